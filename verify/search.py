"""The breadth-first search over the product: the level loop, one chunk's expansion, the bounds.

Each BFS level is a whole numpy array of codes; the only Python loops run over events, threads and
modifiers (and chunks of a big frontier), never over states.

**Bounds.**  Time, states and memory (a :class:`compiler.budget.Budget`) are checked after every
event of every chunk of a frontier, not only between levels; big allocations (a dense bitmap, a hash
table growth, the next chunk) are estimated against ``budget.memory_left()`` first.  A bound, or a
``MemoryError``, ends the search with ``complete=False``, ``stop_reason`` and ``stop_message``, and the
statistics gathered so far.

**Fingerprint mode** (``fingerprint=True``; docs/check.md, "Fingerprint mode").  The visited set is a
:class:`~.visited.FingerprintSet` (64-bit fingerprints only) and the BFS tree lives on disk
(:class:`~.spill.SpillTree`): each level's new states are written out as they are found, the frontier is
read back a chunk at a time, and the result maps the files read-only, so memory holds the fingerprints
and one chunk's working arrays.  The new states of a batch are taken in increasing code order, the
order of the ``bits`` visited set, so that on programs the exact mode explores with it both modes give
every state the same id and every violation the same trace.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .liveness import concat_choices, find_hot_cycles, find_hot_systems, find_livelocks
from .product import ProductModel, bit, expand_bits, has_bit
from .results import ExploreResult, FingerprintStats, Step
from .spill import SpillError, SpillTree
from .tables import ProductTables, members
from .violations import Found, ViolationBuilder
from .visited import (
    DenseBits,
    DenseTags,
    FingerprintSet,
    HashSet,
    RowSet,
    Visited,
    ids_of,
    make_visited,
    miss_probability,
    row_ids,
)

try:
    from ..compiler.budget import HINTS, Budget, Exhausted
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import HINTS, Budget, Exhausted

PROGRESS_EVERY = 2.0       # seconds between progress callbacks
CHUNK_BYTES = 48 << 20     # per-chunk working memory a frontier is cut to
PHASE = "exploring the state space"
SPILL_ROWS = 1 << 18       # fingerprint mode: new states buffered before they are written to disk

I64 = np.int64
U64 = np.uint64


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


class Search:
    """The state of one exploration; ``run`` is the level loop."""

    def __init__(self, tables: ProductTables, budget: Budget, max_states: int | None, deadline: float | None,
                 timeout: float | None, collect_all: bool, progress: Callable[[dict[str, float]], None] | None,
                 store_edges: bool | None, engine: str, progress_every: float, fingerprint: bool = False,
                 spill_dir: str | None = None) -> None:
        self.t0 = time.monotonic()
        self.tables = tables
        self.budget = budget
        self.model = ProductModel(tables, force_wide=engine == "wide")
        self.spill: SpillTree | None = None
        self.max_states = max_states
        self.deadline = deadline
        self.timeout = timeout
        self.collect_all = collect_all
        self.progress = progress
        self.progress_every = progress_every
        self.chunk_bytes = CHUNK_BYTES  # read when the search starts (verify/distributed.py sends it to its workers)
        self.visited: Visited | FingerprintSet
        if fingerprint:
            self.visited = FingerprintSet(self.model.wide, self.reserve)
            self.spill = SpillTree(spill_dir, self.model.n_words, self.model.wide)
        else:
            self.visited = make_visited(engine, self.model, self.reserve, budget.memory_left())
        self.keep_all_edges = bool(store_edges)
        self.keep_hot_edges = self.model.has_hot and store_edges is not False
        self.keep_live_edges = bool(self.model.env) and store_edges is not False
        m = self.model
        self.found = Found(collect_all)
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
        self.spilled = 0                # fingerprint mode: rows of the level being built already on disk
        self.loaded_bytes = 0           # fingerprint mode: codes read back into memory for the cycle checks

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
        if self.spill is not None:      # fingerprint mode: one table slot at a load of at least a half
            return 16
        visited = 0 if isinstance(self.visited, DenseBits | DenseTags) else 32 + (code if m.wide else 0)
        return code + 16 + visited

    def estimate(self, rows: int) -> int:
        """Bytes the next chunk of ``rows`` frontier states will add: its working arrays, the new states
        it may find (at the branching factor seen so far) and the edges kept for them."""
        branching = max(1.0, self.transitions / max(1, self.expanded))
        new = int(rows * branching)
        edges = 24 * new if (self.keep_all_edges or self.keep_hot_edges or self.keep_live_edges) else 0
        if self.keep_live_edges:
            edges += 16 * new
        if self.spill is not None:     # fingerprint mode: new states wait in a buffer of SPILL_ROWS, then go to disk
            buffered = min(new, SPILL_ROWS) * (8 * self.model.n_words + 16)
            return rows * self.row_bytes() + new * self.state_bytes() + buffered + edges
        finish = 8 * (self.level_base + self.out.count + new)    # the largest array the final concatenation makes
        return rows * self.row_bytes() + new * (self.state_bytes() + 8 * self.model.n_words) + edges + finish

    # -- one chunk ---------------------------------------------------------------------------

    def expand(self, lv: _Level) -> bool:
        """Check and expand every state of a chunk; False when a bound stopped the search."""
        m, N, W = self.model, self.model.N, self.model.W
        F, pcs = lv.codes.shape[0], lv.pcs
        stacked = lv.P is not None and m.stack
        reqs: list[np.ndarray] = []
        all_req: np.ndarray | None = None
        idx: np.ndarray | None = None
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
        err_rows = self._outcomes(lv, R.any(axis=1), En.any(axis=1), idx)
        cand = self._candidates(lv, En, err_rows, reqs, all_req, idx)
        del reqs
        cand_union = np.bitwise_or.reduce(cand, axis=0)
        self.selected |= cand_union
        self.expanded += F

        if m.M == 0:
            for e in members(cand_union):
                w, b = bit(e)
                rows = np.flatnonzero(cand[:, w] & b)
                if self.keep_live_edges:
                    self.keep_choice(lv, rows, e, e)
                self.emit(lv, rows, e, e)
                if self.poll():
                    return False
            return True
        return self._expand_modified(lv, cand, cand_union, En, B)

    def _outcomes(self, lv: _Level, r_any: np.ndarray, e_any: np.ndarray, idx: np.ndarray | None
                  ) -> np.ndarray | None:
        """The outcome of each state of a chunk (sync rule 2): error states, stalls, deadlocks and hot
        terminations found, terminal states counted; returns the rows in an error state (None: the
        program has no error states).  ``idx``: the stacked thread-table rows (many threads), else None."""
        m, N, F, pcs, offset, found = self.model, self.model.N, lv.codes.shape[0], lv.pcs, lv.offset, self.found
        err_rows: np.ndarray | None = None
        if m.has_err:
            err_rows = np.zeros(F, dtype=np.bool_)
            all_ek = m.st_ek[idx] if idx is not None else None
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
            if idx is not None:
                hot_rows = m.st_hot[idx].any(axis=1)
            else:
                hot_rows = np.zeros(F, dtype=np.bool_)
                for i in range(N):
                    h = m.hot[i]
                    if h is not None:
                        hot_rows |= h[pcs[i]]
            found.add("hot-termination", offset + np.flatnonzero(terminal & hot_rows))
        return err_rows

    def _candidates(self, lv: _Level, En: np.ndarray, err_rows: np.ndarray | None, reqs: list[np.ndarray],
                    all_req: np.ndarray | None, idx: np.ndarray | None) -> np.ndarray:
        """The candidate tiers (sync rule 3) of each state of a chunk: none in an error state; the low
        (input) events only when nothing else is enabled; under priority, the highest priority's."""
        m = self.model
        cand = En
        if err_rows is not None and err_rows.any():
            cand = np.where(err_rows[:, None], U64(0), En)
        if m.low is not None:
            nl = cand & ~m.low
            has_other = np.asarray(nl.any(axis=1))
            cand = np.where(has_other[:, None], nl, cand)
        if self.tables.priority:
            if all_req is not None and idx is not None:
                cand = self._priority_stacked(cand, all_req, m.st_prio[idx])
            else:
                cand = self._priority(cand, reqs, lv.pcs)
        return cand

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
        entering = self._untouched(lv, cand, cand_union)
        if entering is None:
            return False
        p_row, p_e0, p_cur = self._through_modifiers(lv, entering, En)
        if p_row.size == 0:
            return True
        if self.keep_live_edges:
            self.keep_choice(lv, p_row, p_e0, p_cur)
        p_row, p_e0, p_cur = self._drop_blocked(lv, B, p_row, p_e0, p_cur)
        return self._emit_modified(lv, cand, p_row, p_e0, p_cur)

    def _untouched(self, lv: _Level, cand: np.ndarray, cand_union: np.ndarray
                   ) -> list[list[tuple[np.ndarray, int]]] | None:
        """Emit the (state, e0) pairs no modifier touches (final = e0); the others, per modifier that maps
        them first, as (rows, e0) lists.  None when a bound stopped the search."""
        m, N, E, M = self.model, self.model.N, self.model.E, self.model.M
        entering: list[list[tuple[np.ndarray, int]]] = [[] for _ in range(M)]
        for e in range(E):
            w, b = bit(e)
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
                return None
        return entering

    def _through_modifiers(self, lv: _Level, entering: list[list[tuple[np.ndarray, int]]], En: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pool of touched pairs through the remaining modifiers, in order: (row, e0, final event)."""
        m, N, E, M = self.model, self.model.N, self.model.E, self.model.M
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
                pos, ev = expand_bits(m.mmask[j][q[i1], p_cur[i1]], E)
                parts_r.append(p_row[i1][pos])
                parts_e.append(p_e0[i1][pos])
                parts_c.append(ev)
            i2 = np.flatnonzero(k == 2)
            if i2.size:     # a pick: its enabled candidates; the `else` unless a sure candidate is enabled
                pm = m.mmask[j][q[i2], p_cur[i2]] & En[p_row[i2]]
                fb = m.mfall[j][q[i2], p_cur[i2]]
                open_else = ~(m.msure[j][q[i2], p_cur[i2]] & En[p_row[i2]]).any(axis=1)
                pos, ev = expand_bits(np.where(open_else[:, None], pm | fb, pm), E)
                parts_r.append(p_row[i2][pos])
                parts_e.append(p_e0[i2][pos])
                parts_c.append(ev)
                same = np.flatnonzero(open_else & ~fb.any(axis=1))
                parts_r.append(p_row[i2][same])
                parts_e.append(p_e0[i2][same])
                parts_c.append(p_cur[i2][same])
            p_row = np.concatenate(parts_r)
            p_e0 = np.concatenate(parts_e)
            p_cur = np.concatenate(parts_c)
        return p_row, p_e0, p_cur

    def _drop_blocked(self, lv: _Level, B: np.ndarray, p_row: np.ndarray, p_e0: np.ndarray, p_cur: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Report the pairs whose final event is blocked (blocked-modification) and drop them."""
        bad = has_bit(B[p_row], p_cur)
        if bad.any():
            bi = np.flatnonzero(bad)
            bi = bi[np.lexsort((p_cur[bi], p_e0[bi], p_row[bi]))]
            brow, first = np.unique(p_row[bi], return_index=True)
            for r_, f_ in zip(brow.tolist(), first.tolist(), strict=True):
                self.blocked_mod[lv.offset + r_] = (int(p_e0[bi[f_]]), int(p_cur[bi[f_]]))
            self.found.add("blocked-modification", lv.offset + brow)
            good = np.flatnonzero(~bad)
            p_row, p_e0, p_cur = p_row[good], p_e0[good], p_cur[good]
        return p_row, p_e0, p_cur

    def _emit_modified(self, lv: _Level, cand: np.ndarray, p_row: np.ndarray, p_e0: np.ndarray, p_cur: np.ndarray
                       ) -> bool:
        """Successors of the modified pairs, one edge set per (state, final event), grouped by final event;
        False when a bound stopped the search."""
        m, N, E, M = self.model, self.model.N, self.model.E, self.model.M
        # drop pairs whose final event is also an untouched candidate of the same state (already emitted)
        dup = has_bit(cand[p_row], p_cur)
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
        w, b = bit(f)
        self.triggered[w] |= b
        if isinstance(e0s, int):
            e0v: np.ndarray | None = None
        else:
            e0v = e0s if src is None else e0s[src]
        keep_edges = self.keep_all_edges or self.keep_hot_edges or self.keep_live_edges
        sel = self._kept_edges(lv, prow, succ, f) if keep_edges else None
        idx, dst_all = self.admit(succ)
        if keep_edges:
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
        if self.spill is not None and out.count - self.spilled >= SPILL_ROWS:
            self.flush()

    def flush(self) -> None:
        """Fingerprint mode: write the buffered new states of the level being built to disk."""
        assert self.spill is not None
        out = self.out
        if not out.codes:
            return
        codes = _concat_free(out.codes, self.model.empty())
        self.spill.append(codes, _concat_free(out.parent, np.zeros(0, dtype=I64)),
                          _concat_free(out.e0, np.zeros(0, dtype=np.int32)),
                          _concat_free(out.fin, np.zeros(0, dtype=np.int32)))
        self.spilled = out.count

    def admit(self, succ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Insert successors into the visited set: (positions of the new ones, what a kept edge names as
        its target: the codes, or the row ids on the wide path).

        The new states' order (hence their BFS ids) depends on the batch alone, never on what else the
        set holds: the hash set's probe rounds are sorted back into batch order.  verify/distributed.py
        relies on it (its expanders override this method: there the hash partition's owner decides)."""
        idx = self.visited.insert(succ)
        if isinstance(self.visited, HashSet):
            idx = np.sort(idx)
        elif self.spill is not None and not self.model.wide and idx.size > 1:
            idx = idx[np.argsort(succ[idx], kind="stable")]     # the bits set's order (see the module's docstring)
        return idx, (self.visited.last_ids if isinstance(self.visited, RowSet) else succ)

    # -- the level loop ----------------------------------------------------------------------

    def chunk_rows(self) -> int:
        return max(1024, self.chunk_bytes // self.row_bytes())

    def mark_reached(self, codes: np.ndarray) -> None:
        for c in range(self.model.K):
            self.reached[c][self.model.component(codes, c)] = True

    def level_rows(self, level: np.ndarray | None, offset: int, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) of the level whose first id is ``offset``: from memory, or (fingerprint mode,
        ``level`` None) read back from disk."""
        if level is not None:
            return level[start:stop]
        assert self.spill is not None
        return self.spill.codes(offset + start, offset + stop)

    def mark_level(self, level: np.ndarray | None, offset: int, start: int, stop: int) -> None:
        """mark_reached over rows [start, stop) of a level, a chunk at a time."""
        step = self.chunk_rows()
        for a in range(start, stop, step):
            self.mark_reached(self.level_rows(level, offset, a, min(stop, a + step)))

    def store_initial(self, init: np.ndarray) -> None:
        self.visited.insert(init)
        parent, e0, fin = np.full(1, -1, dtype=I64), np.full(1, -1, dtype=np.int32), np.full(1, -1, dtype=np.int32)
        if self.spill is not None:
            self.spill.append(init, parent, e0, fin)
        else:
            self.lv_codes.append(init)
            self.lv_parent.append(parent)
            self.lv_e0.append(e0)
            self.lv_fin.append(fin)
        self.level_sizes.append(1)
        self.stored = 1

    def levels(self) -> None:
        m = self.model
        init = m.initial()
        self.store_initial(init)
        level: np.ndarray | None = None if self.spill is not None else init
        offset, F = 0, 1
        while F:
            self.frontier_size = F
            self.level_base = offset + F
            self.out = _Out()
            self.spilled = 0
            done = self.expand_frontier(level, offset, F)
            # stored but unexpanded states count as reached only under a state bound (after a timeout
            # or at the memory bound, decoding them would overrun it)
            if done < F and self.stop_reason == "max_states":
                self.mark_level(level, offset, done, F)
            level, n = self.commit()
            offset += F
            if self.stop_reason is not None:
                if self.stop_reason == "max_states":
                    self.mark_level(level, offset, 0, n)
                break
            F = n

    def expand_frontier(self, level: np.ndarray | None, offset: int, F: int | None = None) -> int:
        """Expand the ``F`` states of ``level`` (first state id ``offset``; in memory, or on disk in
        fingerprint mode when ``level`` is None) chunk by chunk into ``self.out``; returns the rows
        expanded (fewer than all when a bound stopped the search).  The chunks start at multiples of
        ``chunk_rows()``, so a slice of a level that starts at one is cut as the whole level would be
        (verify/distributed.py expands its ranges with this)."""
        m = self.model
        if F is None:
            assert level is not None
            F = level.shape[0]
        step = self.chunk_rows()
        done = 0
        while done < F and self.stop_reason is None:
            rows = min(step, F - done)
            need = self.estimate(rows)
            if need > self.budget.memory_left():
                self.stop("memory", detail=f"expanding the next {rows:,} states and assembling the result need about "
                                           f"{need / 2**20:,.0f} MiB more")
                break
            sub = self.level_rows(level, offset, done, done + rows)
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
            done += rows
            self.expand(lv)
            del lv, pcs, sub, P
        return done

    def commit(self) -> tuple[np.ndarray | None, int]:
        """Append the level being built (cut at max_states) to the BFS tree; returns its codes (None in
        fingerprint mode: they are on disk, from id ``level_base``) and its size."""
        m, out = self.model, self.out
        if self.spill is not None:
            self.flush()
            self.out = _Out()
            n = self.spill.count - self.level_base
            if self.max_states is not None and self.level_base + n >= self.max_states and n:
                self.spill.truncate(max(self.level_base, self.max_states))
                n = self.spill.count - self.level_base
                self.stop("max_states")
            self.close_level(n)
            return None, n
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
        self.close_level(n)
        return level, n

    def close_level(self, n: int) -> None:
        """Count a committed level of ``n`` states (none: the search is over)."""
        if n:
            self.level_sizes.append(n)
            self.stored = self.level_base + n
            self.depth += 1
        else:
            self.stored = self.level_base
        self.report(n, self.stored)

    def run(self) -> ExploreResult:
        try:
            return self._run()
        finally:
            if self.spill is not None:
                self.spill.close()

    def _run(self) -> ExploreResult:
        try:
            self.levels()
        except MemoryError:
            self.out = _Out()          # the level being built may not match the visited set: drop it
            self.stored = sum(self.level_sizes)
            self.stop("memory", detail="an allocation failed")
        except Exhausted as exc:
            self.stored = sum(self.level_sizes)
            self.stop(exc.reason, exc.message)
        except SpillError as exc:
            self.out = _Out()
            self.stored = sum(self.level_sizes)
            self.stop("disk", f"{exc} while {PHASE}")
        if self.spill is not None and self.spill.count > self.stored:
            self.spill.truncate(self.stored)      # a level cut short by a bound: only whole levels are kept
        return self.conclude()

    def conclude(self) -> ExploreResult:
        """The result from the stored levels: the cycle checks and the violations when memory allows, the
        statistics alone when not (verify/distributed.py calls it on the levels it gathered)."""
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
        incomplete anyway) until the largest of those arrays fits in the memory left.  (Fingerprint mode
        concatenates nothing: the result maps the files.)"""
        if self.spill is not None:
            return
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
            bytes_per_state=self.visited.nbytes() / max(1, self.stored), fingerprint=self.fingerprint_stats(self.stored),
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
        packed, parents, e0s_all, fins_all, level_offsets = self._tree()
        edges, edge_bytes = self._edges(packed)
        hot_cycles, hot_systems, livelocks, cycle_counts = self._cycles(packed, edges) if cycles else ([], [], [], {})
        ctx = ViolationBuilder(m, packed, parents, e0s_all, fins_all, level_offsets)
        violations = ctx.build(self.found, self.blocked_mod, hot_cycles, livelocks, hot_systems)
        counts = dict(self.found.counts)
        counts.update(cycle_counts)
        if self.spill is not None:     # the tree is on disk: memory per state is the fingerprint table's
            stored_bytes = self.visited.nbytes() + self.loaded_bytes
        else:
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
            fingerprint=self.fingerprint_stats(n),
        )

    def fingerprint_stats(self, n: int) -> FingerprintStats | None:
        """What fingerprint mode traded (None in the exact mode)."""
        if self.spill is None:
            return None
        assert isinstance(self.visited, FingerprintSet)
        return FingerprintStats(bits=64, exact=self.visited.exact, miss_probability=miss_probability(n, self.visited.exact),
                                table_bytes=self.visited.nbytes(), disk_bytes=self.spill.nbytes,
                                spill_dir=str(self.spill.dir.parent))

    def _tree(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The stored levels as one array each: (codes, parents, selected e0, final events, level offsets)."""
        m = self.model
        n = self.stored
        if self.spill is not None:
            packed, parents, e0s_all, fins_all = self.spill.arrays()
            level_offsets = np.concatenate([[0], np.cumsum(self.level_sizes)]).astype(I64)
            return packed, parents, e0s_all, fins_all, level_offsets
        if m.wide:
            assert isinstance(self.visited, RowSet)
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
        return packed, parents, e0s_all, fins_all, level_offsets

    def _edges(self, packed: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None, int]:
        """The kept edges (src, dst, e0, final) between stored states, and their bytes."""
        m = self.model
        n = self.stored
        edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        edge_bytes = 0
        if self.edge_parts:
            src = np.concatenate([p[0] for p in self.edge_parts])
            dst_raw = np.concatenate([p[1] for p in self.edge_parts])
            e_e0 = np.concatenate([p[2] for p in self.edge_parts])
            e_fin = np.concatenate([p[3] for p in self.edge_parts])
            self.edge_parts = []
            if self.spill is not None:
                # fingerprint mode: the cycle checks need the stored codes in memory, to give each edge its
                # target's id (counted in bytes_per_state)
                codes = np.array(packed)
                self.loaded_bytes = int(codes.nbytes)
                dst = row_ids(codes, dst_raw) if m.wide else ids_of(codes, dst_raw, m.product, self.budget)
                known = (dst >= 0) & (src < n)
            elif m.wide:
                dst = dst_raw
                known = (dst >= 0) & (dst < n) & (src < n)
            else:
                dst = ids_of(packed, dst_raw, m.product, self.budget)
                known = (dst >= 0) & (src < n)
            edges = (src[known], dst[known], e_e0[known], e_fin[known])
            edge_bytes = sum(int(x.nbytes) for x in edges)
        return edges, edge_bytes

    def _cycles(self, packed: np.ndarray, edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
                ) -> tuple[list[tuple[int, int, tuple[Step, ...]]], list[tuple[int, tuple[Step, ...]]],
                           list[tuple[int, tuple[Step, ...]]], dict[str, int]]:
        """The cycle checks over the kept edges: (hot cycles, hot systems, livelocks, their counts)."""
        m = self.model
        n = self.stored
        hot_cycles: list[tuple[int, int, tuple[Step, ...]]] = []
        hot_systems: list[tuple[int, tuple[Step, ...]]] = []
        livelocks: list[tuple[int, tuple[Step, ...]]] = []
        n_cycles = n_systems = n_live = 0
        if edges is not None and n:
            try:
                if self.keep_hot_edges:
                    hot_cycles, n_cycles = find_hot_cycles(m, packed, edges, self.collect_all, self.budget)
                    if not n_cycles:
                        hot_systems, n_systems = find_hot_systems(m, packed, edges, self.collect_all, self.budget)
                if self.keep_live_edges:
                    choices = concat_choices(self.cand_parts, n)
                    self.cand_parts = []
                    livelocks, n_live = find_livelocks(m, packed, edges, choices, self.collect_all, self.budget)
            except Exhausted as exc:
                self.stop(exc.reason, exc.message)
        counts: dict[str, int] = {}
        if n_cycles:
            counts["hot-cycle"] = n_cycles
        if n_systems:
            counts["hot-system"] = n_systems
        if n_live:
            counts["livelock"] = n_live
        return hot_cycles, hot_systems, livelocks, counts
