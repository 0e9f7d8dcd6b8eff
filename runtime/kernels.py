"""Compiled inner loops of the batched engine (numba).

At 64 rows a numpy call costs about a microsecond whatever it computes, so a sync written as numpy
calls pays per call, and the rules' share of a step grows with the number of calls a rule needs, not
with the work.  The loops here do a whole decision (draw, sample, pick) per row in one call.  Each
one is the exact arithmetic of :mod:`.sync`'s index functions (same sums in the same order, same
comparisons), so the batched engine stays bit-identical to the scalar one; ``tests/test_kernels.py``
checks every kernel against its numpy statement.  (The sync's own selection, :func:`.sync.select`,
is compiled from those functions themselves.)

Compiled code is cached by numba next to this file (``__pycache__``, like Python's own byte code),
or in ``NUMBA_CACHE_DIR`` when that is set.  Where neither can be written (a read-only install) the
kernels are compiled in memory in every process (about 2 s) and nothing is written anywhere.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
import numpy as np

_HERE = Path(__file__).resolve().parent
_CACHE = bool(os.environ.get("NUMBA_CACHE_DIR")) or os.access(_HERE, os.W_OK) and (
    not (_HERE / "__pycache__").exists() or os.access(_HERE / "__pycache__", os.W_OK))


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """numba's ``njit``, cached only where the cache can be written next to the code (see above)."""
    options["cache"] = options.get("cache", True) and _CACHE
    return numba.njit(**options)

__all__ = ["bad_outputs", "group_pick", "group_pick_write", "sample_columns",
           "table_block_credits", "table_block_credits_into", "table_blocks"]


@njit(cache=True, nogil=True)
def _ready(pos: np.ndarray, rows: np.ndarray, block: int, need: int) -> bool:
    """Whether every listed row has ``need`` buffered uniforms left."""
    for i in range(rows.shape[0]):
        if rows[i] and pos[i] + need > block:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _sample_col(u: float, Sc: np.ndarray, mask: np.ndarray, use_mask: bool, scale: bool, i: int) -> int:
    """Inverse CDF down column ``i`` (see :func:`bpc.runtime.sync.sample_index`)."""
    K = Sc.shape[0]
    total = 0.0
    for j in range(K):
        if not use_mask or mask[j, i]:
            total += Sc[j, i]
        else:
            total += 0.0
    target = u * total if scale else u
    if total > 0.0:
        cum = 0.0
        for j in range(K):
            en = not use_mask or mask[j, i]
            cum += Sc[j, i] if en else 0.0
            if en and target < cum:
                return j
        last = K - 1                              # rounding: the last enabled one
        if use_mask:
            for j in range(K - 1, -1, -1):
                if mask[j, i]:
                    return j
        return last
    cnt = 0                                       # every score zero (or NaN): uniform among enabled
    for j in range(K):
        if not use_mask or mask[j, i]:
            cnt += 1
    kk = int(u * cnt)
    if kk > cnt - 1:
        kk = cnt - 1
    if kk < 0:
        kk = 0
    seen = 0
    for j in range(K):
        if not use_mask or mask[j, i]:
            if seen == kk:
                return j
            seen += 1
    return 0


@njit(cache=True, nogil=True)
def sample_columns(u: np.ndarray, Sc: np.ndarray, mask: np.ndarray, use_mask: bool, scale: np.ndarray,
                   rows: np.ndarray, out: np.ndarray) -> None:
    """Per listed column of (slots, rows) scores: the sampled slot (0 for rows not listed)."""
    for i in range(rows.shape[0]):
        out[i] = _sample_col(u[i], Sc, mask, use_mask, scale[i], i) if rows[i] else 0


@njit(cache=True, nogil=True, inline="always")
def _candidates(M: np.ndarray, i: int) -> tuple[int, int]:
    """How many candidates column ``i`` has, and the first (-1: none)."""
    c, first = 0, -1
    for j in range(M.shape[0]):
        if M[j, i]:
            c += 1
            if first < 0:
                first = j
    return c, first


@njit(cache=True, nogil=True)
def _pick_ready(pos: np.ndarray, rows: np.ndarray, M: np.ndarray, block: int) -> bool:
    """Whether every listed row that will draw (two or more candidates) has a uniform left."""
    for i in range(rows.shape[0]):
        if rows[i] and pos[i] >= block and _candidates(M, i)[0] >= 2:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _pick_one(buf: np.ndarray, pos: np.ndarray, Sc: np.ndarray, M: np.ndarray, i: int) -> int:
    """Row ``i``'s pick among its candidates (-1: none): the one, or sampled by score with one draw."""
    c, first = _candidates(M, i)
    if c <= 1:
        return first
    u = buf[i, pos[i]]
    pos[i] += 1
    return _sample_col(u, Sc, M, True, True, i)


@njit(cache=True, nogil=True)
def group_pick(buf: np.ndarray, pos: np.ndarray, rows: np.ndarray, Sc: np.ndarray, M: np.ndarray,
               k: np.ndarray, sel: np.ndarray, none: np.ndarray) -> bool:
    """`pick` among one classifier DNN's K outputs: per listed row, the candidates ``M[:, i]``; one
    candidate is taken, several are sampled by score (one draw), none leaves the row to `else`.
    False, touching nothing, if a row that needs a draw has used up its uniforms."""
    block = buf.shape[1]
    n = rows.shape[0]
    if not _pick_ready(pos, rows, M, block):
        return False
    for i in range(n):
        sel[i] = False
        none[i] = False
        k[i] = 0
        if not rows[i]:
            continue
        kk = _pick_one(buf, pos, Sc, M, i)
        if kk < 0:
            none[i] = True
            continue
        sel[i] = True
        k[i] = kk
    return True


@njit(cache=True, nogil=True)
def group_pick_write(buf: np.ndarray, pos: np.ndarray, rows: np.ndarray, Sc: np.ndarray, E: np.ndarray,
                     ds: np.ndarray, P: np.ndarray, M: np.ndarray, code: int, rec_type: np.ndarray,
                     rec_score: np.ndarray, enum_vals: np.ndarray, rec_enum: np.ndarray, mod_slot: np.ndarray,
                     changed: np.ndarray, none: np.ndarray) -> bool:
    """:func:`group_pick` on the candidates ``M = E[ds] & rows & P`` (P: the pick's condition per
    candidate; M is written here), that also writes the picked event into the record (its type, the
    score and at most one enum field: ``enum_vals`` per candidate, empty for none), notes the slot it
    came from and says per row whether the event changed (any written field differs, NaN never
    equal).  False, touching nothing else, if a row that needs a draw has used up its uniforms."""
    block = buf.shape[1]
    K, n = M.shape
    has_enum = enum_vals.shape[0] > 0
    for k in range(K):
        j = ds[k]
        for i in range(n):
            M[k, i] = E[j, i] and rows[i] and P[k, i]
    if not _pick_ready(pos, rows, M, block):
        return False
    for i in range(n):
        changed[i] = False
        none[i] = False
        if not rows[i]:
            continue
        k = _pick_one(buf, pos, Sc, M, i)
        if k < 0:
            none[i] = True
            continue
        s = Sc[k, i]
        ch = rec_type[i] != code or rec_score[i] != s
        rec_type[i] = code
        rec_score[i] = s
        if has_enum:
            ch = ch or rec_enum[i] != enum_vals[k]
            rec_enum[i] = enum_vals[k]
        changed[i] = ch
        mod_slot[i] = ds[k]
    return True


@njit(cache=True, nogil=True)
def bad_outputs(y: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray, simplex: bool, tol: float,
                out: np.ndarray) -> int:
    """``out[i]``: whether listed row ``i`` of a model output lies outside its declared domain (columns
    in ``lo..hi``; with ``simplex`` also a sum within ``tol`` of 1, summed left to right); the count.
    Both engines call this one loop, so they decide alike on the edge of the tolerance."""
    n = 0
    for i in range(y.shape[0]):
        bad = False
        if rows[i]:
            s = 0.0
            for j in range(y.shape[1]):
                v = y[i, j]
                s += v
                if not (v >= lo[j] and v <= hi[j]):
                    bad = True
            if simplex and not abs(s - 1.0) <= tol:
                bad = True
        out[i] = bad
        if bad:
            n += 1
    return n


@njit(cache=True, nogil=True)
def table_blocks(BT: np.ndarray, C: np.ndarray, autos: np.ndarray, blocked: np.ndarray) -> None:
    """``blocked[slot, row]``: whether an automaton of ``autos`` blocks the slot, whatever its payload,
    in the state it is in (``BT[automaton, state, slot]``)."""
    S, n = blocked.shape
    for j in range(S):
        for i in range(n):
            blocked[j, i] = False
    for b in range(autos.shape[0]):
        a = autos[b]
        for i in range(n):
            st = C[a, i]
            for j in range(S):
                if BT[b, st, j]:
                    blocked[j, i] = True


@njit(cache=True, nogil=True)
def table_block_credits(BT: np.ndarray, C: np.ndarray, autos: np.ndarray, raw: np.ndarray, over: np.ndarray,
                        hit: np.ndarray) -> int:
    """``hit[b, row]``: the row's DNN choice ``raw`` was overridden and automaton ``autos[b]`` blocks it
    whatever its payload; returns how many automata hit any row."""
    n = over.shape[0]
    count = 0
    for b in range(autos.shape[0]):
        a = autos[b]
        anyb = False
        for i in range(n):
            h = over[i] and raw[i] >= 0 and BT[b, C[a, i], raw[i]]
            hit[b, i] = h
            anyb = anyb or h
        if anyb:
            count += 1
    return count


@njit(cache=True, nogil=True)
def table_block_credits_into(BT: np.ndarray, C: np.ndarray, autos: np.ndarray, src: np.ndarray, raw: np.ndarray,
                             over: np.ndarray, credit: np.ndarray) -> None:
    """:func:`table_block_credits` straight into ``credit[source, row]`` (``src``: each automaton's source)."""
    n = over.shape[0]
    for b in range(autos.shape[0]):
        a = autos[b]
        s = src[b]
        for i in range(n):
            if over[i] and raw[i] >= 0 and BT[b, C[a, i], raw[i]]:
                credit[s, i] = True


LOW = -9223372036854775808           # the lowest priority: no request


@njit(cache=True, nogil=True)
def requests(C: np.ndarray, part: np.ndarray, site_auto: np.ndarray, site_state: np.ndarray, site_flag: np.ndarray,
             site_prio: np.ndarray, site_ptr: np.ndarray, site_slots: np.ndarray, flags: np.ndarray, use_prio: bool,
             req: np.ndarray, prio: np.ndarray, site_any: np.ndarray) -> None:
    """``req[slot, row]`` (and the highest priority of its requests) from every request site whose
    automaton is in the site's state on a row of ``part``; an environment, DNN or replay site also
    needs its flag row (``site_flag``, -1: none).  ``site_any[v]``: site v requested on some row."""
    S, n = req.shape
    for j in range(S):
        for i in range(n):
            req[j, i] = False
            if use_prio:
                prio[j, i] = LOW
    for v in range(site_auto.shape[0]):
        a, s, f, pr = site_auto[v], site_state[v], site_flag[v], site_prio[v]
        hit = False
        for i in range(n):
            if part[i] and C[a, i] == s and (f < 0 or flags[f, i]):
                hit = True
                for p in range(site_ptr[v], site_ptr[v + 1]):
                    j = site_slots[p]
                    req[j, i] = True
                    if use_prio and pr > prio[j, i]:
                        prio[j, i] = pr
        site_any[v] = hit


@njit(cache=True, nogil=True)
def advance(TT: np.ndarray, C: np.ndarray, slot_of: np.ndarray, live: np.ndarray, NEW: np.ndarray, dyn: np.ndarray,
            dyn_any: np.ndarray, moved: np.ndarray) -> None:
    """Every automaton's move by the triggered event's slot on the live rows, from the table
    ``TT[automaton, state, slot]`` (-2: the payload decides, see ``BatchProgram._tables``): ``NEW``
    the states after the moves the table decides, ``dyn`` the rows left to the edges; ``dyn_any``
    and ``moved`` per automaton."""
    A, n = C.shape
    for a in range(A):
        da = False
        ma = False
        for i in range(n):
            c = C[a, i]
            NEW[a, i] = c
            dyn[a, i] = False
            if not live[i]:
                continue
            t = TT[a, c, slot_of[i]]
            if t == c:
                continue
            if t == -2:
                dyn[a, i] = True
                da = True
            else:
                NEW[a, i] = t
                ma = True
        dyn_any[a] = da
        moved[a] = ma


@njit(cache=True, nogil=True)
def env_moves(old: np.ndarray, new: np.ndarray, live: np.ndarray, sense: int, flags: np.ndarray, n_inputs: int,
              waiting: np.ndarray, back: np.ndarray) -> int:
    """The environment automaton moved from ``old`` to ``new``: rows that left its sense state
    (:class:`.plan.EnvRole`) have used their observations (flag rows ``0..n_inputs``); rows back in
    it (``back``) now wait for the environment.  Returns how many came back."""
    nb = 0
    for i in range(live.shape[0]):
        back[i] = False
        if not live[i]:
            continue
        if old[i] == sense and new[i] != sense:
            for r in range(n_inputs):
                flags[r, i] = False
        elif old[i] != sense and new[i] == sense:
            back[i] = True
            waiting[i] = True
            nb += 1
    return nb


@njit(cache=True, nogil=True)
def dnn_moves(old: np.ndarray, new: np.ndarray, live: np.ndarray, choice: np.ndarray, flags: np.ndarray, row: int,
              need: np.ndarray, enter: np.ndarray) -> int:
    """A DNN automaton moved: outside its choosing states its outputs are gone (flag ``row``); rows
    that just entered one need a forward pass (``need``, ``enter``).  Returns how many entered."""
    ne = 0
    for i in range(live.shape[0]):
        enter[i] = False
        if not live[i]:
            continue
        if not choice[new[i]]:
            flags[row, i] = False
        elif not choice[old[i]]:
            flags[row, i] = False
            need[i] = True
            enter[i] = True
            ne += 1
    return ne
