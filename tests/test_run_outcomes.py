"""Episode outcomes of docs/reference.md §12 in both engines: livelock, range, stall, model-error, guarded blocks.

Each program is run by the scalar and the batched engine with the same seeds; the results (outcome,
message, counts, traces) must be the same, as in tests/test_engines.py.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from bpc.commands.run import add_parser, execute
from bpc.compiler.frontend import check_source
from bpc.compiler.ir import EvField, Lit, Local, Match, Op, Program
from bpc.compiler.lower import lower
from bpc.runtime import CallableModel, RunOptions, build_plan, load_model
from bpc.runtime.env import get_env
from bpc.runtime.executor import SCORE_TOLERANCE, livelock_message
from bpc.runtime.plan import Plan
from bpc.runtime.runner import run_episodes

REPLAY = """enum Action { Forward, Left, Right }
input  event Observe(x: real[2] 0..1)
event Choose(action: Action, score: real 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Choose { select sample }
scenario Conservative {
  loop {
    c = wait Choose
    if c.score >= 0.5 { request Act(action = c.action, score = c.score) }
    else { request Observe replay }          # unsure: ask again on the same input
  }
}
"""


def lowered(text: str) -> Program:
    return lower(check_source(text, "<test>"))


def both(plan: Plan, models: list[Any], *, episodes: int = 4, env: str | None = "random",
         env_options: dict[str, str] | None = None, **kw: Any) -> list[Any]:
    """Run with both engines and assert they agree; returns the scalar engine's results."""
    out = []
    for engine in ("scalar", "batch"):
        opts = RunOptions(episodes=episodes, seed=3, batch=episodes, trace=True, engine=engine,
                          env_options=env_options or {"steps": "20"}, record=True, **kw)
        out.append(run_episodes(plan, get_env(env) if env else None, models, opts))
    for a, b in zip(*out, strict=True):
        assert (a.outcome, a.message, a.events, a.env_steps, a.overrides, a.violations, a.hot) == \
            (b.outcome, b.message, b.events, b.env_steps, b.overrides, b.violations, b.hot)
        assert a.trace == b.trace
    return out[0]


def scores(*s: float) -> CallableModel:
    return CallableModel(lambda x: np.tile(np.array(s, dtype=np.float64), (x.shape[0], 1)))


# ---------------------------------------------------------------- livelock


@pytest.fixture(scope="module")
def unsure_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A torch MLP with zero weights: softmax gives 1/3 to every action, below the proxy's 0.5."""
    net = torch.nn.Sequential(torch.nn.Linear(2, 4), torch.nn.ReLU(), torch.nn.Linear(4, 3))
    for p in net.parameters():
        torch.nn.init.zeros_(p)
    path = tmp_path_factory.mktemp("models") / "unsure.pt"
    torch.save(net.state_dict(), path)
    return path


def test_a_replay_loop_ends_as_livelock_with_its_cycle(unsure_model: Path) -> None:
    plan = build_plan(lowered(REPLAY))
    model = load_model(unsure_model, plan.dnns[0])
    rs = both(plan, [model], max_events_per_step=200)
    for r in rs:
        assert r.outcome == "livelock" and r.env_steps == 0 and r.events == 201
        assert r.message == "200 events without an environment step (--max-events-per-step); " \
                            "the cycle: Choose, Observe"
        assert r.failed
    assert r.overrides == {"Conservative": 100}        # every replay is the proxy overriding the DNN


def test_the_livelock_bound_counts_events_since_the_last_step() -> None:
    """A sure model goes on: Observe, Choose, Act per environment step."""
    plan = build_plan(lowered(REPLAY))
    rs = both(plan, [scores(1.0, 0.0, 0.0)], max_events_per_step=3)
    assert {r.outcome for r in rs} == {"done"} and all(r.env_steps == 20 for r in rs)
    rs = both(plan, [scores(1.0, 0.0, 0.0)], max_events_per_step=2)     # Observe, Choose, Act: 3 a step
    assert {r.outcome for r in rs} == {"livelock"} and all(r.events == 3 for r in rs)


def test_rows_livelock_at_their_own_times_in_a_batch() -> None:
    """Sure on some inputs, unsure on others: episodes livelock after different numbers of steps, and
    the batched engine's skipped checks (it looks only when a row can be near the bound) miss none."""
    plan = build_plan(lowered(REPLAY))

    def fn(x: np.ndarray) -> np.ndarray:
        sure = x[:, 0] > 0.2
        return np.where(sure[:, None], np.array([[0.9, 0.05, 0.05]]), np.array([[0.4, 0.3, 0.3]]))

    rs = both(plan, [CallableModel(fn)], episodes=12, max_events_per_step=100, env_options={"steps": "30"})
    ended = [r.env_steps for r in rs if r.outcome == "livelock"]
    assert len(ended) >= 6 and len(set(ended)) >= 3
    assert all(r.events > 101 for r in rs if r.outcome == "livelock" and r.env_steps)


def test_no_bound_falls_back_to_max_events() -> None:
    plan = build_plan(lowered(REPLAY))
    rs = both(plan, [scores(0.4, 0.3, 0.3)], episodes=2, max_events_per_step=None, max_events=300)
    assert [r.outcome for r in rs] == ["max-events", "max-events"]


def test_livelock_message_names_the_shortest_cycle() -> None:
    assert livelock_message(["A", "B", "C", "A", "B", "C", "A"], 7).endswith("the cycle: B, C, A")
    assert livelock_message(["A", "B", "C"], 3).endswith("the last 3: A, B, C")


def cli(*argv: str) -> int:
    import argparse

    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers(dest="cmd"))
    return execute(p.parse_args(["run", *argv]))


def test_cli_livelock_is_a_failure_and_documented_in_the_summary(tmp_path: Path, unsure_model: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "replay.bp"
    prog.write_text(REPLAY, encoding="utf-8")
    out = tmp_path / "out"
    rc = cli(str(prog), "--env", "random", "--model", str(unsure_model), "--episodes", "3",
             "--max-events-per-step", "64", "--out", str(out), "-q")
    assert rc == 1
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["outcomes"] == {"livelock": 3} and summary["config"]["max_events_per_step"] == 64
    assert "the cycle: Choose, Observe" in capsys.readouterr().out
    assert cli(str(prog), "--env", "random", "--model", str(unsure_model), "--max-events-per-step", "-1") == 2


def test_resume_refuses_folders_written_before_the_manifest(tmp_path: Path, unsure_model: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A folder without manifest.jsonl (an older bpc's, with `stalled` rows) cannot be verified: exit 2, start over."""
    prog = tmp_path / "replay.bp"
    prog.write_text(REPLAY, encoding="utf-8")
    out = tmp_path / "out"
    args = [str(prog), "--env", "random", "--model", str(unsure_model), "--episodes", "2", "--out", str(out), "-q"]
    assert cli(*args, "--max-events-per-step", "100") == 1
    (out / "manifest.jsonl").unlink()
    csv_path = out / "episodes.csv"
    lines = csv_path.read_text(encoding="utf-8").splitlines(keepends=True)
    csv_path.write_text(lines[0] + lines[1].replace("livelock", "stalled"), encoding="utf-8")
    capsys.readouterr()
    assert cli(*args, "--max-events-per-step", "100", "--resume") == 2
    err = capsys.readouterr().err
    assert "has episodes.csv but no manifest.jsonl" in err and "run without --resume to start over" in err
    assert cli(*args, "--max-events-per-step", "100") == 1
    assert json.loads((out / "summary.json").read_text(encoding="utf-8"))["outcomes"] == {"livelock": 2}


# ---------------------------------------------------------------- stall

STALL = """input event O(x: real 0..1)
output event Act
scenario S { loop { wait O as o if o.x > 0.5
  request Act } }
"""


def test_an_unanswered_input_is_a_stall() -> None:
    rs = both(build_plan(lowered(STALL)), [], episodes=6)
    assert {r.outcome for r in rs} == {"stall"}
    assert all(r.message == "the environment waits for an output event, but nothing is requested" for r in rs)
    assert all(r.failed for r in rs)


# ---------------------------------------------------------------- range

RANGED = """input event O(x: real 0..1)
output event Act
scenario Count {
  loop {
    o = wait O
    if o.x > 0.7 { assert false, "h = 3 is outside its domain 0..2" }
    request Act
  }
}
property Seen { loop { wait Act } }
"""


def with_kind(program: Program, kind: str) -> Program:
    """The program with every error state's kind set to ``kind`` (what the frontend's range lowering makes)."""
    autos = []
    for a in program.automata:
        states = tuple(dataclasses.replace(s, error_kind=kind) if s.error else s for s in a.states)
        autos.append(dataclasses.replace(a, states=states))
    return dataclasses.replace(program, automata=tuple(autos))


def test_a_range_error_ends_the_episode() -> None:
    program = lowered(RANGED)
    assert any(s.error for a in program.automata for s in a.states)
    rs = both(build_plan(with_kind(program, "range")), [], episodes=6)
    assert {r.outcome for r in rs} == {"range"}
    for r in rs:
        assert r.message == "Count: h = 3 is outside its domain 0..2" and r.failed and not r.violations
        last = r.trace[-1]
        assert last["event"] == "O" and last["payload"]["x"] > 0.7 and last["violations"] == [r.message]
    # the same program with the default kind counts a failed assertion and goes on
    rs = both(build_plan(program), [], episodes=6)
    assert {r.outcome for r in rs} <= {"done", "stall"} and all(r.violations.get("Count") for r in rs)


def test_a_range_error_in_a_standalone_program() -> None:
    text = "event A\nevent B\nscenario S { request A\n request A\n assert false, \"out of range\"\n request B }\n"
    plan = build_plan(with_kind(lowered(text), "range"))
    rs = both(plan, [], episodes=2, env=None)
    assert [(r.outcome, r.events) for r in rs] == [("range", 2)] * 2
    fast = run_episodes(plan, None, [], RunOptions(episodes=1))      # the untraced static path
    assert (fast[0].outcome, fast[0].events, fast[0].message) == ("range", 2, "S: out of range")


# ---------------------------------------------------------------- model outputs in the declared domain

CLASSIFY = """enum Action { Forward, Left, Right }
input  event Observe(x: real[2] 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { select argmax }
property ScoreBound { loop { a = wait Act
  assert a.score <= 1, "a score over 1" } }
"""

REGRESS = """input  event Obs(x: real 0..1)
output event Rate(rate: real 40..1000, gain: real[2] 0..1)
dnn Ctl: Obs -> Rate { }
"""


@pytest.mark.parametrize("bad", [(5.0, -3.0, 7.0), (0.5, 0.5, 0.5), (1.2, -0.1, -0.1)])
def test_classifier_scores_outside_the_simplex_are_a_model_error(bad: tuple[float, ...]) -> None:
    rs = both(build_plan(lowered(CLASSIFY)), [scores(*bad)], episodes=2)
    shown = ", ".join(f"{v:g}" for v in bad)
    for r in rs:
        assert (r.outcome, r.events, r.violations) == ("model-error", 1, {})
        assert r.message == f"dnn `Policy` returned the scores [{shown}]: a classifier's scores must lie in " \
                            f"[0, 1] and sum to 1 (within {SCORE_TOLERANCE:g})"


def test_scores_within_the_tolerance_are_accepted() -> None:
    eps = SCORE_TOLERANCE / 4
    rs = both(build_plan(lowered(CLASSIFY)), [scores(0.5 + eps, 0.5, -eps)], episodes=2)
    assert {r.outcome for r in rs} == {"done"}


def test_regression_outputs_must_lie_in_their_ranges() -> None:
    plan = build_plan(lowered(REGRESS))
    rs = both(plan, [scores(500.0, 0.2, 0.9)], episodes=2)
    assert {r.outcome for r in rs} == {"done"}
    rs = both(plan, [scores(500.0, 0.2, 1.5)], episodes=2)
    assert {r.outcome for r in rs} == {"model-error"}
    assert rs[0].message == "dnn `Ctl` returned gain[1] = 1.5, outside the declared 0..1 of `Rate.gain`"
    rs = both(plan, [scores(20.0, 0.2, 0.5)], episodes=2)
    assert rs[0].message == "dnn `Ctl` returned rate = 20, outside the declared 40..1000 of `Rate.rate`"


def test_only_the_rows_with_bad_outputs_end() -> None:
    """Batched: the check is per row, the other episodes of the batch go on."""
    plan = build_plan(lowered(CLASSIFY))

    def fn(x: np.ndarray) -> np.ndarray:
        y = np.tile(np.array([0.6, 0.3, 0.1]), (x.shape[0], 1))
        y[x[:, 0] > 0.9] = [2.0, -0.5, -0.5]
        return y

    rs = both(plan, [CallableModel(fn)], episodes=8)
    assert {r.outcome for r in rs} == {"done", "model-error"}


# ---------------------------------------------------------------- guarded blocks on data events

TAPS = """event Tap(temp: int 0..100)
event Done
scenario P { repeat 60 { request Tap }
  request Done }
rule Hot { block Tap }
"""


def guard_blocks(program: Program, auto: str, guard: Any) -> Program:
    """Give every block of automaton ``auto`` the guard (what `block Tap as t if guard` lowers to)."""
    def fix(a: Any) -> Any:
        if a.name != auto:
            return a
        states = tuple(dataclasses.replace(s, blocks=tuple(dataclasses.replace(m, guard=guard) for m in s.blocks))
                       for s in a.states)
        return dataclasses.replace(a, states=states)
    return dataclasses.replace(program, automata=tuple(fix(a) for a in program.automata))


def test_a_guarded_block_blocks_exactly_the_events_satisfying_it() -> None:
    program = lowered(TAPS)
    assert any(s.blocks for a in program.automata for s in a.states if a.name == "Hot")
    guard = Op("<=", (EvField("temp"), Lit(50)))
    plan = build_plan(guard_blocks(program, "Hot", guard))
    rs = both(plan, [], episodes=4, env=None)
    seen: set[int] = set()
    for r in rs:
        temps = [ev.p["temp"] for ev in r.triggered if ev.name == "Tap"]
        assert r.outcome == "terminal" and len(temps) == 60 and min(temps) > 50
        seen |= set(temps)
    assert len(seen) > 40                               # every unblocked value can come up


def test_a_guarded_block_on_a_computed_event_deadlocks_on_the_blocked_payloads() -> None:
    text = """input event Obs(temp: real 0..100)
event Tap(temp: real 0..100)
output event Cool
scenario S { loop { o = wait Obs
  request Tap(temp = o.temp)
  request Cool } }
rule Cold { block Tap }
"""
    guard = Op("<=", (EvField("temp"), Lit(50)))
    plan = build_plan(guard_blocks(lowered(text), "Cold", guard))
    rs = both(plan, [], episodes=8, env_options={"steps": "30"})
    assert {r.outcome for r in rs} <= {"deadlock", "done"} and any(r.outcome == "deadlock" for r in rs)
    for r in rs:
        taps = [ln["payload"]["temp"] for ln in r.trace if ln.get("event") == "Tap"]
        assert all(t > 50 for t in taps)
        if r.outcome == "deadlock":
            assert "requested by S, blocked by Cold" in r.message


def test_a_block_guard_may_read_a_local() -> None:
    """`block Tap as t if t.temp <= limit`: a real local of the blocking scenario in the guard."""
    text = """event Tap(temp: int 0..10)
event Raise
scenario P { repeat 30 { request Tap } }
scenario Limit { var limit: real = 3
  loop { wait Raise
    limit = limit + 3 } }
scenario R { repeat 2 { wait Tap  wait Tap  request Raise } }
"""
    program = lowered(text)
    limit = next(a for a in program.automata if a.name == "Limit")
    assert "limit" in limit.locals
    states = tuple(dataclasses.replace(s, blocks=(Match("Tap", guard=Op("<=", (EvField("temp"), Local("limit")))),))
                   for s in limit.states)
    patched = dataclasses.replace(limit, states=states)
    program = dataclasses.replace(program, automata=tuple(patched if a is limit else a for a in program.automata))
    rs = both(build_plan(program), [], episodes=4, env=None)
    for r in rs:
        seq = [(ev.name, ev.p.get("temp")) for ev in r.triggered]
        lim = 3
        for name, t in seq:
            if name == "Raise":
                lim += 3
            else:
                assert t > lim


# ---------------------------------------------------------------- guarded requests

def guarded(req: Any, guard: Any) -> Any:
    """``req`` with ``Request.guard`` (the frontend's field; a subclass with it where main lacks it)."""
    from bpc.compiler.ir import Request

    if "guard" in Request.__dataclass_fields__:
        return dataclasses.replace(req, guard=guard)

    @dataclasses.dataclass(frozen=True)
    class GuardedRequest(Request):
        guard: Any = None

    return GuardedRequest(req.event, req.fixed, req.computed, req.replay, guard)


def guard_requests(program: Program, auto: str, guard: Any) -> Program:
    def fix(a: Any) -> Any:
        if a.name != auto:
            return a
        states = tuple(dataclasses.replace(s, requests=tuple(guarded(r, guard) for r in s.requests))
                       for s in a.states)
        return dataclasses.replace(a, states=states)
    return dataclasses.replace(program, automata=tuple(fix(a) for a in program.automata))


TAP_REQ = """enum Mode { Eco, Fast }
event Tap(temp: int 0..100, mode: Mode, level: real 0..1)
scenario P { repeat 40 { request Tap(level = 0.5) } }
"""


def test_a_guarded_request_requests_the_events_satisfying_its_guard() -> None:
    guard = Op("and", (Op("<=", (EvField("temp"), Lit(50))), Op(">", (EvField("level"), Lit(0.25)))))
    plan = build_plan(guard_requests(lowered(TAP_REQ), "P", guard))
    rs = both(plan, [], episodes=3, env=None)
    seen = set()
    for r in rs:
        assert r.outcome == "terminal" and r.events == 40
        seen |= {(ev.p["temp"], ev.p["mode"].member) for ev in r.triggered}
    assert max(t for t, _ in seen) <= 50 and {m for _, m in seen} == {"Eco", "Fast"} and len(seen) > 30
    fast = run_episodes(plan, None, [], RunOptions(episodes=3))       # the untraced static path
    assert [r.events for r in fast] == [40, 40, 40]


def test_a_guard_no_event_satisfies_requests_nothing() -> None:
    plan = build_plan(guard_requests(lowered(TAP_REQ), "P", Op(">", (EvField("temp"), Lit(100)))))
    assert [(r.outcome, r.events) for r in both(plan, [], episodes=2, env=None)] == [("terminal", 0)] * 2


@pytest.mark.parametrize("guard,words", [
    (Op("==", (Op("*", (EvField("level"), Lit(3))), Lit(1))), "found no values of `level`"),
    (Op(">", (EvField("temp"), Local("limit"))), "reads locals or other events"),
])
def test_a_guarded_request_the_runtime_cannot_decide_is_refused(guard: Any, words: str) -> None:
    from bpc.runtime.plan import PlanError

    text = "enum Mode { Eco, Fast }\nevent Tap(temp: int 0..100, mode: Mode, level: real 0..1)\n" \
           "scenario P { var limit: real = 3\n  repeat 4 { request Tap } }\n"
    with pytest.raises(PlanError, match=words) as exc:
        build_plan(guard_requests(lowered(text), "P", guard))
    assert "help:" in str(exc.value) and "<test>:" in str(exc.value)


def test_a_guarded_request_on_an_unset_real_field_gets_the_first_value_inside_the_guard() -> None:
    """`request Tap as t if t.level > 0.5`: the bounds, the guard's numbers and their midpoints are
    tried in ascending order, so every engine and every run requests level = 0.75 (inside the guard)."""
    text = "event Tap(temp: int 0..2, level: real 0..1)\nscenario P { repeat 2 { request Tap(temp=1) } }\n"
    plan = build_plan(guard_requests(lowered(text), "P", Op(">", (EvField("level"), Lit(0.5)))))
    for r in both(plan, [], episodes=2, env=None):
        assert r.outcome == "terminal" and r.events == 2
        assert {float(ev.p["level"]) for ev in r.triggered} == {0.75}


@pytest.mark.parametrize("hi", ["1000000000", "10**1000"])
def test_wide_int_fields_run_without_listing_their_values(hi: str) -> None:
    """An int field wider than the checker's WIDE_INT is never listed value by value at run time either:
    requests give it its value, random inputs draw it from its bounds (inside int64)."""
    text = (f"input event Obs(i: int 0..{hi})\noutput event Ack\nevent Pick(i: int 0..{hi})\n"
            "scenario A { request Pick(300)\n  loop { o = wait Obs\n  if o.i < 0 { assert false, \"neg\" }\n"
            "  request Ack } }\nscenario B { p = wait Pick\n  if p.i != 300 { assert false, \"wrong\" } }\n")
    plan = build_plan(lowered(text))
    for r in both(plan, [], episodes=2):
        assert not r.violations and r.outcome in ("done", "terminal"), r.outcome
        picks = [ev.p["i"] for ev in r.triggered if ev.name == "Pick"]
        assert picks == [300]
