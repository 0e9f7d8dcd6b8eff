"""The guard stack machine against the numpy closures it stands in for: the same truth on every row."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bpc.compiler.ir import EvField, IExpr, Lit, Local, Op
from bpc.runtime.exprs import Codes, Scope, compile_vec
from bpc.runtime.vm import compile_guard

VALUES = [0.0, -0.0, 0.5, 1.0, -1.0, 2.0, 1e300, float("inf"), float("-inf"), float("nan")]
NUM_LEAVES = st.one_of(
    st.builds(EvField, st.just("x"), st.integers(0, 2)),
    st.builds(EvField, st.just("y")),
    st.builds(Local, st.just("t")),
    st.builds(Lit, st.sampled_from([Fraction(0), Fraction(1, 2), Fraction(-3), Fraction(7, 4)])),
)


def _compare(num: st.SearchStrategy[IExpr]) -> st.SearchStrategy[IExpr]:
    return st.builds(lambda o, a, b: Op(o, (a, b)), st.sampled_from(["<", "<=", ">", ">=", "==", "!="]), num, num)


def _num(children: st.SearchStrategy[IExpr]) -> st.SearchStrategy[IExpr]:
    return st.one_of(
        st.builds(lambda o, a, b: Op(o, (a, b)), st.sampled_from(["+", "-", "*", "/"]), children, children),
        st.builds(lambda o, xs: Op(o, tuple(xs)), st.sampled_from(["min", "max"]),
                  st.lists(children, min_size=2, max_size=3)),
        st.builds(lambda o, a: Op(o, (a,)), st.sampled_from(["neg", "abs"]), children),
        st.builds(lambda a, b, c: Op("clip", (a, b, c)), children, children, children),
        st.builds(lambda c, a, b: Op("if", (c, a, b)), _compare(children), children, children),
    )


NUMS = st.recursive(NUM_LEAVES, _num, max_leaves=6)


def _logic(children: st.SearchStrategy[IExpr]) -> st.SearchStrategy[IExpr]:
    return st.one_of(
        st.builds(lambda o, a, b: Op(o, (a, b)), st.sampled_from(["and", "or"]), children, children),
        st.builds(lambda a: Op("not", (a,)), children),
        st.builds(lambda c, a, b: Op("if", (c, a, b)), children, children, children),
    )


EXPRS = st.recursive(st.one_of(_compare(NUMS), st.builds(Lit, st.booleans())), _logic, max_leaves=5)


@settings(max_examples=500, deadline=None)
@given(EXPRS, st.integers(0, 2**32 - 1))
def test_the_stack_machine_is_the_closures(e: IExpr, seed: int) -> None:
    codes = Codes({})
    vm = compile_guard(e, codes)
    if vm is None:                                   # too small or not compilable: the closures run
        return
    rng = np.random.default_rng(seed)
    n = 9
    ev = {"x": rng.choice(VALUES, size=(n, 3)), "y": rng.choice(VALUES, size=n), "@type": np.zeros(n, dtype=np.int64)}
    loc = {"t": rng.choice(VALUES, size=n)}
    with np.errstate(all="ignore"):
        want = np.broadcast_to(np.asarray(compile_vec(e, Scope(locals=frozenset({"t"})), codes)(ev, loc, {}, None),
                                          dtype=bool), (n,))
    got = vm(ev, loc, {}, None)
    assert got is not None
    assert got.tolist() == want.tolist(), str(e)


def test_values_that_are_not_one_per_row_are_left_to_the_closures() -> None:
    e = Op("and", (Op(">", (EvField("y"), Lit(Fraction(1)))), Op("<", (Op("abs", (EvField("y"),)), Lit(Fraction(3))))))
    vm = compile_guard(e, Codes({}))
    assert vm is not None
    assert vm({"y": 2.0}, {}, {}, None) is None                          # a static slot's constant
    assert vm({"y": np.ones((3, 4))}, {}, {}, None) is None              # a pick's (candidates, rows) block
    assert vm({"y": np.array([2.0, 5.0])}, {}, {}, None).tolist() == [True, False]
    assert compile_guard(Op("<", (EvField("y"), Lit(Fraction(1)))), Codes({})) is None   # one comparison: closures
