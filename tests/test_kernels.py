"""The compiled kernels of the batched engine against the scalar choice rules they must reproduce."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bpc.runtime import kernels, sync
from bpc.runtime.outcome import Outcome
from bpc.runtime.sync import (
    Draws,
    SyncOut,
    SyncProgram,
    SyncRows,
    argmax_index,
    sample_index,
    select,
    uniform_index,
)

SCORES = st.sampled_from([0.0, 0.0, 1e-300, 0.1, 0.2, 0.25, 0.5, 1.0, float("nan")])


def _columns(draw: st.DrawFn, k: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    Sc = np.array([[draw(SCORES) for _ in range(n)] for _ in range(k)])
    mask = np.array([[draw(st.booleans()) for _ in range(n)] for _ in range(k)])
    u = np.array([draw(st.floats(0.0, 1.0, exclude_max=True)) for _ in range(n)])
    return Sc, mask, u


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _columns(draw, draw(st.integers(1, 5)), draw(st.integers(1, 9)))


def _scalar(u: float, col: np.ndarray, en: np.ndarray, scale: bool) -> int:
    """The scalar engine's choice among the enabled entries, as an index of the whole column."""
    idx = np.flatnonzero(en)
    if idx.size == 0:
        return 0
    return int(idx[sample_index(u, col[idx].tolist(), idx.size, scale)])


@settings(max_examples=300, deadline=None)
@given(problems())
def test_sample_columns_is_the_scalar_inverse_cdf(p: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    Sc, mask, u = p
    n = Sc.shape[1]
    rows = np.ones(n, dtype=bool)
    for use_mask in (False, True):
        for scale in (False, True):
            out = np.full(n, -7, dtype=np.int64)
            kernels.sample_columns(u, Sc, mask, use_mask, np.full(n, scale), rows, out)
            en = mask if use_mask else np.ones_like(mask)
            assert out.tolist() == [_scalar(u[i], Sc[:, i], en[:, i], scale) for i in range(n)]


@settings(max_examples=200, deadline=None)
@given(problems())
def test_group_pick_write_takes_one_samples_many_and_reports_changes(
        p: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    Sc, P, u = p
    K, n = Sc.shape
    buf = np.tile(u[:, None], (1, 4))
    pos = np.zeros(n, dtype=np.int64)
    rows = np.ones(n, dtype=bool)
    rows[::3] = False
    ds = np.arange(10, 10 + K, dtype=np.int64)
    E = np.ones((10 + K, n), dtype=bool)
    E[ds[-1], ::2] = False                                 # some candidates are blocked
    M = E[ds] & rows[None, :] & P
    vals = np.arange(K, dtype=np.int64) % 2                # two candidates may share the enum value
    rec_type = np.where(np.arange(n) % 2 == 0, 1, 2).astype(np.int64)
    rec_score = Sc[0].copy()
    rec_enum = np.zeros(n, dtype=np.int64)
    before = (rec_type.copy(), rec_score.copy(), rec_enum.copy())
    mod_slot = np.full(n, 99, dtype=np.int64)
    changed, none = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    got_M = np.empty((K, n), dtype=bool)
    assert kernels.group_pick_write(buf, pos, rows, Sc, E, ds, P, got_M, 1, rec_type, rec_score, vals, rec_enum,
                                    mod_slot, changed, none)
    assert (got_M == M).all()
    for i in range(n):
        cnt = int(M[:, i].sum())
        assert none[i] == (rows[i] and cnt == 0)
        if not rows[i] or cnt == 0:
            assert (rec_type[i], mod_slot[i], changed[i]) == (before[0][i], 99, False)
            continue
        k = int(np.flatnonzero(M[:, i])[0]) if cnt == 1 else _scalar(u[i], Sc[:, i], M[:, i], True)
        assert pos[i] == (1 if cnt >= 2 else 0)            # a draw only between two or more
        assert (rec_type[i], mod_slot[i], rec_enum[i]) == (1, ds[k], vals[k])
        assert rec_score[i] == Sc[k, i] or (np.isnan(rec_score[i]) and np.isnan(Sc[k, i]))
        old = (before[0][i], before[1][i], before[2][i])
        assert changed[i] == (old[0] != 1 or old[1] != Sc[k, i] or old[2] != vals[k])


def test_kernels_that_draw_touch_nothing_when_a_buffer_is_used_up() -> None:
    Sc = np.array([[0.5, 0.5], [0.5, 0.5]])
    M = np.ones((2, 2), dtype=bool)
    buf = np.array([[0.1, 0.2], [0.3, 0.4]])
    pos = np.array([1, 2], dtype=np.int64)                 # row 1 has no uniform left
    rows = np.ones(2, dtype=bool)
    k = np.full(2, 3, dtype=np.int64)
    sel, none = np.zeros(2, dtype=bool), np.zeros(2, dtype=bool)
    assert not kernels.group_pick(buf, pos, rows, Sc, M, k, sel, none)
    assert k.tolist() == [3, 3] and pos.tolist() == [1, 2]
    pos[1] = 0                                             # refilled: now both draw, row 1 from its start
    assert kernels.group_pick(buf, pos, rows, Sc, M, k, sel, none)
    assert pos.tolist() == [2, 1] and k.tolist() == [0, 0]        # u = 0.2 and 0.3, below the first half


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_table_blocks_and_their_credits_are_the_table_gathered(data: st.DataObject) -> None:
    A, W, S, n = (data.draw(st.integers(1, 4)) for _ in range(4))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    BT = rng.random((A, W, S)) < 0.3
    autos = np.array(sorted(rng.choice(A + 2, size=A, replace=False)), dtype=np.int64)
    C = rng.integers(0, W, size=(A + 2, n)).astype(np.int64)
    blocked = np.ones((S, n), dtype=bool)
    kernels.table_blocks(BT, C, autos, blocked)
    want = BT[np.arange(A)[:, None], C[autos]].any(axis=0).T
    assert (blocked == want).all()
    raw = rng.integers(-1, S, size=n).astype(np.int64)
    over = rng.random(n) < 0.6
    hit = np.zeros((A, n), dtype=bool)
    got = kernels.table_block_credits(BT, C, autos, raw, over, hit)
    want_hit = BT[np.arange(A)[:, None], C[autos], np.maximum(raw, 0)[None, :]] & over[None, :] & (raw >= 0)[None, :]
    assert (hit == want_hit).all() and got == int(want_hit.any(axis=1).sum())


Dnn = tuple[np.ndarray, int, np.ndarray]      # (its output slots, its DnnKind, its scores (outputs, rows))


def _select_reference(req: np.ndarray, blocked: np.ndarray, part: np.ndarray, is_input: np.ndarray,
                      prio: np.ndarray | None, dnns: list[Dnn], u: np.ndarray, stalled: np.ndarray,
                      forced: np.ndarray) -> list[tuple[str, int, int, int]]:
    """The selection rules of bpc.runtime.sync's docstring, row by row in plain Python (``forced``:
    per DNN and row the model column a policy outside chose, -1: none; column k is output k here)."""
    out = []
    for i in range(req.shape[1]):
        if not part[i]:
            out.append(("-", 0, -1, -1))
            continue
        E = [bool(req[j, i] and not blocked[j, i]) for j in range(req.shape[0])]
        if not req[:, i].any():
            out.append(("stall" if stalled[i] else "terminal", 0, -1, -1))
            continue
        if not any(E):
            out.append(("deadlock", 0, -1, -1))
            continue
        cand = [j for j, e in enumerate(E) if e]
        if any(not is_input[j] for j in cand):
            cand = [j for j in cand if not is_input[j]]          # inputs last
        if prio is not None:
            top = max(prio[j, i] for j in cand)
            cand = [j for j in cand if prio[j, i] == top]
        for d, (ds, dkind, Sc) in enumerate(dnns):               # the first DNN with a candidate decides
            mine = [k for k, j in enumerate(ds) if j in cand]
            if not mine:
                continue
            f = int(forced[d, i])
            if f >= 0 and dkind != 3:                            # the Shield: its output, else the best
                k = f if f in mine else mine[argmax_index(Sc[mine, i].tolist(), len(mine))]
                out.append(("live", int(ds[k]), int(ds[f]) if f < len(ds) else -1, d))
                break
            if dkind == 1:
                kr = sample_index(u[i], Sc[:, i].tolist(), len(ds), False)
                k = kr if len(mine) == len(ds) else mine[sample_index(u[i], Sc[mine, i].tolist(), len(mine), True)]
            elif dkind == 2:
                kr = argmax_index(Sc[:, i].tolist(), len(ds))
                k = mine[argmax_index(Sc[mine, i].tolist(), len(mine))]
            else:
                k = mine[uniform_index(u[i], len(mine))] if len(mine) > 1 else mine[0]
                kr = k if len(ds) > 1 else 0
            out.append(("live", int(ds[k]), int(ds[kr]), d))
            break
        else:
            out.append(("live", cand[uniform_index(u[i], len(cand))] if len(cand) > 1 else cand[0], -1, -1))
    return out


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_select_is_the_documented_selection(data: st.DataObject) -> None:
    """Several DNNs (disjoint output slots, each of any kind), priorities, inputs, and a stall when
    the environment automaton (automaton 0 here) is away from its sense state."""
    S, n = data.draw(st.integers(1, 6)), data.draw(st.integers(1, 7))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    req, blocked = rng.random((S, n)) < 0.6, rng.random((S, n)) < 0.3
    part, is_input = rng.random(n) < 0.8, rng.random(S) < 0.3
    use_prio = data.draw(st.booleans())
    prio = rng.integers(0, 3, size=(S, n)).astype(np.int64)
    free = list(rng.permutation(S))
    dnns: list[Dnn] = []
    for _ in range(data.draw(st.integers(0, 3))):
        K = data.draw(st.integers(0, len(free)))
        ds = np.array(sorted(free[:K]), dtype=np.int64)
        free = free[K:]
        dnns.append((ds, data.draw(st.sampled_from([1, 2, 3])), rng.dirichlet(np.ones(max(K, 1)), size=n).T[:K].copy()))
    env = data.draw(st.sampled_from([-1, 0]))
    states = rng.integers(0, 2, size=(1, n)).astype(np.int64)
    stalled = (states[0] != 1) if env >= 0 else np.zeros(n, dtype=bool)      # its sense state: 1
    u = rng.random(n)
    buf, pos = np.tile(u[:, None], (1, 2)), np.zeros(n, dtype=np.int64)
    E = np.empty((S, n), dtype=bool)
    live, outcome = np.empty(n, dtype=bool), np.empty(n, dtype=np.int64)
    chosen, raw, deciding = (np.empty(n, dtype=np.int64) for _ in range(3))
    counts = np.zeros(4, dtype=np.int64)
    prog = SyncProgram(is_input, use_prio, np.concatenate([np.zeros(0, dtype=np.int64)] + [ds for ds, _, _ in dnns]),
                       np.cumsum([0] + [len(ds) for ds, _, _ in dnns]).astype(np.int64),
                       np.array([k for _, k, _ in dnns], dtype=np.int64),
                       np.concatenate([np.zeros(0, dtype=np.int64)] + [np.arange(len(ds)) for ds, _, _ in dnns]),
                       env, 1)
    scores = np.concatenate([np.zeros((0, n))] + [sc for _, _, sc in dnns])
    forced = np.array([[data.draw(st.integers(-1, len(ds))) if data.draw(st.booleans()) else -1 for _ in range(n)]
                       for ds, _, _ in dnns], dtype=np.int64).reshape(len(dnns), n)
    rows = SyncRows(part, req, blocked, prio, scores, states, forced)
    out = SyncOut(E, live, outcome, chosen, raw, deciding, counts)
    plain = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in (*out, buf, pos))
    assert select(prog, rows, out, Draws(buf, pos))
    # the same source run as plain Python (what the scalar engine runs) writes the same
    assert sync._select_rows(*prog, *rows, *plain)
    for a, b in zip((*out, buf, pos), plain, strict=True):
        assert (a == b).all()
    want = _select_reference(req, blocked, part, is_input, prio if use_prio else None, dnns, u, stalled, forced)
    got = [("live", int(chosen[i]), int(raw[i]), int(deciding[i])) if live[i] else
           (Outcome(int(outcome[i])).label if part[i] else "-", 0, -1, -1) for i in range(n)]
    assert got == want
    assert (E == (req & ~blocked)).all()
    assert counts.tolist() == [sum(1 for w in want if w[0] == o.label) for o in Outcome]
    assert pos.max() <= 1                                      # at most one draw per row and sync


OUTS = st.sampled_from([-1e-3, -5e-5, 0.0, 0.2, 1 / 3, 0.5, 1.0, 1 + 5e-5, 1.5, 7.0, float("inf"), float("nan")])


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 5), st.integers(1, 6), st.booleans(), st.data())
def test_bad_outputs_is_its_numpy_statement(k: int, n: int, simplex: bool, data: st.DataObject) -> None:
    """Outside ``lo..hi`` (NaN included), or with ``simplex`` a sum further than ``tol`` from 1."""
    y = np.array([[data.draw(OUTS) for _ in range(k)] for _ in range(n)])
    rows = np.array([data.draw(st.booleans()) for _ in range(n)])
    lo, hi = np.full(k, -1e-4), np.full(k, 1 + 1e-4)
    out = np.empty(n, dtype=bool)
    count = kernels.bad_outputs(y, rows, lo, hi, simplex, 1e-4, out)
    sums = np.array([sum(row.tolist()) for row in y])           # left to right, as the kernel sums
    want = rows & (~((y >= lo) & (y <= hi)).all(axis=1) | (simplex & ~(np.abs(sums - 1) <= 1e-4)))
    assert out.tolist() == want.tolist() and count == int(want.sum())
