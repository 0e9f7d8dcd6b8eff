"""What one exploration returns: statistics, violations with their traces, and the BFS tree.

A global state is a tuple of local states (threads, then modifiers) written in mixed radix:
``code = Σ pc_c · radix_c``.  BFS order makes every reported trace a shortest one.
``transitions`` counts distinct ``(state, final event, successor)`` edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from .tables import ProductTables

KINDS = ("assertion", "range", "deadlock", "stall", "hot-termination", "hot-cycle", "hot-system", "livelock",
         "blocked-modification")

I64 = np.int64
U64 = np.uint64


class Step(NamedTuple):
    """One step of a trace: the selected event, the triggered (final) event, the state after it."""

    selected: int
    event: int
    state: tuple[int, ...]


@dataclass(frozen=True)
class BlockedRequest:
    """In a deadlock: an event someone requests, who requests it and who blocks it (thread indices)."""

    event: int
    requesters: tuple[int, ...]
    blockers: tuple[int, ...]


@dataclass(frozen=True)
class Violation:
    """One violating state.  ``trace`` is None only past DETAIL_LIMIT: call ``ExploreResult.trace``."""

    kind: str                                 # one of KINDS (or another ThreadTable.error_kinds entry)
    code: int                                 # mixed-radix state code (an exact Python int)
    state: tuple[int, ...]                    # local states: threads, then modifiers
    message: str
    trace: tuple[Step, ...] | None            # shortest path from the initial state to ``state``
    state_id: int = -1                        # BFS index of the state in ExploreResult.codes
    depth: int = 0                            # BFS level of the state (= len(trace))
    threads: tuple[int, ...] = ()             # erroring (assertion/range), hot, or stalled environment threads
    blocked: tuple[BlockedRequest, ...] = ()  # deadlock: every requested (hence blocked) event
    event: int | None = None                  # blocked-modification: the selected e0
    final_event: int | None = None            # blocked-modification: the blocked modifier output
    cycle: tuple[Step, ...] = ()              # hot-cycle, livelock: steps from ``state`` back to itself


@dataclass(frozen=True)
class FingerprintStats:
    """What fingerprint mode traded for memory: the fingerprint width, whether it is a bijection of the
    state (one-word states: no collision possible), the bound on the probability that a state was missed
    (docs/check.md, "Fingerprint mode"), the table's bytes and the bytes spilled to disk, and where."""

    bits: int
    exact: bool
    miss_probability: float
    table_bytes: int
    disk_bytes: int
    spill_dir: str


@dataclass(frozen=True, eq=False)
class ExploreResult:
    """Statistics, violations and the BFS tree of one exploration."""

    complete: bool                            # False: stopped by max_states / timeout / memory
    stop_reason: str | None                   # None | "max_states" | "timeout" | "memory"
    states: int                               # reachable states stored
    transitions: int                          # distinct (state, final event, successor) edges
    terminal_states: int                      # states requesting nothing (not errors, not stalls)
    deadlock_states: int
    depth: int                                # deepest BFS level reached
    seconds: float
    engine: str                               # visited set: "dense" | "bits" | "hash" | "wide" | "fingerprint"
    violations: tuple[Violation, ...]         # first (shortest) per kind, or all with collect_all
    violation_counts: dict[str, int]          # violating states per kind (hot-cycle, livelock: cyclic SCCs)
    sizes: tuple[int, ...]                    # local state counts: threads, then modifiers
    radix: tuple[int, ...]                    # global mixed radix (exact Python ints)
    n_threads: int
    reached_thread_states: tuple[np.ndarray, ...]    # (S_i,) bool per thread
    reached_modifier_states: tuple[np.ndarray, ...]  # (Q_j,) bool per modifier
    applied_modifications: tuple[np.ndarray, ...]    # (Q_j, E) bool: kind != 0 entries that were used
    triggered: np.ndarray                     # (W,) uint64: final events of some transition
    selected: np.ndarray                      # (W,) uint64: events selected as e0 somewhere
    packed: np.ndarray                        # (states,) int64 codes, or (states, words) int64 rows (wide)
    parents: np.ndarray                       # (states,) int64 parent state id, -1 for the initial one
    selected_events: np.ndarray               # (states,) int32 e0 that discovered the state, -1 initially
    final_events: np.ndarray                  # (states,) int32 final event that discovered it
    level_offsets: np.ndarray                 # (levels + 1,) int64: level k is ids [off[k], off[k+1])
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # (src, dst, e0, final)
    tables: ProductTables | None = field(default=None, repr=False)
    bytes_per_state: float = 0.0              # memory of the visited set, BFS tree and kept edges per state
    stop_message: str | None = None           # which bound stopped the search and how to raise it
    word_of: tuple[int, ...] = ()             # wide: the word holding each component
    word_radix: tuple[int, ...] = ()          # wide: each component's radix inside its word
    fingerprint: FingerprintStats | None = None   # fingerprint mode's trade (None: the exact mode)

    @property
    def wide(self) -> bool:
        """Whether states are rows of several int64 words (the product does not fit one)."""
        return self.packed.ndim == 2

    @cached_property
    def codes(self) -> np.ndarray:
        """(states,) state codes in BFS order (index = state id): int64, or exact Python ints (object
        dtype) on the wide path."""
        if not self.wide:
            return self.packed
        n_words = self.packed.shape[1]
        base = [0] * n_words
        for c, w in enumerate(self.word_of):
            if self.word_radix[c] == 1:
                base[w] = self.radix[c]
        out = np.zeros(self.packed.shape[0], dtype=object)
        for w in range(n_words):
            out = out + self.packed[:, w].astype(object) * base[w]
        return out

    def decode(self, code: int) -> tuple[int, ...]:
        """Local states (threads, then modifiers) of a state code."""
        return tuple((int(code) // r) % s for r, s in zip(self.radix, self.sizes, strict=True))

    def _row(self, code: int) -> np.ndarray:
        row = np.zeros(self.packed.shape[1], dtype=I64)
        for c, pc in enumerate(self.decode(code)):
            row[self.word_of[c]] += pc * self.word_radix[c]
        return row

    def state_at(self, state_id: int) -> tuple[int, ...]:
        """Local states of a stored state id."""
        if not self.wide:
            return self.decode(int(self.packed[state_id]))
        row = self.packed[state_id]
        return tuple((int(row[w]) // r) % s for w, r, s in zip(self.word_of, self.word_radix, self.sizes, strict=True))

    def state_id(self, code: int) -> int:
        """BFS index of a stored state code, or -1."""
        code = int(code)
        if code < 0 or code >= self.radix[-1] * self.sizes[-1]:
            return -1
        if self.wide:
            hits = np.flatnonzero((self.packed == self._row(code)).all(axis=1))
        else:
            hits = np.flatnonzero(self.packed == code)
        return int(hits[0]) if hits.size else -1

    def trace_to(self, state_id: int) -> tuple[Step, ...]:
        """Shortest path (as found by BFS) from the initial state to a stored state."""
        ids: list[int] = []
        i = int(state_id)
        while i > 0:
            ids.append(i)
            i = int(self.parents[i])
        ids.reverse()
        return tuple(Step(int(self.selected_events[k]), int(self.final_events[k]), self.state_at(k)) for k in ids)

    def trace(self, violation: Violation | int) -> list[Step]:
        """The steps from the initial state to a violation (or a state id)."""
        if isinstance(violation, Violation):
            if violation.trace is not None:
                return list(violation.trace)
            sid = violation.state_id if violation.state_id >= 0 else self.state_id(violation.code)
            return list(self.trace_to(sid))
        return list(self.trace_to(int(violation)))

    def first(self, kind: str) -> Violation | None:
        """The first reported violation of a kind."""
        return next((v for v in self.violations if v.kind == kind), None)

    def kinds(self) -> set[str]:
        """The violation kinds found."""
        return {v.kind for v in self.violations}
