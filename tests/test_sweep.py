"""`bpc sweep`: the same table bytes for 1 and 2 local workers and for Ray, the configurations that fail
`bpc check` reported and not run, each run a `bpc run` folder, resume after a kill, tampered folders
refused, bad `--grid` options refused (docs/sweep.md)."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from bpc.cli import main

ROOT = Path(__file__).resolve().parent.parent
WALK = ROOT / "tests" / "cases" / "sweep" / "walk.bp"
GOLDEN = ROOT / "tests" / "golden" / "sweep" / "walk.csv"
GRID = ["--grid", "N=3:5:1", "--grid", "CAP=4,6"]       # 2 of the 6 configurations deadlock


def sweep(out: Path, *extra: str) -> int:
    return main(["sweep", str(WALK), *GRID, "--episodes", "6", "--seed", "3", "--out", str(out), "-q", *extra])


def bpc(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bpc", *argv], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})}, cwd=ROOT)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "one"
    assert sweep(out, "--workers", "1") == 1        # exit 1: some configurations fail their check
    return out


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[None]:
    ray = pytest.importorskip("ray")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    if started:
        ray.shutdown()


def test_the_table_is_the_golden_one_and_failing_configurations_are_not_run(reference: Path) -> None:
    table = (reference / "sweep.csv").read_bytes()
    assert table == GOLDEN.read_bytes(), "regenerate: cp OUT/sweep.csv tests/golden/sweep/walk.csv after review"
    rows = list(csv.DictReader(io.StringIO(table.decode())))
    assert len(rows) == 6 and sum(r["check"] == "deadlock" for r in rows) == 2
    for r in rows:
        failing = r["check"] != "ok"
        assert (r["episodes"], r["run"]) == (("0", "") if failing else ("6", r["run"]))
        assert failing or (reference / r["run"] / "episodes.csv").is_file()
        if r["N"] == "4":       # the verdict is bpc check's: N=4 deadlocks with CAP=4, not with CAP=6
            code = main(["check", str(WALK), "--set", "N=4", "--set", f"CAP={r['CAP']}", "-q"])
            assert code == (1 if failing else 0)
    assert (reference / "sweep.parquet").is_file()
    assert (reference / "figures" / "pareto.png").is_file()
    assert (reference / "figures" / "heatmap-rate.terminal.png").is_file()


def test_two_workers_and_ray_give_the_same_bytes(reference: Path, tmp_path: Path, ray_cluster: None) -> None:
    assert sweep(tmp_path / "two", "--workers", "2") == 1
    assert (tmp_path / "two" / "sweep.csv").read_bytes() == (reference / "sweep.csv").read_bytes()
    assert sweep(tmp_path / "ray", "--ray", "auto") == 1
    assert (tmp_path / "ray" / "sweep.csv").read_bytes() == (reference / "sweep.csv").read_bytes()


def test_a_run_folder_is_the_bpc_run_folder_of_the_same_options(reference: Path, tmp_path: Path) -> None:
    assert main(["run", str(WALK), "--set", "N=5", "--set", "CAP=6", "--episodes", "6", "--seed", "3",
                 "--out", str(tmp_path / "run"), "-q"]) == 0
    for name in ("episodes.csv", "summary.json", "manifest.jsonl"):
        assert (reference / "runs" / "N=5,CAP=6" / "model" / name).read_bytes() == (tmp_path / "run" / name).read_bytes()


def test_resume_after_a_kill_finishes_the_same_table(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    argv = ["sweep", str(WALK), *GRID, "--episodes", "6", "--seed", "3", "--out", str(out), "-q", "--workers", "2"]
    killed = bpc(*argv, "--no-figures", env={"BPC_RUN_FAULT": "kill:6"})     # SIGKILL halfway through a run folder's 6th write
    assert killed.returncode == -9
    assert not (out / "sweep.csv").exists()
    resumed = bpc(*argv, "--resume", "--no-figures")
    assert resumed.returncode == 1, resumed.stderr
    assert (out / "sweep.csv").read_bytes() == (reference / "sweep.csv").read_bytes()
    # a run whose last episode's manifest line is lost runs again; the other runs are verified and kept
    man = out / "runs" / "N=4,CAP=6" / "model" / "manifest.jsonl"
    man.write_bytes(b"".join(man.read_bytes().splitlines(keepends=True)[:-1]))
    (out / "sweep.csv").unlink()
    again = bpc(*[a for a in argv if a != "-q"], "--resume", "--no-figures")
    assert again.returncode == 1, again.stderr
    assert "3 finished runs verified and kept (--resume)" in again.stderr
    assert (out / "sweep.csv").read_bytes() == (reference / "sweep.csv").read_bytes()


def test_a_dead_worker_s_configuration_runs_again(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "dead"
    # task 4: the 5th check; it kills its worker on the first attempt (runtime/sweep/work.py's hook)
    res = bpc("sweep", str(WALK), *GRID, "--episodes", "6", "--seed", "3", "--out", str(out), "--workers", "2",
              "--no-figures", env={"BPC_SWEEP_FAULT": "die:4"})
    assert res.returncode == 1, res.stderr
    assert "a worker process died; running again:" in res.stderr
    assert (out / "sweep.csv").read_bytes() == (reference / "sweep.csv").read_bytes()


def test_a_tampered_folder_is_refused(reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "tampered"
    shutil.copytree(reference, out)
    rows = out / "runs" / "N=3,CAP=4" / "model" / "episodes.csv"
    rows.write_text(rows.read_text().replace(",terminal,", ",deadlock,", 1))
    assert sweep(out, "--workers", "1", "--resume") == 2
    err = capsys.readouterr().err
    assert "N=3,CAP=4/model/episodes.csv line 2 (episode 0) is not the row this run wrote" in err
    shutil.rmtree(out)
    shutil.copytree(reference, out)
    checks = out / "checks.json"
    doc = json.loads(checks.read_text())
    key = next(k for k, v in doc["checks"].items() if v["verdict"] == "deadlock")
    doc["checks"][key]["verdict"] = "ok"                # a failing configuration made to look checked
    checks.write_text(json.dumps(doc))
    assert sweep(out, "--workers", "1", "--resume") == 2
    assert "checks.json is damaged or was edited" in capsys.readouterr().err
    assert sweep(out, "--workers", "1", "--resume", "--seed", "4") == 2     # another seed: other settings
    assert "was made with other settings (seed: the sweep has 3, now 4)" in capsys.readouterr().err


@pytest.mark.parametrize(("grid", "message"), [
    ("N", "--grid expects NAME=START:STOP:STEP or NAME=V1,V2,..., got `N`"),
    ("N=1:5", "--grid N=1:5: a range has three parts, START:STOP:STEP"),
    ("N=1:5:0", "--grid N=1:5:0: the step must be positive, got 0"),
    ("N=5:1:1", "--grid N=5:1:1: the range is empty (stop 1 is below start 5)"),
    ("N=1,x", "--grid N=1,x: value `x` is not a number"),
    ("N=1,,2", "--grid N=1,,2: an empty value in the list"),
    ("N=2,2.0", "--grid N=2,2.0: the value 2.0 is given twice"),
    ("N=0:1e9:1", "--grid N=0:1e9:1: 1,000,000,001 values; at most 100,000 configurations"),
])
def test_a_bad_grid_is_exit_2_with_its_reason(grid: str, message: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", str(WALK), "--grid", grid, "--out", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "help:" in err
    assert not (tmp_path / "o").exists()            # refused before anything was written


def test_a_value_the_program_refuses_is_its_diagnostic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", str(WALK), "--grid", "N=true,false", "--out", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "walk.bp:4:7" in err and "constant `N` is a number" in err and "help:" in err
    assert main(["sweep", str(WALK), "--grid", "M=1,2", "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "this program has no constant `M`" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _without(text: str, column: str) -> list[list[str]]:
    rows = list(csv.reader(io.StringIO(text)))
    j = rows[0].index(column)
    return [r[:j] + r[j + 1:] for r in rows]


def test_the_turtlebot_experiment_on_ray_writes_the_same_files(tmp_path: Path, ray_cluster: None) -> None:
    from bpc.casestudies.turtlebot.experiment import run_experiment, runtime_runner
    from bpc.runtime.sweep.backend import RayBackend

    kw = {"models_dir": ROOT / "models" / "turtlebot", "rules_dir": ROOT / "rules" / "turtlebot", "episodes": 2,
          "step_limit": 40, "only": ["agent-00", "agent-19"]}
    run_experiment(tmp_path / "local", runtime_runner(), **kw)      # type: ignore[arg-type]
    backend = RayBackend("auto")
    run_experiment(tmp_path / "ray", runtime_runner(), backend=backend, **kw)      # type: ignore[arg-type]
    backend.close()
    a, b = tmp_path / "local", tmp_path / "ray"
    assert _without((a / "results.csv").read_text(), "seconds") == _without((b / "results.csv").read_text(), "seconds")
    for name in ("report.md", "collisions.png", "solved.png", "steps.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_the_aurora_experiment_on_ray_writes_the_same_files(tmp_path: Path, ray_cluster: None) -> None:
    import dataclasses

    from bpc.casestudies.aurora.experiment import make_setup, run_experiment
    from bpc.runtime.sweep.backend import RayBackend

    rules = ROOT / "rules" / "aurora"
    setup = dataclasses.replace(make_setup(rules, quick=True, links=1), mis=120, link_mis=60)
    run_experiment(tmp_path / "local", setup, rules_dir=rules)
    backend = RayBackend("auto")
    run_experiment(tmp_path / "ray", setup, rules_dir=rules, backend=backend)
    backend.close()
    a, b = tmp_path / "local", tmp_path / "ray"
    for name in ("rates.csv", "competition.csv", "policies.csv", "links.csv", "rates.png", "competition.png",
                 "policies.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert _without((a / "summary.csv").read_text(), "wall_s") == _without((b / "summary.csv").read_text(), "wall_s")

    def timeless(p: Path) -> list[str]:
        return [line for line in p.read_text().splitlines() if not line.startswith("- wall time")]
    assert timeless(a / "report.md") == timeless(b / "report.md")


def test_models_sweep_each_model_file_and_name_it_by_its_digest(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import hashlib

    guarded = ROOT / "rules" / "turtlebot" / "guarded.bp"
    pattern = str(ROOT / "models" / "turtlebot" / "agent-1[05].pt")
    argv = ["sweep", str(guarded), "--grid", "THRESHOLD=0.1,0.3", "--models", pattern, "--episodes", "2",
            "--env-opt", "step_limit=30", "--workers", "2", "--no-figures", "-q"]
    assert main([*argv, "--out", str(tmp_path / "s")]) == 0
    rows = list(csv.DictReader(io.StringIO((tmp_path / "s" / "sweep.csv").read_text())))
    models = sorted(str(p) for p in (ROOT / "models" / "turtlebot").glob("agent-1[05].pt"))
    assert [(r["THRESHOLD"], r["model"]) for r in rows] == [(t, m) for t in ("0.1", "0.3") for m in models]
    for r in rows:
        assert r["model_sha256"] == hashlib.sha256(Path(r["model"]).read_bytes()).hexdigest()[:12]
        assert r["check"] == "ok" and r["episodes"] == "2" and any(k.startswith("rate.") and v for k, v in r.items())
    assert main(["run", str(guarded), "--set", "THRESHOLD=0.3", "--model", models[1], "--episodes", "2",
                 "--env-opt", "step_limit=30", "--out", str(tmp_path / "run"), "-q"]) == 0
    assert (tmp_path / "s" / rows[3]["run"] / "episodes.csv").read_bytes() == \
        (tmp_path / "run" / "episodes.csv").read_bytes()
    capsys.readouterr()
    assert main([*argv[:6], "--models", str(tmp_path / "none-*.pt"), "--out", str(tmp_path / "t")]) == 2
    assert "no file matches" in capsys.readouterr().err
