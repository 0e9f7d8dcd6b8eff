"""Tests for verify/cubes.py: cube enumeration agrees with brute force, witnesses are exact models,
the fast path matches z3, unknown is treated as feasible, and joint DNN-score combinations are right."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from fractions import Fraction
from pathlib import Path

import pytest
import z3
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

try:
    from bpc.verify import cubes as C
except ImportError:  # verify/ has no __init__.py yet: load the module from its file
    _spec = importlib.util.spec_from_file_location(
        "bpc_verify_cubes", Path(__file__).resolve().parent.parent / "verify" / "cubes.py"
    )
    assert _spec is not None and _spec.loader is not None
    C = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = C
    _spec.loader.exec_module(C)

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def q(v: Fraction | int | str) -> z3.ArithRef:
    """An exact z3 real constant."""
    return z3.RealVal(str(Fraction(v)))


def brute_force(domain: list[z3.BoolRef], preds: list[z3.BoolRef]) -> set[tuple[bool, ...]]:
    """The feasible sign vectors by 2^k independent checks (the naive reference)."""
    out = set()
    for signs in itertools.product((False, True), repeat=len(preds)):
        s = z3.Solver()
        s.add(*domain, *[p if b else z3.Not(p) for p, b in zip(preds, signs, strict=True)])
        r = s.check()
        assert r != z3.unknown
        if r == z3.sat:
            out.add(signs)
    return out


def z3_literal(v: Fraction | int | bool, sort: z3.SortRef) -> z3.ExprRef:
    if sort.kind() == z3.Z3_BOOL_SORT:
        return z3.BoolVal(bool(v))
    if sort.kind() == z3.Z3_INT_SORT:
        return z3.IntVal(int(v))
    return z3.RealVal(str(Fraction(v)))


def witness_holds(cs: C.CubeSet, i: int) -> bool:
    """Independent exact check (z3 substitute + simplify) that cube i's witness satisfies domain ∧ cube."""
    cube = cs.cubes[i]
    pairs = [(v, z3_literal(cube.witness[str(v)], v.sort())) for v in cs.variables]
    f = z3.And(*cs.domain, cs.formula(i))
    return z3.is_true(z3.simplify(z3.substitute(f, *pairs) if pairs else f))


def check_witnesses(cs: C.CubeSet) -> None:
    for i, cube in enumerate(cs.cubes):
        if cube.status == "sat" and cube.exact:
            assert witness_holds(cs, i), (cube, cube.witness)
            assert cs.classify(cube.witness) == i


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    C.cache_clear()


# ------------------------------------------------------------------------------------------ thresholds


@pytest.mark.parametrize("fast", [True, False])
def test_thresholds_on_one_variable_count(fast: bool) -> None:
    x = z3.Real("x")
    consts = [Fraction(1, 5), Fraction(3, 10), Fraction(1), Fraction(-2)]
    lt = C.enumerate_cubes([], [x < q(c) for c in consts], fast_path=fast)
    assert len(lt) == len(consts) + 1  # intervals; each point joins the interval to its right
    both = C.enumerate_cubes([], [x < q(c) for c in consts] + [x == q(c) for c in consts], fast_path=fast)
    assert len(both) == 2 * len(consts) + 1  # open intervals and the points between them
    assert both.method == ("threshold" if fast else "dfs")
    assert (both.n_queries == 0) == fast
    for cs in (lt, both):
        assert not cs.any_unknown
        assert all(c.exact for c in cs)
        check_witnesses(cs)


def test_threshold_witnesses_are_simple() -> None:
    s = z3.Real("score")
    cs = C.enumerate_cubes([s >= 0, s <= 1], [s < q("0.2"), s < q("0.3")])
    values = sorted(c.witness["score"] for c in cs)
    assert values == [Fraction(0), Fraction(1, 4), Fraction(1)]
    assert [c.description for c in cs] == [
        "score ≥ 1/5 ∧ score ≥ 3/10",
        "score ≥ 1/5 ∧ score < 3/10",
        "score < 1/5 ∧ score < 3/10",
    ]


OPS = ["<", "<=", ">", ">=", "==", "!="]


def _cmp(x: z3.ArithRef, op: str, c: Fraction) -> z3.BoolRef:
    k = q(c)
    return {"<": x < k, "<=": x <= k, ">": x > k, ">=": x >= k, "==": x == k, "!=": x != k}[op]


small_q = st.builds(Fraction, st.integers(-6, 6), st.integers(1, 3))


@SETTINGS
@given(
    st.lists(st.tuples(st.sampled_from(OPS), small_q), min_size=0, max_size=6),
    st.lists(st.tuples(st.sampled_from(OPS[:4]), small_q), max_size=2),
    st.booleans(),
)
def test_fast_path_agrees_with_z3(preds: list[tuple[str, Fraction]], dom: list[tuple[str, Fraction]],
                                  negate_some: bool) -> None:  # fmt: skip
    x = z3.Real("x")
    ps = [_cmp(x, op, c) for op, c in preds]
    if negate_some:
        ps = [z3.Not(p) if i % 2 else p for i, p in enumerate(ps)]
    domain = [_cmp(x, op, c) for op, c in dom]
    if not ps and not domain:
        domain = [x >= 0]
    fast = C.enumerate_cubes(domain, ps)
    slow = C.enumerate_cubes(domain, ps, fast_path=False)
    assert fast.method == "threshold"
    assert [c.signs for c in fast] == [c.signs for c in slow]
    assert {c.signs for c in slow} == brute_force(domain, ps)
    check_witnesses(fast)
    check_witnesses(slow)


# ------------------------------------------------------------------------------------------- linear


coef = st.integers(-4, 4)


@SETTINGS
@given(st.lists(st.tuples(coef, coef, st.integers(-8, 8), st.sampled_from(OPS)), min_size=1, max_size=5))
def test_two_variables_linear_vs_brute_force(rows: list[tuple[int, int, int, str]]) -> None:
    x, y = z3.Reals("x y")
    preds = [_cmp(a * x + b * y, op, Fraction(c, 2)) for a, b, c, op in rows]
    domain = [x >= -5, x <= 5, y >= -5, y <= 5]
    cs = C.enumerate_cubes(domain, preds)
    assert {c.signs for c in cs} == brute_force(domain, preds)
    assert [c.signs for c in cs] == sorted(c.signs for c in cs)
    assert all(c.status == "sat" and c.exact for c in cs)
    check_witnesses(cs)


def test_linear_three_reals_k10_matches_brute_force_and_has_nice_witnesses() -> None:
    import random

    rnd = random.Random(7)
    x, y, z = z3.Reals("x y z")
    preds = [
        z3.Sum([q(Fraction(rnd.randint(-9, 9), rnd.randint(1, 4))) * v for v in (x, y, z)])
        < q(Fraction(rnd.randint(-9, 9), rnd.randint(1, 4)))
        for _ in range(8)
    ]
    domain = [c for v in (x, y, z) for c in (v >= -10, v <= 10)]
    cs = C.enumerate_cubes(domain, preds)
    assert {c.signs for c in cs} == brute_force(domain, preds)
    check_witnesses(cs)
    raw = C.enumerate_cubes(domain, preds, nice=False)
    check_witnesses(raw)

    def size(cset: C.CubeSet) -> int:
        return sum(Fraction(v).denominator for c in cset for v in c.witness.values())

    assert size(cs) < size(raw)
    assert size(cs) <= 3 * len(cs) * 4  # mostly integers and small denominators


def test_integer_variables() -> None:
    n, m = z3.Ints("n m")
    preds = [n > 2, n < 4, 2 * n == m, m > 7]
    domain = [n >= 0, n <= 10, m >= 0, m <= 10]
    cs = C.enumerate_cubes(domain, preds)
    assert {c.signs for c in cs} == brute_force(domain, preds)
    for c in cs:
        assert all(type(v) is int for v in c.witness.values())
    check_witnesses(cs)


@SETTINGS
@given(st.lists(st.tuples(coef, coef, st.integers(-6, 6), st.sampled_from(OPS)), min_size=1, max_size=4))
def test_two_integers_linear_vs_brute_force(rows: list[tuple[int, int, int, str]]) -> None:
    n, m = z3.Ints("n m")
    preds = [_cmp(a * n + b * m, op, Fraction(c)) for a, b, c, op in rows]
    domain = [n >= -4, n <= 4, m >= -4, m <= 4]
    cs = C.enumerate_cubes(domain, preds)
    assert {c.signs for c in cs} == brute_force(domain, preds)
    for c in cs:
        assert all(type(v) is int for v in c.witness.values())
    check_witnesses(cs)


def test_literal_text() -> None:
    x, y = z3.Reals("x y")
    assert C.literal_text(x < q("1/5")) == "x < 1/5"  # built as 1/5 > x by Python's reflection
    assert C.literal_text(x < q("1/5"), positive=False) == "x ≥ 1/5"
    assert C.literal_text(z3.Not(x == 2)) == "x ≠ 2"
    assert C.literal_text(2 * x - 3 * y <= 1) == "2*x - 3*y ≤ 1"
    assert C.literal_text(z3.Bool("b"), positive=False) == "¬b"


def test_bool_and_real_mixed() -> None:
    b = z3.Bool("flag")
    x = z3.Real("x")
    cs = C.enumerate_cubes([], [b, x < 1, z3.And(b, x > 2)])
    assert {c.signs for c in cs} == brute_force([], [b, x < 1, z3.And(b, x > 2)])
    check_witnesses(cs)
    assert any(c.description == "flag ∧ x < 1 ∧ ¬(And(flag, x > 2))" for c in cs)


# ----------------------------------------------------------------------------------------- nonlinear


def test_nonlinear_reals_vs_brute_force() -> None:
    x, y = z3.Reals("x y")
    preds = [x * y > 2, x * x + y * y < 4, x > 0, y < q("1/2")]
    domain = [x >= -3, x <= 3, y >= -3, y <= 3]
    cs = C.enumerate_cubes(domain, preds)
    assert {c.signs for c in cs} == brute_force(domain, preds)
    assert not cs.any_unknown
    check_witnesses(cs)


def test_algebraic_witness_is_marked_inexact() -> None:
    x = z3.Real("x")
    cs = C.enumerate_cubes([x > 0], [x * x == 2])
    on = cs.cubes[cs.index((True,))]
    off = cs.cubes[cs.index((False,))]
    assert on.status == "sat" and not on.exact
    assert abs(on.witness["x"] - Fraction(14142135623731, 10**13)) < Fraction(1, 10**10)
    assert off.exact and witness_holds(cs, cs.index((False,)))


def test_unknown_counts_as_feasible() -> None:
    a, b, c = z3.Ints("a b c")
    domain = [a > 0, b > 0, c > 0, a * a * a + b * b * b == c * c * c]
    cs = C.enumerate_cubes(domain, [a < b], timeout_ms=30)
    assert len(cs) == 2  # both over-approximated as feasible
    assert cs.any_unknown and all(cube.status == "unknown" for cube in cs)
    assert all(cube.witness == {} and not cube.exact for cube in cs)
    assert cs.unknown_reason is not None
    assert "unknown" in cs.summary()


def test_total_budget_bounds_the_work() -> None:
    a, b, c = z3.Ints("a b c")
    domain = [a > 0, b > 0, c > 0, a * a * a + b * b * b == c * c * c]
    cs = C.enumerate_cubes(domain, [a < b, b < c, a < 5], timeout_ms=30, total_timeout_ms=1)
    assert cs.n_queries <= 2 and len(cs) == 8 and cs.any_unknown


# ----------------------------------------------------------------------------- normalisation, API


def test_duplicates_and_negations_are_deduplicated() -> None:
    x = z3.Real("x")
    preds = [x < 5, x >= 5, x < 5, z3.Not(x < 5), x > 1, 5 > x, x < x + 1]
    cs = C.enumerate_cubes([], preds, fast_path=False)
    assert len(cs) == 3
    for c in cs:
        s = c.signs
        assert s[0] == (not s[1]) == s[2] == (not s[3]) == s[5]
        assert s[6] is True
    assert {c.signs for c in cs} == brute_force([], preds)
    check_witnesses(cs)
    assert cs.n_queries <= 6  # enumeration ran over 2 atoms, not 7 predicates


def test_classify_exact_and_errors() -> None:
    s = z3.Real("score")
    cs = C.enumerate_cubes([s >= 0, s <= 1], [s < q("0.2"), s < q("0.3")])
    assert cs.classify({"score": Fraction(1, 5)}) == cs.index((False, True))
    assert cs.classify({"score": 0.2}) == cs.index((False, True))  # binary 0.2 is just above 1/5
    assert cs.classify({"score": "0.1999"}) == cs.index((True, True))
    with pytest.raises(ValueError):
        cs.classify({"score": Fraction(3, 2)})
    assert cs.classify({"score": Fraction(3, 2)}, check_domain=False) == cs.index((False, False))


def test_cache_returns_same_object() -> None:
    x = z3.Real("x")
    first = C.enumerate_cubes([x >= 0], [x < 1, x < 2])
    again = C.enumerate_cubes([z3.Real("x") >= 0], [z3.Real("x") < 1, z3.Real("x") < 2])
    assert again is first
    assert C.cache_info()["hits"] == 1
    assert C.enumerate_cubes([x >= 0], [x < 1, x < 2], timeout_ms=99) is not first


def test_empty_domain_and_no_predicates() -> None:
    x = z3.Real("x")
    assert len(C.enumerate_cubes([x > 1, x < 0], [x < 5])) == 0
    assert len(C.enumerate_cubes([x > 1, x < 0], [x < 5], fast_path=False)) == 0
    none = C.enumerate_cubes([x > 1], [])
    assert [c.signs for c in none] == [()] and none.cubes[0].description == "⊤"
    check_witnesses(none)


@SETTINGS
@given(small_q, st.builds(Fraction, st.integers(1, 40), st.integers(1, 40)))
def test_simplest_between(lo: Fraction, width: Fraction) -> None:
    hi = lo + width / 17
    r = C.simplest_between(lo, hi)
    assert lo < r < hi
    for d in range(1, r.denominator):
        n = lo * d
        k = int(n) + 1 if n >= 0 else -int(-n) + 1
        assert not Fraction(k, d) < hi or not lo < Fraction(k, d)


# ----------------------------------------------------------------------------------- combinations


def test_simplex_combinations() -> None:
    score = z3.Real("Act.score")
    base = C.enumerate_cubes([score >= 0, score <= 1], [score < q("0.2"), score < q("0.3")])
    assert len(base) == 3
    scores = [z3.Real(f"Act{i}.score") for i in range(3)]
    groups: list[tuple[list[z3.BoolRef], C.CubeSet]] = [([], base.substitute([(score, s)])) for s in scores]
    combos = C.enumerate_combinations(groups, C.simplex(scores))
    low = base.index((True, True))  # score < 0.2
    mid = base.index((False, True))  # 0.2 <= score < 0.3
    assert (low, low, low) not in combos.combos  # sum < 0.6
    assert (low, low, mid) not in combos.combos  # sum < 0.7
    hi = base.index((False, False))
    assert (hi, hi, hi) in combos.combos and (low, low, hi) in combos.combos
    # reference: each combination checked on its own
    expected = []
    for combo in itertools.product(range(3), repeat=3):
        s = z3.Solver()
        s.add(*C.simplex(scores))
        for g, c in enumerate(combo):
            s.add(groups[g][1].formula(c))
        if s.check() == z3.sat:
            expected.append(combo)
    assert combos.combos == expected
    assert C.feasible_combinations(groups, C.simplex(scores)) == expected
    for combo, w in zip(combos.combos, combos.witnesses, strict=True):
        assert sum(w[f"Act{i}.score"] for i in range(3)) == 1
        assert tuple(groups[i][1].classify({f"Act{i}.score": w[f"Act{i}.score"]}) for i in range(3)) == combo
    assert combos.n_queries < 27 + 9 + 3 + 1


def test_combinations_with_unknown() -> None:
    a, b, c = z3.Ints("a b c")
    x = z3.Real("x")
    cs = C.enumerate_cubes([x >= 0], [x < 1])
    hard = [a > 0, b > 0, c > 0, a * a * a + b * b * b == c * c * c]
    res = C.enumerate_combinations([(hard, cs)], [], timeout_ms=30)
    assert res.combos == [(0,), (1,)] and res.any_unknown
