"""End-to-end `bpc check`: the known answers of LANGUAGE.md §11 and each violation kind."""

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
