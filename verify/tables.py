"""Numeric tables over the abstract alphabet: the contract between lowering and the explorer.

The explorer never sees patterns, guards or payloads.  The abstraction pass maps every event of
the program to a finite *abstract alphabet* (ids 0..E-1) and turns every automaton of the IR into
the arrays below.  Bit sets over the alphabet are ``uint64`` words: event ``e`` is bit ``e % 64``
of word ``e // 64``; ``W = words(E)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NONE = -1  # "no error" in ThreadTable.error


def words(n_events: int) -> int:
    """Number of uint64 words needed for a bit set over ``n_events`` events."""
    return max(1, (n_events + 63) // 64)


def bitset(events: list[int] | set[int] | frozenset[int] | tuple[int, ...], n_events: int) -> np.ndarray:
    """A ``(W,)`` uint64 bit set holding ``events``."""
    out = np.zeros(words(n_events), dtype=np.uint64)
    for e in events:
        out[e // 64] |= np.uint64(1) << np.uint64(e % 64)
    return out


def members(mask: np.ndarray) -> list[int]:
    """The event ids set in a ``(W,)`` uint64 bit set, ascending."""
    out: list[int] = []
    for w, word in enumerate(mask.tolist()):
        while word:
            low = word & -word
            out.append(w * 64 + low.bit_length() - 1)
            word ^= low
    return out


@dataclass(frozen=True)
class ThreadTable:
    """One scenario-like automaton (scenario, rule, dnn, property or the environment).

    ``nxt[s, e]`` is the next local state when ``e`` is triggered in local state ``s``; it equals
    ``s`` when the thread neither requests nor waits for ``e``.  A negative entry ``-(k + 1)``
    means a nondeterministic move to any of ``alts[k]`` (used for DNN black-box outputs and for
    guards the abstraction cannot decide).
    """

    name: str                      # instance name for reports, e.g. "Phil[0]"
    kind: str                      # the automaton's AutomatonKind (compiler/ir.py)
    state_names: tuple[str, ...]   # printable local-state names; index 0 is the initial state
    req: np.ndarray                # (S, W) uint64: requested events per state
    blk: np.ndarray                # (S, W) uint64: blocked events per state
    nxt: np.ndarray                # (S, E) int32: successor per event (see above)
    alts: tuple[tuple[int, ...], ...] = ()
    prio: np.ndarray | None = None   # (S,) int32 priority of this state's requests (default 0)
    hot: np.ndarray | None = None    # (S,) bool: a liveness obligation holds in this state
    error: np.ndarray | None = None  # (S,) int32: index into ``errors`` or NONE
    errors: tuple[str, ...] = ()     # assertion messages for error states
    error_kinds: tuple[str, ...] = ()  # ErrorKind per entry of ``errors`` (ASSERTION when absent)
    spans: tuple[object, ...] = ()   # optional per-state source span (compiler Span), for reports

    @property
    def n_states(self) -> int:
        return len(self.state_names)


@dataclass(frozen=True)
class ModifierTable:
    """A modifier ⟨Q, q0, δ, f⟩.  It never requests or blocks.

    After the selection picked ``e0`` from the enabled set ``en`` (requested and not blocked), each
    modifier in declaration order maps the current event ``e`` in its local state ``s``:

    - ``kind[s, e] == 0``: unchanged;
    - ``kind[s, e] == 1``: replaced by any event of ``mask[s, e]`` (a computed payload may land in
      several abstract classes, each is a separate successor);
    - ``kind[s, e] == 2``: *pick*: any event of ``mask[s, e] & en``; and, unless an event of
      ``sure[s, e] & en`` is enabled, also the `else`: any event of ``fallback[s, e]``, or ``e`` itself
      when ``fallback[s, e]`` is empty.  ``sure`` (candidates for every payload) is ``mask`` unless the
      pick's guard is undecided by the classes (it relates the candidate to the modified event, or
      reads a local); with ``sure == mask`` this is "the candidates if any is enabled, else the `else`".

    Then the modifier moves on the triggered (final) event with ``nxt`` like a thread.
    """

    name: str
    state_names: tuple[str, ...]
    nxt: np.ndarray                # (S, E) int32, same convention as ThreadTable.nxt
    kind: np.ndarray               # (S, E) int8
    mask: np.ndarray               # (S, E, W) uint64
    fallback: np.ndarray           # (S, E, W) uint64
    alts: tuple[tuple[int, ...], ...] = ()
    spans: tuple[object, ...] = ()
    sure: np.ndarray | None = None  # (S, E, W) uint64, the picks' sure candidates (None: ``mask``)

    @property
    def n_states(self) -> int:
        return len(self.state_names)


@dataclass(frozen=True)
class ProductTables:
    """Everything the explorer needs about one program."""

    event_labels: tuple[str, ...]            # printable abstract events, e.g. "Act(Forward, score∈[0,1/5))"
    threads: tuple[ThreadTable, ...]
    modifiers: tuple[ModifierTable, ...] = ()
    low: np.ndarray | None = None            # (W,) events that are candidates only when nothing else is enabled
    priority: bool = False                   # `strategy priority`: only the highest-priority enabled requests
    # meta["choice_groups"] (per event) and meta["argmax_threads"]: random vs adversarial choices for the
    # livelock check (verify/abstraction.py ``_choice_meta``); absent: every candidate is its own random choice
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def n_events(self) -> int:
        return len(self.event_labels)
