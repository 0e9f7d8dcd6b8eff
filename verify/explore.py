"""Explore the product of b-thread tables: the checker's entry, :func:`explore`.

The search is breadth first over whole arrays of mixed-radix state codes, so every reported trace is
a shortest one.  Its parts, one module each: the tables arranged for vectorized lookups
(verify/product.py), the visited sets (verify/visited.py; fingerprint mode's BFS tree on disk:
verify/spill.py), the level loop and its bounds
(verify/search.py), the cycle checks: hot cycles, hot systems, livelocks (verify/liveness.py), the
violations with their traces and messages (verify/violations.py), and what one exploration returns
(verify/results.py).

**The abstract selection.**  The checker applies the rules of one synchronization that
:mod:`bpc.runtime.sync` owns for the run time (docs/architecture.md, "One synchronization"; the
language: docs/reference.md §2, §7, §10, §12), in the same order and the same words.  Under each
rule, what it is on the abstract tables (events are the payload classes of verify/abstraction.py,
``R``/``B``/``E`` bit sets over them), where every choice the run time makes from a seeded stream or
a DNN's scores is explored instead of drawn:

1. **Enabled events.** Every automaton's current state contributes its requested events (its
   *sites*: static events, computed payloads, the environment's inputs, a DNN's outputs, a `replay`)
   and its blocks. An event is enabled when it is requested and no block matches it.
   Here: ``R`` = OR of the threads' requests, ``B`` = OR of their blocks, enabled ``E = R & ~B``.
2. **Outcome of the state.** Nothing requested: `terminal` (with an environment waiting for an
   output: `stall`; `outcome.Outcome`). Something requested, nothing enabled: `deadlock`, with who
   blocked what. An error state (assertion, range, expression-error) reports its kind at its span; a
   property then starts over as `plan.Restart` says (initial state, locals, no captures).
   Here: a state where some thread is in an error state is a violation of that error's kind
   (``ThreadTable.error_kinds``: "assertion" by default, "range" for an out-of-domain assignment,
   "expression-error" for a partial operation that fails): the run ended there, it is not expanded and
   counts neither as terminal nor as deadlocked.  ``R`` empty: terminal (a *hot-termination* if some
   thread is hot), a *stall* when an environment thread waits for an output there (a state of it that
   requests nothing); ``R`` non-empty and ``E`` empty: *deadlock* (``blocked_requests``: who blocked what).
3. **Candidate tiers.** Input events only when nothing else is enabled. Under `strategy priority`
   only the highest priority. Where a DNN decides (the first, in declaration order, with a candidate
   output), its outputs by its `select` (`sync.DnnKind`).
   Here: with ``tables.low``, the low (input) events of ``E`` only when ``E`` has no other event; then,
   with ``tables.priority``, only the candidates requested by a thread whose state priority is the
   highest among the threads requesting a candidate.  Every candidate of the tier is kept, a superset
   of what a deciding DNN may select; the livelock check tells the choices the run time can make from
   the others.
4. **The draw.** From the episode's seeded stream (runtime/selection.py): uniform over the
   candidates in slot order when there are two or more; DNN `sample` always draws once (inverse CDF
   over the enabled scores, renormalised when some are blocked); `argmax` draws nothing.
   Here: nothing is drawn; every candidate is explored.  The livelock check counts a uniform or
   `sample` draw as random (each candidate has positive probability) and an `argmax` DNN's choice as
   adversarial (its scores are unknown).
5. **Modifiers.** Every modifier, in declaration order, maps the selected event (`modify`); a
   blocked result ends the episode as `blocked-modification`.
   Here: every candidate ``e0`` goes through the modifiers in order (``pick`` sees ``E``, not the
   filtered candidates), which yields a set of final events; a final event in ``B`` is a
   *blocked-modification* violation and has no successor.
6. **Transitions.** Every automaton and modifier takes its first matching edge, the first branch
   whose `require` steps hold (applying its `x = e` steps), and keeps the event where the edge binds
   it. A partial operation that fails on the way is an `expression-error`.
   Here: the edges are already resolved into the tables; every thread and modifier moves on the final
   event (negative ``nxt`` entries: any alternative, cartesian product over components), and a failing
   operation leads to an error state (rule 2).

On top of the states, *livelock* (programs with an environment; verify/liveness.py): the program can
stay, with positive probability, in a set of states forever without an environment step.
``transitions`` counts distinct ``(state, final event, successor)`` edges.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from .results import ExploreResult
from .search import PROGRESS_EVERY, Search
from .tables import ProductTables

try:
    from ..compiler.budget import Budget
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import Budget

__all__ = [
    "explore",
    "search_bounds",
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
    fingerprint: bool = False,
    spill_dir: str | None = None,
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
    ``fingerprint``: keep only 64-bit fingerprints of the states in memory and the BFS tree on disk, in a
    temporary folder under ``spill_dir`` (default: the system's) removed before this returns; the
    result's tree is then mapped from the removed files (verify/spill.py).  ``engine`` is then ignored.
    """
    budget, limit, deadline, eff_timeout = search_bounds(budget, max_states, timeout, max_memory)
    return Search(tables, budget, limit, deadline, eff_timeout, collect_all, progress, store_edges, engine,
                  progress_every, fingerprint=fingerprint, spill_dir=spill_dir).run()


def search_bounds(budget: Budget | None, max_states: int | None, timeout: float | None, max_memory: int | None
                  ) -> tuple[Budget, int | None, float | None, float | None]:
    """:func:`explore`'s bounds as the search takes them: (budget, state bound, deadline, time limit); a
    ``max_states`` or ``timeout`` given beside a budget tightens it (verify/distributed.py shares it)."""
    t0 = time.monotonic()
    if budget is None:
        budget = Budget(timeout=timeout, max_states=max_states, max_memory=max_memory, t0=t0)
    limit = budget.max_states if max_states is None else (
        max_states if budget.max_states is None else min(max_states, budget.max_states))
    deadline = budget.deadline
    if timeout is not None:
        deadline = t0 + timeout if deadline is None else min(deadline, t0 + timeout)
    eff_timeout = timeout if timeout is not None else budget.timeout
    return budget, limit, deadline, eff_timeout
