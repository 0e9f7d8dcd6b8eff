"""verify/nn/reuse.py: a new condition answered from the answers cached for the same class (a
threshold edit), checked against the engine itself on the shipped agent."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from bpc.verify.nn.query import Condition, Order, Region, Threshold, argmax
from bpc.verify.nn.reuse import covered, parse_condition

ROOT = Path(__file__).resolve().parent.parent


def _cell(signs: tuple[bool, ...], t: float) -> Condition:
    return Condition(tuple(Threshold(k, ">=" if s else "<", t) for k, s in enumerate(signs)))


@pytest.mark.parametrize("cond", [argmax(1, 3), _cell((True, False, True), 0.2), Condition(()),
                                  Condition((Order(0, "<=", 2), Threshold(1, ">", 1e-07)))])
def test_parse_inverts_str(cond: Condition) -> None:
    assert parse_condition(str(cond)) == cond


def test_parse_refuses_other_text() -> None:
    assert parse_condition("y0 == 0.2") is None and parse_condition("z1 < 2") is None


def test_covering_by_the_old_thresholds_cells() -> None:
    """At 0.25, `y0 >= .25, y1 < .25, y2 < .25` meets the 0.2-cells with y0 >= .2 and any y1, y2: covered
    when all four are unsat, not when one of them is missing."""
    new = _cell((True, False, False), 0.25)
    meets = [_cell((True, a, b), 0.2) for a, b in itertools.product((False, True), repeat=2)]
    assert covered(new, meets, 3)
    for k in range(4):
        assert not covered(new, meets[:k] + meets[k + 1:], 3)
    assert not covered(new, [], 3)
    assert covered(_cell((True, True, True), 0.4), [], 3) is False     # empty on the simplex, but no proof asked


def test_a_threshold_edit_reuses_the_class_and_agrees_with_the_engine(tmp_path: Path) -> None:
    """Every answer derived from the 0.2 answers of a class equals the engine's own at 0.25."""
    from bpc.verify.nn.cache import QueryCache
    from bpc.verify.nn.network import load_mlp
    from bpc.verify.nn.solve import Budget, Solver

    net = load_mlp(ROOT / "models" / "turtlebot" / "agent-10.pt")
    solver = Solver(net)
    lo, hi = [0.0] * 9, [1.0] * 9
    hi[8] = 2.0
    hi[3] = 0.22                      # the central ray reads 0.22 or less
    region = [Region.box(lo, hi)]
    cache = QueryCache()
    budget = Budget(seconds=20)
    for signs in itertools.product((False, True), repeat=3):
        if any(signs):
            cond = _cell(signs, 0.2)
            cache.put(net.sha256, region, cond, solver.decide_any(region, cond, budget))
    pool = cache.of_class(net.sha256, region)
    assert len(pool) == 7
    unsat = [c for text, a in pool if a.verdict == "unsat" and (c := parse_condition(text)) is not None]
    derived = 0
    for signs in itertools.product((False, True), repeat=3):
        cond = _cell(signs, 0.25)
        if sum(signs) == 0:
            continue
        witness = next((w for _, a in pool if (w := solver.replay(region, cond, a)) is not None), None)
        truth = solver.decide_any(region, cond, budget)
        if witness is not None:
            assert truth.verdict != "unsat"
            derived += 1
        if covered(cond, unsat, 3):
            assert truth.verdict != "sat"
            derived += 1
    assert derived > 0
