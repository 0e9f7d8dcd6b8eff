"""Breadth-first exploration of the product of b-thread tables (TECHNIQUES.md §1.3).

A global state is one ``int64`` in mixed radix over the local states of the threads followed by the
modifiers: ``code = Σ pc_c · radix_c``.  Each BFS level is a whole numpy array of codes; the only
Python loops run over events, threads and modifiers, never over states.  BFS order makes every
reported trace a shortest one.

Semantics (LANGUAGE.md §2, §7, §10) in one state:

- ``R`` = OR of the threads' requests, ``B`` = OR of their blocks, enabled ``E = R & ~B``;
- a state where some thread is in an error state is an *assertion* violation: the run ended there, it
  is not expanded and counts neither as terminal nor as deadlocked;
- ``R`` empty: *terminal* (not an error; a *hot-termination* if some thread is hot);
  ``R`` non-empty and ``E`` empty: *deadlock*;
- candidates: with ``tables.low``, the low events of ``E`` only when ``E`` has no other event; then,
  with ``tables.priority``, only the candidates requested by a thread whose state priority is the
  highest among the threads requesting a candidate;
- every candidate ``e0`` goes through the modifiers in order (``pick`` sees ``E``, not the filtered
  candidates), which yields a set of final events; a final event in ``B`` is a
  *blocked-modification* violation and has no successor; otherwise every thread and modifier moves
  on the final event (negative ``nxt`` entries: any alternative, cartesian product over components).

``transitions`` counts distinct ``(state, final event, successor)`` edges.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .tables import NONE, ProductTables, members, words

__all__ = [
    "BlockedRequest",
    "ExploreResult",
    "Step",
    "Violation",
    "blocked_requests",
    "explore",
    "state_space_size",
]

KINDS = ("assertion", "deadlock", "hot-termination", "hot-cycle", "blocked-modification")
DETAIL_LIMIT = 1000        # violations that get an eager trace and deadlock details (collect_all)
DENSE_MAX = 1 << 33        # largest product indexed by a dense visited bit array (1 GiB)
PROGRESS_EVERY = 2.0       # seconds between progress callbacks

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

    kind: str                                 # one of KINDS
    code: int                                 # mixed-radix state code
    state: tuple[int, ...]                    # local states: threads, then modifiers
    message: str
    trace: tuple[Step, ...] | None            # shortest path from the initial state to ``state``
    state_id: int = -1                        # BFS index of the state in ExploreResult.codes
    depth: int = 0                            # BFS level of the state (= len(trace))
    threads: tuple[int, ...] = ()             # erroring (assertion) or hot threads
    blocked: tuple[BlockedRequest, ...] = ()  # deadlock: every requested (hence blocked) event
    event: int | None = None                  # blocked-modification: the selected e0
    final_event: int | None = None            # blocked-modification: the blocked modifier output
    cycle: tuple[Step, ...] = ()              # hot-cycle: steps from ``state`` back to itself


@dataclass(frozen=True, eq=False)
class ExploreResult:
    """Statistics, violations and the BFS tree of one exploration."""

    complete: bool                            # False: stopped by max_states / timeout / memory
    stop_reason: str | None                   # None | "max_states" | "timeout" | "memory"
    states: int                               # reachable states stored
    transitions: int                          # distinct (state, final event, successor) edges
    terminal_states: int                      # states requesting nothing (not errors)
    deadlock_states: int
    depth: int                                # deepest BFS level reached
    seconds: float
    engine: str                               # visited set: "dense" | "bits" | "hash"
    violations: tuple[Violation, ...]         # first (shortest) per kind, or all with collect_all
    violation_counts: dict[str, int]          # violating states per kind (hot-cycle: cyclic SCCs)
    sizes: tuple[int, ...]                    # local state counts: threads, then modifiers
    radix: tuple[int, ...]
    n_threads: int
    reached_thread_states: tuple[np.ndarray, ...]    # (S_i,) bool per thread
    reached_modifier_states: tuple[np.ndarray, ...]  # (Q_j,) bool per modifier
    applied_modifications: tuple[np.ndarray, ...]    # (Q_j, E) bool: kind != 0 entries that were used
    triggered: np.ndarray                     # (W,) uint64: final events of some transition
    selected: np.ndarray                      # (W,) uint64: events selected as e0 somewhere
    codes: np.ndarray                         # (states,) int64 in BFS order; index = state id
    parents: np.ndarray                       # (states,) int64 parent state id, -1 for the initial one
    selected_events: np.ndarray               # (states,) int32 e0 that discovered the state, -1 initially
    final_events: np.ndarray                  # (states,) int32 final event that discovered it
    level_offsets: np.ndarray                 # (levels + 1,) int64: level k is ids [off[k], off[k+1])
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # (src, dst, e0, final)
    tables: ProductTables | None = field(default=None, repr=False)

    def decode(self, code: int) -> tuple[int, ...]:
        """Local states (threads, then modifiers) of a state code."""
        return tuple((int(code) // r) % s for r, s in zip(self.radix, self.sizes, strict=True))

    def state_id(self, code: int) -> int:
        """BFS index of a stored state code, or -1."""
        hits = np.flatnonzero(self.codes == code)
        return int(hits[0]) if hits.size else -1

    def trace_to(self, state_id: int) -> tuple[Step, ...]:
        """Shortest path (as found by BFS) from the initial state to a stored state."""
        ids: list[int] = []
        i = int(state_id)
        while i > 0:
            ids.append(i)
            i = int(self.parents[i])
        ids.reverse()
        return tuple(
            Step(int(self.selected_events[k]), int(self.final_events[k]), self.decode(int(self.codes[k])))
            for k in ids
        )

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


class _DenseTags:
    """``mark[code]`` = 0 unseen, else a batch tag; the same array dedupes within a batch (last writer wins)."""

    name = "dense"

    def __init__(self, size: int) -> None:
        self.mark = np.zeros(size, dtype=np.int32)  # calloc: untouched pages cost nothing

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

    def __init__(self, log2_capacity: int = 16) -> None:
        self._alloc(log2_capacity)
        self.count = 0

    def _alloc(self, log2_capacity: int) -> None:
        self.log2 = log2_capacity
        self.table = np.zeros(1 << log2_capacity, dtype=I64)
        self.claim = np.zeros(1 << log2_capacity, dtype=I64)
        self.mask = U64((1 << log2_capacity) - 1)

    def _grow(self, needed: int) -> None:
        log2 = self.log2
        while (1 << log2) < 2 * needed:
            log2 += 1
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
    """The tables rearranged for vectorized lookups: per-component columns, deltas and care sets."""

    def __init__(self, tables: ProductTables) -> None:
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
        if r > (1 << 63) - 1:
            raise ValueError(
                f"explore: the product of local state counts is {r} >= 2^63; "
                "state codes do not fit in int64 (split the program or reduce the abstraction)"
            )
        self.radix = radix
        E, W = self.E, self.W

        # transitions: deterministic deltas per (component, event) column, alternatives padded
        self.dcol: list[list[np.ndarray]] = []
        self.ncol: list[list[np.ndarray]] = []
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
            delta = np.where(nxt >= 0, (nxt - states) * radix[c], 0).astype(I64)
            self.dcol.append([np.ascontiguousarray(delta[:, e]) for e in range(E)])
            self.ncol.append([np.ascontiguousarray(nxt[:, e]) for e in range(E)])
            for e in range(E):
                if (nxt[:, e] < 0).any():
                    self.care_alt[e].append(c)
                elif (delta[:, e] != 0).any():
                    self.care_det[e].append(c)

        # thread masks
        self.req: list[np.ndarray] = []
        self.blk: list[np.ndarray] = []
        self.hot: list[np.ndarray | None] = []
        self.err: list[np.ndarray | None] = []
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
            self.prio.append(np.zeros(S, dtype=I64) if t.prio is None else np.asarray(t.prio, dtype=I64))
        self.has_hot = any(h is not None for h in self.hot)
        self.has_err = any(e is not None for e in self.err)
        self.low = None if tables.low is None else np.asarray(tables.low, dtype=U64).reshape(W)
        if self.low is not None and not self.low.any():
            self.low = None

        # modifiers
        self.mkind: list[np.ndarray] = []
        self.mkind_col: list[list[np.ndarray]] = []
        self.mmask: list[np.ndarray] = []
        self.mfall: list[np.ndarray] = []
        for m in tables.modifiers:
            S = m.n_states
            self.mkind.append(np.asarray(m.kind, dtype=np.int8).reshape(S, E))
            self.mkind_col.append([np.ascontiguousarray(self.mkind[-1][:, e]) for e in range(E)])
            self.mmask.append(np.asarray(m.mask, dtype=U64).reshape(S, E, W))
            self.mfall.append(np.asarray(m.fallback, dtype=U64).reshape(S, E, W))

    # ---------------------------------------------------------------------------------------

    def decode(self, codes: np.ndarray) -> list[np.ndarray]:
        """Per-component local states of a code array (shifts and masks where the radix allows)."""
        out: list[np.ndarray] = []
        for c in range(self.K):
            r, s = self.radix[c], self.sizes[c]
            if s == 1:
                out.append(np.zeros(codes.size, dtype=I64))
                continue
            last = c == self.K - 1
            if r & (r - 1) == 0 and s & (s - 1) == 0:      # bit field
                x = codes >> (r.bit_length() - 1) if r > 1 else codes
                out.append(x if last else x & (s - 1))
            elif r == 1:
                out.append(codes % s)
            elif last:
                out.append(codes // r)
            else:
                out.append((codes // r) % s)
        return out

    def decode_one(self, code: int) -> tuple[int, ...]:
        return tuple((int(code) // r) % s for r, s in zip(self.radix, self.sizes, strict=True))

    def successors(
        self, codes: np.ndarray, pcs: list[np.ndarray], rows: np.ndarray, e: int
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """Successor codes of ``rows`` on final event ``e``; ``src`` maps each back to its row position
        (None: one successor per row, in order)."""
        base = codes[rows]
        for c in self.care_det[e]:
            base += self.dcol[c][e][pcs[c][rows]]
        if not self.care_alt[e]:
            return None, base
        src = np.arange(rows.size, dtype=I64)
        for c in self.care_alt[e]:
            p = pcs[c][rows[src]]
            nx = self.ncol[c][e][p]
            base += self.dcol[c][e][p]
            nd = np.flatnonzero(nx < 0)
            if nd.size == 0:
                continue
            k = -nx[nd] - 1
            cnt = self.alt_cnt[c][k]
            keep = np.flatnonzero(nx >= 0)
            parts_src = [src[keep]]
            parts_code = [base[keep]]
            r = self.radix[c]
            for t in range(int(cnt.max())):
                sel = np.flatnonzero(cnt > t)
                j = nd[sel]
                parts_src.append(src[j])
                parts_code.append(base[j] + (self.alt_tab[c][k[sel], t] - p[j]) * r)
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


def _make_visited(engine: str, product: int) -> _DenseTags | _DenseBits | _HashSet:
    """The visited set: one bit per code while the product allows (fastest in our measurements: it
    stays in cache), else a hash set; "dense" (4-byte tags per code) on request."""
    if engine == "auto":
        engine = "bits" if product <= DENSE_MAX and product // 8 <= _mem_available() // 2 else "hash"
    if engine in ("dense", "bits") and product > DENSE_MAX:
        raise ValueError(f"explore: engine {engine!r} needs a product of at most {DENSE_MAX} codes")
    if engine == "dense":
        return _DenseTags(product)
    if engine == "bits":
        return _DenseBits(product)
    if engine == "hash":
        return _HashSet()
    raise ValueError(f"explore: unknown engine {engine!r}")


class _Level:
    """One frontier being expanded: its codes, local states, masks and the new states it finds."""

    def __init__(self, codes: np.ndarray, offset: int, pcs: list[np.ndarray]) -> None:
        self.codes = codes
        self.offset = offset
        self.pcs = pcs
        self.new_codes: list[np.ndarray] = []
        self.new_parent: list[np.ndarray] = []
        self.new_e0: list[np.ndarray] = []
        self.new_fin: list[np.ndarray] = []

    def found(self) -> int:
        return sum(x.size for x in self.new_codes)


class _Search:
    """The state of one exploration; ``run`` is the level loop."""

    def __init__(self, tables: ProductTables, max_states: int | None, timeout: float | None,
                 collect_all: bool, progress: Callable[[dict[str, float]], None] | None,
                 store_edges: bool | None, engine: str, progress_every: float,
                 max_memory: int | None) -> None:
        self.t0 = time.monotonic()
        self.tables = tables
        self.model = _Model(tables)
        self.max_states = max_states
        self.max_memory = int(0.8 * _mem_available()) if max_memory is None else max_memory
        self.deadline = None if timeout is None else self.t0 + timeout
        self.collect_all = collect_all
        self.progress = progress
        self.progress_every = progress_every
        self.visited = _make_visited(engine, self.model.product)
        self.keep_all_edges = bool(store_edges)
        self.keep_hot_edges = self.model.has_hot and store_edges is not False
        m = self.model
        self.found = _Found(collect_all)
        self.reached = [np.zeros(s, dtype=np.bool_) for s in m.sizes]
        self.applied = [np.zeros((mt.n_states, m.E), dtype=np.bool_) for mt in tables.modifiers]
        self.triggered = np.zeros(m.W, dtype=U64)
        self.selected = np.zeros(m.W, dtype=U64)
        self.blocked_mod: dict[int, tuple[int, int]] = {}
        self.edge_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.transitions = 0
        self.terminal_states = 0
        self.depth = 0
        self.stop_reason: str | None = None
        self.last_report = self.t0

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

    def _estimate(self, stored: int, frontier: int) -> int:
        """Bytes the search will hold while expanding the next frontier: the stored BFS tree (24 B per
        state), kept edges, the visited set, the frontier's masks and its successor arrays."""
        m = self.model
        expanded = max(1, stored - frontier)
        branching = max(1.0, self.transitions / expanded)
        edges = sum(p[0].size for p in self.edge_parts) * 24
        per_frontier = m.K * 8 + 4 * m.W * 8 + int(branching * 48)
        return stored * 24 + edges + self.visited_bytes() + frontier * per_frontier

    def visited_bytes(self) -> int:
        v = self.visited
        if isinstance(v, _DenseBits):
            return int(v.bits.nbytes)
        if isinstance(v, _DenseTags):
            return int(v.mark.nbytes)
        return int(v.table.nbytes + v.claim.nbytes)

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.monotonic() > self.deadline

    # -- one level ---------------------------------------------------------------------------

    def expand(self, lv: _Level) -> bool:
        """Check and expand every state of a frontier; False when the deadline hit mid-level."""
        m, N, W = self.model, self.model.N, self.model.W
        F, pcs, offset, found = lv.codes.size, lv.pcs, lv.offset, self.found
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
            for i in range(N):
                er = m.err[i]
                if er is not None:
                    err_rows |= er[pcs[i]]
            found.add("assertion", offset + np.flatnonzero(err_rows))
            ok = ~err_rows
            terminal = ~r_any & ok
            dead = r_any & ~e_any & ok
        else:
            terminal = ~r_any
            dead = r_any & ~e_any
        self.terminal_states += int(terminal.sum())
        found.add("deadlock", offset + np.flatnonzero(dead))
        if m.has_hot:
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
            cand = self._priority(cand, reqs, pcs)
        del reqs
        cand_union = np.bitwise_or.reduce(cand, axis=0)
        self.selected |= cand_union

        if m.M == 0:
            for e in range(m.E):
                w, b = _bit(e)
                if not (cand_union[w] & b):
                    continue
                self.emit(lv, np.flatnonzero(cand[:, w] & b), e, e)
                if self.out_of_time():
                    return False
                self.report(F, offset + F + lv.found())
            return True
        return self._expand_modified(lv, cand, cand_union, En, B)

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
                    plain = plain[k == 0]
            if plain.size:
                self.emit(lv, plain, e, e)
            if self.out_of_time():
                return False
            self.report(lv.codes.size, lv.offset + lv.codes.size + lv.found())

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
            if self.out_of_time():
                return False
            self.report(lv.codes.size, lv.offset + lv.codes.size + lv.found())
        return True

    def _hot_edges(self, lv: _Level, prow: np.ndarray, succ: np.ndarray) -> np.ndarray:
        """Positions of the edges whose source and target share a hot thread (hot-cycle candidates)."""
        m = self.model
        keep = np.zeros(succ.size, dtype=np.bool_)
        for i in range(m.N):
            h = m.hot[i]
            if h is None:
                continue
            r, s = m.radix[i], m.sizes[i]
            keep |= h[lv.pcs[i][prow]] & h[(succ // r) % s]
        return np.flatnonzero(keep)

    def emit(self, lv: _Level, rows: np.ndarray, e0s: np.ndarray | int, f: int) -> None:
        """Successors of frontier ``rows`` on final event ``f``; count them, store the new ones."""
        src, succ = self.model.successors(lv.codes, lv.pcs, rows, f)
        if succ.size == 0:
            return
        prow = rows if src is None else rows[src]
        self.transitions += succ.size
        w, b = _bit(f)
        self.triggered[w] |= b
        if isinstance(e0s, int):
            e0v: np.ndarray | None = None
        else:
            e0v = e0s if src is None else e0s[src]
        if self.keep_all_edges or self.keep_hot_edges:
            sel = np.arange(succ.size) if self.keep_all_edges else self._hot_edges(lv, prow, succ)
            ee = np.full(sel.size, e0s, dtype=np.int32) if e0v is None else e0v[sel].astype(np.int32)
            self.edge_parts.append((lv.offset + prow[sel], succ[sel], ee, np.full(sel.size, f, dtype=np.int32)))
        idx = self.visited.insert(succ)
        if idx.size == 0:
            return
        lv.new_codes.append(succ[idx])
        lv.new_parent.append(lv.offset + prow[idx])
        lv.new_e0.append(np.full(idx.size, e0s, dtype=np.int32) if e0v is None else e0v[idx].astype(np.int32))
        lv.new_fin.append(np.full(idx.size, f, dtype=np.int32))

    # -- the level loop ----------------------------------------------------------------------

    def run(self) -> ExploreResult:
        m = self.model
        init = np.zeros(1, dtype=I64)
        self.visited.insert(init)
        lv_codes: list[np.ndarray] = [init]
        lv_parent: list[np.ndarray] = [np.full(1, -1, dtype=I64)]
        lv_e0: list[np.ndarray] = [np.full(1, -1, dtype=np.int32)]
        lv_fin: list[np.ndarray] = [np.full(1, -1, dtype=np.int32)]
        frontier, offset = init, 0
        while frontier.size:
            F = frontier.size
            pcs = m.decode(frontier)
            for c in range(m.K):
                self.reached[c][pcs[c]] = True
            if self.max_memory is not None and self._estimate(offset + F, F) > self.max_memory:
                self.stop_reason = "memory"
                break
            lv = _Level(frontier, offset, pcs)
            finished = self.expand(lv)
            level = np.concatenate(lv.new_codes) if lv.new_codes else np.zeros(0, dtype=I64)
            parent = np.concatenate(lv.new_parent) if lv.new_parent else np.zeros(0, dtype=I64)
            e0l = np.concatenate(lv.new_e0) if lv.new_e0 else np.zeros(0, dtype=np.int32)
            finl = np.concatenate(lv.new_fin) if lv.new_fin else np.zeros(0, dtype=np.int32)
            del lv
            total = offset + F + level.size
            if self.max_states is not None and total >= self.max_states and level.size:
                cut = max(0, self.max_states - offset - F)
                level, parent, e0l, finl = level[:cut], parent[:cut], e0l[:cut], finl[:cut]
                self.stop_reason = "max_states"
            elif not finished or (level.size and self.out_of_time()):
                self.stop_reason = "timeout"
            offset += F
            if level.size:
                lv_codes.append(level)
                lv_parent.append(parent)
                lv_e0.append(e0l)
                lv_fin.append(finl)
                self.depth += 1
            self.report(level.size, offset + level.size)
            if self.stop_reason is not None:
                for c, arr in enumerate(m.decode(level)):
                    self.reached[c][arr] = True
                break
            frontier = level
        return self.finish(lv_codes, lv_parent, lv_e0, lv_fin)

    def finish(self, lv_codes: list[np.ndarray], lv_parent: list[np.ndarray], lv_e0: list[np.ndarray],
               lv_fin: list[np.ndarray]) -> ExploreResult:
        """Concatenate the levels, run the hot-cycle check, build the violations and the result."""
        m = self.model
        codes = np.concatenate(lv_codes)
        parents = np.concatenate(lv_parent)
        e0s_all = np.concatenate(lv_e0)
        fins_all = np.concatenate(lv_fin)
        level_offsets = np.concatenate([[0], np.cumsum([x.size for x in lv_codes])]).astype(I64)
        del lv_codes, lv_parent, lv_e0, lv_fin

        edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        if self.edge_parts:
            src = np.concatenate([p[0] for p in self.edge_parts])
            dst_code = np.concatenate([p[1] for p in self.edge_parts])
            e_e0 = np.concatenate([p[2] for p in self.edge_parts])
            e_fin = np.concatenate([p[3] for p in self.edge_parts])
            self.edge_parts = []
            dst = _ids_of(codes, dst_code, m.product)
            known = dst >= 0
            edges = (src[known], dst[known], e_e0[known], e_fin[known])

        hot_cycles: list[tuple[int, int, tuple[Step, ...]]] = []
        n_cycles = 0
        if self.keep_hot_edges and edges is not None:
            hot_cycles, n_cycles = _hot_cycles(m, codes, edges, self.collect_all)
        ctx = _Report(m, codes, parents, e0s_all, fins_all, level_offsets)
        violations = ctx.build(self.found, self.blocked_mod, hot_cycles)
        counts = dict(self.found.counts)
        if n_cycles:
            counts["hot-cycle"] = n_cycles
        return ExploreResult(
            complete=self.stop_reason is None,
            stop_reason=self.stop_reason,
            states=int(codes.size),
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
            codes=codes,
            parents=parents,
            selected_events=e0s_all,
            final_events=fins_all,
            level_offsets=level_offsets,
            edges=edges if self.keep_all_edges else None,
            tables=self.tables,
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
) -> ExploreResult:
    """Explore every reachable state breadth first; check deadlocks, assertions, hot states and
    modifier outputs.

    ``max_states`` / ``timeout`` (seconds) / ``max_memory`` (bytes; default 80% of MemAvailable,
    checked against an estimate before each level) stop cleanly with ``complete=False``.  ``progress`` gets a
    dict (depth, states, frontier, transitions, states_per_s, seconds) about every 2 s.
    ``store_edges``: None keeps the edges leaving hot states (for the hot-cycle check) when some
    thread has a hot state; True keeps all edges and returns them in ``ExploreResult.edges``; False
    keeps none (no hot-cycle check).  ``engine``: "auto", "dense", "bits" or "hash".
    """
    return _Search(tables, max_states, timeout, collect_all, progress, store_edges, engine,
                   progress_every, max_memory).run()



# --------------------------------------------------------------------------------------------
# hot cycles


def _ids_of(codes: np.ndarray, query: np.ndarray, product: int) -> np.ndarray:
    """BFS ids of state codes (-1 where not stored): a scatter table when the product is small enough,
    else a binary search over the sorted codes."""
    if product <= (1 << 28) and 4 * product <= _mem_available() // 2:
        idmap = np.full(product, -1, dtype=np.int32) if product <= (1 << 24) else np.zeros(product, np.int32) - 1
        idmap[codes] = np.arange(codes.size, dtype=np.int32)
        return idmap[query].astype(I64)
    order = np.argsort(codes, kind="stable")
    pos = np.minimum(np.searchsorted(codes[order], query), codes.size - 1)
    ids = order[pos].astype(I64)
    ids[codes[ids] != query] = -1
    return ids


def _hot_cycles(
    model: _Model,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
) -> tuple[list[tuple[int, int, tuple[Step, ...]]], int]:
    """(thread, entry state id, cycle steps) for each cyclic SCC of the sub-graph where the thread is hot.

    The entry state is the SCC's shallowest state (lowest BFS id), so the first entry overall has a
    shortest trace.  Without collect_all only the best one is returned.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    src, dst, e0, fin = edges
    pcs_all = model.decode(codes)
    # candidates over all threads: (entry state id, thread, component); per thread the intra-SCC
    # edges sorted by component, to cut out one component's edges without rescanning
    cand_entry: list[np.ndarray] = []
    cand_thread: list[np.ndarray] = []
    cand_comp: list[np.ndarray] = []
    per_thread: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    V = codes.size
    for i in range(model.N):
        h = model.hot[i]
        if h is None:
            continue
        hot_state = h[pcs_all[i]]
        m = np.flatnonzero(hot_state[src] & hot_state[dst])
        if m.size == 0:
            continue
        a, b = src[m], dst[m]
        g = csr_matrix((np.ones(m.size, dtype=np.int8), (a, b)), shape=(V, V))
        ncomp, label = connected_components(g, directed=True, connection="strong")
        cyclic = np.bincount(label, minlength=ncomp) >= 2
        cyclic[label[a[a == b]]] = True
        if not cyclic.any():
            continue
        comps = np.flatnonzero(cyclic)
        first_node = np.full(ncomp, -1, dtype=I64)
        rev = np.arange(V - 1, -1, -1)
        first_node[label[rev]] = rev          # the lowest BFS id of each component
        cand_entry.append(first_node[comps])
        cand_thread.append(np.full(comps.size, i, dtype=I64))
        cand_comp.append(comps)
        intra = np.flatnonzero(label[a] == label[b])
        intra = intra[np.argsort(label[a[intra]], kind="stable")]
        per_thread[i] = (m[intra], label[a[intra]])
    if not cand_entry:
        return [], 0
    entry = np.concatenate(cand_entry)
    thread = np.concatenate(cand_thread)
    comp = np.concatenate(cand_comp)
    total = int(entry.size)
    order = np.lexsort((thread, entry))
    if not collect_all:
        order = order[:1]
    out: list[tuple[int, int, tuple[Step, ...]]] = []
    for n_done, k in enumerate(order.tolist()):
        u, i, c = int(entry[k]), int(thread[k]), int(comp[k])
        cyc: tuple[Step, ...] = ()
        if n_done < DETAIL_LIMIT:
            eidx_all, elab = per_thread[i]
            lo, hi = np.searchsorted(elab, [c, c + 1])
            eidx = eidx_all[lo:hi]
            cyc = _cycle_steps(u, src[eidx], dst[eidx], e0[eidx], fin[eidx], model, codes,
                               csr_matrix, breadth_first_order)
        out.append((i, u, cyc))
    return out, total


def _cycle_steps(
    u: int,
    src: np.ndarray,
    dst: np.ndarray,
    e0: np.ndarray,
    fin: np.ndarray,
    model: _Model,
    codes: np.ndarray,
    csr_matrix: Callable[..., object],
    breadth_first_order: Callable[..., tuple[np.ndarray, np.ndarray]],
) -> tuple[Step, ...]:
    """A shortest cycle through state ``u`` inside one SCC's edges, as steps starting after ``u``."""
    loop = np.flatnonzero((src == u) & (dst == u))
    if loop.size:
        k = int(loop[0])
        return (Step(int(e0[k]), int(fin[k]), model.decode_one(int(codes[u]))),)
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
    steps: list[Step] = []
    for x, y in zip(path[:-1], path[1:], strict=True):
        k = int(np.flatnonzero((a == x) & (b == y))[0])
        steps.append(Step(int(e0[k]), int(fin[k]), model.decode_one(int(codes[int(nodes[y])]))))
    return tuple(steps)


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
        return tuple(Step(int(self.e0[k]), int(self.fin[k]), self.model.decode_one(int(self.codes[k])))
                     for k in ids)

    def depth(self, sid: int) -> int:
        return int(np.searchsorted(self.level_offsets, sid, side="right")) - 1

    def build(self, found: _Found, blocked_mod: dict[int, tuple[int, int]],
              hot_cycles: list[tuple[int, int, tuple[Step, ...]]]) -> tuple[Violation, ...]:
        m = self.model
        out: list[Violation] = []
        n_detail = 0
        entries: list[tuple[str, int, int, tuple[Step, ...]]] = []
        for kind in KINDS:
            if kind == "hot-cycle":
                entries += [(kind, sid, thread, cyc) for thread, sid, cyc in hot_cycles]
            else:
                entries += [(kind, sid, -1, ()) for sid in found.hits.get(kind, [])]
        for kind, sid, thread, cyc in entries:
            code = int(self.codes[sid])
            state = m.decode_one(code)
            detail = n_detail < DETAIL_LIMIT
            n_detail += 1
            trace = self.trace(sid) if detail else None
            depth = self.depth(sid)
            threads: tuple[int, ...] = ()
            blocked: tuple[BlockedRequest, ...] = ()
            ev: int | None = None
            fe: int | None = None
            if kind == "assertion":
                threads = tuple(i for i in range(m.N) if _flag(m.err[i], state[i]))
                msgs = []
                for i in threads:
                    t = m.tables.threads[i]
                    assert t.error is not None
                    k = int(t.error[state[i]])
                    text = t.errors[k] if 0 <= k < len(t.errors) else f"error {k}"
                    msgs.append(f"{t.name}: {text}")
                message = "assertion failed: " + "; ".join(msgs)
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
            elif kind == "hot-termination":
                threads = tuple(i for i in range(m.N) if _flag(m.hot[i], state[i]))
                message = "program terminates while hot: " + ", ".join(self.name(i) for i in threads)
            elif kind == "hot-cycle":
                threads = (thread,)
                message = f"{self.name(thread)} can stay hot forever (a cycle of hot states)"
            else:
                ev, fe = blocked_mod.get(sid, (-1, -1))
                message = (f"modifier produced a blocked event: {self.label(ev)} was selected and modified "
                           f"into {self.label(fe)}, which is blocked")
            out.append(Violation(kind=kind, code=code, state=state, message=message, trace=trace,
                                 state_id=sid, depth=depth, threads=threads, blocked=blocked,
                                 event=ev, final_event=fe, cycle=cyc))
        return tuple(out)
