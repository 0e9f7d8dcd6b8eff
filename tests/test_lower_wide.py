"""Wide int locals (more than `WIDE_INT` values): the lowering never lists their domain.

A wide local assigned constants stays exact (its reachable values are the state); one computed from a
payload is symbolic until the next sync point (tests on it are edge guards z3 splits exactly) and
untracked after it (the runtime tracks it through `SetLocal`, tests are `Require` branches, the replay
confirms or downgrades a trace); its range check is a guarded or `Require` branch into a `range` state.
"""

from __future__ import annotations

from typing import Any

from bpc.compiler.frontend import check_source
from bpc.compiler.ir import Program, Require, SetLocal
from bpc.compiler.lower import lower
from bpc.runtime import RunOptions, build_plan
from bpc.runtime.runner import run_episodes
from bpc.verify.report import Report, check_program

PICK = """event Pick(i: int 0..1000000000)
event Tick
"""

PROBE = PICK + """scenario A { request Pick(300) }
scenario B { var n: int 0..1000000000 = 0
  p = wait Pick
  n = p.i
  if n > 100 { assert false, "big" } }
"""


def lowered(text: str) -> Program:
    return lower(check_source(text, "t.bp"))


def check(text: str) -> Report:
    return check_program(check_source(text, "t.bp"), timeout=60)


def auto(p: Program, name: str) -> Any:
    return next(a for a in p.automata if a.name == name)


def test_a_local_from_a_wide_payload_is_not_expanded() -> None:
    b = auto(lowered(PROBE), "B")
    # start, the assertion, the end, the range state: never one state (or edge) per value
    assert len(b.states) == 4
    assert sum(len(s.edges) for s in b.states) == 3
    guards = [str(e.match) for s in b.states for e in s.edges]
    assert any("e.i > 100" in g for g in guards), guards       # the test on `n` is a test on the payload


def test_the_probe_is_a_definite_replayed_assertion() -> None:
    rep = check(PROBE)
    v = [x for x in rep.violations if x["kind"] == "assertion"]
    assert len(v) == 1 and v[0]["replay"] == {"reproduced": True} and not v[0]["possibly_spurious"]
    assert [s["payload"] for s in v[0]["trace"]] == [{"i": 300}]
    assert rep.exit_code == 1


def test_the_probe_below_the_threshold_has_no_violation() -> None:
    rep = check(PROBE.replace("Pick(300)", "Pick(30)"))
    assert rep.violations == [] and rep.exit_code == 0


def test_a_wide_local_assigned_constants_stays_exact() -> None:
    text = """event Go(b: bool)
scenario A { request Go(true)
  request Go(false) }
scenario B { var n: int 0..1000000000 = 0
  loop { g = wait Go
    if g.b { n = 1000000 } else { n = 5 }
    if n == 5 { assert false, "five" } } }
"""
    b = auto(lowered(text), "B")
    assert b.locals == ()                                      # tracked by the checker, not the runtime
    # n is written before every read, so at the wait it is dead and not part of the state
    assert sorted(s.name for s in b.states) == ["5:14", "assert@7:17"]
    rep = check(text)
    v = [x for x in rep.violations if x["kind"] == "assertion"]
    assert len(v) == 1 and not v[0]["possibly_spurious"] and rep.imprecision == []


def test_a_counting_wide_local_has_its_reachable_values_only() -> None:
    text = """event Tick
scenario A { repeat 5 { request Tick } }
scenario B { var n: int 0..1000000000 = 0
  loop { wait Tick
    n = n + 1
    if n > 3 { assert false, "more than three" } } }
"""
    b = auto(lowered(text), "B")
    assert [s.name for s in b.states] == [f"4:10 [n={k}]" for k in range(4)] + ["assert@6:16 [n=4]"]
    v = check(text).violations
    assert len(v) == 1 and not v[0]["possibly_spurious"] and len(v[0]["trace"]) == 4


def later(value: int) -> str:
    return PICK + f"""scenario A {{ request Pick({value})
  request Tick }}
scenario B {{ var n: int 0..1000000000 = 0
  p = wait Pick
  n = p.i
  wait Tick
  if n > 100 {{ assert false, "big later" }} }}
"""


def test_across_a_sync_point_the_local_reads_the_kept_event() -> None:
    b = auto(lowered(later(300)), "B")
    assert b.locals == ("n",)                                  # the runtime still tracks it (SetLocal)
    steps = [st for s in b.states for e in s.edges for br in e.branches for st in br.steps]
    assert any(isinstance(st, SetLocal) and st.name == "n" for st in steps)
    assert any(isinstance(st, Require) and "p.i" in str(st.cond) for st in steps)
    waiting = next(s for s in b.states if s.carries)
    assert waiting.name.endswith("[n=p.i]") and waiting.carries == (("p", "Pick"),)
    v = check(later(300)).violations
    assert len(v) == 1 and v[0]["kind"] == "assertion" and not v[0]["possibly_spurious"]
    assert check(later(30)).violations == []                   # decided per class of `p`: exact


def twice(a: int, b: int) -> str:
    return PICK + f"""scenario A {{ request Pick({a})
  request Pick({b})
  request Tick }}
scenario B {{ var n: int 0..1000000000 = 0
  p = wait Pick
  n = n + p.i
  p = wait Pick
  n = n + p.i
  wait Tick
  if n > 100 {{ assert false, "big sum" }} }}
"""


def test_a_local_that_outlives_its_event_is_untracked_and_the_replay_decides() -> None:
    b = auto(lowered(twice(60, 50)), "B")
    assert b.locals == ("n",) and len(b.states) <= 8
    rep = check(twice(60, 50))
    assert any("`n`" in x for x in rep.imprecision)
    by_kind = {x["kind"]: x for x in rep.violations}
    assert not by_kind["assertion"]["possibly_spurious"]       # 60 + 50 > 100: the replay reproduces it
    assert by_kind["range"]["possibly_spurious"]               # taken either way by the search, not by the replay
    rep = check(twice(40, 50))
    assert rep.violations and all(x["possibly_spurious"] for x in rep.violations) and rep.exit_code == 3


def ranged(value: int) -> str:
    return PICK + f"""scenario A {{ request Pick({value}) }}
scenario B {{ var n: int 0..1000 = 0
  p = wait Pick
  n = p.i + 1 }}
"""


def test_a_wide_local_out_of_its_domain_is_a_range_violation() -> None:
    b = auto(lowered(ranged(3000)), "B")
    assert sum(1 for s in b.states if s.error_kind == "range") == 1 and len(b.states) == 3
    v = check(ranged(3000)).violations
    assert [x["kind"] for x in v] == ["range"] and not v[0]["possibly_spurious"]
    assert [s["payload"] for s in v[0]["trace"]] == [{"i": 3000}]
    assert check(ranged(300)).violations == []


# wide (more than WIDE_INT values) but small enough for the runtime's own tables
RANGE_LATER = """event Pick(i: int 0..5000)
event Tick
scenario A { request Pick(3000)
  request Tick
  request Tick }
scenario B { var n: int 0..5000 = 0
  var k: int 0..1000 = 0
  p = wait Pick
  n = p.i
  wait Tick
  k = n + 1 }
"""


def test_a_range_check_on_an_untracked_value_is_a_require_branch() -> None:
    b = auto(lowered(RANGE_LATER), "B")
    # `n = p.i` keeps a (guarded, unsatisfiable) range branch, `k = n + 1` a Require one
    assert b.locals == ("n", "k") and sum(1 for s in b.states if s.error_kind == "range") == 2
    assert len(b.states) == 5
    rep = check(RANGE_LATER)
    v = [x for x in rep.violations if x["kind"] == "range"]
    assert len(v) == 1 and not v[0]["possibly_spurious"]
    # the runtime executes the same branches: the episode ends with outcome `range` in both engines
    plan = build_plan(lowered(RANGE_LATER))
    for engine in ("scalar", "batch"):
        rs = run_episodes(plan, None, [], RunOptions(episodes=2, seed=1, batch=2, engine=engine))
        assert [(r.outcome, r.events) for r in rs] == [("range", 2)] * 2
    fine = build_plan(lowered(RANGE_LATER.replace("Pick(3000)", "Pick(300)")))
    rs = run_episodes(fine, None, [], RunOptions(episodes=1, seed=1))
    assert rs[0].outcome != "range"


STATES = PICK + """scenario A { request Pick(300)
  request Tick }
scenario B {
  var n: int 0..1000000000 = 0
  state S0 { on Pick as p do n = p.i -> S1 }
  state S1 { assert n <= 100, "big"
             on Tick if n > 100 -> S2
             on Tick -> S0 }
  state S2 { }
}
"""


def test_state_form_guards_on_a_symbolic_local() -> None:
    b = auto(lowered(STATES), "B")
    s1 = next(s for s in b.states if s.name == "S1 [n=p.i]")
    assert s1.carries == (("p", "Pick"),)
    # the guard reads the kept event, not the candidate: later clauses still get the event
    assert [(str(e.match), e.may_skip) for e in s1.edges] == [("Tick if (p.i > 100)", True), ("Tick", False)]
    assert any(e.bind == "p" for s in b.states for e in s.edges)
    v = check(STATES).violations
    assert len(v) == 1 and v[0]["kind"] == "assertion" and not v[0]["possibly_spurious"]
    assert check(STATES.replace("Pick(300)", "Pick(30)")).violations == []
