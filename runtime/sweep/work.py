"""What a sweep's worker does: check one configuration, or run one configuration with one model.

Both are plain functions of a small frozen record, so a local process pool and Ray send the same
thing (the record, pickled: a file path, `--set` texts, options; never a plan or a model) and get
the same thing back (verdict words, or CSV rows as text).  The worker reads the program and the
model from its own disk and returns their sha256; the driver refuses results whose digests differ
from the files it read (a cluster machine with another checkout), so a table never mixes programs.

The check is :func:`bpc.verify.report.run_check`, the body of `bpc check` (its verdict words are those
of `bpc check --models`); the run is :func:`bpc.runtime.cli_run.prepare_run` and
:func:`bpc.runtime.runner.run_episodes`, the path of `bpc run`, so a sweep's run folder holds the
bytes `bpc run --out` would write.

Test hook (harmless; unset in normal use): ``BPC_SWEEP_FAULT=die:K`` makes the worker that starts
task K on its first attempt SIGKILL itself, so the tests can see a dead worker's task run again.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class CheckTask:
    """Check the program with these consts (the sweep checks each configuration once, for every model)."""

    file: str
    sets: tuple[tuple[str, str], ...]     # (const, `--set` text)
    timeout: float | None = None          # --check-timeout: seconds per configuration


@dataclass(frozen=True)
class CheckVerdict:
    """What the check of one configuration decided, in the words `bpc check --models` uses."""

    exit_code: int                        # bpc check's exit code
    verdict: str                          # ok, a violation kind (kind+kind), incomplete, error
    message: str = ""                     # the first violation's or the bound's message, in short


@dataclass(frozen=True)
class RunSettings:
    """The `bpc run` options every run of a sweep shares: its environment, its bounds, its engine."""

    env: str | None = None
    env_opt: tuple[str, ...] = ()
    batch: int = 64
    max_events: int | None = None
    max_events_per_step: int | None = None
    model_timeout: float | None = None
    allow_torchscript: bool = False
    engine: str = "auto"

    def identity(self) -> dict[str, Any]:
        """What of them a sweep's results depend on (sweep.json): not the time limit, not the trust."""
        return {"env": self.env, "env_opt": list(self.env_opt), "batch": self.batch, "max_events": self.max_events,
                "max_events_per_step": self.max_events_per_step, "engine": self.engine}


@dataclass(frozen=True)
class RunTask:
    """Run one configuration with one model."""

    file: str
    sets: tuple[tuple[str, str], ...]
    model: str                            # `--model [DNN=]PATH`; "" when the program's own model is used
    episodes: int
    seed: int
    settings: RunSettings = RunSettings()


@dataclass(frozen=True)
class RunResult:
    """A run's episodes as episodes.csv rows (text), and what they depend on (for the run's manifest)."""

    columns: tuple[str, ...]
    rows: tuple[dict[str, str], ...]
    config: dict[str, Any]                # what summary.json's `config` and the manifest record
    sources: dict[str, str]               # file -> sha256 of the text the worker read
    models: dict[str, str | None]         # dnn -> sha256 of the model file the worker read
    seconds: float


def fault(key: int, attempt: int) -> None:
    """The test hook of the module docstring."""
    spec = os.environ.get("BPC_SWEEP_FAULT", "")
    mode, _, k = spec.partition(":")
    if mode == "die" and k.isdigit() and int(k) == key and attempt == 0:
        os.kill(os.getpid(), signal.SIGKILL)


def sets_of(pairs: tuple[tuple[str, str], ...]) -> dict[str, Any]:
    """`--set` values from (const, text) pairs, read as `bpc run --set` reads them."""
    from bpc.compiler.semantics import parse_sets

    return parse_sets([f"{k}={v}" for k, v in pairs])


def check_configuration(task: CheckTask) -> CheckVerdict:
    """`bpc check FILE --set ...` on this configuration, nothing printed."""
    from bpc.compiler.budget import Budget, Exhausted, memory_error
    from bpc.compiler.diagnostics import CompileError, Sources
    from bpc.compiler.frontend import load
    from bpc.verify.report import BoundHit, CheckOptions, ModelRow, incomplete_outcome, run_check

    budget = Budget(timeout=task.timeout)
    sources = Sources()
    try:
        text, checked = load(task.file, sets_of(task.sets))
    except (Exhausted, MemoryError) as exc:
        hit = exc if isinstance(exc, Exhausted) else memory_error("reading and type-checking the program", budget)
        outcome = incomplete_outcome(BoundHit(hit, {}, task.file))
    except CompileError as exc:
        return CheckVerdict(2, "error", "; ".join(d.message for d in exc.diagnostics)[:300])
    else:
        for name, src in checked.sources.items():
            sources.add(name, src)
        sources.add(task.file, text)
        outcome = run_check(checked, sources, CheckOptions(progress=False), budget)
    doc = outcome.doc
    verdict = ModelRow(task.file, outcome, "").verdict()     # the --models table's words, for one program
    message = ""
    if doc.get("violations"):
        message = str(doc["violations"][0].get("message", ""))
    elif doc.get("bound"):
        message = str(doc["bound"].get("message", ""))
    return CheckVerdict(outcome.exit_code, verdict, message[:300])


def run_configuration(task: RunTask) -> RunResult:
    """`bpc run FILE --set ... --model M --episodes N --seed S` on this configuration; the rows it would
    write to episodes.csv."""
    from .. import cli_run
    from ..runfolder import model_digests
    from ..runner import run_episodes

    t0 = time.perf_counter()
    o = task.settings
    req = cli_run.RunRequest(file=task.file, sets=sets_of(task.sets), env=o.env, env_opt=o.env_opt,
                             model=(task.model,) if task.model else (), allow_torchscript=o.allow_torchscript,
                             model_timeout=o.model_timeout, episodes=task.episodes, seed=task.seed,
                             max_events=o.max_events, max_events_per_step=o.max_events_per_step,
                             batch=o.batch, engine=o.engine, quiet=True)
    prep = cli_run.prepare_run(req)
    rows: list[dict[str, str]] = []
    run_episodes(prep.plan, prep.env, prep.models, prep.opts,
                 lambda r: rows.append({k: str(v) for k, v in cli_run.episode_row(r, prep.plan).items()}))
    return RunResult(tuple(cli_run.csv_columns(prep.plan)), tuple(rows), prep.config, prep.sources(),
                     model_digests(prep.model_files()), time.perf_counter() - t0)


def call(fn: Any, key: int, attempt: int, arg: Any) -> Any:
    """What a backend runs in its worker: the test hook, then ``fn(arg)``."""
    fault(key, attempt)
    return fn(arg)


__all__ = ["CheckTask", "CheckVerdict", "RunResult", "RunSettings", "RunTask", "call", "check_configuration", "run_configuration"]
