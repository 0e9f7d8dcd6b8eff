"""The body of `bpc sweep FILE.bp` (its options: bpc/commands/sweep.py): check every configuration,
run the ones that pass with every model, and write one table and its figures.

The order of work: the grid and the models are read; the program is read with each swept value on
its own (so a value the const cannot take is the front end's error, exit 2, before any work); the
folder is claimed (sweep.json, or verified on --resume); every configuration is checked once (the
check does not depend on the model; verdicts kept in checks.json by program digest); every
configuration that passed runs with every model, each run's episodes written to its own `bpc run`
folder by this process as the run comes back; then sweep.csv, sweep.parquet and the figures.

Seeds: every run uses ``--seed`` (episode j: seed + j), whatever its configuration and model, so the
cells of the table differ by their configuration and not by the luck of their draws (common random
numbers); ``--independent-seeds`` gives each run its own seed, derived from --seed, the
configuration and the model (a digest, never the order of the work).  Either way a run's seed is
fixed before any task is sent, which is why the table is the same whatever the backend and the
number of workers.

Exit codes: 0 every configuration passed its check and every episode ended normally; 1 some
configuration failed its check or some episode failed (a violation, a deadlock, ...: as `bpc run`);
2 usage or input error (bad --grid, a value the program refuses, a locked or tampered folder);
3 a task's workers died too often (the finished runs are kept: --resume continues).
"""

from __future__ import annotations

import glob
import hashlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bpc.compiler.errors import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, EXIT_VIOLATION, UsageError
from bpc.compiler.safeio import printable

from .backend import Task, make_backend
from .grid import Axis, configurations, parse_grid
from .work import (
    CheckTask,
    CheckVerdict,
    RunResult,
    RunSettings,
    RunTask,
    check_configuration,
    run_configuration,
)


@dataclass(frozen=True)
class SweepRequest:
    """`bpc sweep`'s command line, read (bpc/commands/sweep.py makes it)."""

    file: str
    out: str
    grid: tuple[str, ...] = ()             # `--grid` as given
    models: str | None = None              # `--models [DNN=]GLOB`
    episodes: int = 100
    seed: int = 0
    independent_seeds: bool = False
    run: RunSettings = RunSettings()       # `bpc run`'s options, for every run
    check_timeout: float | None = None
    pareto: str | None = None
    figures: bool = True
    resume: bool = False
    workers: int | None = None
    ray: str | None = None
    quiet: bool = False


@dataclass(frozen=True)
class Config:
    """One configuration: the swept consts' values, its program digest, its folder name."""

    consts: tuple[tuple[str, str], ...]
    digest: str
    name: str


def _stderr(quiet: bool, bar: Any = None) -> Any:
    def log(msg: str) -> None:
        if quiet:
            return
        text = f"bpc sweep: {msg}"
        if bar is not None:
            bar.write(text, file=sys.stderr)
        else:
            sys.stderr.write(text + "\n")
    return log


def _bar(total: int, desc: str, quiet: bool) -> Any:
    """tqdm on stderr (its ETA), or nothing with -q or without tqdm."""
    if quiet or total == 0:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, unit="run" if desc == "run" else "config", file=sys.stderr,
                mininterval=0.5 if sys.stderr.isatty() else 10.0, dynamic_ncols=True)


def _model_files(req: SweepRequest, dnns: Sequence[str]) -> tuple[str, list[tuple[str, str]]]:
    """The dnn whose model is swept and each (model path, its sha256); [] without --models."""
    from ..dnn import resolve_model_path
    from ..runfolder import file_sha256

    if req.models is None:
        return "", []
    name, sep, pattern = req.models.partition("=")
    if not (sep and name in dnns):            # `DNN=GLOB`, or a glob alone for the program's one dnn
        if len(dnns) != 1:
            raise UsageError(f"--models {req.models}: the program has {len(dnns)} dnns, so which model to replace "
                             "is not clear", help="name the dnn: --models DNN=GLOB" if dnns else "drop --models")
        name, pattern = dnns[0], req.models
    dnn = name
    paths = sorted(glob.glob(pattern))
    if not paths:
        raise UsageError(f"--models {req.models}: no file matches {pattern!r}",
                         help="quote the pattern so the shell leaves it to bpc, e.g. 'models/turtlebot/agent-*.pt'")
    out = []
    for p in paths:
        try:
            out.append((p, file_sha256(resolve_model_path(p, req.file))))
        except OSError as exc:
            raise UsageError(f"--models: cannot read {printable(p)}: {exc.strerror}") from None
    return dnn, out


def _front_end(req: SweepRequest, axes: Sequence[Axis]) -> Any:
    """The program as written, then with each swept value on its own: a value the program refuses is its
    diagnostic (exit 2) now, not a row of errors later."""
    from bpc.compiler.diagnostics import CompileError
    from bpc.compiler.frontend import load

    from ..cli_run import _render
    from .work import sets_of

    try:
        _text, checked = load(req.file, {})
        for a in axes:
            for v in a.values:
                load(req.file, sets_of(((a.name, v),)))
    except CompileError as exc:
        _render(exc.diagnostics, exc.sources)
        return None
    return checked


def _seed(req: SweepRequest, consts: tuple[tuple[str, str], ...], model: str) -> int:
    if not req.independent_seeds:
        return req.seed
    h = hashlib.sha256(json.dumps([req.seed, list(consts), model]).encode()).hexdigest()
    return int(h[:8], 16) % (2 ** 31)


def sweep_command(req: SweepRequest) -> int:
    """The body of `bpc sweep`; returns the exit code (usage and folder errors are raised)."""
    from ..runfolder import FolderError, FolderLock, prepare_folder, text_sha256

    axes = parse_grid(req.grid)
    if req.pareto is not None:
        from .figures import parse_pareto

        parse_pareto(req.pareto)
    if req.episodes < 1 or req.seed < 0:
        raise UsageError("--episodes must be at least 1 and --seed must not be negative")
    checked = _front_end(req, axes)
    if checked is None:
        return EXIT_INPUT
    sources = {f: text_sha256(t) for f, t in checked.sources.items()}
    dnn, models = _model_files(req, [d.decl.name for d in checked.dnns])
    # imported once by the local fork server, so each worker starts with them (z3: every check needs it)
    engines = ["bpc.verify.report", "bpc.runtime.cli_run", "bpc.runtime.batch", "z3"]
    out = Path(req.out)
    if req.resume and not out.is_dir():
        raise FolderError(f"--resume: {printable(req.out)} has no sweep to continue (there is no such folder); "
                          "run without --resume to start one")
    backend = make_backend(req.ray, req.workers, engines + (["torch"] if checked.dnns else []))
    try:
        prepare_folder(out)
        lock = FolderLock(out)
    except BaseException:
        backend.close()
        raise
    try:
        return _sweep(req, axes, sources, dnn, models, backend, out)
    except KeyboardInterrupt:
        sys.stderr.write(f"bpc sweep: interrupted; the finished runs are kept: continue with --resume --out "
                         f"{printable(req.out)}\n")
        return EXIT_INTERRUPTED
    finally:
        backend.close()
        lock.release()


def _identity(req: SweepRequest, axes: Sequence[Axis], sources: dict[str, str], dnn: str,
              models: Sequence[tuple[str, str]]) -> dict[str, Any]:
    return {"file": req.file, "sources": dict(sorted(sources.items())),
            "grid": [[a.name, list(a.values)] for a in axes], "dnn": dnn, "models": [list(m) for m in models],
            "episodes": req.episodes, "seed": req.seed, "independent_seeds": req.independent_seeds,
            **req.run.identity(),
            "check_timeout": req.check_timeout}


def _sweep(req: SweepRequest, axes: Sequence[Axis], sources: dict[str, str], dnn: str,
           models: Sequence[tuple[str, str]], backend: Any, out: Path) -> int:
    from . import folder as sf
    from .table import Cell, build, write_csv, write_parquet

    t0 = time.perf_counter()
    identity = _identity(req, axes, sources, dnn, models)
    if req.resume:
        sf.verify_identity(out, identity)
        checks = sf.read_checks(out)
    else:
        sf.write_identity(out, identity)
        checks = {}
    log = _stderr(req.quiet)
    src_key = json.dumps(sorted(sources.items()))
    configs = []
    for consts in configurations(axes):
        canon = json.dumps([src_key, [[k, str(_canon_value(v))] for k, v in consts]])
        name = ",".join(f"{k}={v}" for k, v in consts) or "program"
        configs.append(Config(consts, hashlib.sha256(canon.encode()).hexdigest()[:32], sf.slug(name)))
    mode = _n(backend.workers, "Ray CPU" if backend.name == "ray" else "local worker")
    log(f"{_n(len(configs), 'configuration')} x {_n(max(len(models), 1), 'model')}, "
        f"{_n(req.episodes, 'episode')} each, on {mode}")

    # 1. every configuration checked once, the verdict kept by program digest
    todo = [c for c in dict.fromkeys(c.digest for c in configs) if c not in checks]
    by_digest = {c.digest: c for c in configs}
    tasks = [Task(check_configuration, CheckTask(req.file, by_digest[d].consts, req.check_timeout),
                  f"check {by_digest[d].name}") for d in todo]
    bar = _bar(len(tasks), "check", req.quiet)
    log = _stderr(req.quiet, bar)
    last = time.monotonic()
    for k, verdict in backend.run(tasks, log):
        assert isinstance(verdict, CheckVerdict)
        checks[todo[k]] = {"exit_code": verdict.exit_code, "verdict": verdict.verdict, "message": verdict.message}
        if bar is not None:
            bar.update(1)
        if time.monotonic() - last >= 5.0:
            sf.write_checks(out, checks)
            last = time.monotonic()
    sf.write_checks(out, checks)
    if bar is not None:
        bar.close()
    failing = [c for c in configs if checks[c.digest]["verdict"] != "ok"]
    log = _stderr(req.quiet)
    if failing:
        log(f"{len(failing)} of {len(configs)} configurations failed bpc check and are not run, e.g. "
            f"{printable(failing[0].name)}: {printable(checks[failing[0].digest]['verdict'])}")

    # 2. every configuration that passed, with every model; finished runs kept on --resume
    model_list = list(models) or [("", "")]
    cells: list[Cell | None] = []
    jobs: list[tuple[int, RunTask, Path, str, str]] = []      # (cell, task, folder, model, its sha256)
    for c in configs:
        v = checks[c.digest]
        for j, (m, sha) in enumerate(model_list):
            seed = _seed(req, c.consts, m)
            rel = f"{sf.RUNS}/{c.name}/{j:03d}-{sf.slug(Path(m).stem)}" if m else f"{sf.RUNS}/{c.name}/model"
            if v["verdict"] != "ok":
                cells.append(Cell(c.consts, m, sha, v["verdict"], v["message"], seed, ""))
                continue
            rows: list[dict[str, str]] = []
            expect = {"file": req.file, "sets": {k: str(_canon_value(x)) for k, x in sorted(c.consts)},
                      "seed": seed, "trace": False}
            if req.resume and sf.read_run(out / rel, expect, sources, sha or None, req.episodes, rows.append):
                cells.append(Cell(c.consts, m, sha or _model_sha(out / rel), "ok", "", seed, rel, tuple(rows)))
                continue
            cells.append(None)
            task = RunTask(req.file, c.consts, f"{dnn}={m}" if m and dnn else m, req.episodes, seed, req.run)
            jobs.append((len(cells) - 1, task, out / rel, m, sha))
    kept = sum(1 for c in cells if c is not None and c.run)
    if kept:
        log(f"{kept} finished runs verified and kept (--resume)")
    bar = _bar(len(jobs), "run", req.quiet)
    log = _stderr(req.quiet, bar)
    tasks = [Task(run_configuration, t, f"{t.model or 'model'} with {','.join(f'{k}={v}' for k, v in t.sets)}")
             for _, t, _, _, _ in jobs]
    for k, result in backend.run(tasks, log):
        assert isinstance(result, RunResult)
        slot, task, path, m, sha = jobs[k]
        _accept(result, sources, sha, task)
        _write_run(path, result, req.episodes)
        cells[slot] = Cell(task.sets, m, sha or next(iter(result.models.values()), None) or "", "ok", "",
                           task.seed, str(path.relative_to(out)), result.rows)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    log = _stderr(req.quiet)

    # 3. the table and the figures, from the verified and the new runs, in grid order
    done = [c for c in cells if c is not None]
    table = build([a.name for a in axes], done)
    write_csv(out / "sweep.csv", table)
    parquet = write_parquet(out / "sweep.parquet", table)
    from .figures import figures

    figs = figures(out / "figures", table, req.pareto, log) if req.figures else []
    failed_runs = sum(1 for c in done if any(r["outcome"] in _failed() or int(r["violations"]) for r in c.rows))
    if not req.quiet:
        print(f"{printable(req.file)}: {_n(len(configs), 'configuration')} x {_n(len(model_list), 'model')}: "
              f"{len(configs) - len(failing)} passed bpc check, {len(jobs)} runs now, {kept} kept; "
              f"{time.perf_counter() - t0:.1f} s")
        print(f"wrote {printable(str(out / 'sweep.csv'))} ({len(table.rows)} rows)"
              + (", sweep.parquet" if parquet else "") + (f" and {len(figs)} figures in "
                                                         f"{printable(str(out / 'figures'))}" if figs else ""))
    return EXIT_VIOLATION if failing or failed_runs else EXIT_OK


def _n(k: int, what: str) -> str:
    return f"{k} {what}{'' if k == 1 else 's'}"


def _failed() -> frozenset[str]:
    from ..executor import VIOLATION_OUTCOMES

    return frozenset(VIOLATION_OUTCOMES)


def _canon_value(text: str) -> Any:
    from bpc.compiler.semantics import parse_override

    return parse_override(text)


def _model_sha(folder: Path) -> str:
    """The model digest a kept run's manifest recorded (the program's own model: no --models)."""
    from ..runfolder import MANIFEST

    with open(folder / MANIFEST, "rb") as fh:
        models = json.loads(fh.readline()).get("models", {})
    return next((v for v in models.values() if isinstance(v, str)), "")


def _accept(result: RunResult, sources: dict[str, str], sha: str, task: RunTask) -> None:
    """A worker's run must come from the files this machine read (a cluster machine may hold others)."""
    if dict(result.sources) != sources:
        raise UsageError(f"a worker read another version of {printable(task.file)} (or of its imports) than this "
                         "machine: its sha256 differs",
                         help="every machine of the cluster needs the same program and model files at the same "
                         "paths (docs/sweep.md)")
    if sha and sha not in result.models.values():
        raise UsageError(f"a worker read another model file {printable(task.model)} than this machine: its "
                         "sha256 differs", help="every machine of the cluster needs the same model files at the "
                         "same paths (docs/sweep.md)")


def _write_run(path: Path, result: RunResult, episodes: int) -> None:
    """The run's `bpc run --out` folder, written here (workers write nothing): rows, manifest, summary."""
    from ..cli_run import RunWriter

    writer = RunWriter(path, None, result.config, episodes, False, sources=result.sources, models=result.models,
                       columns=result.columns)
    try:
        for row in result.rows:
            writer.write_row(row)
        writer.finish()
    finally:
        writer.close()


__all__ = ["SweepRequest", "sweep_command"]
