"""The exact leaf solver: a ReLU network on a box as a mixed-integer program for HiGHS (``highspy``).

Why MILP in HiGHS and not Marabou: measured on the Turtlebot agents (numbers in solve.py's
docstring), and HiGHS is a plain wheel with a small, stable API.  The encoding is the standard one
with the propagated pre-activation bounds ``[l, u]`` as big-M constants: a stable neuron is exact
without a binary (``a = z`` or ``a = 0``), an unstable one gets ``a >= z, a >= 0, a <= z - l (1 - d),
a <= u d`` with ``d`` binary, so the program is exact for ReLU and its size is the number of unstable
neurons the bounds leave.  tanh neurons get their linear relaxation (bounds.py): a sound
over-approximation.

Softmax thresholds are not linear; with ``d_r`` the logit differences of a threshold (query.py,
``y_k >= t  <=>  sum_r exp(d_r) <= 1/t - 1``):

* ``sum exp(d_r) <= c`` (and ``<``): ``s_r >= exp(p)(1 + d_r - p)`` (tangents: ``exp`` is convex,
  every tangent lies below it) at the box's ends and middle, ``sum s_r <= c``; a candidate whose true
  sum exceeds ``c`` adds the tangents at its own ``d_r`` and the program is solved again (a cut).
* ``sum exp(d_r) >= c`` (and ``>``): ``s_r <= min(C, secant of exp on [L_r, min(U_r, log C)])`` with
  ``C = c + 1`` (a term at ``C`` already makes the sum exceed ``c``, and the secant lies above ``exp``
  on its interval and above ``C`` past it), ``sum s_r >= c``.

Both are outer approximations (every true solution is feasible), so infeasible means UNSAT; a
feasible point is only a candidate, which the caller evaluates exactly.  The objective maximises a
common slack of every atom (up to ``MARGIN``), stopping at the first point with a tenth of it: a
candidate exactly on a boundary would not survive the float32 rounding of the runtime's input.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .bounds import LayerBounds, relaxation
from .network import Mlp

EXP_CAP = 60.0           # exponents above this are clipped in the tangents (exp(60) ~ 1e26)
MARGIN = 1e-4            # the slack the MILP maximises, up to this: a candidate off the boundary survives
                         # float32 rounding; a zero optimum still proves nothing false (closure)


@dataclass(frozen=True)
class LinAtom:
    """``c . z op rhs`` over the logits ``z`` (op ``>``/``>=`` read as ``>=``, ``<``/``<=`` as ``<=``)."""

    c: np.ndarray
    op: str
    rhs: float


@dataclass(frozen=True)
class ExpAtom:
    """``sum_r exp(rows[r] . z) op c`` over the logits ``z``."""

    rows: np.ndarray
    op: str
    c: float


@dataclass
class _Program:
    """A MILP being assembled: columns with bounds and integrality, rows in CSR form."""

    lo: list[float] = field(default_factory=list)
    hi: list[float] = field(default_factory=list)
    integer: list[int] = field(default_factory=list)
    row_lo: list[float] = field(default_factory=list)
    row_hi: list[float] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)
    index: list[int] = field(default_factory=list)
    value: list[float] = field(default_factory=list)

    def col(self, lo: float, hi: float, integer: bool = False) -> int:
        self.lo.append(lo)
        self.hi.append(hi)
        if integer:
            self.integer.append(len(self.lo) - 1)
        return len(self.lo) - 1

    def row(self, idx: list[int], val: list[float], lo: float, hi: float) -> None:
        self.starts.append(len(self.index))
        self.index.extend(idx)
        self.value.extend(val)
        self.row_lo.append(lo)
        self.row_hi.append(hi)


INF = math.inf


def _affine(prog: _Program, prev: list[tuple[int, float]], w_row: np.ndarray) -> tuple[list[int], list[float], float]:
    """``w_row . a_prev`` as (columns, coefficients, constant) where ``prev`` lists each previous
    value as (column, 0) or (-1, constant)."""
    idx: list[int] = []
    val: list[float] = []
    const = 0.0
    for (col, cst), wv in zip(prev, w_row, strict=True):
        if wv == 0.0:
            continue
        if col < 0:
            const += float(wv) * cst
        else:
            idx.append(col)
            val.append(float(wv))
    return idx, val, const


def solve_leaf(net: Mlp, lb: LayerBounds, lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray,
               atoms: list[LinAtom | ExpAtom], row_lo: np.ndarray, row_hi: np.ndarray, *,
               time_limit: float, cuts: int = 8) -> tuple[str, np.ndarray | None]:
    """``("unsat", None)``, ``("candidate", x)`` or ``("unknown", None)`` for the box ``[lo, hi]``
    with ``a x <= b``; ``row_lo``/``row_hi`` bound each ExpAtom row (in atom order, flattened)."""
    import highspy

    prog = _Program()
    xs = [prog.col(float(lo[i]), float(hi[i])) for i in range(net.n_in)]
    prev: list[tuple[int, float]] = [(c, 0.0) for c in xs]
    for r in range(a.shape[0]):
        idx, val, _ = _affine(prog, prev, a[r])
        prog.row(idx, val, -INF, float(b[r]))
    last = len(net.weights) - 1
    for layer in range(last):
        w, bias = net.weights[layer], net.biases[layer]
        l, u = lb.lo[layer], lb.hi[layer]  # noqa: E741
        cur: list[tuple[int, float]] = []
        rl = relaxation(net.activation, l, u)
        for j in range(w.shape[0]):
            idx, val, const = _affine(prog, prev, w[j])
            bj = float(bias[j]) + const
            lj, uj = float(l[j]), float(u[j])
            if net.activation == "relu":
                if uj <= 0:
                    cur.append((-1, 0.0))
                    continue
                if lj >= 0:
                    col = prog.col(max(lj, 0.0), uj)
                    prog.row([col] + idx, [1.0] + [-v for v in val], bj, bj)
                else:
                    col = prog.col(0.0, uj)
                    d = prog.col(0.0, 1.0, integer=True)
                    prog.row([col] + idx, [1.0] + [-v for v in val], bj, INF)            # a >= z
                    prog.row([col, d] + idx, [1.0, -lj] + [-v for v in val], -INF, bj - lj)  # a <= z - l(1-d)
                    prog.row([col, d], [1.0, -uj], -INF, 0.0)                          # a <= u d
            else:
                a_l, b_l, a_u, b_u = (float(v[j]) for v in rl)
                col = prog.col(math.tanh(lj), math.tanh(uj))
                prog.row([col] + idx, [1.0] + [-a_l * v for v in val], a_l * bj + b_l, INF)
                prog.row([col] + idx, [1.0] + [-a_u * v for v in val], -INF, a_u * bj + b_u)
            cur.append((col, 0.0))
        prev = cur
    w, bias = net.weights[last], net.biases[last]
    zs: list[int] = []
    for j in range(w.shape[0]):
        idx, val, const = _affine(prog, prev, w[j])
        col = prog.col(float(lb.lo[last][j]) - 1e-6, float(lb.hi[last][j]) + 1e-6)
        prog.row([col] + idx, [1.0] + [-v for v in val], float(bias[j]) + const, float(bias[j]) + const)
        zs.append(col)
    cut_rows: list[tuple[int, np.ndarray]] = []        # (s column, row over z) of "<=" exp atoms
    margin = prog.col(0.0, MARGIN)                     # every atom holds with this much to spare
    k = 0
    for atom in atoms:
        if isinstance(atom, LinAtom):
            nz = [(zs[i], float(v)) for i, v in enumerate(atom.c) if v != 0.0]
            up = atom.op in (">", ">=")
            lo_r, hi_r = (atom.rhs, INF) if up else (-INF, atom.rhs)
            prog.row([i for i, _ in nz] + [margin], [v for _, v in nz] + [-1.0 if up else 1.0], lo_r, hi_r)
            continue
        scols: list[int] = []
        for row in atom.rows:
            lr, ur = float(row_lo[k]), float(row_hi[k])
            k += 1
            nz = [(zs[i], float(v)) for i, v in enumerate(row) if v != 0.0]
            if atom.op in ("<", "<="):
                s = prog.col(0.0, INF)
                for p in {lr, ur, 0.5 * (lr + ur)}:
                    _tangent(prog, s, nz, min(max(p, -EXP_CAP), EXP_CAP))
                cut_rows.append((s, row))
            else:
                cap = atom.c + 1.0
                top = min(ur, math.log(cap))
                s = prog.col(0.0, cap)
                if top > lr:
                    el, et = math.exp(max(lr, -700.0)), math.exp(top)
                    slope = (et - el) / (top - lr)
                    prog.row([s] + [i for i, _ in nz], [1.0] + [-slope * v for _, v in nz], -INF, el - slope * lr)
            scols.append(s)
        if atom.op in ("<", "<="):
            prog.row(scols + [margin], [1.0] * len(scols) + [1.0], -INF, atom.c)
        else:
            prog.row(scols + [margin], [1.0] * len(scols) + [-1.0], atom.c, INF)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("mip_abs_gap", 0.9 * MARGIN)     # any point with a tenth of the margin will do
    h.setOptionValue("mip_rel_gap", 0.9)
    lp = highspy.HighsLp()
    lp.num_col_ = len(prog.lo)
    lp.num_row_ = len(prog.row_lo)
    cost = np.zeros(len(prog.lo))
    cost[margin] = -1.0
    lp.col_cost_ = cost
    lp.col_lower_ = np.array(prog.lo)
    lp.col_upper_ = np.array(prog.hi)
    lp.row_lower_ = np.array(prog.row_lo)
    lp.row_upper_ = np.array(prog.row_hi)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(prog.starts + [len(prog.index)], dtype=np.int32)
    lp.a_matrix_.index_ = np.array(prog.index, dtype=np.int32)
    lp.a_matrix_.value_ = np.array(prog.value)
    if prog.integer:
        kinds = [highspy.HighsVarType.kContinuous] * len(prog.lo)
        for i in prog.integer:
            kinds[i] = highspy.HighsVarType.kInteger
        lp.integrality_ = kinds
    h.passModel(lp)
    deadline = time.monotonic() + time_limit
    for _ in range(cuts + 1):
        left = deadline - time.monotonic()
        if left <= 0:
            return "unknown", None
        h.setOptionValue("time_limit", float(left))
        h.run()
        status = h.getModelStatus()
        if status == highspy.HighsModelStatus.kInfeasible:
            return "unsat", None
        if status != highspy.HighsModelStatus.kOptimal:
            return "unknown", None
        sol = np.array(h.getSolution().col_value)
        x = np.clip(sol[xs], lo, hi)
        z = net.logits(x)[0]
        added = False
        for s, row in cut_rows:       # the candidate's true exp sums: cut those the tangents underrate
            dv = float(row @ z)
            if math.exp(min(dv, EXP_CAP)) > sol[s] + 1e-9:
                nz = [(zs[i], float(v)) for i, v in enumerate(row) if v != 0.0]
                p = min(max(dv, -EXP_CAP), EXP_CAP)
                h.addRow(math.exp(p) * (1 - p), INF, len(nz) + 1, np.array([s] + [i for i, _ in nz], dtype=np.int32),
                         np.array([1.0] + [-math.exp(p) * v for _, v in nz]))
                added = True
        if not added or not cut_rows:
            return "candidate", x
    return "candidate", x


def _tangent(prog: _Program, s: int, nz: list[tuple[int, float]], p: float) -> None:
    """``s >= exp(p) (1 + d - p)`` with ``d = sum v z_i``."""
    e = math.exp(p)
    prog.row([s] + [i for i, _ in nz], [1.0] + [-e * v for _, v in nz], e * (1 - p), INF)


def lp_point(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """A point of the box with ``a x <= b`` as deep inside the constraints as the box allows (max
    slack, normalised rows), or None when the closure is empty."""
    import highspy

    n = lo.shape[0]
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    lp = highspy.HighsLp()
    lp.num_col_ = n + 1
    lp.num_row_ = a.shape[0]
    cost = np.zeros(n + 1)
    cost[n] = -1.0
    lp.col_cost_ = cost
    lp.col_lower_ = np.concatenate([lo, [-INF]])
    lp.col_upper_ = np.concatenate([hi, [1.0]])
    norms = np.linalg.norm(a, axis=1)
    norms[norms == 0] = 1.0
    lp.row_lower_ = np.full(a.shape[0], -INF)
    lp.row_upper_ = b.astype(np.float64)
    dense = np.hstack([a, norms[:, None]])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.arange(0, dense.size + 1, n + 1, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(np.arange(n + 1, dtype=np.int32), a.shape[0])
    lp.a_matrix_.value_ = dense.ravel()
    h.passModel(lp)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    sol = np.array(h.getSolution().col_value)
    if sol[n] < -1e-9:
        return None
    return np.clip(sol[:n], lo, hi)
