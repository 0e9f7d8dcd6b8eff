"""`bpc check --dnn --models GLOB` (issue 16): one program against several shipped Turtlebot agents,
one table and one JSON document of the per-model reports, the worst exit code, the answer cache
shared by model hash, and the usage errors of a pattern that names no file or no single dnn."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from test_check_dnn import HEADER, NEVER_FORWARD, OBSTACLE_AHEAD

from bpc.cli import main

ROOT = Path(__file__).resolve().parent.parent
AGENTS = ROOT / "models" / "turtlebot"


def _models(tmp_path: Path, *names: str) -> str:
    folder = tmp_path / "models"
    folder.mkdir()
    for n in names:
        (folder / f"agent-{n}.pt").symlink_to(AGENTS / f"agent-{n}.pt")
    return str(folder / "agent-*.pt")


def _run(tmp_path: Path, body: str, *argv: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    path = tmp_path / "prog.bp"
    path.write_text(HEADER.format(model=(AGENTS / "agent-10.pt").as_posix()) + body, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(path), "--dnn", "--dnn-timeout", "2", *argv])
    got = capsys.readouterr()
    return code, got.out, got.err


def test_unguarded_agents_each_show_where_they_drive_forward(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    pattern = _models(tmp_path, "00", "19")
    code, out, err = _run(tmp_path, NEVER_FORWARD, "--models", pattern, "--json", "-q", capsys=capsys)
    doc = json.loads(out)
    assert code == 1 and doc["exit_code"] == 1 and err == ""
    assert [m["dnn"]["dnns"][0]["model"] for m in doc["models"]] == [
        str(tmp_path / "models" / f"agent-{n}.pt") for n in ("00", "19")]
    shas = {m["dnn"]["dnns"][0]["sha256"] for m in doc["models"]}
    assert len(shas) == 2                               # each check used its own model
    for m in doc["models"]:                             # each entry is the single-model report
        assert m["result"] == "violation" and m["violations"][0]["kind"] == "assertion"
        assert m["violations"][0]["replay"]["reproduced"]
    code, out, err = _run(tmp_path, NEVER_FORWARD, "--models", pattern, capsys=capsys)
    assert code == 1
    rows = [ln for ln in out.splitlines() if "agent-" in ln]
    assert len(rows) == 2 and all("assertion" in r and "lidar=[" in r for r in rows)
    assert err.count("bpc: model ") == 2                # one progress line per model


def test_a_rule_that_changes_every_agents_decision_is_named(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    pattern = _models(tmp_path, "00", "10", "19")
    code, out, _ = _run(tmp_path, NEVER_FORWARD + OBSTACLE_AHEAD, "--models", pattern, "-q", capsys=capsys)
    assert code == 0
    rows = [ln.split() for ln in out.splitlines() if "agent-" in ln]
    assert len(rows) == 3 and all(r[2] == "ok" and "ObstacleAhead" in r for r in rows)


def test_identical_models_share_the_answers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "models"
    folder.mkdir()
    for n in ("a", "b"):
        shutil.copy(AGENTS / "agent-10.pt", folder / f"copy-{n}.pt")
    code, out, _ = _run(tmp_path, NEVER_FORWARD, "--models", f"Policy={folder}/copy-*.pt", "--json", "-q",
                        capsys=capsys)
    first, second = (m["dnn"]["dnns"][0] for m in json.loads(out)["models"])
    assert code == 1 and first["cached"] == 0 and second["cached"] == second["queries"] > 0


def test_a_model_that_does_not_load_is_its_row_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    pattern = _models(tmp_path, "00")
    (tmp_path / "models" / "agent-xx.pt").write_bytes(b"not a model")
    code, out, _ = _run(tmp_path, NEVER_FORWARD, "--models", pattern, "--json", "-q", capsys=capsys)
    doc = json.loads(out)
    assert code == 2 and [m["exit_code"] for m in doc["models"]] == [1, 2]
    assert doc["models"][1]["result"] == "error"


@pytest.mark.parametrize(("argv", "message"), [
    (["--models", "nothing-*.pt"], "no file matches"),
    (["--models", "Other=x-*.pt"], "has no dnn `Other`"),
    (["--models", ""], "needs a file pattern"),
    (["--models", "x-*.pt", "--sarif", "out.sarif"], "--sarif cannot be combined with --models"),
])
def test_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    code, out, _ = _run(tmp_path, NEVER_FORWARD, *argv, "--json", capsys=capsys)
    assert code == 2 and message in json.loads(out)["error"]


def test_models_needs_dnn(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "prog.bp"
    path.write_text(HEADER.format(model="m.pt") + NEVER_FORWARD, encoding="utf-8")
    assert main(["check", str(path), "--models", "x-*.pt", "--json"]) == 2
    assert "--models needs --dnn" in json.loads(capsys.readouterr().out)["error"]


def test_the_overall_query_time_stops_the_run_with_partial_rows(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """`--dnn-timeout S,TOTAL`: TOTAL seconds for every query of the run; when they are spent the model
    being checked is marked incomplete, the rest are listed as not checked, exit 3 (a program every
    model satisfies, so no violation decides the exit code)."""
    pattern = _models(tmp_path, "10", "11", "12")
    code, out, err = _run(tmp_path, NEVER_FORWARD + OBSTACLE_AHEAD, "--models", pattern, "--dnn-timeout", "2,0.000001", "--json", "-q",
                          capsys=capsys)
    doc = json.loads(out)
    assert code == doc["exit_code"] == 3
    stopped = doc["stopped"]
    assert stopped["reason"] == "dnn_total" and "--dnn-timeout S,TOTAL" in stopped["message"]
    last = doc["models"][-1]
    assert last["result"] == "incomplete" and last["stats"]["dnn"]["dnns"][0]["queries"] > 0
    assert len(doc["models"]) + len(stopped["not_checked"]) == 3
    code, out, err = _run(tmp_path, NEVER_FORWARD + OBSTACLE_AHEAD, "--models", pattern, "--dnn-timeout", "2,0.000001", capsys=capsys)
    rows = [ln for ln in out.splitlines() if ln.startswith("  agent-")]
    assert code == 3 and "incomplete (dnn_total)" in rows[-1] and "stopped:" in out and "marked incomplete" in out
    assert rows[-1].split()[-1] == "?"                 # no dead-rule report for a check that did not finish
    assert "help: raise TOTAL" in out and "s per query" in err       # progress lines of the queries


def test_sigint_prints_the_models_done_and_marks_the_one_interrupted(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    from bpc.verify.nn.solve import Solver

    pattern = _models(tmp_path, "00", "01", "02")
    real = Solver.decide_any
    seen: set[str] = set()

    def interrupt_on_the_second_model(self: Solver, *a: object, **k: object) -> object:
        seen.add(self.net.sha256)
        if len(seen) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(Solver, "decide_any", interrupt_on_the_second_model)
    code, out, _ = _run(tmp_path, NEVER_FORWARD, "--models", pattern, "--json", "-q", capsys=capsys)
    doc = json.loads(out)
    assert code == doc["exit_code"] == 1          # the first model's violation was decided: the worst code
    assert [m["result"] for m in doc["models"]] == ["violation", "incomplete"]
    assert doc["stopped"]["reason"] == "interrupted" and len(doc["stopped"]["not_checked"]) == 1


def test_dnn_timeout_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("x", "1,-3", ",", "0"):
        code, out, _ = _run(tmp_path, NEVER_FORWARD, "--dnn-timeout", bad, "--json", capsys=capsys)
        assert code == 2 and "--dnn-timeout" in json.loads(out)["error"]
    code, out, _ = _run(tmp_path, NEVER_FORWARD + OBSTACLE_AHEAD, "--dnn-timeout", ",0.000001", "--json", "-q",
                        capsys=capsys)
    doc = json.loads(out)
    assert code == 3 and doc["bound"]["reason"] == "dnn_total" and doc["stats"]["dnn"]["dnns"][0]["queries"] >= 1


def test_a_check_network_binding_needs_no_dnn_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pattern = _models(tmp_path, "00")
    path = tmp_path / "bound.bp"
    path.write_text(HEADER.format(model=(AGENTS / "agent-10.pt").as_posix()).replace(
        "  select sample\n", "  select sample\n  check network\n") + NEVER_FORWARD, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(path), "--models", pattern, "--dnn-timeout", "2", "--json", "-q"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 1 and doc["models"][0]["dnn"]["dnns"][0]["used"]
    assert doc["models"][0]["violations"][0]["kind"] == "assertion"
