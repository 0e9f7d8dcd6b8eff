"""Expression errors (docs/language.md, "Partial operators"): a division or modulo by zero, `log` of a
number that is not positive, `exp` overflow, an undefined `**` end a `bpc run` episode with outcome
`expression-error` at the operator's span, the same in both engines and at every batch size, and are
`bpc check` violations of kind `expression-error` whose trace the replay reproduces.

The check reports themselves are goldens (tests/golden/check/expression_*.bp); here: the run side,
the agreement of run and check, guards, constants and the places the lowering cannot branch on.
"""

from __future__ import annotations

import csv
import warnings
from fractions import Fraction
from pathlib import Path

import pytest

from bpc.cli import main
from bpc.compiler.frontend import check_source
from bpc.compiler.ir import EvField, Lit, Op
from bpc.compiler.machine import failures
from bpc.runtime import RunOptions
from bpc.runtime.batchplan import BatchProgram, Unsupported, unchecked_partial
from bpc.runtime.compile import compile_text, plan_of
from bpc.runtime.env import get_env
from bpc.runtime.executor import VIOLATION_OUTCOMES
from bpc.runtime.runner import run_episodes
from bpc.verify.report import check_program

GOLDEN = Path(__file__).resolve().parent / "golden" / "check"

PROGRAMS = {
    # name: (program, the message every failing episode ends with)
    "payload": ("expression_payload.bp", "Ctl: division by zero (`/` at {f}:7:21)"),
    "guard": ("expression_guard.bp", "Ctl: `log` of a number that is not positive (`log` at {f}:6:22)"),
    "local": ("expression_local.bp", "Count: division by zero (`/` at {f}:9:22)"),
}

MODULO_GUARD = """input event Obs(x: int 0..3)
output event Act(v: real 0..10)
scenario S {
  loop {
    wait Obs as o if o.x % 0 == 1
    request Act(v = 1)
  }
}
"""


def _run(tmp: Path, program: Path, engine: str, batch: int, episodes: int = 8) -> Path:
    out = tmp / f"{engine}-{batch}"
    args = ["run", str(program), "--episodes", str(episodes), "--engine", engine, "--batch", str(batch),
            "--out", str(out), "--trace", "--max-events", "200", "-q"]
    if "input event" in program.read_text():
        args[2:2] = ["--env", "random"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # numpy must not warn (no silent inf / NaN either)
        code = main(args)
    assert code == 1, f"{engine} {batch}: exit {code}"
    return out


@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_run_ends_with_expression_error_identically_in_both_engines(name: str, tmp_path: Path) -> None:
    file, message = PROGRAMS[name]
    program = tmp_path / file
    program.write_text((GOLDEN / file).read_text())
    outs = [_run(tmp_path, program, engine, batch) for engine, batch in
            (("scalar", 1), ("batch", 1), ("batch", 64), ("scalar", 64))]
    first = outs[0]
    for other in outs[1:]:
        for f in ("episodes.csv", "trace.jsonl"):
            assert (other / f).read_bytes() == (first / f).read_bytes(), (other, f)
    rows = list(csv.DictReader((first / "episodes.csv").open()))
    assert rows and {r["outcome"] for r in rows} == {"expression-error"}
    assert {r["message"] for r in rows} == {message.format(f=program)}
    assert "expression-error" in VIOLATION_OUTCOMES


# `o.x * 1e300 * 1e8 * (o.x - 2)` overflows a double for o.x > 2.67 (and only at run time: the check is exact)
OVERFLOW = """input event Obs(x: real 0..4)
output event Act(v: real)
scenario Ctl {
  loop {
    o = wait Obs
    request Act(v = o.x * 1e300 * 1e8 * (o.x - 2))
  }
}
"""


def test_a_payload_that_overflows_is_an_expression_error_in_both_engines(tmp_path: Path) -> None:
    """Not a finite number where a payload field is declared: the episode ends at that sync point,
    in every engine and batch size at the same event (the check computes exactly: no overflow)."""
    program = tmp_path / "overflow.bp"
    program.write_text(OVERFLOW)
    outs = [_run(tmp_path, program, engine, batch, episodes=12) for engine, batch in
            (("scalar", 1), ("batch", 1), ("batch", 64))]
    for other in outs[1:]:
        for f in ("episodes.csv", "trace.jsonl"):
            assert (other / f).read_bytes() == (outs[0] / f).read_bytes(), (other, f)
    rows = list(csv.DictReader((outs[0] / "episodes.csv").open()))
    assert {r["outcome"] for r in rows} == {"expression-error"}
    assert {r["message"] for r in rows} <= {f"Ctl: `Act.v` gets {v}, not a finite number (the expression at "
                                            f"{program}:6:21)" for v in ("inf", "-inf")}
    assert len({r["events"] for r in rows}) > 1       # at different steps of different episodes


def test_a_guard_that_fails_is_an_expression_error_not_a_stall(tmp_path: Path) -> None:
    program = tmp_path / "mod.bp"
    program.write_text(MODULO_GUARD)
    out = _run(tmp_path, program, "batch", 4, episodes=4)
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert {r["outcome"] for r in rows} == {"expression-error"}          # was `stall`
    assert {r["message"] for r in rows} == {f"S: modulo by zero (`%` at {program}:5:22)"}
    assert {r["events"] for r in rows} == {"1"}                         # at the first Obs


@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_check_reports_it_definite_with_the_trace_run_takes(name: str) -> None:
    file, message = PROGRAMS[name]
    rep = check_program(check_source((GOLDEN / file).read_text(), file))
    assert rep.exit_code == 1
    (v,) = [v for v in rep.violations if v["kind"] == "expression-error"]
    assert not v["possibly_spurious"] and v["replay"] == {"reproduced": True}
    assert message.format(f=file).split(": ", 1)[1] in v["message"]


def test_the_witness_is_the_failing_payload() -> None:
    rep = check_program(check_source((GOLDEN / "expression_payload.bp").read_text(), "p.bp"))
    (v,) = rep.violations
    assert [s["event"] for s in v["trace"]] == ["Obs(2)"]


def test_an_operation_the_left_side_protects_never_fails(tmp_path: Path) -> None:
    program = tmp_path / "g.bp"
    program.write_text((GOLDEN / "expression_guarded.bp").read_text())
    for engine in ("scalar", "batch"):
        code = main(["run", str(program), "--env", "random", "--episodes", "4", "--engine", engine,
                     "--out", str(tmp_path / engine), "-q"])
        assert code == 0
        rows = list(csv.DictReader((tmp_path / engine / "episodes.csv").open()))
        assert {r["outcome"] for r in rows} == {"done"}


def test_a_constant_that_fails_is_a_compile_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    program = tmp_path / "k.bp"
    program.write_text("const K = 1 / 0\nevent A\nscenario S { request A }\n")
    assert main(["check", str(program)]) == 2
    err = capsys.readouterr()
    assert f"{program}:1:11" in err.out + err.err and "division by zero" in err.out + err.err
    assert main(["run", str(program), "--episodes", "1", "-q"]) == 2


def test_failure_conditions() -> None:
    """Constant divisors cost nothing; `and` puts its left side into the condition of its right."""
    x = EvField("x")
    assert failures(Op("/", (x, Lit(2)))) == []
    assert failures(Op("**", (x, Lit(2)))) == []
    assert failures(Op("**", (Lit(2), x))) == []
    (c, msg, _), = failures(Op("log", (x,)))
    assert c == Op("<=", (x, Lit(0))) and msg.startswith("`log` of a number that is not positive")
    guarded = Op("and", (Op(">", (x, Lit(0))), Op(">", (Op("/", (Lit(1), x)), Lit(2)))))
    (c, _, _), = failures(guarded)
    assert c == Op("and", (Op(">", (x, Lit(0))), Op("==", (x, Lit(0)))))
    half = failures(Op("**", (x, Lit(Fraction(1, 2)))))
    assert [m.split(" (")[0] for _, m, _ in half] == ["a negative number to a power that is not an integer"]


BLOCK_GUARD = """input event Obs(x: int 0..3)
output event Act(v: int 0..3)
scenario Ask { loop { wait Obs; request Act } }
scenario Rule { block Act as a if 6 / (a.v - 1) > 0 }
"""


def test_where_no_branch_can_be_placed_the_scalar_engine_runs_and_stops(tmp_path: Path) -> None:
    """A block's guard on candidate events: the scalar engine raises there; the batched one would
    compute NaN, so it hands the program to the scalar one (same rows)."""
    plan = compile_text(BLOCK_GUARD, "b.bp")
    assert unchecked_partial(plan) == "in a block guard of `Rule`"
    with pytest.raises(Unsupported):
        BatchProgram(plan)
    res = []
    for engine in ("scalar", "batch"):
        opts = RunOptions(episodes=4, seed=1, batch=4, engine=engine, env_options={"steps": "20"})
        res.append(run_episodes(plan, get_env("random"), [], opts))
    assert [(r.outcome, r.message, r.events) for r in res[0]] == [(r.outcome, r.message, r.events) for r in res[1]]
    assert {r.outcome for r in res[0]} == {"expression-error"}
    assert {r.message for r in res[0]} == {"division by zero (`/` at b.bp:4:35)"}


REQUEST_GUARD = """event Tap(x: int 0..3)
scenario Ask { loop { request Tap as t if 3 / t.x > 1 } }
"""


def test_a_request_guard_that_fails_for_a_member_fails_on_entering_the_sync_point() -> None:
    program = check_source(REQUEST_GUARD, "r.bp")
    rep = check_program(program)
    (v,) = rep.violations
    assert v["kind"] == "expression-error" and "r.bp:2:43" in v["message"] and not v["possibly_spurious"]
    plan = plan_of(program)
    res = []
    for engine in ("scalar", "batch"):
        opts = RunOptions(episodes=3, seed=0, batch=3, engine=engine)
        res.append([(r.outcome, r.message, r.events) for r in run_episodes(plan, None, [], opts)])
    assert res[0] == res[1] == [("expression-error", "Ask: division by zero (`/` at r.bp:2:43)", 0)] * 3


def test_case_study_rules_stay_on_the_batched_engine() -> None:
    """Their partial operations (`x ** 0.9`, `exp(-k t)`) all get branches: nothing falls back."""
    root = Path(__file__).resolve().parents[1] / "rules"
    from bpc.compiler.frontend import load

    for f in sorted(root.glob("*/*.bp")):
        got = load(f)
        plan = plan_of(got[1])
        assert unchecked_partial(plan) is None, f
