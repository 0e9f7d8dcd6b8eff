"""The product of the b-thread tables, rearranged for vectorized lookups.

A global state is a tuple of local states (threads, then modifiers) written in mixed radix:
``code = Σ pc_c · radix_c``; the model decodes code arrays into local states and computes successor
codes on one final event, whole arrays at a time.
"""

from __future__ import annotations

import numpy as np

from .tables import NONE, ProductTables, words

WORD_LIMIT = 1 << 63       # a word's radix product stays below this (tests lower it to force many words)
STACK_MIN = 32             # more components (threads) than this: one matrix decode (stacked tables)

I64 = np.int64
U64 = np.uint64


def bit(e: int) -> tuple[int, np.uint64]:
    return e >> 6, U64(1 << (e & 63))


class ProductModel:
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
        self._layout(force_wide)
        self._transitions(comps)
        self._thread_masks()
        self._environment()
        self._stacked()
        self._modifiers()

    def _layout(self, force_wide: bool) -> None:
        """The global mixed radix and, on the wide path, the grouping of components into words."""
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

    def _transitions(self, comps: list[tuple[str, np.ndarray, tuple[tuple[int, ...], ...], int]]) -> None:
        """Deterministic deltas per (component, event) column, alternatives padded, and which components
        each event moves."""
        E = self.E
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

    def _thread_masks(self) -> None:
        """The threads' request, block, hot, error and priority arrays, checked against their shapes."""
        tables, W = self.tables, self.W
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

    def _environment(self) -> None:
        """The environment: its waiting states (stalls) and which (state, event) pairs are its steps."""
        tables, E = self.tables, self.E
        self.env = [i for i, t in enumerate(tables.threads) if t.kind == "environment"]
        self.env_wait: dict[int, np.ndarray] = {}
        self.env_step: dict[int, np.ndarray] = {}
        for i in self.env:
            rq = self.req[i]
            self.env_wait[i] = np.asarray(~rq.any(axis=1), dtype=np.bool_)
            bits = np.zeros((rq.shape[0], E), dtype=np.bool_)
            for e in range(E):
                w_, b_ = bit(e)
                bits[:, e] = (rq[:, w_] & b_) != 0
            self.env_step[i] = bits
        self.has_stall = any(wt.any() for wt in self.env_wait.values())

    def _stacked(self) -> None:
        """Many components: local states decoded as one (F, K) matrix, thread tables stacked."""
        tables = self.tables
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

    def _modifiers(self) -> None:
        """The modifiers' kind, mask and fallback arrays, per state and event."""
        tables, E, W = self.tables, self.E, self.W
        self.mkind: list[np.ndarray] = []
        self.mkind_col: list[np.ndarray] = []
        self.mmask: list[np.ndarray] = []
        self.mfall: list[np.ndarray] = []
        self.msure: list[np.ndarray] = []
        for m in tables.modifiers:
            S = m.n_states
            self.mkind.append(np.asarray(m.kind, dtype=np.int8).reshape(S, E))
            self.mkind_col.append(np.ascontiguousarray(self.mkind[-1].T))
            self.mmask.append(np.asarray(m.mask, dtype=U64).reshape(S, E, W))
            self.mfall.append(np.asarray(m.fallback, dtype=U64).reshape(S, E, W))
            self.msure.append(self.mmask[-1] if m.sure is None else np.asarray(m.sure, dtype=U64).reshape(S, E, W))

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

def expand_bits(masks: np.ndarray, E: int) -> tuple[np.ndarray, np.ndarray]:
    """(position, event) for every bit set in an (n, W) mask array, grouped by event."""
    pos: list[np.ndarray] = []
    evs: list[np.ndarray] = []
    if masks.shape[0] == 0:
        return np.zeros(0, dtype=I64), np.zeros(0, dtype=I64)
    union = np.bitwise_or.reduce(masks, axis=0)
    for e in range(E):
        w, b = bit(e)
        if not (union[w] & b):
            continue
        p = np.flatnonzero(masks[:, w] & b)
        pos.append(p)
        evs.append(np.full(p.size, e, dtype=I64))
    if not pos:
        return np.zeros(0, dtype=I64), np.zeros(0, dtype=I64)
    return np.concatenate(pos), np.concatenate(evs)


def has_bit(masks: np.ndarray, ev: np.ndarray) -> np.ndarray:
    """masks[i] contains event ev[i], for an (n, W) mask array."""
    word = masks[np.arange(ev.size), ev >> 6]
    return ((word >> (ev & 63).astype(U64)) & U64(1)) != 0
