"""End-to-end `bpc check`: the known answers of docs/reference.md §11 and each violation kind."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest

from bpc.cli import main
from bpc.compiler.frontend import check_source, load
from bpc.verify.report import Report, check_program, to_json

ROOT = Path(__file__).resolve().parent.parent


def run(src: str, **kw: object) -> Report:
    return check_program(check_source(src, "t.bp"), **kw)  # type: ignore[arg-type]


def kinds(rep: Report) -> list[str]:
    return [v["kind"] for v in rep.violations]


def test_hot_cold_known_answer() -> None:
    rep = check_program(load(ROOT / "rules/examples/hot_cold.bp")[1], collect_all=True)
    r = rep.result
    assert (r.states, r.transitions, r.terminal_states, r.deadlock_states) == (19, 21, 2, 2)
    first = rep.violations[0]
    assert first["kind"] == "deadlock"
    assert [s["event"] for s in first["trace"]] == ["COLD", "COLD", "COLD", "HOT"]
    assert first["blocked"][0]["requested_by"][0]["scenario"] == "AddHot"
    assert first["blocked"][0]["blocked_by"][0]["span"]["line"] == 12
    assert rep.exit_code == 1


@pytest.mark.parametrize("n,k", [(2, 2), (3, 3), (4, 2)])
def test_counters(n: int, k: int) -> None:
    rep = check_program(load(ROOT / "rules/examples/counters.bp", {"N": n, "K": k})[1])
    r = rep.result
    assert r.states == (k + 1) ** n
    assert r.transitions == n * k * (k + 1) ** (n - 1)
    assert r.terminal_states == 1 and not rep.violations


def test_philosophers_deadlock_and_state_counts() -> None:
    rep = check_program(load(ROOT / "rules/examples/philosophers.bp")[1])
    sizes = to_json(rep)["stats"]["automata"]
    assert all(sizes[f"Fork[{i}]"] == 3 and sizes[f"Phil[{i}]"] == 4 for i in range(3))
    assert kinds(rep) == ["deadlock"]
    assert len(rep.violations[0]["trace"]) == 3


def test_turtlebot_conflicting_rules_deadlock_with_witness() -> None:
    rep = check_program(load(ROOT / "rules/turtlebot/conflict.bp")[1])
    assert kinds(rep) == ["deadlock"]
    step = rep.violations[0]["trace"][0]
    assert step["name"] == "Observe"
    lidar = [Fraction(x).limit_denominator() for x in step["payload"]["lidar"]]
    assert min(lidar[2], lidar[3], lidar[4]) <= Fraction(22, 100)
    assert lidar[0] < Fraction(3, 10) and lidar[6] < Fraction(3, 10)
    blockers = {b["blocked_by"][0]["scenario"] for b in rep.violations[0]["blocked"]}
    assert blockers == {"ObstacleAhead", "BothSidesNear"}


def test_obstacle_rule_alone_is_free_of_deadlock() -> None:
    src = (ROOT / "rules/turtlebot/conflict.bp").read_text().split("rule BothSidesNear")[0]
    rep = run(src)
    assert not rep.violations and rep.result.complete


def test_assertion_violation_has_shortest_trace() -> None:
    rep = run("event A\nevent B\nscenario S {\n  var n: int 0..3 = 0\n  loop {\n    wait A\n    n = n + 1\n"
              "    assert n < 2, \"too many A\"\n  }\n}\nscenario G { loop { request A } }\n")
    v = [x for x in rep.violations if x["kind"] == "assertion"]
    assert v and [s["event"] for s in v[0]["trace"]] == ["A", "A"]
    assert "too many A" in v[0]["message"]


def test_dead_rule_reported() -> None:
    src = (ROOT / "rules/turtlebot/conflict.bp").read_text().replace(
        "o.lidar[0] < SIDE and o.lidar[6] < SIDE", "o.lidar[0] < 0 and o.lidar[6] < SIDE")
    rep = run(src)
    dead = [v for v in rep.violations if v["kind"] == "dead-rule"]
    assert [d["rule"] for d in dead] == ["BothSidesNear"]


def test_modifier_producing_blocked_event() -> None:
    src = """
event A
event B
scenario Req { loop { request A } }
scenario Blk { loop { wait A block B } }
modifier Swap { state s { modify A -> B } }
"""
    rep = run(src)
    assert "blocked-modification" in kinds(rep)


def test_hot_cycle_and_hot_termination() -> None:
    cyc = run("event A\nevent B\nscenario P { loop { request A } }\nscenario H { wait B hot }\n")
    assert "hot-cycle" in kinds(cyc)
    term = run("event A\nevent B\nscenario P { request A }\nscenario H { wait B hot }\n")
    assert "hot-termination" in kinds(term)


def test_max_states_is_incomplete(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["check", str(ROOT / "rules/examples/counters.bp"), "--max-states", "10"])
    assert code == 3
    assert "INCOMPLETE" in capsys.readouterr().out


def test_cli_json_and_sarif(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    sarif = tmp_path / "out.sarif"
    code = main(["check", str(ROOT / "rules/examples/hot_cold.bp"), "--json", "--sarif", str(sarif)])
    assert code == 1
    data = json.loads(capsys.readouterr().out)
    assert data["stats"]["states"] == 19 and data["violations"][0]["kind"] == "deadlock"
    s = json.loads(sarif.read_text())
    assert s["version"] == "2.1.0" and s["runs"][0]["results"][0]["codeFlows"]


@pytest.mark.parametrize("command", ["check", "run", "fmt"])
def test_an_unknown_option_shows_the_commands_own_usage(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, "--bogus", "rules/examples/hot_cold.bp"]) == 2
    err = capsys.readouterr().err
    assert f"usage: bpc {command} " in err and f"bpc {command}: error: unrecognized arguments: --bogus" in err
    assert f"run `bpc {command} --help`" in err


# ---------------------------------------------------------------- issue 13: replay, bounds, new kinds, item 10

def _json_run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, object]]:
    import json

    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_every_violation_carries_its_replay() -> None:
    rep = check_program(load(ROOT / "rules/examples/hot_cold.bp")[1], collect_all=True)
    assert rep.violations and all(v["replay"] == {"reproduced": True} for v in rep.violations)
    assert all(not v["possibly_spurious"] for v in rep.violations)


def test_a_false_trace_on_a_real_local_is_possibly_spurious_and_exits_3(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "total.bp"
    src.write_text("""input event Sense(temp: real 0..50)
output event Act
scenario Acc {
  var total: real = 0
  loop {
    wait Sense as s
    total = total + s.temp
    if total > 100 { assert false }
  }
}
scenario Ctl {
  loop {
    wait Sense
    request Act
  }
}
""")
    code, doc = _json_run(["check", str(src), "--json", "-q"], capsys)
    assert code == 3
    assert doc["verdict"] == "possibly-spurious" and doc["exit_code"] == 3
    assert any("total" in str(x) for x in doc["imprecision"])  # type: ignore[attr-defined]
    v = doc["violations"][0]  # type: ignore[index]
    assert v["possibly_spurious"] and v["replay"]["reproduced"] is False and v["replay"]["step"] == 1


def test_a_definite_trace_on_a_real_local_is_reproduced() -> None:
    rep = run("""event Add(v: real 0..10)
scenario Src {
  request Add(v=6)
  request Add(v=6)
}
scenario Acc {
  var total: real = 0
  wait Add as a
  total = total + a.v
  wait Add as b
  total = total + b.v
  if total > 10 { assert false }
}
""")
    v = next(v for v in rep.violations if v["kind"] == "assertion")
    assert v["replay"] == {"reproduced": True} and not v["possibly_spurious"]
    assert [s["payload"] for s in v["trace"]] == [{"v": 6}, {"v": 6}]
    assert rep.exit_code == 1


def _with_kind(rep: Report, kind: str, **changes: object) -> dict[str, object]:
    """The report entry of the first violation, re-kinded (the explorer may not produce the kind yet)."""
    import dataclasses

    from bpc.verify.report import _describe

    v = dataclasses.replace(rep.result.violations[0], kind=kind, **changes)
    return _describe(rep.abstraction, rep.result, v)


@pytest.mark.parametrize("kind,words,helpword", [
    ("range", "value out of range in", "declared domain"),
    ("stall", "the program stalls", "stalled"),
    ("livelock", "livelock", "livelock"),
])
def test_new_violation_kinds_have_a_message_a_help_and_sarif(kind: str, words: str, helpword: str) -> None:
    from bpc.verify.report import to_sarif, violation_diagnostic

    rep = run("event A\nscenario S {\n  request A\n  assert false\n}\n")
    extra: dict[str, object] = {}
    if kind == "livelock":
        extra["cycle"] = rep.result.trace(rep.result.violations[0])[-1:]
    entry = _with_kind(rep, kind, **extra)
    assert words in entry["message"] and entry["span"] is not None  # type: ignore[operator]
    d = violation_diagnostic(entry, "t.bp")
    assert any(helpword in h for h in d.help)
    rep.violations = [entry]
    sarif = to_sarif(rep)
    assert sarif["runs"][0]["results"][0]["ruleId"] == kind
    assert sarif["runs"][0]["tool"]["driver"]["rules"][0]["help"]["text"]


def test_hot_helps_say_what_went_wrong() -> None:
    from bpc.verify.report import violation_diagnostic

    rep = run("event A\nevent B\nscenario P { loop { request A } }\nscenario H { wait B hot }\n")
    v = next(v for v in rep.violations if v["kind"] == "hot-cycle")
    text = " ".join(violation_diagnostic(v, "t.bp").help)
    assert "must eventually happen" not in text and "cycle" in text
    rep = run("event A\nscenario H {\n  request A\n  wait A hot\n}\n")
    v = next(v for v in rep.violations if v["kind"] == "hot-termination")
    assert "ends" in " ".join(violation_diagnostic(v, "t.bp").help)


def test_no_unreached_warnings_after_an_assertion_cut_the_search() -> None:
    """The search does not expand an error state, so what lies behind it is not "unreached" (issue 13 item 10)."""
    rep = run("""event Go
event X
event Y
scenario S {
  request Go
  request X
  request Y
}
property P {
  wait Go
  assert false
}
""")
    assert [v["kind"] for v in rep.violations] == ["assertion"]
    assert not [w for w in rep.warnings if w.code == "unreached-state"]
    clean = run("event Go\nevent X\nscenario S {\n  request Go\n  wait X\n  request Go\n}\n")
    assert [w.code for w in clean.warnings] == ["unreached-state"]  # an exhaustive search still warns


def test_dot_is_written_for_a_deadlock_in_the_initial_state(tmp_path: Path) -> None:
    rep = run("event A\nscenario R { request A }\nscenario B { block A }\n", dot_dir=str(tmp_path))
    assert rep.violations[0]["message"].startswith("deadlock in the initial state")
    text = (tmp_path / "product.dot").read_text()
    assert "n0 [label=" in text and "mistyrose" in text


def test_singular_event_in_messages() -> None:
    rep = run("event A\nevent B\nscenario R {\n  request A\n  request B\n}\nscenario X {\n  wait A\n  wait B block B\n}\n")
    assert rep.violations[0]["message"] == "deadlock after 1 event: every requested event is blocked"


def test_a_bound_in_the_abstraction_is_exit_3_with_json(monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    import bpc.verify.report as report
    from bpc.compiler.budget import Budget

    def too_many(program: object, **kw: object) -> object:
        budget = kw.get("budget")
        b = budget if isinstance(budget, Budget) else Budget(max_classes=8)
        raise b.exhausted("max_classes", "abstracting event payloads (cube enumeration)",
                          "the guards on `O` split it into more than 8 classes")

    monkeypatch.setattr(report, "abstract", too_many)
    path = str(ROOT / "rules/examples/hot_cold.bp")
    code, doc = _json_run(["check", path, "--json", "-q", "--max-classes", "8"], capsys)
    assert code == 3 and doc["result"] == "incomplete" and doc["exit_code"] == 3
    bound = doc["bound"]
    assert bound["reason"] == "max_classes" and "cube enumeration" in bound["phase"]  # type: ignore[index]
    assert "--max-classes" in bound["help"]  # type: ignore[index]
    assert doc["stats"]["automata"] == 3  # type: ignore[index]
    code = main(["check", path, "-q", "--max-classes", "8"])
    out = capsys.readouterr().out
    assert code == 3 and "INCOMPLETE" in out and "help: raise --max-classes" in out


def test_memory_error_in_lowering_is_exit_3(monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    import bpc.verify.report as report

    def boom(checked: object, **kw: object) -> object:
        raise MemoryError

    monkeypatch.setattr(report, "lower", boom)
    code, doc = _json_run(["check", str(ROOT / "rules/examples/hot_cold.bp"), "--json", "-q"], capsys)
    assert code == 3 and doc["bound"]["reason"] == "memory"  # type: ignore[index]
    assert "lowering" in doc["bound"]["phase"] and "--max-memory" in doc["bound"]["help"]  # type: ignore[index]


def test_an_internal_error_still_prints_one_json_document(monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    import bpc.verify.report as report

    def broken(*a: object, **kw: object) -> object:
        raise ValueError("explore: the product of local state counts is too large")

    monkeypatch.setattr(report, "explore", broken)
    code, doc = _json_run(["check", str(ROOT / "rules/examples/hot_cold.bp"), "--json", "-q"], capsys)
    assert code == 70 and doc["result"] == "internal-error" and "ValueError" in str(doc["error"])


@pytest.mark.parametrize("argv", [["--max-memory", "lots"], ["--max-memory", "0"], ["--max-classes", "0"]])
def test_bad_bounds_are_usage_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(ROOT / "rules/examples/hot_cold.bp"), *argv]) == 2
    assert "bpc: error:" in capsys.readouterr().err


def test_max_memory_bound_in_the_search(capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _json_run(["check", str(ROOT / "rules/examples/philosophers.bp"), "--json", "-q",
                           "--max-memory", "1K"], capsys)
    assert code == 3 and doc["complete"] is False and doc["bound"]["reason"] == "memory"  # type: ignore[index]
    assert "--max-memory" in doc["bound"]["help"]  # type: ignore[index]


def test_labels_print_each_predicate_once() -> None:
    from bpc.verify.report import _clean_label

    assert _clean_label("Obs(humidity < 0.2, humidity < 0.2)") == "Obs(humidity < 0.2)"
    assert _clean_label("Obs(**(x, 2) > 4)") == "Obs(x ** 2 > 4)"
    assert _clean_label("Take(0, Left)") == "Take(0, Left)"
    assert _clean_label("Act(Forward; score == score, score >= 0.9)") == "Act(Forward; score >= 0.9)"
    assert _clean_label("Act(Left; min(a, b) <= 1, c > 2)") == "Act(Left; min(a, b) <= 1, c > 2)"


@pytest.mark.parametrize("argv", [["--max-states", "0"], ["--bogus"], ["--max-memory", "x"]])
def test_json_usage_errors_still_print_one_document(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code, doc = _json_run(["check", str(ROOT / "rules/examples/hot_cold.bp"), "--json", *argv], capsys)
    assert code == 2 and doc["result"] == "error" and doc["exit_code"] == 2 and doc["error"]


def test_replay_tries_other_points_of_a_class_and_prints_the_concrete_trace() -> None:
    """The witness x=0 gives Act(v=1), no violation; x=1 (same class) gives v=4: a real one."""
    rep = run("""input event Obs(x: real 0..1)
output event Act(v: real 0..10)
scenario Ctl {
  loop {
    wait Obs as o
    request Act(v = o.x * 3 + 1)
  }
}
property Cap {
  loop {
    wait Act as a
    assert a.v < 3.5, "too high"
  }
}
""")
    v = rep.violations[0]
    assert v["kind"] == "assertion" and v["replay"] == {"reproduced": True} and rep.exit_code == 1
    x = v["trace"][0]["payload"]["x"]
    assert v["trace"][1]["payload"] == {"v": x * 3 + 1} and x * 3 + 1 >= 3.5


def test_an_expression_the_replay_cannot_evaluate_is_undecided_then_another_point_decides() -> None:
    rep = run("""input event Obs(x: real 0..1)
output event Act(v: real -100..100)
scenario Ctl {
  loop {
    wait Obs as o
    request Act(v = log(o.x))
  }
}
property Cap {
  loop {
    wait Act as a
    assert a.v < -200, "never"
  }
}
""")
    from bpc.verify.replay import replay_violation

    # `log(o.x)` fails for x <= 0: since expression errors are violations, that is a class of its own
    # (an `expression-error` with the witness x=0), and the assertion's class has x > 0, where the
    # replay evaluates `log` at the first point
    kinds = {v["kind"]: v for v in rep.violations}
    assert set(kinds) == {"assertion", "expression-error"} and rep.exit_code == 1
    assert kinds["expression-error"]["trace"][0]["payload"]["x"] == 0
    assert not kinds["expression-error"]["possibly_spurious"]
    v = next(x for x in rep.result.violations if x.kind == "assertion")
    one = replay_violation(rep.abstraction, v, rep.result.trace(v), attempts=1)
    assert one.reproduced and not kinds["assertion"]["possibly_spurious"]
    assert kinds["assertion"]["trace"][0]["payload"]["x"] > 0


def test_a_clause_guarded_by_an_untracked_local_can_fire_and_can_pass_the_event_on() -> None:
    """State form: `on Pick if n > 100 -> S2` reads a real local, so the search takes it both ways;
    the later clause for the same event must not replace the first clause's target (it did: S2 was
    never reached and the check said "no violations")."""
    text = """input event Pick(x: real 0..10)
output event Ack
scenario S {
  var n: real = 0
  state S1 {
    on Pick as p if n > 100 -> S2
    on Pick as p do n = n + p.x -> S3
  }
  state S3 { request Ack; on Ack -> S1 }
  state S2 { assert false, "reached" }
}
scenario T {
  state a { on Pick -> b }
  state b { request Ack; on Ack -> a }
}
"""
    rep = check_program(check_source(text, "skip.bp"))
    kinds = {v["kind"] for v in rep.violations}
    assert "assertion" in kinds
    v = next(v for v in rep.violations if v["kind"] == "assertion")
    assert v["possibly_spurious"]          # n > 100 needs eleven big picks: the witnesses do not get there
