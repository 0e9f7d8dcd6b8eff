"""An input class of the abstraction (a z3 formula over the payload's fields) as a union of regions.

Why: the abstraction's classes are cubes of predicates such as ``min(l[2], l[3], l[4]) <= 0.22`` and
``abs(h - 0.5) < 0.1``; z3 writes ``min``/``abs``/``clip``/``if`` as ``If`` terms.  The solvers need
boxes with linear constraints, so the formula is put in disjunctive normal form over linear
comparisons: negations pushed to the comparisons (``not a <= b`` is ``a > b``), every ``If`` inside a
term split into its two cases (guard and value), ``==`` as two inequalities, ``!=`` as two parts.
Each conjunction becomes one :class:`Region`: a comparison of one variable tightens the box, any
other is a row of ``a x <= b`` (strict where the comparison is).  Parts whose closure is empty are
dropped (an LP).  Exact: the union of the regions is the class (up to the closure of strict rows,
which the solvers treat as query.py says).  A formula outside linear real arithmetic, or a DNF with
more than ``max_parts`` parts, raises :class:`RegionError` (the caller falls back to the black box).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from fractions import Fraction
from typing import Any

import numpy as np

from bpc.compiler.errors import BpcError

from .milp import lp_point
from .query import Region

Linear = tuple[dict[int, Fraction], Fraction]          # sum coef[i] x_i + const
Atom = tuple[Linear, str]                               # linear op 0, op in "<=", "<"
Conj = list[Atom]


class RegionError(BpcError):
    """The class has no exact form as a small union of polytopes over the model's inputs."""


def regions_of(formula: Any, inputs: Sequence[Any], lo: Sequence[float], hi: Sequence[float],
               max_parts: int = 256) -> list[Region]:
    """The class ``formula`` (a z3 Boolean over the z3 variables ``inputs``, in the model's input
    order) inside the box ``[lo, hi]`` (the declared domains), as a union of regions."""
    import z3

    index = {str(v): i for i, v in enumerate(inputs)}
    parts = _dnf(formula, True, index, max_parts, z3)
    out: list[Region] = []
    for conj in parts:
        r = _region(conj, len(inputs), lo, hi)
        if r is not None:
            out.append(r)
    return out


def _dnf(f: Any, positive: bool, index: dict[str, int], cap: int, z3: Any) -> list[Conj]:
    if z3.is_true(f):
        return [[]] if positive else []
    if z3.is_false(f):
        return [] if positive else [[]]
    if z3.is_not(f):
        return _dnf(f.arg(0), not positive, index, cap, z3)
    if z3.is_and(f) or z3.is_or(f):
        kids = [_dnf(c, positive, index, cap, z3) for c in f.children()]
        if z3.is_and(f) == positive:           # a conjunction: the product of the kids' parts
            acc: list[Conj] = [[]]
            for k in kids:
                acc = [a + b for a, b in itertools.product(acc, k)]
                if len(acc) > cap:
                    raise RegionError(f"the class has more than {cap} parts")
            return acc
        out = [c for k in kids for c in k]
        if len(out) > cap:
            raise RegionError(f"the class has more than {cap} parts")
        return out
    if z3.is_app_of(f, z3.Z3_OP_ITE) and z3.is_bool(f):
        c, a, b = f.children()
        return _dnf(z3.Or(z3.And(c, a), z3.And(z3.Not(c), b)), positive, index, cap, z3)
    kind = f.decl().kind()
    ops = {z3.Z3_OP_LE: "<=", z3.Z3_OP_LT: "<", z3.Z3_OP_GE: ">=", z3.Z3_OP_GT: ">", z3.Z3_OP_EQ: "==",
           z3.Z3_OP_DISTINCT: "!="}
    split = _min_max_split(f, z3)
    if split is not None:
        return _dnf(split, positive, index, cap, z3)
    if kind not in ops or f.num_args() != 2 or not z3.is_arith(f.arg(0)):
        raise RegionError(f"`{f}` is not a linear comparison of the model's inputs")
    op = ops[kind]
    if not positive:
        op = {"<=": ">", "<": ">=", ">=": "<", ">": "<=", "==": "!=", "!=": "=="}[op]
    out = []
    for (ga, la), (gb, lb) in itertools.product(_cases(f.arg(0), index, cap, z3), _cases(f.arg(1), index, cap, z3)):
        diff = _sub(la, lb)                   # la - lb op 0
        for atoms in _compare(diff, op):
            for g in itertools.product(ga, gb):
                out.append(g[0] + g[1] + atoms)
    if len(out) > cap:
        raise RegionError(f"the class has more than {cap} parts")
    return out


def _min_max_split(f: Any, z3: Any) -> Any:
    """``min(p, q) <= t`` as ``p <= t or q <= t`` (and the three other exact identities of min and max
    against a bound), or None when ``f`` is no such comparison.  Why: an ``If`` split into its cases
    gives polytopes with relational rows (``p <= q``) that the branch and bound splits slowly, where
    the identity keeps boxes (``max(l2, l3, l4) <= 0.22`` is one box, not six pieces)."""
    lt, le, gt, ge = z3.Z3_OP_LT, z3.Z3_OP_LE, z3.Z3_OP_GT, z3.Z3_OP_GE
    if f.num_args() != 2 or f.decl().kind() not in (lt, le, gt, ge):
        return None
    below = f.decl().kind() in (lt, le)        # term below the bound
    for side in (0, 1):
        t = f.arg(side)
        if not z3.is_app_of(t, z3.Z3_OP_ITE):
            continue
        c, p, q = t.children()
        if not (z3.is_app(c) and c.num_args() == 2 and c.decl().kind() in (lt, le, gt, ge)):
            continue
        u, v = c.arg(0), c.arg(1)
        if not ((u.eq(p) and v.eq(q)) or (u.eq(q) and v.eq(p))):
            continue
        then_smaller = (u.eq(p)) == (c.decl().kind() in (lt, le))
        parts = [f.decl()(x, f.arg(1)) if side == 0 else f.decl()(f.arg(0), x) for x in (p, q)]
        on_lhs_below = below if side == 0 else not below     # the ITE term lies below the other side
        # min below / max above: either branch suffices; min above / max below: both must hold
        either = then_smaller == on_lhs_below
        return z3.Or(*parts) if either else z3.And(*parts)
    return None


def _compare(d: Linear, op: str) -> list[Conj]:
    """``d op 0`` as parts of atoms ``linear (<=|<) 0``."""
    neg = _scale(d, Fraction(-1))
    if op == "<=":
        return [[(d, "<=")]]
    if op == "<":
        return [[(d, "<")]]
    if op == ">=":
        return [[(neg, "<=")]]
    if op == ">":
        return [[(neg, "<")]]
    if op == "==":
        return [[(d, "<="), (neg, "<=")]]
    return [[(d, "<")], [(neg, "<")]]


def _cases(t: Any, index: dict[str, int], cap: int, z3: Any) -> list[tuple[list[Conj], Linear]]:
    """A term as (guard parts, linear value) cases: each ``If`` splits into its two branches."""
    if z3.is_rational_value(t) or z3.is_int_value(t):
        return [([[]], ({}, Fraction(str(t.as_fraction() if z3.is_rational_value(t) else t.as_long()))))]
    if z3.is_const(t) and str(t) in index:
        return [([[]], ({index[str(t)]: Fraction(1)}, Fraction(0)))]
    if z3.is_app_of(t, z3.Z3_OP_ITE):
        c, a, b = t.children()
        yes, no = _dnf(c, True, index, cap, z3), _dnf(c, False, index, cap, z3)
        out = [([g + h for g in yes for h in ga], la) for ga, la in _cases(a, index, cap, z3)]
        out += [([g + h for g in no for h in gb], lb) for gb, lb in _cases(b, index, cap, z3)]
        return [(g, lin) for g, lin in out if g]
    kind = t.decl().kind() if z3.is_app(t) else None
    if kind in (z3.Z3_OP_ADD, z3.Z3_OP_SUB):
        acc = _cases(t.arg(0), index, cap, z3)
        for k in t.children()[1:]:
            acc = [([g + h for g in ga for h in gb], (_add if kind == z3.Z3_OP_ADD else _sub)(la, lb))
                   for (ga, la), (gb, lb) in itertools.product(acc, _cases(k, index, cap, z3))]
        return acc
    if kind == z3.Z3_OP_UMINUS:
        return [(g, _scale(lin, Fraction(-1))) for g, lin in _cases(t.arg(0), index, cap, z3)]
    if kind == z3.Z3_OP_TO_REAL:
        return _cases(t.arg(0), index, cap, z3)
    if kind in (z3.Z3_OP_MUL, z3.Z3_OP_DIV):
        left, right = _cases(t.arg(0), index, cap, z3), _cases(t.arg(1), index, cap, z3)
        out2 = []
        for (ga, la), (gb, lb) in itertools.product(left, right):
            g = [x + y for x in ga for y in gb]
            if kind == z3.Z3_OP_MUL and not la[0]:
                out2.append((g, _scale(lb, la[1])))
            elif not lb[0] and (kind == z3.Z3_OP_MUL or lb[1] != 0):
                out2.append((g, _scale(la, lb[1] if kind == z3.Z3_OP_MUL else 1 / lb[1])))
            else:
                raise RegionError(f"`{t}` is not linear in the model's inputs")
        return out2
    raise RegionError(f"`{t}` is not a linear term of the model's inputs")


def _add(a: Linear, b: Linear) -> Linear:
    d = dict(a[0])
    for k, v in b[0].items():
        d[k] = d.get(k, Fraction(0)) + v
    return {k: v for k, v in d.items() if v != 0}, a[1] + b[1]


def _sub(a: Linear, b: Linear) -> Linear:
    return _add(a, _scale(b, Fraction(-1)))


def _scale(a: Linear, c: Fraction) -> Linear:
    return {k: v * c for k, v in a[0].items() if v * c != 0}, a[1] * c


def _region(conj: Conj, n: int, lo: Sequence[float], hi: Sequence[float]) -> Region | None:
    """One conjunction as a region, or None when its closure is empty."""
    blo, bhi = [float(v) for v in lo], [float(v) for v in hi]
    rows: list[list[float]] = []
    rhs: list[float] = []
    strict: list[bool] = []
    for (coef, const), op in conj:
        if not coef:
            if const > 0 or (op == "<" and const == 0):
                return None
            continue
        if len(coef) == 1:          # c x + k <= 0: a bound on x (a strict one also stays a row, for witnesses)
            (i, c), = coef.items()
            bound = float(-const / c)
            if c > 0:
                bhi[i] = min(bhi[i], bound)
            else:
                blo[i] = max(blo[i], bound)
            if op == "<=":
                continue
        row = [0.0] * n
        for i, c in coef.items():
            row[i] = float(c)
        rows.append(row)
        rhs.append(float(-const))
        strict.append(op == "<")
    if any(a > b for a, b in zip(blo, bhi, strict=True)):
        return None
    r = Region.box(blo, bhi, np.array(rows) if rows else None, np.array(rhs) if rows else None,
                   strict if rows else None)
    if rows and lp_point(r.lo_array, r.hi_array, r.a_array, r.b_array) is None:
        return None
    return r
