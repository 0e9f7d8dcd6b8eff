"""verify/abstraction.py on hostile inputs: wide int fields are split by the program's constants (not
enumerated), non-linear guards are sound (`**` multiplied out, `exp`/`log` by range and monotonicity
facts), every witness lies in its own class on the shared evaluator, the class bound holds before
anything large is built, and independent predicates are enumerated group by group."""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bpc.compiler.budget import Budget, Exhausted
from bpc.compiler.frontend import check_source
from bpc.compiler.ir import EvField, Lit, Match, Op, Program, Request, evaluate
from bpc.compiler.lower import lower
from bpc.compiler.semantics import FoldError
from bpc.compiler.types import DomainTooLarge, IntT, domain, domain_size, is_wide
from bpc.verify import cubes as C
from bpc.verify.abstraction import DEFAULT_MAX_CLASSES, Abstraction, _cube_text, abstract
from bpc.verify.report import check_program

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])

HEAD = """environment turtlebot
enum Action { Forward, Left, Right }
output event Act(action: Action, score: real 0..1)
dnn Policy: Obs -> Act {
  model "models/turtlebot/agent-19.pt"
}
"""


def program(src: str) -> Program:
    return lower(check_source(src, "t.bp"))


def rule_program(fields: str, *guards: str) -> Program:
    rules = "\n".join(f"rule R{i} {{ when Obs as o if {g} block Act(Forward) }}" for i, g in enumerate(guards))
    return program(HEAD + f"input event Obs({fields})\n" + rules + "\n")


def labels(ab: Abstraction, event: str) -> list[str]:
    return [ab.events[i].label for i in ab.per_event[event].ids]


def assert_witnesses_in_class(ab: Abstraction) -> None:
    """Every abstract event not marked unknown has a witness on which each predicate has its sign."""
    for a in ab.events:
        ea = ab.per_event[a.event]
        if ea.cubes is None or a.unknown:
            continue
        signs = ea.cubes.cubes[a.cube].signs
        for atom, sign in zip(ea.atoms, signs, strict=True):
            assert bool(evaluate(atom, (a.event, a.witness), lambda n: 0)) == sign, (a.label, a.witness)


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    C.cache_clear()


# ------------------------------------------------------------------------------------------ types


def test_domain_size_is_cheap_and_domain_refuses_huge_ranges() -> None:
    assert domain_size(IntT(0, 10**1000)) == 10**1000 + 1
    assert domain_size(IntT(5, 1)) == 0
    assert domain(IntT(0, 3)) == (0, 1, 2, 3)
    with pytest.raises(DomainTooLarge, match=r"int 0\.\.10\*\*12 has 1,000,000,000,001 values"):
        domain(IntT(0, 10**12))
    with pytest.raises(DomainTooLarge, match=r"about 10\^1000 values"):
        domain(IntT(0, 10**1000))
    assert is_wide(IntT(0, 10**9)) and not is_wide(IntT(0, 255)) and not is_wide(IntT())


# ------------------------------------------------------------------------------------------ wide ints

PICK = """event Pick(i: int 0..{hi})
scenario A {{ request Pick(3) }}
scenario B {{ wait Pick(7) }}
"""


@pytest.mark.parametrize("hi", ["1000000000", "10**12", "10**1000"])
def test_wide_int_split_by_the_constants(hi: str) -> None:
    ab = abstract(program(PICK.format(hi=hi)))
    assert ab.counts() == {"Pick": 3}
    assert sorted(labels(ab, "Pick")) == ["Pick(i != 3, i != 7)", "Pick(i == 3)", "Pick(i == 7)"]
    wits = sorted(int(str(ab.events[i].witness["i"])) for i in ab.per_event["Pick"].ids)
    assert wits[1:] == [3, 7] and wits[0] not in (3, 7)
    assert_witnesses_in_class(ab)
    assert not ab.possibly_spurious


def test_small_int_domain_still_enumerated() -> None:
    ab = abstract(program(PICK.format(hi="10")))
    assert ab.counts() == {"Pick": 11}
    assert ab.per_event["Pick"].cubes is None
    ab = abstract(program(PICK.format(hi="255")))
    assert ab.counts() == {"Pick": 256}


def test_wide_int_check_matches_the_enumerated_answer() -> None:
    small = check_program(check_source(PICK.format(hi="10"), "t.bp")).result
    wide = check_program(check_source(PICK.format(hi="10**1000"), "t.bp")).result
    assert (small.states, small.transitions, small.terminal_states) == (wide.states, wide.transitions,
                                                                         wide.terminal_states)


def test_wide_int_guard_and_witness() -> None:
    src = """event Pick(i: int 0..1000000000)
scenario A { request Pick(3) request Pick(500) }
scenario B { wait Pick as p if p.i > 100
  assert false }
"""
    rep = check_program(check_source(src, "t.bp"))
    assert [v["kind"] for v in rep.violations] == ["assertion"]
    ab = abstract(program(src))
    assert "Pick(i == 500, i > 100)" in labels(ab, "Pick")
    assert_witnesses_in_class(ab)


# ------------------------------------------------------------------------------------------ non-linear


@pytest.mark.parametrize("guard", ["o.x ** 2 > 4", "o.x * o.x > 4", "exp(o.x) > 100", "log(o.x + 1) > 1"])
def test_impossible_nonlinear_guard_is_a_dead_rule(guard: str) -> None:
    src = HEAD + f"input event Obs(x: real 0..1)\nrule R1 {{ when Obs as o if {guard} block Act }}\n"
    rep = check_program(check_source(src, "t.bp"))
    assert [v["kind"] for v in rep.violations] == ["dead-rule"]
    assert rep.exit_code == 1


@pytest.mark.parametrize("guard", ["exp(o.x) > 2", "o.x ** 3 > 0.5", "log(o.x) < -1", "exp(o.x) > exp(o.y) + 1"])
def test_feasible_nonlinear_guard_has_a_witness_inside_its_class(guard: str) -> None:
    ab = abstract(rule_program("x: real 0..1, y: real 0..1", guard))
    assert ab.counts()["Obs"] == 2
    assert_witnesses_in_class(ab)
    assert not any(ab.events[i].unknown for i in ab.per_event["Obs"].ids)
    assert ab.witness_problems == []


def test_deadlock_through_exp_reports_an_in_class_witness() -> None:
    src = HEAD + "input event Obs(x: real 0..1)\nrule R1 { when Obs as o if exp(o.x) > 2 block Act }\n"
    rep = check_program(check_source(src, "t.bp"))
    (v,) = rep.violations
    assert v["kind"] == "deadlock" and not v["possibly_spurious"]
    x = Fraction(v["trace"][0]["payload"]["x"])
    assert evaluate(Op(">", (Op("exp", (Lit(x),)), Lit(2))), None, lambda n: 0) is True


def test_witness_outside_every_rational_is_marked() -> None:
    ab = abstract(rule_program("x: real 0..2", "o.x * o.x == 2"))
    inside = [ab.events[i] for i in ab.per_event["Obs"].ids if "== 2" in ab.events[i].label]
    assert len(inside) == 1 and inside[0].unknown
    assert ab.possibly_spurious
    assert any("no payload inside the class" in p for p in ab.witness_problems)
    assert set(ab.witness_problems) <= set(ab.imprecise)


# ------------------------------------------------------------------------------------------ labels


def test_labels_print_operators_as_source_and_never_repeat() -> None:
    ab = abstract(rule_program("x: real 0..3", "o.x ** 2 > 4"))
    assert sorted(labels(ab, "Obs")) == ["Obs(x ** 2 <= 4)", "Obs(x ** 2 > 4)"]
    x = EvField("x")
    same = [Op("<", (x, Lit(Fraction(1, 5)))), Op("<", (EvField("x", None, "o"), Lit(Fraction(1, 5))))]
    assert _cube_text(same, (True, True)) == "x < 0.2"
    eqs = [Op("==", (x, Lit(k))) for k in range(5)]
    assert _cube_text(eqs, (False, False, True, False, False)) == "x == 2"
    assert _cube_text(eqs, (False,) * 5) == "x not in {0, 1, 2, ...} (5 values)"


# ------------------------------------------------------------------------------------------ bounds


def independent(n: int) -> Program:
    return rule_program(f"v: real[{n}] 0..1", *(f"o.v[{i}] > 0.5" for i in range(n)))


def test_independent_predicates_enumerated_by_group() -> None:
    ab = abstract(independent(8))
    ea = ab.per_event["Obs"]
    assert ab.counts()["Obs"] == 256 and len(ea.groups) == 8
    assert ea.cubes is not None and ea.cubes.n_queries <= 8 * 3
    assert_witnesses_in_class(ab)


def test_class_bound_is_a_clear_exhausted() -> None:
    with pytest.raises(Exhausted) as info:
        abstract(independent(20))
    e = info.value
    assert e.reason == "max_classes" and "`Obs`" in e.phase
    assert f"more than {DEFAULT_MAX_CLASSES:,} classes" in e.message
    assert "20 independent groups" in e.message and "`v[0] > 0.5`" in e.message
    assert "--max-classes" in e.hint
    with pytest.raises(Exhausted, match="more than 100 classes"):
        abstract(independent(8), budget=Budget(max_classes=100))


def test_family_product_over_the_bound_is_refused_before_enumeration() -> None:
    src = "event Set(x: int 0..200, y: int 0..200)\nscenario A { request Set(1, 2) }\n"
    with pytest.raises(Exhausted, match="40,401 value combinations"):
        abstract(program(src))


def test_timeout_holds_inside_enumeration() -> None:
    with pytest.raises(Exhausted) as info:
        abstract(independent(10), budget=Budget(timeout=0.0))
    assert info.value.reason == "timeout"


def test_compound_guard_used_whole_is_one_predicate() -> None:
    guard = " or ".join(f"o.v[{i}] > 0.5" for i in range(50))
    ab = abstract(rule_program("v: real[50] 0..1", guard))
    assert ab.counts()["Obs"] == 2
    assert_witnesses_in_class(ab)
    # a small compound keeps its comparisons as predicates (today's classes and labels)
    ab = abstract(rule_program("v: real[2] 0..1", "o.v[0] > 0.5 or o.v[1] > 0.5"))
    assert ab.counts()["Obs"] == 4


# ------------------------------------------------------------------------------------------ guarded sync


def _guarded(src: str) -> tuple[Program, Match]:
    p = program(src)
    guard = Op("<=", (EvField("temp"), Lit(50)))
    return p, Match("Tap", (), (), guard)


TAP = """event Tap(temp: real 0..100)
event Go
scenario A { request Tap }
scenario B { wait Tap as t if t.temp > 80
  request Go }
"""


def test_guarded_block_maps_to_exactly_the_classes_inside() -> None:
    p, blk = _guarded(TAP)
    a = p.automata[0]
    st = dataclasses.replace(a.states[0], blocks=(blk,))
    p2 = dataclasses.replace(p, automata=(dataclasses.replace(a, states=(st, *a.states[1:])), *p.automata[1:]))
    ab = abstract(p2)
    tap = ab.per_event["Tap"]
    inside = {i for i in tap.ids if Fraction(str(ab.events[i].witness["temp"])) <= 50}
    assert inside and inside != set(tap.ids)
    blocked = {i for i in tap.ids if (ab.tables.threads[0].blk[0, i // 64] >> (i % 64)) & 1}
    assert blocked == inside


@dataclasses.dataclass(frozen=True)
class GuardedRequest(Request):
    """A Request with the `guard` the frontend adds (why: this test must not depend on that branch)."""

    guard: object = None


def test_request_guard_maps_to_exactly_the_classes_inside() -> None:
    p, blk = _guarded(TAP)
    a = p.automata[0]
    req = GuardedRequest("Tap", (), (), False, blk.guard)
    st = dataclasses.replace(a.states[0], requests=(req,))
    p2 = dataclasses.replace(p, automata=(dataclasses.replace(a, states=(st, *a.states[1:])), *p.automata[1:]))
    ab = abstract(p2)
    tap = ab.per_event["Tap"]
    req_ids = {i for i in tap.ids if (ab.tables.threads[0].req[0, i // 64] >> (i % 64)) & 1}
    assert req_ids and all(Fraction(str(ab.events[i].witness["temp"])) <= 50 for i in req_ids)
    assert len(req_ids) < len(tap.ids)
    assert_witnesses_in_class(ab)


# ------------------------------------------------------------------------------------------ soundness

TERMS = ["o.x", "o.y", "o.x * o.y", "o.x ** 2", "exp(o.x)", "exp(o.y) - exp(o.x)", "log(o.x + 1)",
         "min(o.x, o.y)", "o.x + 2 * o.y", "o.i / 1000000", "o.i % 7", "o.x ** 0.5", "o.y ** -2",
         "o.x ** o.y"]
CONSTS = ["0", "0.25", "0.5", "1", "1.5", "2"]


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(TERMS), st.sampled_from(["<", "<=", ">", ">=", "=="]),
                          st.sampled_from(CONSTS)), min_size=1, max_size=4),
       st.lists(st.tuples(st.fractions(0, 1, max_denominator=8), st.fractions(0, 1, max_denominator=8),
                          st.integers(0, 10**9)), min_size=1, max_size=12))
def test_every_payload_falls_in_a_class(guards: list[tuple[str, str, str]],
                                        points: list[tuple[Fraction, Fraction, int]]) -> None:
    """Soundness of the abstraction: the signs of the predicates at any concrete payload (on the
    shared evaluator) are those of some abstract event, so no behaviour is lost."""
    ab = abstract(rule_program("x: real 0..1, y: real 0..1, i: int 0..1000000000",
                               *(f"{t} {op} {c}" for t, op, c in guards)))
    ea = ab.per_event["Obs"]
    assert ea.cubes is not None
    feasible = {c.signs for c in ea.cubes.cubes}
    for x, y, i in [*points, (Fraction(0), Fraction(0), 0), (Fraction(1), Fraction(1), 10**9)]:
        payload = {"x": x, "y": y, "i": i}
        try:
            signs = tuple(bool(evaluate(a, ("Obs", payload), lambda n: 0)) for a in ea.atoms)
        except FoldError:  # the run time fails on this payload (0 ** -2): not an event
            continue
        assert signs in feasible, (payload, [str(a) for a in ea.atoms])
    assert_witnesses_in_class(ab)


@pytest.mark.parametrize("guard", ["o.x ** 0.5 > 0.9", "o.x ** o.y > 0.5", "o.x ** 20 > 0.5"])
def test_powers_outside_the_fragment_get_checked_witnesses(guard: str) -> None:
    ab = abstract(rule_program("x: real 0..1, y: real 0..1", guard))
    assert ab.counts()["Obs"] == 2
    assert not any(ab.events[i].unknown for i in ab.per_event["Obs"].ids)
    assert_witnesses_in_class(ab)


@pytest.mark.parametrize("guard", ["log(o.x) > 0", "exp(o.x - 1) > 1", "o.x ** 0.5 > 1", "exp(0 - o.x) > 1"])
def test_exact_points_need_no_slack(guard: str) -> None:
    """log(1) = 0, exp(0) = 1, 1 ** c = 1 are exact doubles: a guard just past them over [0, 1] is empty,
    not a sliver of width 2^-80 with a witness that fails (docs/check.md, "How `exp`, `log` and powers are abstracted")."""
    src = HEAD + f"input event Obs(x: real 0..1)\nrule R1 {{ when Obs as o if {guard} block Act }}\n"
    rep = check_program(check_source(src, "t.bp"))
    assert [v["kind"] for v in rep.violations] == ["dead-rule"]


def test_power_range_facts_make_impossible_guards_dead() -> None:
    ab = abstract(rule_program("x: real 0..1", "o.x ** 0.5 > 1.5"))
    assert labels(ab, "Obs") == ["Obs(x ** 0.5 <= 1.5)"]
