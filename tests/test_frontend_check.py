"""Guarded sync statements and ranges, end to end through `bpc check`'s pipeline (docs/reference.md §12).

The front end lowers `block E as e if g` to a guarded Match, `request E as e if g` to the members of a
small family (or a Request with a guard), and an out-of-domain assignment to an error state of kind
`range`; these tests check that the verifier's answers follow.
"""

from __future__ import annotations

from typing import Any

import pytest

from bpc.compiler.frontend import check_source
from bpc.compiler.lower import lower

report = pytest.importorskip("bpc.verify.report")


def check(src: str) -> Any:
    return report.check_program(check_source(src, "t.bp"), collect_all=True)


def kinds(rep: Any) -> list[str]:
    return sorted({v["kind"] for v in rep.violations})


def test_guarded_block_blocks_only_the_guarded_payloads() -> None:
    base = "event Tap(temp: real 0..100)\nscenario Ask { request Tap }\n"
    rep = check(base + "scenario Cold { block Tap as t if t.temp <= 50 }\n")
    assert kinds(rep) == []                        # a Tap above 50 remains
    rep = check(base + "scenario All { block Tap as t if t.temp <= 100 }\n")
    assert kinds(rep) == ["deadlock"]              # every Tap is blocked


def test_guarded_request_of_a_family() -> None:
    src = """
event P(i: int 0..5)
scenario Ask { request P as p if p.i >= 3 }
scenario NoBig { block P as p if p.i >= 4 }
scenario Never { wait P as p if p.i < 3; assert false, "a request outside the guard was granted" }
"""
    prog = lower(check_source(src, "t.bp"))
    ask = next(a for a in prog.automata if a.name == "Ask")
    assert [str(r) for r in ask.states[0].requests] == ["P(i=3)", "P(i=4)", "P(i=5)"]
    rep = check(src)
    assert kinds(rep) == []
    assert rep.result.states == 2 and rep.result.terminal_states == 1   # only P(3) can happen


def test_guarded_request_of_a_data_event_keeps_its_guard() -> None:
    src = "event Tap(temp: real 0..100)\nscenario Ask { request Tap as t if t.temp > 60 }\n"
    prog = lower(check_source(src, "t.bp"))
    req = prog.automata[0].states[0].requests[0]
    assert req.event == "Tap" and str(req.guard) == "(e.temp > 60)"


def test_range_violation_is_found_with_a_trace() -> None:
    src = """
event Hot
scenario AddHot { repeat 3 { request Hot } }
scenario Monitor {
  var h: int 0..2 = 0
  loop {
    wait Hot
    h = h + 1
  }
}
"""
    prog = lower(check_source(src, "t.bp"))
    mon = next(a for a in prog.automata if a.name == "Monitor")
    errs = [s for s in mon.states if s.error]
    assert len(errs) == 1 and errs[0].error_kind == "range"
    assert errs[0].error == "`h` gets the value `3` outside its domain `int 0..2`"
    rep = check(src)
    assert len(rep.violations) == 1
    v = rep.violations[0]
    assert v["kind"] in ("range", "assertion")    # the explorer reports the state's error_kind
    assert "outside its domain" in v["message"]


def test_in_range_counter_has_no_violation() -> None:
    src = """
event Hot
scenario AddHot { repeat 2 { request Hot } }
scenario Monitor {
  var h: int 0..2 = 0
  loop {
    wait Hot
    h = h + 1
  }
}
"""
    assert kinds(check(src)) == []


def test_range_from_a_payload_is_a_guarded_branch() -> None:
    src = """
event Level(x: real 0..10)
event Go
scenario S {
  var k: int 0..3 = 0
  l = wait Level
  k = if l.x > 5 then 4 else 1
  request Go
}
scenario Env { request Level }
"""
    prog = lower(check_source(src, "t.bp"))
    s = prog.automata[0]
    assert any(st.error_kind == "range" for st in s.states)
    rep = check(src)
    assert [v for v in rep.violations if "outside its domain" in v["message"]]


def test_lowering_budget_bounds_a_huge_repeat() -> None:
    from bpc.compiler.budget import Budget, Exhausted

    src = "event E\nscenario S { repeat 1000000 { request E } }\n"
    with pytest.raises(Exhausted) as info:
        lower(check_source(src, "t.bp"), budget=Budget(max_states=1000))
    assert info.value.reason == "max_states" and "lowering scenario `S`" in info.value.message


def test_a_huge_family_domain_is_not_enumerated() -> None:
    src = """
event Pick(i: int 0..1000000000)
event Go
scenario S { p = wait Pick; if p.i > 5 { request Go } }
scenario R { request Pick(7) }
"""
    prog = lower(check_source(src, "t.bp"))
    s = next(a for a in prog.automata if a.name == "S")
    assert [str(e.match) for e in s.states[0].edges] == ["Pick if (e.i > 5)", "Pick if not (e.i > 5)"]


def test_priority_without_strategy_warns() -> None:
    c = check_source("event A\nevent B\nscenario S { request A priority 2 }\nscenario T { request B priority 1 }\n")
    ws = [d for d in c.warnings if d.code == "priority-ignored"]
    assert len(ws) == 1 and ws[0].span.line == 3 and "strategy priority" in ws[0].help[0]
    c = check_source("strategy priority\nevent A\nscenario S { request A priority 2 }\n")
    assert not [d for d in c.warnings if d.code == "priority-ignored"]


def test_declared_locals_stay_in_the_state() -> None:
    # `x` is set and never read: BPjs and BPpy keep it in the b-thread's scope (part of its state), so
    # do we, and counts are those of the program as written (liveness alone would give 2 states)
    src = """
event A
event T(b: bool)
scenario S {
  var x: int 0..1 = 0
  loop {
    e = wait T
    if e.b { x = 1 } else { x = 0 }
    request A
  }
}
"""
    prog = lower(check_source(src, "t.bp"))
    assert len(prog.automata[0].states) == 4


def test_bpjs_hot_cold_thread_monitor_counts() -> None:
    from pathlib import Path

    path = Path(__file__).resolve().parent / "golden" / "lower" / "hot_cold_monitor.bp"
    rep = report.check_program(check_source(path.read_text(encoding="utf-8"), path.name))
    assert kinds(rep) == []
    assert (rep.result.states, rep.result.transitions) == (9, 12)     # BPjs: 9 states
