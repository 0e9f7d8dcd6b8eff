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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import numpy as np

from .tables import NONE, ProductTables, members, words

try:
    from ..compiler.budget import HINTS, Budget, Exhausted
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import HINTS, Budget, Exhausted

__all__ = [
    "BlockedRequest",
    "ExploreResult",
    "Step",
    "Violation",
    "blocked_requests",
    "explore",
    "state_space_size",
]

KINDS = ("assertion", "range", "deadlock", "stall", "hot-termination", "hot-cycle", "hot-system", "livelock",
         "blocked-modification")
DETAIL_LIMIT = 1000        # violations that get an eager trace and deadlock details (collect_all)
DENSE_MAX = 1 << 33        # largest product indexed by a dense visited bit array (1 GiB)
PROGRESS_EVERY = 2.0       # seconds between progress callbacks
WORD_LIMIT = 1 << 63       # a word's radix product stays below this (tests lower it to force many words)
CHUNK_BYTES = 48 << 20     # per-chunk working memory a frontier is cut to
STACK_MIN = 32             # more components (threads) than this: one matrix decode (stacked tables)
PHASE = "exploring the state space"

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
    engine: str                               # visited set: "dense" | "bits" | "hash" | "wide"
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


def state_space_size(tables: ProductTables) -> int:
    """Product of all local state counts (threads and modifiers), an exact Python int."""
    n = 1
    for t in tables.threads:
        n *= t.n_states
    for m in tables.modifiers:
        n *= m.n_states
    return n


# --------------------------------------------------------------------------------------------
# visited sets

Reserve = Callable[[int, str], None]


def _no_reserve(nbytes: int, what: str) -> None:
    return None


class _DenseTags:
    """``mark[code]`` = 0 unseen, else a batch tag; the same array dedupes within a batch (last writer wins)."""

    name = "dense"

    def __init__(self, size: int) -> None:
        self.mark = np.zeros(size, dtype=np.int32)  # calloc: untouched pages cost nothing

    def nbytes(self) -> int:
        return int(self.mark.nbytes)

    def insert(self, keys: np.ndarray) -> np.ndarray:
        """Indices into ``keys`` of one occurrence of every key not seen before; marks them seen."""
        fresh = np.flatnonzero(self.mark[keys] == 0)
        if fresh.size == 0:
            return fresh
        cand = keys[fresh]
        tag = np.arange(1, cand.size + 1, dtype=np.int32)
        self.mark[cand] = tag
        return fresh[self.mark[cand] == tag]


class _DenseBits:
    """One bit per code (P/8 bytes) for products too big for tags; dedupes a batch with np.unique."""

    name = "bits"

    def __init__(self, size: int) -> None:
        self.bits = np.zeros((size + 7) // 8, dtype=np.uint8)

    def nbytes(self) -> int:
        return int(self.bits.nbytes)

    def insert(self, keys: np.ndarray) -> np.ndarray:
        shift = (keys & 7).astype(np.uint8)
        fresh = np.flatnonzero(((self.bits[keys >> 3] >> shift) & np.uint8(1)) == 0)
        if fresh.size == 0:
            return fresh
        _, first = np.unique(keys[fresh], return_index=True)
        won = fresh[first]
        k = keys[won]
        np.bitwise_or.at(self.bits, k >> 3, np.left_shift(np.uint8(1), (k & 7).astype(np.uint8)))
        return won


_SM1 = U64(0x9E3779B97F4A7C15)
_SM2 = U64(0xBF58476D1CE4E5B9)
_SM3 = U64(0x94D049BB133111EB)


def splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finalizer on an int64/uint64 array (wrapping uint64 arithmetic)."""
    z = x.view(U64) + _SM1
    z = (z ^ (z >> U64(30))) * _SM2
    z = (z ^ (z >> U64(27))) * _SM3
    return z ^ (z >> U64(31))


class _HashSet:
    """Open addressing over int64 keys, linear probing, vectorized batch claim of empty slots.

    Slots hold ``key + 1`` (0 = empty) so a fresh table is all zeros.  A batch is resolved in rounds:
    a key that meets itself is old; keys that meet an empty slot write their batch position into
    ``claim`` and the last writer wins the slot; the losers look at the same slot again next round;
    keys that meet another key probe the next slot.
    """

    name = "hash"

    def __init__(self, log2_capacity: int = 16, reserve: Reserve = _no_reserve) -> None:
        self.reserve = reserve
        self._alloc(log2_capacity)
        self.count = 0

    def nbytes(self) -> int:
        return int(self.table.nbytes + self.claim.nbytes)

    def _alloc(self, log2_capacity: int) -> None:
        self.log2 = log2_capacity
        self.table = np.zeros(1 << log2_capacity, dtype=I64)
        self.claim = np.zeros(1 << log2_capacity, dtype=I64)
        self.mask = U64((1 << log2_capacity) - 1)

    def _grow(self, needed: int) -> None:
        log2 = self.log2
        while (1 << log2) < 2 * needed:
            log2 += 1
        self.reserve(16 << log2, "growing the visited set")
        old = self.table[self.table != 0] - 1
        self._alloc(log2)
        self.count = 0
        self._insert(old)

    def insert(self, keys: np.ndarray) -> np.ndarray:
        if self.count + keys.size > (1 << self.log2) // 2:
            self._grow(self.count + keys.size)
        return self._insert(keys)

    def _insert(self, keys: np.ndarray) -> np.ndarray:
        stored = keys + 1
        slot = (splitmix64(keys) & self.mask).astype(I64)
        pending = np.arange(keys.size, dtype=I64)
        won_all: list[np.ndarray] = []
        table, claim, wrap = self.table, self.claim, int(self.mask)
        while pending.size:
            s = slot[pending]
            cur = table[s]
            k = stored[pending]
            empty = cur == 0
            other = (cur != k) & ~empty
            e_pos = pending[empty]
            e_slot = s[empty]
            again: list[np.ndarray] = []
            if e_pos.size:
                claim[e_slot] = e_pos
                won = claim[e_slot] == e_pos
                table[e_slot[won]] = stored[e_pos[won]]
                won_all.append(e_pos[won])
                again.append(e_pos[~won])
            if other.any():
                o_pos = pending[other]
                slot[o_pos] = (s[other] + 1) & wrap
                again.append(o_pos)
            pending = np.concatenate(again) if again else pending[:0]
        out = np.concatenate(won_all) if won_all else np.zeros(0, dtype=I64)
        self.count += out.size
        return out


def _row_hash(rows: np.ndarray) -> np.ndarray:
    """A 64-bit hash of every row of an (n, words) int64 array (splitmix64 chained over the words)."""
    h = splitmix64(np.ascontiguousarray(rows[:, 0]))
    for w in range(1, rows.shape[1]):
        h = splitmix64(h ^ np.ascontiguousarray(rows[:, w]).view(U64))
    return h


class _RowSet:
    """An exact hash set over rows of int64 words (wide states), in insertion order.

    ``rows[:count]`` holds every inserted row; id ``k`` is the k-th one inserted, which is the BFS id
    because the search inserts states in BFS order.  The table holds ``id + 1`` (0 = empty) under linear
    probing; a probe that meets a stored id compares the stored row with the candidate word by word, so
    the hash only places rows and never decides equality.  A batch is resolved in rounds like
    :class:`_HashSet`; a winner's row is appended at once so the losers of that slot compare against it
    next round.  ``last_ids`` holds, after ``insert``, the id of every key of the batch.
    """

    name = "wide"

    def __init__(self, n_words: int, reserve: Reserve = _no_reserve, log2_capacity: int = 12) -> None:
        self.reserve = reserve
        self.n_words = n_words
        self.rows = np.zeros((1 << (log2_capacity - 1), n_words), dtype=I64)
        self.count = 0
        self._alloc(log2_capacity)
        self.last_ids = np.zeros(0, dtype=I64)

    def nbytes(self) -> int:
        return int(self.table.nbytes + self.claim.nbytes + self.rows.nbytes)

    def _alloc(self, log2_capacity: int) -> None:
        self.log2 = log2_capacity
        self.table = np.zeros(1 << log2_capacity, dtype=I64)
        self.claim = np.zeros(1 << log2_capacity, dtype=np.int32)
        self.mask = U64((1 << log2_capacity) - 1)

    def _grow(self, needed: int) -> None:
        log2 = self.log2
        while (1 << log2) < 2 * needed:
            log2 += 1
        if log2 != self.log2:
            self.reserve(12 << log2, "growing the visited set")
            self._alloc(log2)
            ids = np.arange(self.count, dtype=I64)
            self._place(ids, _row_hash(self.rows[: self.count]))
        if self.rows.shape[0] < needed:
            cap = max(needed, 2 * self.rows.shape[0])
            self.reserve(cap * self.n_words * 8, "growing the state store")
            grown = np.zeros((cap, self.n_words), dtype=I64)
            grown[: self.count] = self.rows[: self.count]
            self.rows = grown

    def _place(self, ids: np.ndarray, h: np.ndarray) -> None:
        """Put distinct stored ids into a fresh table (no comparisons needed)."""
        slot = (h & self.mask).astype(I64)
        pending = np.arange(ids.size, dtype=I64)
        table, claim, wrap = self.table, self.claim, int(self.mask)
        while pending.size:
            s = slot[pending]
            empty = table[s] == 0
            e_pos, e_slot = pending[empty], s[empty]
            claim[e_slot] = e_pos
            won = claim[e_slot] == e_pos
            table[e_slot[won]] = ids[e_pos[won]] + 1
            busy = pending[~empty]
            slot[busy] = (slot[busy] + 1) & wrap
            pending = np.concatenate([e_pos[~won], busy])

    def insert(self, keys: np.ndarray) -> np.ndarray:
        """Positions in ``keys`` (in id order) of the rows not seen before; stores them."""
        n = keys.shape[0]
        if self.count + n > (1 << self.log2) // 2 or self.count + n > self.rows.shape[0]:
            self._grow(self.count + n)
        ids_all = np.full(n, -1, dtype=I64)
        slot = (_row_hash(keys) & self.mask).astype(I64)
        pending = np.arange(n, dtype=I64)
        won_all: list[np.ndarray] = []
        table, claim, wrap = self.table, self.claim, int(self.mask)
        while pending.size:
            s = slot[pending]
            cur = table[s]
            empty = cur == 0
            busy = np.flatnonzero(~empty)
            again: list[np.ndarray] = []
            if busy.size:
                b_pos = pending[busy]
                stored = cur[busy] - 1
                same = (self.rows[stored] == keys[b_pos]).all(axis=1)
                ids_all[b_pos[same]] = stored[same]
                o_pos = b_pos[~same]
                slot[o_pos] = (slot[o_pos] + 1) & wrap
                again.append(o_pos)
            e_pos, e_slot = pending[empty], s[empty]
            if e_pos.size:
                claim[e_slot] = e_pos
                won = claim[e_slot] == e_pos
                w_pos = e_pos[won]
                new_ids = self.count + np.arange(w_pos.size, dtype=I64)
                self.rows[self.count: self.count + w_pos.size] = keys[w_pos]
                self.count += w_pos.size
                table[e_slot[won]] = new_ids + 1
                ids_all[w_pos] = new_ids
                won_all.append(w_pos)
                again.append(e_pos[~won])
            pending = np.concatenate(again) if again else pending[:0]
        self.last_ids = ids_all
        return np.concatenate(won_all) if won_all else np.zeros(0, dtype=I64)


def _mem_available() -> int:
    """MemAvailable in bytes (8 GiB when /proc/meminfo cannot be read)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 << 30


# --------------------------------------------------------------------------------------------
# compiled model


def _bit(e: int) -> tuple[int, np.uint64]:
    return e >> 6, U64(1 << (e & 63))


class _Model:
    """The tables rearranged for vectorized lookups: per-component columns, deltas and care sets.

    ``wide``: components are grouped in order into ``n_words`` words (``word_of``), each with its own
    radix (``wradix``) below WORD_LIMIT; a state is then a row of words.  Otherwise one word, and
    ``wradix`` is the global radix."""

    def __init__(self, tables: ProductTables, force_wide: bool = False) -> None:
        self.tables = tables
        self.E = tables.n_events
        self.W = words(self.E)
        self.N = len(tables.threads)
        self.M = len(tables.modifiers)
        comps: list[tuple[str, np.ndarray, tuple[tuple[int, ...], ...], int]] = []
        for t in tables.threads:
            comps.append((t.name, np.asarray(t.nxt), t.alts, t.n_states))
        for m in tables.modifiers:
            comps.append((m.name, np.asarray(m.nxt), m.alts, m.n_states))
        self.K = len(comps)
        self.sizes = [c[3] for c in comps]
        radix: list[int] = []
        r = 1
        for s in self.sizes:
            if s < 1:
                raise ValueError("explore: every automaton needs at least one state")
            radix.append(r)
            r *= s
        self.product = r
        self.radix = radix
        self.wide = force_wide or r > (1 << 63) - 1
        limit = WORD_LIMIT if self.wide else 1 << 63
        self.word_of: list[int] = []
        self.wradix: list[int] = []
        w, wr = 0, 1
        for s in self.sizes:
            if wr > 1 and wr * s >= limit:
                w, wr = w + 1, 1
            if s >= 1 << 63:
                raise ValueError("explore: an automaton has more than 2^63 states")
            self.word_of.append(w)
            self.wradix.append(wr)
            wr *= s
        self.n_words = w + 1
        self.last_in_word = [c == self.K - 1 or self.word_of[c + 1] != self.word_of[c] for c in range(self.K)]
        E, W = self.E, self.W

        # transitions: deterministic deltas per (component, event) column, alternatives padded
        self.dcol: list[np.ndarray] = []       # (E, S) per component: row e is the delta column of event e
        self.ncol: list[np.ndarray] = []
        self.alt_tab: list[np.ndarray] = []
        self.alt_cnt: list[np.ndarray] = []
        self.care_det: list[list[int]] = [[] for _ in range(E)]
        self.care_alt: list[list[int]] = [[] for _ in range(E)]
        for c, (name, nxt, alts, S) in enumerate(comps):
            if nxt.shape != (S, E):
                raise ValueError(f"explore: {name}.nxt has shape {nxt.shape}, expected {(S, E)}")
            nxt = nxt.astype(I64)
            if nxt.size and (nxt.max() >= S or nxt.min() < -len(alts)):
                raise ValueError(f"explore: {name}.nxt has an entry out of range")
            clean = [tuple(sorted(set(a))) for a in alts]
            for a in clean:
                if not a or min(a) < 0 or max(a) >= S:
                    raise ValueError(f"explore: {name} has an empty or out-of-range alternative list")
            width = max((len(a) for a in clean), default=1)
            tab = np.zeros((max(1, len(clean)), width), dtype=I64)
            cnt = np.zeros(max(1, len(clean)), dtype=I64)
            for k, a in enumerate(clean):
                tab[k, : len(a)] = a
                cnt[k] = len(a)
            self.alt_tab.append(tab)
            self.alt_cnt.append(cnt)
            states = np.arange(S, dtype=I64)[:, None]
            delta = np.where(nxt >= 0, (nxt - states) * self.wradix[c], 0).astype(I64)
            self.dcol.append(np.ascontiguousarray(delta.T))
            self.ncol.append(np.ascontiguousarray(nxt.T))
            alt_cols = (nxt < 0).any(axis=0)
            det_cols = (delta != 0).any(axis=0) & ~alt_cols
            for e in np.flatnonzero(alt_cols).tolist():
                self.care_alt[e].append(c)
            for e in np.flatnonzero(det_cols).tolist():
                self.care_det[e].append(c)
        # wide: the deterministic movers of each event grouped by word
        self.det_words: list[list[tuple[int, list[int]]]] = []
        for e in range(E):
            groups: dict[int, list[int]] = {}
            for c in self.care_det[e]:
                groups.setdefault(self.word_of[c], []).append(c)
            self.det_words.append(sorted(groups.items()))

        # thread masks
        self.req: list[np.ndarray] = []
        self.blk: list[np.ndarray] = []
        self.hot: list[np.ndarray | None] = []
        self.err: list[np.ndarray | None] = []
        self.errkind: list[np.ndarray | None] = []     # (S,) index into err_kinds, -1: no error
        self.err_kinds: list[str] = []
        self.prio: list[np.ndarray] = []
        for t in tables.threads:
            S = t.n_states
            for nm, arr in (("req", t.req), ("blk", t.blk)):
                if np.asarray(arr).shape != (S, W):
                    raise ValueError(f"explore: {t.name}.{nm} has shape {np.asarray(arr).shape}, expected {(S, W)}")
            for nm, opt in (("prio", t.prio), ("hot", t.hot), ("error", t.error)):
                if opt is not None and np.asarray(opt).shape != (S,):
                    raise ValueError(f"explore: {t.name}.{nm} has shape {np.asarray(opt).shape}, expected {(S,)}")
            self.req.append(np.ascontiguousarray(t.req, dtype=U64))
            self.blk.append(np.ascontiguousarray(t.blk, dtype=U64))
            hot = None if t.hot is None else np.asarray(t.hot, dtype=np.bool_)
            self.hot.append(hot if hot is not None and hot.any() else None)
            err = None if t.error is None else np.asarray(t.error) != NONE
            self.err.append(err if err is not None and err.any() else None)
            if err is not None and err.any():
                assert t.error is not None
                ek = np.full(S, -1, dtype=I64)
                for s in np.flatnonzero(err).tolist():
                    k = int(t.error[s])
                    kind = t.error_kinds[k] if 0 <= k < len(t.error_kinds) and t.error_kinds[k] else "assertion"
                    if kind not in self.err_kinds:
                        self.err_kinds.append(kind)
                    ek[s] = self.err_kinds.index(kind)
                self.errkind.append(ek)
            else:
                self.errkind.append(None)
            self.prio.append(np.zeros(S, dtype=I64) if t.prio is None else np.asarray(t.prio, dtype=I64))
        self.has_hot = any(h is not None for h in self.hot)
        self.has_err = any(e is not None for e in self.err)
        self.low = None if tables.low is None else np.asarray(tables.low, dtype=U64).reshape(W)
        if self.low is not None and not self.low.any():
            self.low = None

        # the environment: its waiting states (stalls) and which (state, event) pairs are its steps
        self.env = [i for i, t in enumerate(tables.threads) if t.kind == "environment"]
        self.env_wait: dict[int, np.ndarray] = {}
        self.env_step: dict[int, np.ndarray] = {}
        for i in self.env:
            rq = self.req[i]
            self.env_wait[i] = np.asarray(~rq.any(axis=1), dtype=np.bool_)
            bits = np.zeros((rq.shape[0], E), dtype=np.bool_)
            for e in range(E):
                w_, b_ = _bit(e)
                bits[:, e] = (rq[:, w_] & b_) != 0
            self.env_step[i] = bits
        self.has_stall = any(wt.any() for wt in self.env_wait.values())

        # many components: local states decoded as one (F, K) matrix, thread tables stacked
        self.matrix = self.K > STACK_MIN
        self.stack = self.N > STACK_MIN
        self.all_off = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(I64)
        self.wo_arr = np.asarray(self.word_of, dtype=I64)
        self.wr_arr = np.asarray(self.wradix, dtype=I64)
        self.sz_arr = np.asarray(self.sizes, dtype=I64)
        if self.stack:
            self.st_off = self.all_off[: self.N]
            self.st_req = np.concatenate(self.req)
            self.st_blk = np.concatenate(self.blk)
            self.st_hot = np.concatenate([np.zeros(t.n_states, np.bool_) if h is None else h
                                          for t, h in zip(tables.threads, self.hot, strict=True)])
            self.st_ek = np.concatenate([np.full(t.n_states, -1, I64) if ek is None else ek
                                         for t, ek in zip(tables.threads, self.errkind, strict=True)])
            self.st_prio = np.concatenate(self.prio)

        # modifiers
        self.mkind: list[np.ndarray] = []
        self.mkind_col: list[np.ndarray] = []
        self.mmask: list[np.ndarray] = []
        self.mfall: list[np.ndarray] = []
        for m in tables.modifiers:
            S = m.n_states
            self.mkind.append(np.asarray(m.kind, dtype=np.int8).reshape(S, E))
            self.mkind_col.append(np.ascontiguousarray(self.mkind[-1].T))
            self.mmask.append(np.asarray(m.mask, dtype=U64).reshape(S, E, W))
            self.mfall.append(np.asarray(m.fallback, dtype=U64).reshape(S, E, W))

    # ---------------------------------------------------------------------------------------

    def initial(self) -> np.ndarray:
        return np.zeros((1, self.n_words) if self.wide else 1, dtype=I64)

    def empty(self) -> np.ndarray:
        return np.zeros((0, self.n_words) if self.wide else 0, dtype=I64)

    def component(self, codes: np.ndarray, c: int) -> np.ndarray:
        """Local states of component ``c`` for a code array (shifts and masks where the radix allows)."""
        r, s = self.wradix[c], self.sizes[c]
        col = codes[:, self.word_of[c]] if self.wide else codes
        if s == 1:
            return np.zeros(col.shape[0], dtype=I64)
        last = self.last_in_word[c]
        if r & (r - 1) == 0 and s & (s - 1) == 0:      # bit field
            x = col >> (r.bit_length() - 1) if r > 1 else col
            return x if last else x & (s - 1)
        if r == 1:
            return col % s
        if last:
            return col // r
        return (col // r) % s

    def decode_matrix(self, codes: np.ndarray) -> np.ndarray:
        """(F, K) local states of a code array, all components at once."""
        if self.wide:
            return (codes[:, self.wo_arr] // self.wr_arr) % self.sz_arr
        return (codes[:, None] // self.wr_arr) % self.sz_arr

    def decode(self, codes: np.ndarray) -> list[np.ndarray]:
        """Per-component local states of a code array."""
        return [self.component(codes, c) for c in range(self.K)]

    def decode_at(self, codes: np.ndarray, k: int) -> tuple[int, ...]:
        """Local states of the k-th code of an array."""
        if not self.wide:
            return self.decode_one(int(codes[k]))
        row = codes[k].tolist()
        return tuple((row[w] // r) % s for w, r, s in zip(self.word_of, self.wradix, self.sizes, strict=True))

    def code_at(self, codes: np.ndarray, k: int) -> int:
        """The exact mixed-radix code (a Python int) of the k-th code of an array."""
        if not self.wide:
            return int(codes[k])
        return sum(pc * r for pc, r in zip(self.decode_at(codes, k), self.radix, strict=True))

    def decode_one(self, code: int) -> tuple[int, ...]:
        return tuple((int(code) // r) % s for r, s in zip(self.radix, self.sizes, strict=True))

    def successors(
        self, codes: np.ndarray, pcs: list[np.ndarray], rows: np.ndarray, e: int
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """Successor codes of ``rows`` on final event ``e``; ``src`` maps each back to its row position
        (None: one successor per row, in order)."""
        base = codes[rows]
        wide = self.wide
        if wide:
            for w, cs in self.det_words[e]:
                d = self.dcol[cs[0]][e][pcs[cs[0]][rows]]
                for c in cs[1:]:
                    d += self.dcol[c][e][pcs[c][rows]]
                base[:, w] += d
        else:
            for c in self.care_det[e]:
                base += self.dcol[c][e][pcs[c][rows]]
        if not self.care_alt[e]:
            return None, base
        src = np.arange(rows.size, dtype=I64)
        for c in self.care_alt[e]:
            p = pcs[c][rows[src]]
            nx = self.ncol[c][e][p]
            w = self.word_of[c]
            if wide:
                base[:, w] += self.dcol[c][e][p]
            else:
                base += self.dcol[c][e][p]
            nd = np.flatnonzero(nx < 0)
            if nd.size == 0:
                continue
            k = -nx[nd] - 1
            cnt = self.alt_cnt[c][k]
            keep = np.flatnonzero(nx >= 0)
            parts_src = [src[keep]]
            parts_code = [base[keep]]
            r = self.wradix[c]
            for t in range(int(cnt.max())):
                sel = np.flatnonzero(cnt > t)
                j = nd[sel]
                parts_src.append(src[j])
                moved = base[j]
                if wide:
                    moved[:, w] += (self.alt_tab[c][k[sel], t] - p[j]) * r
                else:
                    moved += (self.alt_tab[c][k[sel], t] - p[j]) * r
                parts_code.append(moved)
            src = np.concatenate(parts_src)
            base = np.concatenate(parts_code)
        return src, base

def _expand_bits(masks: np.ndarray, E: int) -> tuple[np.ndarray, np.ndarray]:
    """(position, event) for every bit set in an (n, W) mask array, grouped by event."""
    pos: list[np.ndarray] = []
    evs: list[np.ndarray] = []
    if masks.shape[0] == 0:
        return np.zeros(0, dtype=I64), np.zeros(0, dtype=I64)
    union = np.bitwise_or.reduce(masks, axis=0)
    for e in range(E):
        w, b = _bit(e)
        if not (union[w] & b):
            continue
        p = np.flatnonzero(masks[:, w] & b)
        pos.append(p)
        evs.append(np.full(p.size, e, dtype=I64))
    if not pos:
        return np.zeros(0, dtype=I64), np.zeros(0, dtype=I64)
    return np.concatenate(pos), np.concatenate(evs)


def _has_bit(masks: np.ndarray, ev: np.ndarray) -> np.ndarray:
    """masks[i] contains event ev[i], for an (n, W) mask array."""
    word = masks[np.arange(ev.size), ev >> 6]
    return ((word >> (ev & 63).astype(U64)) & U64(1)) != 0


# --------------------------------------------------------------------------------------------
# the search


@dataclass
class _Found:
    """Violating state ids found so far, per kind (only the first unless collect_all), and counts."""

    collect_all: bool
    hits: dict[str, list[int]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, kind: str, ids: np.ndarray) -> None:
        if ids.size == 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + int(ids.size)
        lst = self.hits.setdefault(kind, [])
        if self.collect_all:
            lst.extend(ids.tolist())
        elif not lst:
            lst.append(int(ids[0]))


_Visited = _DenseTags | _DenseBits | _HashSet | _RowSet


def _make_visited(engine: str, model: _Model, reserve: Reserve, memory_left: int) -> _Visited:
    """The visited set: one bit per code while the product allows (fastest in our measurements: it
    stays in cache) and its bitmap fits in half the memory left, else a hash set; "dense" (4-byte tags
    per code) on request; rows of words when the product does not fit one int64."""
    product = model.product
    if model.wide:
        if engine not in ("auto", "wide"):
            raise ValueError(f"explore: engine {engine!r} needs a product below 2^63; this one is {product} "
                             "(use engine 'wide' or 'auto')")
        return _RowSet(model.n_words, reserve)
    if engine == "auto":
        engine = "bits" if product <= DENSE_MAX and product // 8 <= max(0, memory_left) // 2 else "hash"
    if engine in ("dense", "bits") and product > DENSE_MAX:
        raise ValueError(f"explore: engine {engine!r} needs a product of at most {DENSE_MAX} codes")
    if engine == "dense":
        reserve(4 * product, "allocating the visited set")
        return _DenseTags(product)
    if engine == "bits":
        reserve(product // 8, "allocating the visited set")
        return _DenseBits(product)
    if engine == "hash":
        return _HashSet(reserve=reserve)
    raise ValueError(f"explore: unknown engine {engine!r}")


class _Out:
    """The new states one level finds, in discovery order (which is BFS id order)."""

    def __init__(self) -> None:
        self.codes: list[np.ndarray] = []
        self.parent: list[np.ndarray] = []
        self.e0: list[np.ndarray] = []
        self.fin: list[np.ndarray] = []
        self.count = 0


class _Level:
    """One chunk of a frontier being expanded: its codes, first state id and local states."""

    def __init__(self, codes: np.ndarray, offset: int, pcs: list[np.ndarray], out: _Out,
                 P: np.ndarray | None = None) -> None:
        self.codes = codes
        self.offset = offset
        self.pcs = pcs
        self.out = out
        self.P = P              # (F, K) local states as one matrix (many components), else None


def _concat_free(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
    """Concatenate and empty a list of arrays, dropping each part once copied (the peak is one part,
    not a second copy of everything)."""
    if not parts:
        return empty
    if len(parts) == 1:
        return parts.pop()
    total = sum(p.shape[0] for p in parts)
    out = np.empty((total,) + parts[0].shape[1:], dtype=parts[0].dtype)
    at = 0
    while parts:
        p = parts.pop(0)
        out[at: at + p.shape[0]] = p
        at += p.shape[0]
        del p
    return out


class _Search:
    """The state of one exploration; ``run`` is the level loop."""

    def __init__(self, tables: ProductTables, budget: Budget, max_states: int | None, deadline: float | None,
                 timeout: float | None, collect_all: bool, progress: Callable[[dict[str, float]], None] | None,
                 store_edges: bool | None, engine: str, progress_every: float) -> None:
        self.t0 = time.monotonic()
        self.tables = tables
        self.budget = budget
        self.model = _Model(tables, force_wide=engine == "wide")
        self.max_states = max_states
        self.deadline = deadline
        self.timeout = timeout
        self.collect_all = collect_all
        self.progress = progress
        self.progress_every = progress_every
        self.visited = _make_visited(engine, self.model, self.reserve, budget.memory_left())
        self.keep_all_edges = bool(store_edges)
        self.keep_hot_edges = self.model.has_hot and store_edges is not False
        self.keep_live_edges = bool(self.model.env) and store_edges is not False
        m = self.model
        self.found = _Found(collect_all)
        self.reached_flat = np.zeros(sum(m.sizes), dtype=np.bool_)
        self.reached = [self.reached_flat[o: o + s] for o, s in zip(m.all_off.tolist(), m.sizes, strict=True)]
        self.applied = [np.zeros((mt.n_states, m.E), dtype=np.bool_) for mt in tables.modifiers]
        self.triggered = np.zeros(m.W, dtype=U64)
        self.selected = np.zeros(m.W, dtype=U64)
        self.blocked_mod: dict[int, tuple[int, int]] = {}
        self.edge_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        # (state id, selected e0, final event) for every candidate of every state: the livelock check needs
        # each state's whole choice, environment steps and blocked modifications included
        self.cand_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.transitions = 0
        self.terminal_states = 0
        self.depth = 0
        self.expanded = 0
        self.stop_reason: str | None = None
        self.stop_message: str | None = None
        self.last_report = self.t0
        self.lv_codes: list[np.ndarray] = []
        self.lv_parent: list[np.ndarray] = []
        self.lv_e0: list[np.ndarray] = []
        self.lv_fin: list[np.ndarray] = []
        self.level_sizes: list[int] = []
        self.stored = 0                 # committed states (whole levels, the last one possibly cut)
        self.level_base = 0             # states stored before the level being built
        self.frontier_size = 0
        self.out = _Out()

    # -- bounds ------------------------------------------------------------------------------

    def reserve(self, nbytes: int, what: str) -> None:
        """Raise Exhausted("memory") when ``nbytes`` more would cross the memory bound."""
        if not self.budget.fits(nbytes):
            raise self.budget.exhausted("memory", PHASE, f"{what} needs {nbytes / 2**20:,.0f} MiB more")

    def stop(self, reason: str, message: str | None = None, detail: str = "") -> None:
        if self.stop_reason is not None:
            return
        self.stop_reason = reason
        if message is None:
            if reason == "max_states":
                message = f"the state bound of {self.max_states:,} was reached while {PHASE}"
            elif reason == "timeout" and self.timeout is not None and (
                    self.budget.deadline is None or self.t0 + self.timeout <= self.budget.deadline):
                message = f"the time limit of {self.timeout:g} s was reached while {PHASE}"
            else:
                message = self.budget.exhausted(reason, PHASE, detail).message
        hint = HINTS.get(reason, "")
        self.stop_message = message + (f" (help: {hint})" if hint else "")

    def poll(self) -> bool:
        """Check every bound (inside levels: after each event of each chunk); True when the search must stop."""
        if self.stop_reason is not None:
            return True
        if self.deadline is not None and time.monotonic() > self.deadline:
            self.stop("timeout")
            return True
        stored = self.level_base + self.out.count
        if self.max_states is not None and stored >= self.max_states:
            self.stop("max_states")
            return True
        try:
            self.budget.check(PHASE)
        except Exhausted as exc:
            self.stop(exc.reason, exc.message)
            return True
        self.report(self.frontier_size, stored)
        return False

    def report(self, frontier: int, states: int) -> None:
        """Call the progress callback (at most about every PROGRESS_EVERY seconds)."""
        now = time.monotonic()
        if now - self.last_report < self.progress_every:
            return
        self.last_report = now
        if self.progress is not None:
            el = max(now - self.t0, 1e-9)
            self.progress({"depth": self.depth, "states": states, "frontier": frontier,
                           "transitions": self.transitions, "states_per_s": states / el, "seconds": el})

    def row_bytes(self) -> int:
        """Working memory per frontier row while it is expanded (local states, masks, successors)."""
        m = self.model
        stacked = (24 * m.W + 24) * m.N if m.stack else 0
        return 8 * m.K + 48 * m.W + 64 + 4 * (8 * m.n_words + 40) + stacked

    def state_bytes(self) -> int:
        """Memory per stored state: BFS tree, visited set (table slots, row store)."""
        m = self.model
        code = 8 * m.n_words
        visited = 0 if isinstance(self.visited, _DenseBits | _DenseTags) else 32 + (code if m.wide else 0)
        return code + 16 + visited

    def estimate(self, rows: int) -> int:
        """Bytes the next chunk of ``rows`` frontier states will add: its working arrays, the new states
        it may find (at the branching factor seen so far) and the edges kept for them."""
        branching = max(1.0, self.transitions / max(1, self.expanded))
        new = int(rows * branching)
        edges = 24 * new if (self.keep_all_edges or self.keep_hot_edges or self.keep_live_edges) else 0
        if self.keep_live_edges:
            edges += 16 * new
        finish = 8 * (self.level_base + self.out.count + new)    # the largest array the final concatenation makes
        return rows * self.row_bytes() + new * (self.state_bytes() + 8 * self.model.n_words) + edges + finish

    # -- one chunk ---------------------------------------------------------------------------

    def expand(self, lv: _Level) -> bool:
        """Check and expand every state of a chunk; False when a bound stopped the search."""
        m, N, W = self.model, self.model.N, self.model.W
        F, pcs, offset, found = lv.codes.shape[0], lv.pcs, lv.offset, self.found
        stacked = lv.P is not None and m.stack
        reqs: list[np.ndarray] = []
        if stacked:
            # many threads: one gather over all of them (the per-thread loop costs more than the rows)
            assert lv.P is not None
            idx = lv.P[:, :N] + m.st_off
            all_req = m.st_req[idx]                      # (F, N, W)
            R = np.bitwise_or.reduce(all_req, axis=1)
            B = np.bitwise_or.reduce(m.st_blk[idx], axis=1)
        else:
            reqs = [m.req[i][pcs[i]] for i in range(N)]
            R = np.zeros((F, W), dtype=U64)
            B = np.zeros((F, W), dtype=U64)
            for i in range(N):
                R |= reqs[i]
                B |= m.blk[i][pcs[i]]
        En = R & ~B
        r_any = R.any(axis=1)
        e_any = En.any(axis=1)

        err_rows: np.ndarray | None = None
        if m.has_err:
            err_rows = np.zeros(F, dtype=np.bool_)
            all_ek = m.st_ek[idx] if stacked else None
            for k, kind in enumerate(m.err_kinds):
                if all_ek is not None:
                    rows_k = (all_ek == k).any(axis=1)
                else:
                    rows_k = np.zeros(F, dtype=np.bool_)
                    for i in range(N):
                        ek = m.errkind[i]
                        if ek is not None:
                            rows_k |= ek[pcs[i]] == k
                found.add(kind, offset + np.flatnonzero(rows_k))
                err_rows |= rows_k
            ok = ~err_rows
            terminal = ~r_any & ok
            dead = r_any & ~e_any & ok
        else:
            terminal = ~r_any
            dead = r_any & ~e_any
        if m.has_stall:
            waiting = np.zeros(F, dtype=np.bool_)
            for i in m.env:
                waiting |= m.env_wait[i][pcs[i]]
            found.add("stall", offset + np.flatnonzero(terminal & waiting))
            terminal = terminal & ~waiting
        self.terminal_states += int(terminal.sum())
        found.add("deadlock", offset + np.flatnonzero(dead))
        if m.has_hot:
            if stacked:
                hot_rows = m.st_hot[idx].any(axis=1)
            else:
                hot_rows = np.zeros(F, dtype=np.bool_)
                for i in range(N):
                    h = m.hot[i]
                    if h is not None:
                        hot_rows |= h[pcs[i]]
            found.add("hot-termination", offset + np.flatnonzero(terminal & hot_rows))

        cand = En
        if err_rows is not None and err_rows.any():
            cand = np.where(err_rows[:, None], U64(0), En)
        if m.low is not None:
            nl = cand & ~m.low
            has_other = np.asarray(nl.any(axis=1))
            cand = np.where(has_other[:, None], nl, cand)
        if self.tables.priority:
            if stacked:
                cand = self._priority_stacked(cand, all_req, m.st_prio[idx])
            else:
                cand = self._priority(cand, reqs, pcs)
        del reqs
        cand_union = np.bitwise_or.reduce(cand, axis=0)
        self.selected |= cand_union
        self.expanded += F

        if m.M == 0:
            for e in members(cand_union):
                w, b = _bit(e)
                rows = np.flatnonzero(cand[:, w] & b)
                if self.keep_live_edges:
                    self.keep_choice(lv, rows, e, e)
                self.emit(lv, rows, e, e)
                if self.poll():
                    return False
            return True
        return self._expand_modified(lv, cand, cand_union, En, B)

    def _priority_stacked(self, cand: np.ndarray, all_req: np.ndarray, prio: np.ndarray) -> np.ndarray:
        """_priority over stacked (F, N, W) requests and (F, N) priorities."""
        touch = (all_req & cand[:, None, :]).any(axis=2)
        best = np.where(touch, prio, np.iinfo(I64).min).max(axis=1)
        top = touch & (prio == best[:, None])
        keep = np.bitwise_or.reduce(np.where(top[:, :, None], all_req, U64(0)), axis=1)
        return cand & keep

    def _priority(self, cand: np.ndarray, reqs: list[np.ndarray], pcs: list[np.ndarray]) -> np.ndarray:
        """Keep the candidates requested by a thread of the highest priority among candidate requesters."""
        m = self.model
        F = cand.shape[0]
        best = np.full(F, np.iinfo(I64).min, dtype=I64)
        touch: list[np.ndarray] = []
        pr: list[np.ndarray] = []
        for i in range(m.N):
            ti = (reqs[i] & cand).any(axis=1)
            pi = m.prio[i][pcs[i]]
            touch.append(ti)
            pr.append(pi)
            best = np.where(ti & (pi > best), pi, best)
        keep = np.zeros_like(cand)
        for i in range(m.N):
            keep |= np.where((touch[i] & (pr[i] == best))[:, None], reqs[i], U64(0))
        return cand & keep

    def _expand_modified(self, lv: _Level, cand: np.ndarray, cand_union: np.ndarray, En: np.ndarray,
                         B: np.ndarray) -> bool:
        """Candidates through the modifiers, blocked outputs reported, successors per final event.

        Pairs (state, e0) that no modifier touches take the fast path at once (final = e0, never
        blocked since e0 is enabled).  The others enter a pool at the first modifier that maps them,
        go through the remaining modifiers, are checked against B, dropped when they duplicate an
        untouched pair, deduplicated, and expanded grouped by final event.
        """
        m, N, E, M = self.model, self.model.N, self.model.E, self.model.M
        entering: list[list[tuple[np.ndarray, int]]] = [[] for _ in range(M)]
        for e in range(E):
            w, b = _bit(e)
            if not (cand_union[w] & b):
                continue
            plain = np.flatnonzero(cand[:, w] & b)
            for j in range(M):
                q = lv.pcs[N + j][plain]
                k = m.mkind_col[j][e][q]
                hit = np.flatnonzero(k)
                if hit.size:
                    entering[j].append((plain[hit], e))
                    if self.keep_live_edges:   # a candidate even if the modifiers leave it no final event
                        self.keep_choice(lv, plain[hit], e, E)
                    plain = plain[k == 0]
            if plain.size:
                if self.keep_live_edges:
                    self.keep_choice(lv, plain, e, e)
                self.emit(lv, plain, e, e)
            if self.poll():
                return False

        p_row = np.zeros(0, dtype=I64)
        p_e0 = np.zeros(0, dtype=I64)
        p_cur = np.zeros(0, dtype=I64)
        for j in range(M):
            if entering[j]:
                p_row = np.concatenate([p_row] + [r for r, _ in entering[j]])
                new_e0 = [np.full(r.size, e, dtype=I64) for r, e in entering[j]]
                p_e0 = np.concatenate([p_e0] + new_e0)
                p_cur = np.concatenate([p_cur] + new_e0)
            if p_row.size == 0:
                continue
            q = lv.pcs[N + j][p_row]
            k = m.mkind[j][q, p_cur]
            nz = k != 0
            if not nz.any():
                continue
            self.applied[j][q[nz], p_cur[nz]] = True
            i0 = np.flatnonzero(k == 0)
            parts_r, parts_e, parts_c = [p_row[i0]], [p_e0[i0]], [p_cur[i0]]
            i1 = np.flatnonzero(k == 1)
            if i1.size:
                pos, ev = _expand_bits(m.mmask[j][q[i1], p_cur[i1]], E)
                parts_r.append(p_row[i1][pos])
                parts_e.append(p_e0[i1][pos])
                parts_c.append(ev)
            i2 = np.flatnonzero(k == 2)
            if i2.size:
                pm = m.mmask[j][q[i2], p_cur[i2]] & En[p_row[i2]]
                fb = m.mfall[j][q[i2], p_cur[i2]]
                has_pm = pm.any(axis=1)
                has_fb = fb.any(axis=1)
                pos, ev = _expand_bits(np.where(has_pm[:, None], pm, fb), E)
                parts_r.append(p_row[i2][pos])
                parts_e.append(p_e0[i2][pos])
                parts_c.append(ev)
                same = np.flatnonzero(~has_pm & ~has_fb)
                parts_r.append(p_row[i2][same])
                parts_e.append(p_e0[i2][same])
                parts_c.append(p_cur[i2][same])
            p_row = np.concatenate(parts_r)
            p_e0 = np.concatenate(parts_e)
            p_cur = np.concatenate(parts_c)
        if p_row.size == 0:
            return True
        if self.keep_live_edges:
            self.keep_choice(lv, p_row, p_e0, p_cur)
        bad = _has_bit(B[p_row], p_cur)
        if bad.any():
            bi = np.flatnonzero(bad)
            bi = bi[np.lexsort((p_cur[bi], p_e0[bi], p_row[bi]))]
            brow, first = np.unique(p_row[bi], return_index=True)
            for r_, f_ in zip(brow.tolist(), first.tolist(), strict=True):
                self.blocked_mod[lv.offset + r_] = (int(p_e0[bi[f_]]), int(p_cur[bi[f_]]))
            self.found.add("blocked-modification", lv.offset + brow)
            good = np.flatnonzero(~bad)
            p_row, p_e0, p_cur = p_row[good], p_e0[good], p_cur[good]
        # drop pairs whose final event is also an untouched candidate of the same state (already emitted)
        dup = _has_bit(cand[p_row], p_cur)
        for j in range(M):
            dup &= m.mkind[j][lv.pcs[N + j][p_row], p_cur] == 0
        keep = np.flatnonzero(~dup)
        p_row, p_e0, p_cur = p_row[keep], p_e0[keep], p_cur[keep]
        # one edge set per (state, final event), whichever e0 produced it
        _, first = np.unique(p_row * E + p_cur, return_index=True)
        p_row, p_e0, p_cur = p_row[first], p_e0[first], p_cur[first]
        order = np.argsort(p_cur, kind="stable")
        p_row, p_e0, p_cur = p_row[order], p_e0[order], p_cur[order]
        bounds = np.searchsorted(p_cur, np.arange(E + 1)).tolist()
        for f in range(E):
            lo, hi = bounds[f], bounds[f + 1]
            if lo == hi:
                continue
            self.emit(lv, p_row[lo:hi], p_e0[lo:hi], f)
            if self.poll():
                return False
        return True

    def _kept_edges(self, lv: _Level, prow: np.ndarray, succ: np.ndarray, f: int) -> np.ndarray | None:
        """Positions of the edges to keep: all, or those whose source and target share a hot thread
        (hot-cycle candidates) and those that are not environment steps (livelock candidates)."""
        if self.keep_all_edges:
            return None
        m = self.model
        keep = np.zeros(succ.shape[0], dtype=np.bool_)
        if self.keep_hot_edges:   # some thread hot at both ends: hot-cycle and hot-system candidates
            hot_src = np.zeros(succ.shape[0], dtype=np.bool_)
            hot_dst = np.zeros(succ.shape[0], dtype=np.bool_)
            for i in range(m.N):
                h = m.hot[i]
                if h is not None:
                    hot_src |= h[lv.pcs[i][prow]]
                    hot_dst |= h[m.component(succ, i)]
            keep |= hot_src & hot_dst
        if self.keep_live_edges:
            step = np.zeros(succ.shape[0], dtype=np.bool_)
            for i in m.env:
                step |= m.env_step[i][lv.pcs[i][prow], f]
            keep |= ~step
        return np.flatnonzero(keep)

    def keep_choice(self, lv: _Level, rows: np.ndarray, e0s: np.ndarray | int, fs: np.ndarray | int) -> None:
        """Remember that states ``rows`` have candidate e0 with final event f (livelock check)."""
        n = rows.size
        self.cand_parts.append((lv.offset + rows.astype(I64),
                                np.broadcast_to(np.asarray(e0s, dtype=np.int32), (n,)).copy(),
                                np.broadcast_to(np.asarray(fs, dtype=np.int32), (n,)).copy()))

    def emit(self, lv: _Level, rows: np.ndarray, e0s: np.ndarray | int, f: int) -> None:
        """Successors of chunk ``rows`` on final event ``f``; count them, store the new ones."""
        src, succ = self.model.successors(lv.codes, lv.pcs, rows, f)
        n = succ.shape[0]
        if n == 0:
            return
        prow = rows if src is None else rows[src]
        self.transitions += n
        w, b = _bit(f)
        self.triggered[w] |= b
        if isinstance(e0s, int):
            e0v: np.ndarray | None = None
        else:
            e0v = e0s if src is None else e0s[src]
        keep_edges = self.keep_all_edges or self.keep_hot_edges or self.keep_live_edges
        sel = self._kept_edges(lv, prow, succ, f) if keep_edges else None
        idx = self.visited.insert(succ)
        if keep_edges:
            dst_all = self.visited.last_ids if isinstance(self.visited, _RowSet) else succ
            if sel is None:
                sel = np.arange(n)
            if sel.size:
                ee = np.full(sel.size, e0s, dtype=np.int32) if e0v is None else e0v[sel].astype(np.int32)
                self.edge_parts.append((lv.offset + prow[sel], dst_all[sel], ee,
                                        np.full(sel.size, f, dtype=np.int32)))
        if idx.size == 0:
            return
        out = lv.out
        out.codes.append(succ[idx])
        out.parent.append(lv.offset + prow[idx])
        out.e0.append(np.full(idx.size, e0s, dtype=np.int32) if e0v is None else e0v[idx].astype(np.int32))
        out.fin.append(np.full(idx.size, f, dtype=np.int32))
        out.count += idx.size

    # -- the level loop ----------------------------------------------------------------------

    def chunk_rows(self) -> int:
        return max(1024, CHUNK_BYTES // self.row_bytes())

    def mark_reached(self, codes: np.ndarray) -> None:
        for c in range(self.model.K):
            self.reached[c][self.model.component(codes, c)] = True

    def levels(self) -> None:
        m = self.model
        init = m.initial()
        self.visited.insert(init)
        self.lv_codes.append(init)
        self.lv_parent.append(np.full(1, -1, dtype=I64))
        self.lv_e0.append(np.full(1, -1, dtype=np.int32))
        self.lv_fin.append(np.full(1, -1, dtype=np.int32))
        self.level_sizes.append(1)
        self.stored = 1
        frontier, offset = init, 0
        while frontier.shape[0]:
            F = frontier.shape[0]
            self.frontier_size = F
            self.level_base = offset + F
            self.out = _Out()
            step = self.chunk_rows()
            done = 0
            while done < F and self.stop_reason is None:
                sub = frontier[done: done + step]
                need = self.estimate(sub.shape[0])
                if need > self.budget.memory_left():
                    self.stop("memory", detail=f"expanding the next {sub.shape[0]:,} states and assembling the result need about "
                                               f"{need / 2**20:,.0f} MiB more")
                    break
                P: np.ndarray | None = None
                if m.matrix:
                    P = m.decode_matrix(sub)
                    pcs = [P[:, c] for c in range(m.K)]
                    self.reached_flat[P + m.all_off] = True
                else:
                    pcs = m.decode(sub)
                    for c in range(m.K):
                        self.reached[c][pcs[c]] = True
                lv = _Level(sub, offset + done, pcs, self.out, P)
                done += sub.shape[0]
                self.expand(lv)
                del lv, pcs, sub, P
            # stored but unexpanded states count as reached only under a state bound (after a timeout
            # or at the memory bound, decoding them would overrun it)
            if done < F and self.stop_reason == "max_states":
                self.mark_reached(frontier[done:])
            level = self.commit()
            offset += F
            if self.stop_reason is not None:
                if self.stop_reason == "max_states":
                    self.mark_reached(level)
                break
            frontier = level

    def commit(self) -> np.ndarray:
        """Append the level being built (cut at max_states) to the BFS tree; returns its codes."""
        m, out = self.model, self.out
        level = _concat_free(out.codes, m.empty())
        parent = _concat_free(out.parent, np.zeros(0, dtype=I64))
        e0l = _concat_free(out.e0, np.zeros(0, dtype=np.int32))
        finl = _concat_free(out.fin, np.zeros(0, dtype=np.int32))
        self.out = _Out()
        n = level.shape[0]
        if self.max_states is not None and self.level_base + n >= self.max_states and n:
            cut = max(0, self.max_states - self.level_base)
            level, parent, e0l, finl = level[:cut], parent[:cut], e0l[:cut], finl[:cut]
            n = level.shape[0]
            self.stop("max_states")
        if n:
            if not m.wide:           # wide: the row store of the visited set holds the codes in id order
                self.lv_codes.append(level)
            self.lv_parent.append(parent)
            self.lv_e0.append(e0l)
            self.lv_fin.append(finl)
            self.level_sizes.append(n)
            self.stored = self.level_base + n
            self.depth += 1
        else:
            self.stored = self.level_base
        self.report(n, self.stored)
        return level

    def run(self) -> ExploreResult:
        try:
            self.levels()
        except MemoryError:
            self.out = _Out()          # the level being built may not match the visited set: drop it
            self.stored = sum(self.level_sizes)
            self.stop("memory", detail="an allocation failed")
        except Exhausted as exc:
            self.stored = sum(self.level_sizes)
            self.stop(exc.reason, exc.message)
        self.fit_for_finish()
        try:
            return self.finish(cycles=True)
        except MemoryError:
            self.stop("memory", detail="an allocation failed while building the result")
            self.edge_parts = []
            self.cand_parts = []
        try:
            return self.finish(cycles=False)
        except MemoryError:
            return self.bare_result()

    def drop_level(self) -> None:
        """Forget the deepest stored level (to make room for the result)."""
        n = self.level_sizes.pop()
        for lst in (self.lv_codes, self.lv_parent, self.lv_e0, self.lv_fin):
            if len(lst) > len(self.level_sizes):
                lst.pop()
        self.stored -= n
        self.depth -= 1
        for kind, ids in list(self.found.hits.items()):
            self.found.hits[kind] = [i for i in ids if i < self.stored]
        self.blocked_mod = {k: v for k, v in self.blocked_mod.items() if k < self.stored}

    def fit_for_finish(self) -> None:
        """The result concatenates the levels into one array each: drop the deepest levels (the search is
        incomplete anyway) until the largest of those arrays fits in the memory left."""
        slack = 32 << 20
        while len(self.level_sizes) > 1 and not self.budget.fits(8 * self.stored + slack):
            self.stop("memory", detail="no room left to assemble the states found")
            self.drop_level()
            self.edge_parts = []
            self.cand_parts = []

    def bare_result(self) -> ExploreResult:
        """Statistics only (the initial state as the whole tree), when not even the result fits."""
        m = self.model
        self.stop("memory", detail="an allocation failed while building the result")
        one = np.full(1, -1, dtype=I64)
        return ExploreResult(
            complete=False, stop_reason=self.stop_reason, states=int(self.stored), transitions=int(self.transitions),
            terminal_states=self.terminal_states, deadlock_states=self.found.counts.get("deadlock", 0),
            depth=self.depth, seconds=time.monotonic() - self.t0, engine=self.visited.name, violations=(),
            violation_counts=dict(self.found.counts), sizes=tuple(m.sizes), radix=tuple(m.radix), n_threads=m.N,
            reached_thread_states=tuple(self.reached[: m.N]), reached_modifier_states=tuple(self.reached[m.N:]),
            applied_modifications=tuple(self.applied), triggered=self.triggered, selected=self.selected,
            packed=m.initial(), parents=one, selected_events=one.astype(np.int32), final_events=one.astype(np.int32),
            level_offsets=np.array([0, 1], dtype=I64), tables=self.tables, stop_message=self.stop_message,
            word_of=tuple(m.word_of) if m.wide else (), word_radix=tuple(m.wradix) if m.wide else ())

    def finish(self, cycles: bool) -> ExploreResult:
        """Concatenate the levels, run the cycle checks, build the violations and the result."""
        m = self.model
        n = self.stored
        if m.wide:
            assert isinstance(self.visited, _RowSet)
            packed = self.visited.rows[:n]
        else:
            if sum(x.shape[0] for x in self.lv_codes) != n:
                self.lv_codes = [np.concatenate(self.lv_codes)[:n]]
            packed = _concat_free(self.lv_codes, m.empty())
        sizes = self.level_sizes
        level_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(I64)
        parents = _concat_free(self.lv_parent, np.zeros(0, dtype=I64))[:n]
        e0s_all = _concat_free(self.lv_e0, np.zeros(0, dtype=np.int32))[:n]
        fins_all = _concat_free(self.lv_fin, np.zeros(0, dtype=np.int32))[:n]
        # keep the arrays reachable for a retry after a MemoryError further down
        self.lv_codes, self.lv_parent, self.lv_e0, self.lv_fin = [packed], [parents], [e0s_all], [fins_all]

        edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        edge_bytes = 0
        if self.edge_parts:
            src = np.concatenate([p[0] for p in self.edge_parts])
            dst_raw = np.concatenate([p[1] for p in self.edge_parts])
            e_e0 = np.concatenate([p[2] for p in self.edge_parts])
            e_fin = np.concatenate([p[3] for p in self.edge_parts])
            self.edge_parts = []
            if m.wide:
                dst = dst_raw
                known = (dst >= 0) & (dst < n) & (src < n)
            else:
                dst = _ids_of(packed, dst_raw, m.product, self.budget)
                known = (dst >= 0) & (src < n)
            edges = (src[known], dst[known], e_e0[known], e_fin[known])
            edge_bytes = sum(int(x.nbytes) for x in edges)

        hot_cycles: list[tuple[int, int, tuple[Step, ...]]] = []
        hot_systems: list[tuple[int, tuple[Step, ...]]] = []
        livelocks: list[tuple[int, tuple[Step, ...]]] = []
        n_cycles = n_systems = n_live = 0
        if cycles and edges is not None and n:
            try:
                if self.keep_hot_edges:
                    hot_cycles, n_cycles = _hot_cycles(m, packed, edges, self.collect_all, self.budget)
                    if not n_cycles:
                        hot_systems, n_systems = _hot_systems(m, packed, edges, self.collect_all, self.budget)
                if self.keep_live_edges:
                    choices = _concat_choices(self.cand_parts, n)
                    self.cand_parts = []
                    livelocks, n_live = _livelocks(m, packed, edges, choices, self.collect_all, self.budget)
            except Exhausted as exc:
                self.stop(exc.reason, exc.message)
        ctx = _Report(m, packed, parents, e0s_all, fins_all, level_offsets)
        violations = ctx.build(self.found, self.blocked_mod, hot_cycles, livelocks, hot_systems)
        counts = dict(self.found.counts)
        if n_cycles:
            counts["hot-cycle"] = n_cycles
        if n_systems:
            counts["hot-system"] = n_systems
        if n_live:
            counts["livelock"] = n_live
        stored_bytes = self.visited.nbytes() + int(parents.nbytes + e0s_all.nbytes + fins_all.nbytes)
        if not m.wide:
            stored_bytes += int(packed.nbytes)
        return ExploreResult(
            complete=self.stop_reason is None,
            stop_reason=self.stop_reason,
            states=int(n),
            transitions=int(self.transitions),
            terminal_states=self.terminal_states,
            deadlock_states=self.found.counts.get("deadlock", 0),
            depth=self.depth,
            seconds=time.monotonic() - self.t0,
            engine=self.visited.name,
            violations=violations,
            violation_counts=counts,
            sizes=tuple(m.sizes),
            radix=tuple(m.radix),
            n_threads=m.N,
            reached_thread_states=tuple(self.reached[: m.N]),
            reached_modifier_states=tuple(self.reached[m.N:]),
            applied_modifications=tuple(self.applied),
            triggered=self.triggered,
            selected=self.selected,
            packed=packed,
            parents=parents,
            selected_events=e0s_all,
            final_events=fins_all,
            level_offsets=level_offsets,
            edges=edges if self.keep_all_edges else None,
            tables=self.tables,
            bytes_per_state=(stored_bytes + edge_bytes) / max(1, n),
            stop_message=self.stop_message,
            word_of=tuple(m.word_of) if m.wide else (),
            word_radix=tuple(m.wradix) if m.wide else (),
        )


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


# --------------------------------------------------------------------------------------------
# cycles: hot cycles and livelocks


def _ids_of(codes: np.ndarray, query: np.ndarray, product: int, budget: Budget | None = None) -> np.ndarray:
    """BFS ids of state codes (-1 where not stored): a scatter table when the product is small enough,
    else a binary search over the sorted codes."""
    room = budget.memory_left() if budget is not None else _mem_available()
    if product <= (1 << 28) and 4 * product <= room // 2:
        idmap = np.full(product, -1, dtype=np.int32)
        idmap[codes] = np.arange(codes.size, dtype=np.int32)
        return idmap[query].astype(I64)
    order = np.argsort(codes, kind="stable")
    pos = np.minimum(np.searchsorted(codes[order], query), codes.size - 1)
    ids = order[pos].astype(I64)
    ids[codes[ids] != query] = -1
    return ids


def _cyclic_sccs(V: int, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The strongly connected components of a sub-graph (edges a -> b over V states) that hold a cycle:
    (component labels, their entry = lowest BFS id, positions of the intra-component edges sorted by
    component, and those edges' component labels)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    g = csr_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(V, V))
    ncomp, label = connected_components(g, directed=True, connection="strong")
    cyclic = np.bincount(label, minlength=ncomp) >= 2
    cyclic[label[a[a == b]]] = True
    if not cyclic.any():
        z = np.zeros(0, dtype=I64)
        return z, z, z, z
    comps = np.flatnonzero(cyclic)
    first_node = np.full(ncomp, -1, dtype=I64)
    rev = np.arange(V - 1, -1, -1)
    first_node[label[rev]] = rev          # the lowest BFS id of each component
    intra = np.flatnonzero((label[a] == label[b]) & cyclic[label[a]])
    intra = intra[np.argsort(label[a[intra]], kind="stable")]
    return comps, first_node[comps], intra, label[a[intra]]


def _hot_cycles(
    model: _Model,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, int, tuple[Step, ...]]], int]:
    """(thread, entry state id, cycle steps) for each cyclic SCC of the sub-graph where the thread is hot.

    The entry state is the SCC's shallowest state (lowest BFS id), so the first entry overall has a
    shortest trace.  Without collect_all only the best one is returned.
    """
    src, dst, e0, fin = edges
    cand_entry: list[np.ndarray] = []
    cand_thread: list[np.ndarray] = []
    cand_comp: list[np.ndarray] = []
    per_thread: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    V = codes.shape[0]
    for i in range(model.N):
        h = model.hot[i]
        if h is None:
            continue
        if budget is not None:
            budget.check("looking for hot cycles")
        hot_state = h[model.component(codes, i)]
        m = np.flatnonzero(hot_state[src] & hot_state[dst])
        if m.size == 0:
            continue
        comps, entry, intra, ilab = _cyclic_sccs(V, src[m], dst[m])
        if comps.size == 0:
            continue
        cand_entry.append(entry)
        cand_thread.append(np.full(comps.size, i, dtype=I64))
        cand_comp.append(comps)
        per_thread[i] = (m[intra], ilab)
    if not cand_entry:
        return [], 0
    entry_all = np.concatenate(cand_entry)
    thread = np.concatenate(cand_thread)
    comp = np.concatenate(cand_comp)
    total = int(entry_all.size)
    order = np.lexsort((thread, entry_all))
    if not collect_all:
        order = order[:1]
    out: list[tuple[int, int, tuple[Step, ...]]] = []
    for n_done, k in enumerate(order.tolist()):
        u, i, c = int(entry_all[k]), int(thread[k]), int(comp[k])
        cyc: tuple[Step, ...] = ()
        if n_done < DETAIL_LIMIT:
            eidx_all, elab = per_thread[i]
            lo, hi = np.searchsorted(elab, [c, c + 1])
            eidx = eidx_all[lo:hi]
            cyc = _cycle_steps(u, src[eidx], dst[eidx], e0[eidx], fin[eidx], model, codes)
        out.append((i, u, cyc))
    return out, total


def _concat_choices(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recorded (state, e0, final event) choices as three arrays, states beyond ``n`` dropped."""
    if not parts:
        z = np.zeros(0, dtype=I64)
        return z, z.astype(np.int32), z.astype(np.int32)
    src = np.concatenate([p[0] for p in parts])
    e0 = np.concatenate([p[1] for p in parts])
    f = np.concatenate([p[2] for p in parts])
    keep = src < n
    return src[keep], e0[keep], f[keep]


def _ranges(ptr: np.ndarray, items: np.ndarray) -> np.ndarray:
    """The positions ptr[i] .. ptr[i+1]-1 of every i in ``items``, concatenated (a CSR gather)."""
    starts = ptr[items]
    lens = ptr[items + 1] - starts
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=I64)
    return np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(total, dtype=I64)


def _drop(cnt: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Decrement ``cnt`` once per occurrence in ``idx``; the indices that reached zero."""
    if idx.size == 0:
        return idx
    u, c = np.unique(idx, return_counts=True)
    cnt[u] -= c
    return u[cnt[u] == 0]


def _choice_kinds(model: _Model, codes: np.ndarray, cs: np.ndarray, ce: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per recorded choice (state ``cs``, selected ``ce``): whether it is one the run time can make
    (when a DNN's outputs are candidates, it decides among its own outputs, the first DNN first, as
    runtime/executor.py ``_select`` does), and whether its state chooses adversarially (that DNN has
    `select argmax`: its unknown scores decide)."""
    tables = model.tables
    dnns = [i for i, t in enumerate(tables.threads) if t.kind == "dnn"]
    if not dnns:
        return np.ones(cs.size, dtype=np.bool_), np.zeros(cs.size, dtype=np.bool_)
    argmax = {int(i) for i in tables.meta.get("argmax_threads", ())}  # type: ignore[attr-defined]
    big = len(dnns)
    owner = np.full(cs.size, big, dtype=I64)
    for k in range(len(dnns) - 1, -1, -1):
        i = dnns[k]
        owner[_has_bit(model.req[i][model.component(codes, i)[cs]], ce)] = k
    dec = np.full(codes.shape[0], big, dtype=I64)
    np.minimum.at(dec, cs, owner)
    eff = owner == dec[cs]
    adv_k = np.array([dnns[k] in argmax for k in range(big)] + [False], dtype=np.bool_)
    return eff, adv_k[dec[cs]]


def _hot_systems(
    model: _Model,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) for each cyclic SCC of the sub-graph where *some* thread is hot
    in every state (BPjs's hot system).  Only looked for when no single thread has a hot cycle, which
    is the more specific finding."""
    if budget is not None:
        budget.check("looking for hot systems")
    src, dst, e0, fin = edges
    any_hot = np.zeros(codes.shape[0], dtype=np.bool_)
    for i in range(model.N):
        h = model.hot[i]
        if h is not None:
            any_hot |= h[model.component(codes, i)]
    m = np.flatnonzero(any_hot[src] & any_hot[dst])
    if m.size == 0:
        return [], 0
    sccs = _cyclic_sccs(codes.shape[0], src[m], dst[m])
    return _scc_cycles(sccs, m, edges, model, codes, collect_all)


def _livelocks(
    model: _Model,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    choices: tuple[np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) for each cyclic SCC of the sub-graph induced by the states the program
    can stay in forever, with positive probability, without an environment step.

    The run time resolves some choices at random (the selected event among a state's candidates: the
    uniform strategy, priority ties, a DNN's `select sample`) and the rest we cannot know, so they are
    adversarial (a DNN's scores, hence `select argmax`; modifier outcomes; alternative successors;
    which real-valued class a requested event falls in: candidates of one ``choice_groups`` id).  A set S
    is kept when each of its states has no environment step among its choices and, for every random
    choice (one per choice group; a single one in an argmax state), some outcome stays in S.  The
    greatest such S, found inside each cyclic SCC of the non-environment graph by removing failing states
    with counters (each edge, choice and group is touched once), is what is reported.
    """
    if budget is not None:
        budget.check("looking for livelocks")
    src, dst, e0, fin = edges
    V = codes.shape[0]
    E = model.E
    step = np.zeros(src.size, dtype=np.bool_)
    for i in model.env:
        step |= model.env_step[i][model.component(codes, i)[src], fin]
    m = np.flatnonzero(~step)
    if m.size == 0:
        return [], 0
    a, b, f = src[m], dst[m], fin[m]
    first = _cyclic_sccs(V, a, b)
    comps, _entry, intra, ilab = first
    if comps.size == 0:
        return [], 0
    region = np.full(V, -1, dtype=I64)
    region[a[intra]] = ilab
    ea, eb, ef = a[intra], b[intra], f[intra]           # edges inside one cyclic SCC

    cs, ce, cf = choices
    sel = np.flatnonzero(region[cs] >= 0)
    cs, ce, cf = cs[sel], ce[sel].astype(I64), cf[sel].astype(I64)
    if cs.size:
        order = np.lexsort((cf, ce, cs))
        cs, ce, cf = cs[order], ce[order], cf[order]
        new = np.ones(cs.size, dtype=np.bool_)
        new[1:] = (np.diff(cs) != 0) | (np.diff(ce) != 0) | (np.diff(cf) != 0)
        cs, ce, cf = cs[new], ce[new], cf[new]
    eff, adv = _choice_kinds(model, codes, cs, ce)
    envc = np.zeros(cs.size, dtype=np.bool_)
    real = np.flatnonzero(cf < E)                        # final event E: "a candidate", no outcome
    for i in model.env:
        envc[real] |= model.env_step[i][model.component(codes, i)[cs[real]], cf[real]]
    alive = region >= 0
    alive[cs[eff & envc]] = False                        # an environment step among its choices
    cs, ce, cf, adv = cs[eff], ce[eff], cf[eff], adv[eff]
    groups = _choice_groups(model, E)
    g = np.where(adv, -1, groups[ce])
    G = int(groups.max(initial=0)) + 2

    usf, pair_sf = np.unique(cs * (E + 1) + cf, return_inverse=True)
    use, pair_se = np.unique(cs * E + ce, return_inverse=True)
    se_group = np.zeros(use.size, dtype=I64)
    se_group[pair_se] = g
    usg, se_sg = np.unique((use // E) * G + se_group + 1, return_inverse=True)
    sg_src = usg // G
    has_sg = np.zeros(V, dtype=np.bool_)
    has_sg[sg_src] = True
    alive &= has_sg

    ekey = ea * (E + 1) + ef
    pos = np.minimum(np.searchsorted(usf, ekey), max(usf.size - 1, 0))
    live = (usf.size > 0) & (usf[pos] == ekey) if usf.size else np.zeros(ekey.size, dtype=np.bool_)
    live &= alive[ea] & alive[eb]
    le = np.flatnonzero(live)
    e_sf, e_dst = pos[le], eb[le]
    cnt_sf = np.bincount(e_sf, minlength=usf.size)
    cnt_se = np.bincount(pair_se, weights=cnt_sf[pair_sf] > 0, minlength=use.size).astype(I64)
    cnt_sg = np.bincount(se_sg, weights=cnt_se > 0, minlength=usg.size).astype(I64)
    failing = np.bincount(sg_src, weights=cnt_sg == 0, minlength=V) > 0
    by_dst = np.argsort(e_dst, kind="stable")
    ptr_dst = np.searchsorted(e_dst[by_dst], np.arange(V + 1))
    by_sf = np.argsort(pair_sf, kind="stable")
    ptr_sf = np.searchsorted(pair_sf[by_sf], np.arange(usf.size + 1))
    frontier = np.flatnonzero(alive & failing)
    whole = bool(alive[ea].all()) and frontier.size == 0      # nothing fails: the SCCs stay as they are
    while frontier.size:
        if budget is not None:
            budget.check("looking for livelocks")
        alive[frontier] = False
        if frontier.size < SCALAR_FRONTIER:
            # a thin front (a long cycle unravelling state by state): whole rounds cost more in numpy
            # calls than walking the few counters one by one
            frontier = _unravel(frontier.tolist(), alive, cnt_sf, cnt_se, cnt_sg, e_sf, by_dst, ptr_dst, pair_se,
                                by_sf, ptr_sf, se_sg, sg_src, budget)
            continue
        zero_sf = _drop(cnt_sf, e_sf[by_dst[_ranges(ptr_dst, frontier)]])
        zero_se = _drop(cnt_se, pair_se[by_sf[_ranges(ptr_sf, zero_sf)]])
        zero_sg = _drop(cnt_sg, se_sg[zero_se])
        hit = np.unique(sg_src[zero_sg])
        frontier = hit[alive[hit]]

    keep = np.flatnonzero(alive[a] & alive[b])
    if keep.size == 0:
        return [], 0
    if whole:
        comps, entry, intra, ilab = first
        keep = np.arange(a.size)
    else:
        comps, entry, intra, ilab = _cyclic_sccs(V, a[keep], b[keep])
    return _scc_cycles((comps, entry, intra, ilab), m[keep], edges, model, codes, collect_all)


def _scc_cycles(
    sccs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    positions: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    model: _Model,
    codes: np.ndarray,
    collect_all: bool,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) per cyclic SCC from :func:`_cyclic_sccs` over the edges at
    ``positions``: the shallowest first, only that one without collect_all; and the SCC count."""
    comps, entry, intra, ilab = sccs
    if comps.size == 0:
        return [], 0
    src, dst, e0, fin = edges
    order = np.argsort(entry, kind="stable")
    if not collect_all:
        order = order[:1]
    out: list[tuple[int, tuple[Step, ...]]] = []
    eidx_all = positions[intra]
    for n_done, k in enumerate(order.tolist()):
        u, c = int(entry[k]), int(comps[k])
        cyc: tuple[Step, ...] = ()
        if n_done < DETAIL_LIMIT:
            lo, hi = np.searchsorted(ilab, [c, c + 1])
            eidx = eidx_all[lo:hi]
            cyc = _cycle_steps(u, src[eidx], dst[eidx], e0[eidx], fin[eidx], model, codes)
        out.append((u, cyc))
    return out, int(comps.size)


SCALAR_FRONTIER = 16       # fewer removed states than this: the livelock check walks them one by one
SCALAR_STACK = 4096        # ... until this many wait, then it goes back to whole vectorized rounds


def _unravel(stack: list[int], alive: np.ndarray, cnt_sf: np.ndarray, cnt_se: np.ndarray, cnt_sg: np.ndarray,
             e_sf: np.ndarray, by_dst: np.ndarray, ptr_dst: np.ndarray, pair_se: np.ndarray, by_sf: np.ndarray,
             ptr_sf: np.ndarray, se_sg: np.ndarray, sg_src: np.ndarray, budget: Budget | None) -> np.ndarray:
    """The removal of ``_livelocks`` state by state (depth first), for removed states whose counters are
    already updated except for their in-edges; returns the states still to process (as a vectorized
    frontier, already marked dead) when too many pile up, else an empty array."""
    done = 0
    while stack:
        if len(stack) >= SCALAR_STACK:
            return np.asarray(stack, dtype=I64)
        done += 1
        if budget is not None and done % 4096 == 0:
            budget.check("looking for livelocks")
        x = stack.pop()
        for j in range(int(ptr_dst[x]), int(ptr_dst[x + 1])):
            k = int(e_sf[by_dst[j]])
            cnt_sf[k] -= 1
            if cnt_sf[k]:
                continue
            for q in range(int(ptr_sf[k]), int(ptr_sf[k + 1])):
                y = int(pair_se[by_sf[q]])
                cnt_se[y] -= 1
                if cnt_se[y]:
                    continue
                z = int(se_sg[y])
                cnt_sg[z] -= 1
                if cnt_sg[z] == 0:
                    t = int(sg_src[z])
                    if alive[t]:
                        alive[t] = False
                        stack.append(t)
    return np.zeros(0, dtype=I64)


def _choice_groups(model: _Model, E: int) -> np.ndarray:
    """``meta["choice_groups"]`` as an array (every event its own group when absent)."""
    cg = model.tables.meta.get("choice_groups")
    if cg is None:
        return np.arange(E, dtype=I64)
    return np.asarray(cg, dtype=I64).reshape(E)


def _cycle_steps(
    u: int,
    src: np.ndarray,
    dst: np.ndarray,
    e0: np.ndarray,
    fin: np.ndarray,
    model: _Model,
    codes: np.ndarray,
) -> tuple[Step, ...]:
    """A shortest cycle through state ``u`` inside one SCC's edges, as steps starting after ``u``."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order

    loop = np.flatnonzero((src == u) & (dst == u))
    if loop.size:
        k = int(loop[0])
        return (Step(int(e0[k]), int(fin[k]), model.decode_at(codes, u)),)
    nodes, inv = np.unique(np.concatenate([src, dst]), return_inverse=True)
    a, b = inv[: src.size], inv[src.size:]
    n = nodes.size
    lu = int(np.searchsorted(nodes, u))
    g = csr_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n, n))
    order, pred = breadth_first_order(g, lu, directed=True, return_predecessors=True)
    rank = np.full(n, n + 1, dtype=I64)
    rank[order] = np.arange(order.size)
    into = np.flatnonzero(b == lu)
    last = into[np.argmin(rank[a[into]])]
    path = [int(a[last])]
    while path[-1] != lu:
        path.append(int(pred[path[-1]]))
    path.reverse()                 # lu ... last source
    path.append(lu)
    # the first edge of each step, found by binary search over the (source, target) keys (a scan per
    # step would make long cycles quadratic)
    key = a.astype(I64) * n + b
    by_key = np.argsort(key, kind="stable")
    px, py = np.asarray(path[:-1], dtype=I64), np.asarray(path[1:], dtype=I64)
    ks = by_key[np.searchsorted(key[by_key], px * n + py)]
    return tuple(Step(int(e0[k]), int(fin[k]), model.decode_at(codes, int(nodes[y])))
                 for k, y in zip(ks.tolist(), py.tolist(), strict=True))


# --------------------------------------------------------------------------------------------
# reports


def _flag(arr: np.ndarray | None, s: int) -> bool:
    return arr is not None and bool(arr[s])


def blocked_requests(tables: ProductTables, state: Sequence[int]) -> tuple[BlockedRequest, ...]:
    """Every event requested in ``state`` with who requests and who blocks it (thread indices)."""
    out: list[BlockedRequest] = []
    W = words(tables.n_events)
    R = np.zeros(W, dtype=U64)
    for i, t in enumerate(tables.threads):
        R |= np.asarray(t.req, dtype=U64)[state[i]]
    for e in members(R):
        w, b = _bit(e)
        reqs = tuple(i for i, t in enumerate(tables.threads) if int(t.req[state[i], w]) & int(b))
        blks = tuple(i for i, t in enumerate(tables.threads) if int(t.blk[state[i], w]) & int(b))
        out.append(BlockedRequest(e, reqs, blks))
    return tuple(out)


class _Report:
    """Turns violating state ids into Violation objects with traces and messages."""

    def __init__(self, model: _Model, codes: np.ndarray, parents: np.ndarray, e0: np.ndarray,
                 fin: np.ndarray, level_offsets: np.ndarray) -> None:
        self.model = model
        self.codes = codes
        self.parents = parents
        self.e0 = e0
        self.fin = fin
        self.level_offsets = level_offsets

    def label(self, e: int) -> str:
        labels = self.model.tables.event_labels
        return labels[e] if 0 <= e < len(labels) else f"#{e}"

    def name(self, c: int) -> str:
        t = self.model.tables
        return t.threads[c].name if c < self.model.N else t.modifiers[c - self.model.N].name

    def trace(self, sid: int) -> tuple[Step, ...]:
        ids: list[int] = []
        i = sid
        while i > 0:
            ids.append(i)
            i = int(self.parents[i])
        ids.reverse()
        return tuple(Step(int(self.e0[k]), int(self.fin[k]), self.model.decode_at(self.codes, k)) for k in ids)

    def depth(self, sid: int) -> int:
        return int(np.searchsorted(self.level_offsets, sid, side="right")) - 1

    def error_message(self, kind: str, state: tuple[int, ...]) -> tuple[tuple[int, ...], str]:
        m = self.model
        k = m.err_kinds.index(kind)
        threads = tuple(i for i, ek in enumerate(m.errkind) if ek is not None and int(ek[state[i]]) == k)
        msgs = []
        for i in threads:
            t = m.tables.threads[i]
            assert t.error is not None
            e = int(t.error[state[i]])
            text = t.errors[e] if 0 <= e < len(t.errors) else f"error {e}"
            msgs.append(f"{t.name}: {text}")
        head = {"assertion": "assertion failed", "range": "value out of range"}.get(kind, f"{kind} violation")
        return threads, head + ": " + "; ".join(msgs)

    def build(self, found: _Found, blocked_mod: dict[int, tuple[int, int]],
              hot_cycles: list[tuple[int, int, tuple[Step, ...]]],
              livelocks: list[tuple[int, tuple[Step, ...]]],
              hot_systems: Sequence[tuple[int, tuple[Step, ...]]] = ()) -> tuple[Violation, ...]:
        m = self.model
        out: list[Violation] = []
        n_detail = 0
        order = list(KINDS)
        extra = [k for k in m.err_kinds if k not in order]
        order[order.index("range") + 1: order.index("range") + 1] = extra
        entries: list[tuple[str, int, int, tuple[Step, ...]]] = []
        for kind in order:
            if kind == "hot-cycle":
                entries += [(kind, sid, thread, cyc) for thread, sid, cyc in hot_cycles]
            elif kind == "livelock":
                entries += [(kind, sid, -1, cyc) for sid, cyc in livelocks]
            elif kind == "hot-system":
                entries += [(kind, sid, -1, cyc) for sid, cyc in hot_systems]
            else:
                entries += [(kind, sid, -1, ()) for sid in found.hits.get(kind, [])]
        for kind, sid, thread, cyc in entries:
            code = m.code_at(self.codes, sid)
            state = m.decode_at(self.codes, sid)
            detail = n_detail < DETAIL_LIMIT
            n_detail += 1
            trace = self.trace(sid) if detail else None
            depth = self.depth(sid)
            threads: tuple[int, ...] = ()
            blocked: tuple[BlockedRequest, ...] = ()
            ev: int | None = None
            fe: int | None = None
            if kind in m.err_kinds:
                threads, message = self.error_message(kind, state)
            elif kind == "deadlock":
                blocked = blocked_requests(m.tables, state) if detail else ()
                if blocked:
                    bits = []
                    for br in blocked:
                        who = ", ".join(self.name(i) for i in br.requesters)
                        by = ", ".join(self.name(i) for i in br.blockers)
                        bits.append(f"{self.label(br.event)} (requested by {who}; blocked by {by})")
                    message = "deadlock: every requested event is blocked: " + "; ".join(bits)
                else:
                    message = "deadlock: every requested event is blocked"
            elif kind == "stall":
                threads = tuple(i for i in m.env if bool(m.env_wait[i][state[i]]))
                message = "stall: the environment waits for an output event, but nothing is requested"
            elif kind == "hot-termination":
                threads = tuple(i for i in range(m.N) if _flag(m.hot[i], state[i]))
                message = "program terminates while hot: " + ", ".join(self.name(i) for i in threads)
            elif kind == "hot-cycle":
                threads = (thread,)
                message = f"{self.name(thread)} can stay hot forever (a cycle of hot states)"
            elif kind == "hot-system":
                threads = tuple(i for i in range(m.N) if _flag(m.hot[i], state[i]))
                message = ("the program can run forever while some scenario is hot in every state "
                           "(a hot system: not always the same scenario)")
            elif kind == "livelock":
                message = ("livelock: the program can cycle through these events forever, with positive "
                           "probability, and the environment never gets a step (no new input is delivered)")
            else:
                ev, fe = blocked_mod.get(sid, (-1, -1))
                message = (f"modifier produced a blocked event: {self.label(ev)} was selected and modified "
                           f"into {self.label(fe)}, which is blocked")
            out.append(Violation(kind=kind, code=code, state=state, message=message, trace=trace,
                                 state_id=sid, depth=depth, threads=threads, blocked=blocked,
                                 event=ev, final_event=fe, cycle=cyc))
        return tuple(out)
