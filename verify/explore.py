"""Breadth-first exploration of the product of b-thread tables.

A global state is a tuple of local states (threads, then modifiers) written in mixed radix:
``code = Σ pc_c · radix_c``.  Each BFS level is a whole numpy array of codes; the only Python loops
run over events, threads and modifiers (and chunks of a big frontier), never over states.  BFS order
makes every reported trace a shortest one.

**State storage.**  When the product of the local state counts is below 2^63 a state is one
``int64`` and the visited set is a bit array over all codes (fastest: it stays in cache) or, for
bigger products, an open-addressing hash set over the ``int64`` codes.  When the product does not fit
(30 template instances of 10 states each are already 10^30), the components are grouped, in order,
into *words* whose radix products stay below 2^63, and a state is a row of ``int64`` words; the
visited set is then an exact hash set over rows (:class:`_RowSet`): the table holds state ids, a
probe compares the whole stored row with the candidate, so no two different states are ever merged.
We chose packed words over byte strings in a Python ``set``: words keep every step vectorized
(successors add per-word deltas, the hash mixes whole columns), cost 8 bytes per word per state
plus two table slots, and the row store doubles as the BFS tree's code array.  Programs that fit one
word keep the single-``int64`` path unchanged.  ``ExploreResult.bytes_per_state`` says what a stored
state costs (visited set, BFS tree, kept edges).

**Bounds.**  Time, states and memory (a :class:`compiler.budget.Budget`) are checked after every
event of every chunk of a frontier, not only between levels; big allocations (a dense bitmap, a hash
table growth, the next chunk) are estimated against ``budget.memory_left()`` first.  A bound, or a
``MemoryError``, ends the search with ``complete=False``, ``stop_reason`` and ``stop_message``, and the
statistics gathered so far.

Semantics (docs/reference.md §2, §7, §10, §12) in one state:

- ``R`` = OR of the threads' requests, ``B`` = OR of their blocks, enabled ``E = R & ~B``;
- a state where some thread is in an error state is a violation of that error's kind
  (``ThreadTable.error_kinds``: "assertion" by default, "range" for an out-of-domain assignment,
  "expression-error" for a partial operation that fails): the
  run ended there, it is not expanded and counts neither as terminal nor as deadlocked;
- ``R`` empty: *terminal* (not an error; a *hot-termination* if some thread is hot), except when an
  environment thread waits for an output there (a state of it that requests nothing): a *stall*;
  ``R`` non-empty and ``E`` empty: *deadlock*;
- candidates: with ``tables.low``, the low events of ``E`` only when ``E`` has no other event; then,
  with ``tables.priority``, only the candidates requested by a thread whose state priority is the
  highest among the threads requesting a candidate;
- every candidate ``e0`` goes through the modifiers in order (``pick`` sees ``E``, not the filtered
  candidates), which yields a set of final events; a final event in ``B`` is a
  *blocked-modification* violation and has no successor; otherwise every thread and modifier moves
  on the final event (negative ``nxt`` entries: any alternative, cartesian product over components);
- *livelock* (programs with an environment): the program can stay, with positive probability, in a
  set of states forever without an environment step (``_livelocks``: the selection among candidates
  is random, DNN values under ``select argmax``, alternatives, modifier outcomes and real-valued
  classes of one concrete event are adversarial).  An environment step is a transition whose final
  event the environment requests in its source state (an input delivered from its sense state); an
  input put in play by a scenario's ``request E replay`` while the environment waits for an output is
  not one.

``transitions`` counts distinct ``(state, final event, successor)`` edges.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from .results import ExploreResult
from .search import PROGRESS_EVERY, _Search
from .tables import ProductTables

try:
    from ..compiler.budget import Budget
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import Budget

__all__ = [
    "explore",
    "state_space_size",
]


def state_space_size(tables: ProductTables) -> int:
    """Product of all local state counts (threads and modifiers), an exact Python int."""
    n = 1
    for t in tables.threads:
        n *= t.n_states
    for m in tables.modifiers:
        n *= m.n_states
    return n


def explore(
    tables: ProductTables,
    *,
    max_states: int | None = None,
    timeout: float | None = None,
    collect_all: bool = False,
    progress: Callable[[dict[str, float]], None] | None = None,
    store_edges: bool | None = None,
    engine: str = "auto",
    progress_every: float = PROGRESS_EVERY,
    max_memory: int | None = None,
    budget: Budget | None = None,
) -> ExploreResult:
    """Explore every reachable state breadth first; check errors (assertion, range), deadlocks, stalls,
    hot states, livelocks and modifier outputs.

    Bounds: ``budget`` (time from its start, states, resident memory from the process's own limits),
    or, without one, a Budget made of ``timeout`` (seconds), ``max_states`` and ``max_memory`` (bytes of
    resident memory; default from RLIMIT_AS, the cgroup's memory.max and the host's free memory).  With
    a budget, ``max_states`` / ``timeout`` may still tighten it.  Every bound is checked inside levels and
    ends the search cleanly with ``complete=False``, ``stop_reason`` and ``stop_message``; so does a
    ``MemoryError``.  ``progress`` gets a dict (depth, states, frontier, transitions, states_per_s,
    seconds) about every 2 s.  ``store_edges``: None keeps the edges the cycle checks need (between hot
    states; not environment steps); True keeps all edges and returns them in ``ExploreResult.edges``;
    False keeps none (no hot-cycle or livelock check).  ``engine``: "auto", "dense", "bits", "hash"
    (one int64 per state) or "wide" (rows of words, forced even when one word would do).
    """
    t0 = time.monotonic()
    if budget is None:
        budget = Budget(timeout=timeout, max_states=max_states, max_memory=max_memory, t0=t0)
    limit = budget.max_states if max_states is None else (
        max_states if budget.max_states is None else min(max_states, budget.max_states))
    deadline = budget.deadline
    if timeout is not None:
        deadline = t0 + timeout if deadline is None else min(deadline, t0 + timeout)
    eff_timeout = timeout if timeout is not None else budget.timeout
    return _Search(tables, budget, limit, deadline, eff_timeout, collect_all, progress, store_edges, engine,
                   progress_every).run()
