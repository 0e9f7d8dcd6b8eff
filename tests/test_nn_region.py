"""verify/nn/region.py: z3 classes (min, abs, not, or) as unions of regions, checked point by point."""

from __future__ import annotations

import numpy as np
import pytest
import z3

from bpc.verify.nn.region import RegionError, regions_of


def _agree(formula: z3.BoolRef, xs: list[z3.ArithRef], lo: list[float], hi: list[float], n: int = 600) -> None:
    parts = regions_of(formula, xs, lo, hi)
    rng = np.random.default_rng(0)
    pts = np.array(lo) + rng.random((n, len(xs))) * (np.array(hi) - np.array(lo))
    for p in pts:
        sub = [(x, z3.RealVal(float(v))) for x, v in zip(xs, p, strict=True)]
        want = z3.is_true(z3.simplify(z3.substitute(formula, *sub)))
        got = any(r.contains(p) for r in parts)
        assert want == got, (p, want, [r for r in parts if r.contains(p)])


def test_guarded_bp_predicates() -> None:
    l2, l3, l4, h = z3.Reals("l2 l3 l4 h")
    xs = [l2, l3, l4, h]
    lo, hi = [0.0] * 4, [1.0] * 4
    m = z3.If(l3 < l2, l3, l2)
    m = z3.If(l4 < m, l4, m)
    front = m <= z3.RealVal("0.22")
    aligned = z3.If(h - 0.5 >= 0, h - 0.5, -(h - 0.5)) < z3.RealVal("0.1")
    for f in [front, z3.Not(front), z3.And(front, aligned), z3.And(z3.Not(front), z3.Not(aligned), l3 > 0.35),
              z3.Or(l2 + l3 <= 0.5, z3.Not(aligned))]:
        _agree(f, xs, lo, hi)


def test_relational_and_equalities() -> None:
    x, y = z3.Reals("x y")
    _agree(z3.And(2 * x - y < 0.3, x + y / 2 >= 0.2, x != 0.5), [x, y], [0.0, 0.0], [1.0, 1.0])
    parts = regions_of(z3.And(x <= 0.2, x >= 0.4), [x, y], [0.0, 0.0], [1.0, 1.0])
    assert parts == []


def test_nonlinear_is_refused() -> None:
    x, y = z3.Reals("x y")
    with pytest.raises(RegionError, match="not linear"):
        regions_of(x * y <= 0.5, [x, y], [0.0, 0.0], [1.0, 1.0])


def test_min_and_max_against_a_bound_stay_boxes() -> None:
    """`max(a, b, c) <= t` is one box and `min(a, b, c) <= t` three, not the If's relational pieces
    (rows on one variable are the strict bounds a region keeps for its witnesses)."""
    a, b, c = z3.Reals("a b c")
    xs, lo, hi = [a, b, c], [0.0] * 3, [1.0] * 3
    mn = z3.If(c < z3.If(b < a, b, a), c, z3.If(b < a, b, a))
    mx = z3.If(c > z3.If(a >= b, a, b), c, z3.If(a >= b, a, b))
    for f, parts in [(mx <= 0.22, 1), (mn <= 0.22, 3), (z3.Not(mn <= 0.22), 1), (0.3 < mx, 3), (mn >= 0.5, 1)]:
        got = regions_of(f, xs, lo, hi)
        single = all((np.count_nonzero(row) == 1) for r in got for row in r.a_array)   # strict bounds only
        assert len(got) == parts and single, (f, got)
        _agree(f, xs, lo, hi)
