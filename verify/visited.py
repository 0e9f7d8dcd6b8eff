"""The visited sets of the search: which state codes were seen, and their BFS ids.

**State storage.**  When the product of the local state counts is below 2^63 a state is one
``int64`` and the visited set is a bit array over all codes (fastest: it stays in cache) or, for
bigger products, an open-addressing hash set over the ``int64`` codes.  When the product does not fit
(30 template instances of 10 states each are already 10^30), the components are grouped, in order,
into *words* whose radix products stay below 2^63, and a state is a row of ``int64`` words; the
visited set is then an exact hash set over rows (:class:`RowSet`): the table holds state ids, a
probe compares the whole stored row with the candidate, so no two different states are ever merged.
We chose packed words over byte strings in a Python ``set``: words keep every step vectorized
(successors add per-word deltas, the hash mixes whole columns), cost 8 bytes per word per state
plus two table slots, and the row store doubles as the BFS tree's code array.  Programs that fit one
word keep the single-``int64`` path unchanged.  ``ExploreResult.bytes_per_state`` says what a stored
state costs (visited set, BFS tree, kept edges).
"""

from __future__ import annotations

import mmap
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .product import ProductModel

try:
    from ..compiler.budget import Budget
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import Budget

DENSE_MAX = 1 << 33        # largest product indexed by a dense visited bit array (1 GiB)

I64 = np.int64
U64 = np.uint64


Reserve = Callable[[int, str], None]


def _no_reserve(nbytes: int, what: str) -> None:
    return None


class DenseTags:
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


class DenseBits:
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


class HashSet:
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


class RowSet:
    """An exact hash set over rows of int64 words (wide states), in insertion order.

    ``rows[:count]`` holds every inserted row; id ``k`` is the k-th one inserted, which is the BFS id
    because the search inserts states in BFS order.  The table holds ``id + 1`` (0 = empty) under linear
    probing; a probe that meets a stored id compares the stored row with the candidate word by word, so
    the hash only places rows and never decides equality.  A batch is resolved in rounds like
    :class:`HashSet`; a winner's row is appended at once so the losers of that slot compare against it
    next round, and the batch's new rows are renumbered in batch order at the end (of repeated rows, the
    last occurrence is the one kept).  ``last_ids`` holds, after ``insert``, the id of every key of the
    batch.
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
        slot_all: list[np.ndarray] = []
        first_new = self.count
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
                slot_all.append(e_slot[won])
                again.append(e_pos[~won])
            pending = np.concatenate(again) if again else pending[:0]
        won_pos = np.concatenate(won_all) if won_all else np.zeros(0, dtype=I64)
        if won_pos.size > 1:
            self._renumber(first_new, won_pos, np.concatenate(slot_all), ids_all)
            won_pos = np.sort(won_pos)
        self.last_ids = ids_all
        return won_pos

    def _renumber(self, first_new: int, won_pos: np.ndarray, won_slot: np.ndarray, ids_all: np.ndarray) -> None:
        """Number a batch's new rows in batch order (the probe rounds found them in another), so the ids
        depend on the batch alone, not on what the table held (verify/distributed.py relies on it).
        ``won_pos[i]`` is the batch position of id ``first_new + i``, stored in slot ``won_slot[i]``."""
        order = np.argsort(won_pos, kind="stable")
        new_of_old = np.empty(order.size, dtype=I64)
        new_of_old[order] = np.arange(order.size, dtype=I64)
        self.rows[first_new: self.count] = self.rows[first_new + order]
        self.table[won_slot] = first_new + new_of_old + 1
        fresh = ids_all >= first_new
        ids_all[fresh] = first_new + new_of_old[ids_all[fresh] - first_new]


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


Visited = DenseTags | DenseBits | HashSet | RowSet


def make_visited(engine: str, model: ProductModel, reserve: Reserve, memory_left: int) -> Visited:
    """The visited set: one bit per code while the product allows (fastest in our measurements: it
    stays in cache) and its bitmap fits in half the memory left, else a hash set; "dense" (4-byte tags
    per code) on request; rows of words when the product does not fit one int64."""
    product = model.product
    if model.wide:
        if engine not in ("auto", "wide"):
            raise ValueError(f"explore: engine {engine!r} needs a product below 2^63; this one is {product} "
                             "(use engine 'wide' or 'auto')")
        return RowSet(model.n_words, reserve)
    if engine == "auto":
        engine = "bits" if product <= DENSE_MAX and product // 8 <= max(0, memory_left) // 2 else "hash"
    if engine in ("dense", "bits") and product > DENSE_MAX:
        raise ValueError(f"explore: engine {engine!r} needs a product of at most {DENSE_MAX} codes")
    if engine == "dense":
        reserve(4 * product, "allocating the visited set")
        return DenseTags(product)
    if engine == "bits":
        reserve(product // 8, "allocating the visited set")
        return DenseBits(product)
    if engine == "hash":
        return HashSet(reserve=reserve)
    raise ValueError(f"explore: unknown engine {engine!r}")


def ids_of(codes: np.ndarray, query: np.ndarray, product: int, budget: Budget | None = None) -> np.ndarray:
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


# -- fingerprint mode (`bpc check --fingerprint`) -------------------------------------------------

FP_MAX_LOAD = 0.75          # the table grows past this load ...
FP_GROWTH = 1.5             # ... by this factor, so the load after a growth is 0.5: at most 16 bytes a state
FP_MIN_CAPACITY = 1 << 10
FP_MAX_CAPACITY = (1 << 32) - 1   # the slot is (high 32 bits of the fingerprint * capacity) >> 32
FP_BITS = 64
_REHASH_CHUNK = 1 << 23     # table entries moved per step of a growth (64 MiB)


class _Mapped:
    """A zero-filled uint64 array in private anonymous memory, so that a part already read can be handed
    back to the system (``release``) while the rest is still in use: a growth moves the old table into the
    new one chunk by chunk and releases each chunk, so the two never fill memory together."""

    def __init__(self, size: int) -> None:
        self.size = size
        try:
            self.map = mmap.mmap(-1, max(8, 8 * size), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        except OSError as exc:     # ENOMEM (ulimit -v, overcommit): the search stops at its memory bound
            raise MemoryError(f"mapping {8 * size:,} bytes for the fingerprint table failed: {exc}") from None
        if hasattr(mmap, "MADV_HUGEPAGE"):  # 2 MiB pages where the system allows, as numpy asks for its big
            try:                            # arrays: fewer TLB misses on random probes
                self.map.madvise(mmap.MADV_HUGEPAGE)
            except OSError:
                pass
        self.array = np.frombuffer(self.map, dtype=U64, count=size)

    def release(self, start: int, stop: int) -> None:
        """Give back the whole pages inside entries [start, stop) (their content becomes zeros)."""
        page = mmap.PAGESIZE
        lo = -(-8 * start // page) * page
        hi = (8 * stop // page) * page
        if hi > lo:
            self.map.madvise(mmap.MADV_DONTNEED, lo, hi - lo)


def fingerprints(keys: np.ndarray) -> np.ndarray:
    """64-bit fingerprints of state codes (splitmix64: a bijection of one int64 code, so one-word states
    never collide) or of rows of words (splitmix64 chained over the words: collisions possible)."""
    return splitmix64(keys) if keys.ndim == 1 else _row_hash(keys)


class FingerprintSet:
    """The visited set of fingerprint mode: one 64-bit fingerprint per state and nothing else.

    Open addressing with linear probing over a uint64 table whose slot is the fingerprint's high half
    scaled to the capacity (a monotone map, so a growth reads the old table and writes the new one in
    the same order, a few pages at a time).  The table grows by FP_GROWTH when its load passes
    FP_MAX_LOAD, so it is always between half and three quarters full: 10.7 to 16 bytes per state.
    Inserts run in one compiled loop per batch.  ``exact`` says whether equal fingerprints imply equal
    states (one-word states: the fingerprint is a bijection of the code)."""

    name = "fingerprint"

    def __init__(self, wide: bool, reserve: Reserve = _no_reserve, capacity: int = FP_MIN_CAPACITY) -> None:
        from . import fp_kernels  # numba, only for a fingerprint table (tests/test_startup.py)

        self._kernels = fp_kernels
        self.reserve = reserve
        self.exact = not wide
        self.zero = np.zeros(1, dtype=np.uint8)
        self.count = 0
        self._store = _Mapped(capacity)
        self.table = self._store.array

    def nbytes(self) -> int:
        return int(self.table.nbytes)

    def _grow(self, needed: int) -> None:
        cap = self.table.size
        while cap * FP_MAX_LOAD < needed:
            cap = int(cap * FP_GROWTH) + 1
        if cap > FP_MAX_CAPACITY:
            raise MemoryError(f"a fingerprint table of {cap:,} slots is beyond the {FP_MAX_CAPACITY:,} supported")
        self.reserve(8 * (cap - self.table.size) + 8 * _REHASH_CHUNK, "growing the fingerprint table")
        old, old_table = self._store, self.table
        new = _Mapped(cap)
        for start in range(0, old_table.size, _REHASH_CHUNK):
            stop = min(start + _REHASH_CHUNK, old_table.size)
            self._kernels.fp_move(new.array, old_table[start:stop])
            old.release(start, stop)
        del old_table, old
        self._store = new
        self.table = new.array

    def insert(self, keys: np.ndarray) -> np.ndarray:
        """Positions in ``keys`` of the states not seen before (the first occurrence of each, in batch
        order); marks them seen."""
        return self.insert_fingerprints(fingerprints(keys))

    def insert_fingerprints(self, fps: np.ndarray) -> np.ndarray:
        if self.count + fps.size > self.table.size * FP_MAX_LOAD:
            self._grow(self.count + fps.size)
        out = np.empty(fps.size, dtype=I64)
        n = self._kernels.fp_insert(self.table, self.zero, fps, out)
        self.count += n
        return out[:n]


def miss_probability(states: int, exact: bool, bits: int = FP_BITS) -> float:
    """An upper bound on the probability that fingerprint mode missed a state: some two of ``states``
    distinct states share a fingerprint, at most n(n-1)/2 pairs each 2^-bits likely (the birthday bound);
    0 when the fingerprint is a bijection of the state (``exact``)."""
    if exact or states < 2:
        return 0.0
    return min(1.0, states * (states - 1) / 2 / 2.0 ** bits)


def row_ids(rows: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Ids (positions in ``rows``) of the query rows of int64 words, -1 where absent: a binary search over
    the rows' hashes, every candidate compared word by word (rows sharing a hash are all looked at)."""
    h = _row_hash(rows)
    order = np.argsort(h, kind="stable")
    hs = h[order]
    hq = _row_hash(query)
    lo = np.searchsorted(hs, hq, side="left")
    hi = np.searchsorted(hs, hq, side="right")
    ids = np.full(query.shape[0], -1, dtype=I64)
    cand = order[np.minimum(lo, max(0, rows.shape[0] - 1))]
    hit = (lo < hi) & (rows[cand] == query).all(axis=1)
    ids[hit] = cand[hit]
    for q in np.flatnonzero(~hit & (hi - lo > 1)).tolist():   # a shared hash: look at every row that has it
        for k in order[lo[q]: hi[q]].tolist():
            if (rows[k] == query[q]).all():
                ids[q] = k
                break
    return ids
