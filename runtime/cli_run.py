"""The body of `bpc run FILE.bp` (its options: bpc/commands/run.py): execute a program against an
environment and its DNNs, and report what the rules did.

Without input events the program runs on its own, like BPpy's ``BProgram.run()``: one episode prints
every triggered event, then how it ended (terminated, deadlock, ``--max-events``).  With input events
it needs an environment (``--env NAME``, default: the program's ``environment`` declaration) and runs
``--episodes`` episodes, batched.

Files in ``--out DIR``, each brought up to date as every episode ends (in episode order):
``episodes.csv`` (one row per episode), ``summary.json`` (the totals and the run's configuration),
``trace.jsonl`` (with ``--trace``: one line per triggered event, with its payload, the DNN's own
choice and which rules changed it), ``manifest.jsonl`` (what the results depend on and a digest per
episode) and ``.lock`` (held while a run writes the folder); :mod:`.runfolder` says what a folder is.
``--resume`` verifies the folder and continues an interrupted run in it.  Nothing in them depends
on time, so the same command gives the same bytes.

Exit codes: 0 every episode ended normally; 1 some episode deadlocked, produced a blocked
modification, got NaN or an output outside its declared domain from a model (``model-error``),
stalled (``stall``), livelocked (``livelock``: ``--max-events-per-step`` events without an
environment step), assigned a local outside its domain (``range``), failed an assertion or hit an
expression error;
2 usage or input error (bad .bp file, bad model file, unknown environment, an --out folder that is
locked, cannot be written or does not verify on --resume).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bpc.compiler.errors import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, EXIT_VIOLATION, UsageError
from bpc.compiler.safeio import printable

if TYPE_CHECKING:
    from bpc.compiler.types import Value

# --batch bound: every row of a batch is allocated when the batch starts (state, payloads, the model's
# input), and the model's forward gains nothing per row beyond a few thousand rows
MAX_BATCH = 65_536
CSV_BASE = ["episode", "seed", "outcome", "events", "env_steps", "reward", "overrides", "violations"]


@dataclass(frozen=True)
class RunRequest:
    """`bpc run`'s command line, read (bpc/commands/run.py makes it): what :func:`run_command` runs on.

    Values are as given; the defaults that depend on the program (episodes, the event bounds) and the
    checks of their ranges are the body's, so a bad program is reported before a bad number."""

    file: str
    sets: Mapping[str, Value] = field(default_factory=dict)     # `--set`, parsed
    env: str | None = None                 # None: the program's `environment`
    env_opt: tuple[str, ...] = ()          # `--env-opt KEY=VALUE`, as given
    model: tuple[str, ...] = ()            # `--model [DNN=]PATH`, as given
    allow_torchscript: bool = False
    model_timeout: float | None = None     # None: DEFAULT_MODEL_TIMEOUT
    episodes: int | None = None            # None: 1 standalone, 100 with an environment
    seed: int = 0
    out: str | None = None
    trace: bool = False
    max_events: int | None = None
    max_events_per_step: int | None = None
    resume: bool = False
    batch: int = 64
    engine: str = "auto"                   # auto, scalar or batch
    quiet: bool = False


def _probe_env(env: Any, plan: Any, options: dict[str, str]) -> None:
    """Build the environment once before the run, so that a bad option value is a usage error."""
    try:
        if env.vec is not None:
            env.vec(plan.program, 1, options)
        else:
            env.single(plan.program, options)
    except (ValueError, TypeError, KeyError) as exc:
        opts = ", ".join(f"{k}={v}" for k, v in options.items())
        raise UsageError(f"the environment `{env.name}` cannot run this program"
                         f"{f' with {opts}' if opts else ''}: {exc}") from None


def _kv(items: Sequence[str], what: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"{what} expects KEY=VALUE, got `{item}`")
        k, _, v = item.partition("=")
        out[k.strip()] = v.strip()
    return out


def _render(diags: Any, files: Mapping[str, str]) -> None:
    from bpc.compiler.diagnostics import Sources, render_all

    sources = Sources()
    for name, src in files.items():
        sources.add(name, src)
    sys.stderr.write(render_all(sorted(diags, key=lambda d: (d.span.file, d.span.line, d.span.column)), sources)
                     + "\n")


def run_command(req: RunRequest) -> int:
    """The body of `bpc run`; returns the exit code (its usage and folder errors are raised)."""
    import gc

    was = gc.isenabled()
    gc.disable()            # building a large program makes millions of objects: see compiler/gcpause.py
    try:
        return _run(req, gc_was_enabled=was)
    finally:
        if was:
            gc.enable()


def room(exc: Exception) -> str:
    """What to do about a write error: a full disk or a size limit wants room, anything else a fix."""
    full = any(code in str(exc) for code in ("ENOSPC", "EFBIG", "EDQUOT"))
    return "make room" if full else "fix that"


@dataclass(frozen=True)
class Prepared:
    """A `bpc run` command line made ready to run: the program compiled, its environment found and probed,
    its models loaded, the options and the configuration that summary.json and the manifest record.

    `bpc sweep` prepares each of its runs with the same call (:func:`prepare_run`), so a sweep's run is
    the `bpc run` of the same options: same defaults, same refusals, same bytes."""

    text: str                          # the program's text (its digest is config["sha256"])
    checked: Any                       # the checked program (``checked.sources``: every file read)
    plan: Any
    env: Any                           # the environment's EnvEntry; None standalone
    models: list[Any]
    opts: Any                          # the RunOptions
    config: dict[str, Any]
    model_args: dict[str, str]         # dnn -> model path given with --model
    standalone: bool
    episodes: int

    def sources(self) -> dict[str, str]:
        """sha256 of every file the front end read (the manifest's ``sources``)."""
        from .runfolder import text_sha256

        return {f: text_sha256(t) for f, t in self.checked.sources.items()}

    def model_files(self) -> dict[str, Path | None]:
        """Each dnn's model file (for its digest in the manifest)."""
        return {d.name: _model_path(self.model_args.get(d.name, d.model), self.plan) for d in self.plan.dnns}


def prepare_run(req: RunRequest) -> Prepared:
    """Everything `bpc run` does before its first episode; a program with errors raises its CompileError
    (the caller renders it), anything else wrong a :class:`UsageError`."""
    from .compile import compile_program
    from .dnn import DEFAULT_MODEL_TIMEOUT, ModelError
    from .env import EnvNotFound, get_env
    from .executor import DEFAULT_MAX_EVENTS_PER_STEP
    from .plan import PlanError
    from .runner import RunOptions, choose_engine, load_models

    sets = req.sets
    try:
        compiled = compile_program(req.file, sets)
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    text, checked, plan = compiled.text, compiled.checked, compiled.plan
    standalone = not plan.inputs
    env_name = req.env or plan.program.environment
    env = None
    if not standalone:
        if env_name is None:
            raise UsageError(f"{req.file} has input events ({', '.join(plan.inputs)}) but no environment: "
                             "give one with --env NAME (e.g. --env random)")
        try:
            env = get_env(env_name)
        except EnvNotFound as exc:
            raise UsageError(str(exc)) from None
    elif req.env and not req.quiet:
        sys.stderr.write(f"bpc run: note: {req.file} has no input events; --env {req.env} is not used\n")
    if req.trace and not req.out:
        raise UsageError("--trace writes trace.jsonl into the --out folder: give --out DIR")
    model_args = _models(req.model, plan)
    # torch's threads are set where torch runs: a dnn, a --model, or an environment whose module loaded
    # it (get_env above imported it); a pure program, or one fed by `random`, never loads torch (~1 s)
    if plan.dnns or model_args or "torch" in sys.modules:
        _torch_threads()
    try:
        timeout = DEFAULT_MODEL_TIMEOUT if req.model_timeout is None else req.model_timeout
        if not timeout >= 0 or timeout == float("inf"):
            raise UsageError(f"--model-timeout must be a number of seconds, 0 for no limit; got {timeout:g}")
        models = load_models(plan, model_args, allow_torchscript=req.allow_torchscript, model_timeout=timeout)
    except ModelError as exc:
        raise UsageError(str(exc)) from None
    episodes = req.episodes if req.episodes is not None else (1 if standalone else 100)
    if episodes < 0 or req.seed < 0 or req.batch < 1:
        raise UsageError("--episodes and --seed must not be negative, --batch must be at least 1")
    if req.batch > MAX_BATCH:
        raise UsageError(f"--batch {req.batch} is too large: at most {MAX_BATCH:,} episodes are stepped "
                         "together (every row is allocated up front, and a model forward is no faster per row "
                         "beyond a few thousand); give a smaller --batch")
    max_events = req.max_events if req.max_events is not None else (10_000 if standalone else 1_000_000)
    per_step = req.max_events_per_step if req.max_events_per_step is not None else DEFAULT_MAX_EVENTS_PER_STEP
    if per_step < 0:
        raise UsageError("--max-events-per-step must not be negative (0: no bound)")
    env_options = _kv(req.env_opt, "--env-opt")
    if env is not None and (bad := env.unknown_options(env_options)):
        raise UsageError("; ".join(bad))
    if env is not None and plan.inputs:
        _probe_env(env, plan, env_options)
    opts = RunOptions(episodes=episodes, seed=req.seed, batch=req.batch, trace=req.trace,
                      max_events=max_events, max_events_per_step=per_step or None, engine=req.engine,
                      env_options=env_options,
                      record=standalone and episodes == 1 and not req.quiet)
    import hashlib

    config = {"file": req.file, "sha256": hashlib.sha256(text.encode()).hexdigest(),
              "sets": {k: str(v) for k, v in sorted(sets.items())}, "env": env_name if env else None,
              "env_options": dict(sorted(env_options.items())),
              "models": {d.name: model_args.get(d.name, d.model) for d in plan.dnns},
              "seed": req.seed, "max_events": max_events, "trace": bool(req.trace),
              "max_events_per_step": per_step if not standalone else None,
              "batch": req.batch, "engine": choose_engine(plan, env, opts)}
    return Prepared(text, checked, plan, env, models, opts, config, model_args, standalone, episodes)


def _run(req: RunRequest, gc_was_enabled: bool = True) -> int:
    from bpc.compiler.diagnostics import CompileError
    from bpc.compiler.gcpause import freeze_built
    from bpc.compiler.safeio import OutputError

    from .runfolder import model_digests
    from .runner import run_episodes

    try:
        prep = prepare_run(req)
    except CompileError as exc:       # its sources: every file read (never re-read: it may be a device)
        _render(exc.diagnostics, exc.sources)
        return EXIT_INPUT
    plan, env, models, opts, config = prep.plan, prep.env, prep.models, prep.opts, prep.config
    standalone, episodes = prep.standalone, prep.episodes
    # the program, plan and tables live as long as the run: keep the GC off them, and on for the episodes
    freeze_built(enable=gc_was_enabled)
    if req.resume and not req.out:
        raise UsageError("--resume needs --out DIR (the folder of the run to continue)")
    try:
        writer = RunWriter(Path(req.out), plan, config, episodes, req.resume,
                           sources=prep.sources(), models=model_digests(prep.model_files())) if req.out else None
    except OutputError as exc:      # before the first episode: nothing new was recorded
        raise UsageError(f"{exc}; {room(exc)} and run the command again") from None
    if writer is not None and writer.repaired and not req.quiet:
        for what in writer.repaired:
            sys.stderr.write(f"bpc run: note: {printable(req.out)}/{what} "
                             "(left by an interrupted run; those episodes run again)\n")
    start = writer.done if writer is not None else 0
    opts.start = start
    progress = Progress(episodes, start, quiet=req.quiet or (standalone and episodes == 1))
    agg = writer.agg if writer is not None else Aggregate(plan)
    listing = opts.record

    def on_result(r: Any) -> None:
        if writer is not None:
            writer.write(r)
        else:
            agg.add(_row(r, plan))
        if listing and r.triggered is not None:
            _print_events(r)
        progress.update()

    t0 = time.perf_counter()
    events_before = agg.events
    if episodes == 0 and not req.quiet:
        sys.stderr.write("bpc run: --episodes 0: nothing to run\n")
    elif start >= episodes and not req.quiet and req.out:
        sys.stderr.write(f"bpc run: all {episodes} episodes are already in {printable(req.out)}\n")
    try:
        try:
            run_episodes(plan, env, models, opts, on_result)
        except MemoryError:
            raise UsageError(f"out of memory with --batch {req.batch} after {agg.n} episodes; give a smaller "
                             "--batch" + (f" (the folder is intact: continue with --resume --out "
                                         f"{printable(req.out)})" if req.out else "")) from None
        if writer is not None:
            writer.finish()
    except KeyboardInterrupt:
        progress.close()
        if writer is not None:
            with contextlib.suppress(OutputError, KeyboardInterrupt):
                writer.finish()
        sys.stderr.write(f"bpc run: interrupted after {agg.n} episodes" +
                         (f"; continue with --resume --out {printable(req.out)}\n" if req.out else "\n"))
        return EXIT_INTERRUPTED
    finally:
        if writer is not None:
            writer.close()
    progress.close()
    seconds = time.perf_counter() - t0
    _summary(agg, plan, seconds, agg.events - events_before, standalone and episodes == 1, req.out)
    return EXIT_VIOLATION if agg.failed else EXIT_OK


def _model_path(given: str | None, plan: Any) -> Path | None:
    """The model file a dnn was loaded from (for its digest in the manifest)."""
    from .dnn import resolve_model_path

    return resolve_model_path(given, plan.program.file) if isinstance(given, str) and given else None


def _models(items: Sequence[str], plan: Any) -> dict[str, str]:
    out: dict[str, str] = {}
    names = [d.name for d in plan.dnns]
    for item in items:
        name, sep, path = item.partition("=")
        if sep and name in names:
            out[name] = path
        elif len(names) == 1:
            out[names[0]] = item
        elif not names:
            raise UsageError("--model given, but the program has no dnn")
        else:
            raise UsageError(f"the program has several dnns ({', '.join(names)}): write --model NAME=PATH")
    return out


def _torch_threads() -> None:
    """Small MLPs run fastest on one thread; OpenMP's wake-ups dominate otherwise (BPC_TORCH_THREADS)."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(int(os.environ.get("BPC_TORCH_THREADS", "1")))


# ---------------------------------------------------------------- results, files


class Aggregate:
    """Totals over episodes, rebuilt from episodes.csv on --resume.

    Its rules and scenarios come from the plan, or (``plan=None``) from episodes.csv's ``columns``: `bpc
    sweep` writes its runs' folders from rows a worker made, without the plan."""

    def __init__(self, plan: Any, columns: Sequence[str] = ()) -> None:
        if plan is not None:
            self.sources = _sources(plan)
            self.viol_sources = _viol_sources(plan)
        else:
            self.sources = [c.removeprefix("override.") for c in columns if c.startswith("override.")]
            self.viol_sources = [c.removeprefix("violations.") for c in columns if c.startswith("violations.")]
        self.n = 0
        self.outcomes: dict[str, int] = {}
        self.events = 0
        self.env_steps = 0
        self.reward = 0.0
        self.overrides = {s: 0 for s in self.sources}
        self.violations = {s: 0 for s in self.viol_sources}
        self.failed = 0
        self.last_message = ""
        self.first_failure: tuple[int, str, str] | None = None     # (episode, outcome, message)

    def add(self, row: dict[str, Any]) -> None:
        from .executor import LEGACY_OUTCOMES, VIOLATION_OUTCOMES

        self.n += 1
        o = str(row["outcome"])
        o = LEGACY_OUTCOMES.get(o, o)        # episodes.csv written before an outcome was renamed
        self.outcomes[o] = self.outcomes.get(o, 0) + 1
        self.events += int(row["events"])
        self.env_steps += int(row["env_steps"])
        self.reward += float(row["reward"])
        for s in self.sources:
            self.overrides[s] += int(row.get(f"override.{s}", 0) or 0)
        for s in self.viol_sources:
            self.violations[s] += int(row.get(f"violations.{s}", 0) or 0)
        if o in VIOLATION_OUTCOMES or int(row["violations"]):
            self.failed += 1
            if self.first_failure is None and row.get("message"):
                self.first_failure = (int(row["episode"]), o, str(row["message"]))
        self.last_message = str(row.get("message", ""))

    def to_json(self, config: dict[str, Any], total: int) -> dict[str, Any]:
        return {"file": config["file"], "complete": self.n >= total, "episodes": total, "episodes_done": self.n,
                "outcomes": dict(sorted(self.outcomes.items())), "failed_episodes": self.failed,
                "events": self.events, "env_steps": self.env_steps,
                "mean_reward": self.reward / self.n if self.n else 0.0,
                "overrides": self.overrides, "violations": self.violations, "config": config}


def _sources(plan: Any) -> list[str]:
    """Rules, modifiers and scenarios that re-query the DNN (`replay`): what overrides are counted for."""
    from .plan import ReplaySite

    out: list[str] = []
    for ap in plan.autos:
        replays = any(isinstance(site, ReplaySite) for s in ap.states for site in s.sites)
        if (ap.kind in ("rule", "modifier") or replays) and ap.source not in out:
            out.append(ap.source)
    return out


def _viol_sources(plan: Any) -> list[str]:
    out: list[str] = []
    for ap in plan.autos:
        # an expression-error state ends the episode (its outcome) and counts no violation: no column
        if any((s.error and s.ir.error_kind != "expression-error") or s.ir.hot for s in ap.states) \
                and ap.source not in out:
            out.append(ap.source)
    return out


def _num(x: float) -> str:
    return repr(float(x))


def csv_columns(plan: Any) -> list[str]:
    """The columns of episodes.csv for ``plan``."""
    agg = Aggregate(plan)
    return CSV_BASE + [f"override.{s}" for s in agg.sources] + [f"violations.{s}" for s in agg.viol_sources] + \
        ["hot", "message"]


def episode_row(r: Any, plan: Any) -> dict[str, Any]:
    """Episode ``r``'s row of episodes.csv (by column)."""
    return _row(r, plan)


def _row(r: Any, plan: Any) -> dict[str, Any]:
    row: dict[str, Any] = {"episode": r.episode, "seed": r.seed + r.episode, "outcome": r.outcome,
                           "events": r.events, "env_steps": r.env_steps, "reward": _num(r.reward),
                           "overrides": sum(r.overrides.values()), "violations": sum(r.violations.values())}
    for s in _sources(plan):
        row[f"override.{s}"] = r.overrides.get(s, 0)
    for s in _viol_sources(plan):
        row[f"violations.{s}"] = r.violations.get(s, 0)
    row["hot"] = " ".join(r.hot)
    row["message"] = r.message
    return row


def _row_bytes(row: Mapping[str, Any], columns: Sequence[str]) -> bytes:
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row.get(c, "") for c in columns])
    return buf.getvalue().encode("utf-8", "backslashreplace")


class RunWriter:
    """episodes.csv, trace.jsonl, manifest.jsonl and summary.json in one locked folder (see runfolder.py).

    Each finished episode is appended (trace lines, row, manifest line); summary.json is replaced every
    SUMMARY_EVERY episodes, at least every second, and when the run ends: its final bytes depend on
    the results only."""

    SUMMARY_EVERY = 64

    def __init__(self, out: Path, plan: Any, config: dict[str, Any], episodes: int, resume: bool, *,
                 sources: dict[str, str] | None = None, models: dict[str, str | None] | None = None,
                 columns: Sequence[str] = ()) -> None:
        """``plan=None``: the rows come ready made (:meth:`write_row`) with these ``columns``."""
        from .runfolder import Identity, RunFolder

        self.out = out
        self.plan = plan
        self.config = config
        self.episodes = episodes
        self.agg = Aggregate(plan, columns)
        self.columns = csv_columns(plan) if plan is not None else list(columns)
        ident = Identity(config, sources or {}, models or {}, self.columns)
        self.folder = RunFolder(out, ident, trace=bool(config["trace"]), resume=resume, episodes=episodes,
                                on_row=self.agg.add)
        self.repaired = self.folder.repaired
        self.done = self.folder.done
        self.last_summary = time.monotonic()
        self._summary()

    def write(self, r: Any) -> None:
        import json

        trace = "".join(json.dumps(line) + "\n" for line in r.trace).encode() \
            if self.config["trace"] and r.trace is not None else None
        self.write_row(_row(r, self.plan), trace)

    def write_row(self, row: Mapping[str, Any], trace: bytes | None = None) -> None:
        """Record one finished episode given as its row (and its trace lines, with --trace)."""
        self.folder.append(_row_bytes(row, self.columns), trace if self.config["trace"] else None)
        self.done = self.folder.done
        self.agg.add({k: str(v) for k, v in row.items()})
        if self.done % self.SUMMARY_EVERY == 0 or time.monotonic() - self.last_summary >= 1.0:
            self.folder.sync()
            self._summary()

    def _summary(self) -> None:
        import json

        self.folder.write_summary((json.dumps(self.agg.to_json(self.config, self.episodes), indent=2)
                                   + "\n").encode())
        self.last_summary = time.monotonic()

    def finish(self) -> None:
        """The last summary.json (also after Ctrl-C): the one a complete run leaves."""
        if not self.folder.broken:
            self.folder.sync()
            self._summary()

    def close(self) -> None:
        """Close the files and release the lock (never raises)."""
        self.folder.close()


# ---------------------------------------------------------------- the terminal


class Progress:
    """tqdm on a TTY, a line every ~2 s otherwise (on stderr)."""

    def __init__(self, total: int, start: int, quiet: bool) -> None:
        self.total, self.n, self.quiet = total, start, quiet
        self.bar: Any = None
        self.last = time.monotonic()
        if quiet or total - start <= 1:
            self.quiet = True
            return
        if sys.stderr.isatty():
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=start, unit="ep", file=sys.stderr, leave=False)
            except ImportError:
                self.bar = None

    def update(self) -> None:
        self.n += 1
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.update(1)
        elif time.monotonic() - self.last >= 2.0:
            self.last = time.monotonic()
            sys.stderr.write(f"bpc run: {self.n}/{self.total} episodes\n")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _print_events(r: Any) -> None:
    from .values import show_event

    out = sys.stdout
    for i, ev in enumerate(r.triggered):
        out.write(f"{i + 1:>6}  {printable(show_event(ev.name, ev.p))}\n")


def _describe(outcome: str, message: str, events: int) -> str:
    """How one episode ended, in words; program text in it (an assert's message) made terminal-safe."""
    outcome, message = printable(outcome), printable(message)
    if outcome == "terminal":
        hot = f"; {message} (a liveness violation)" if message.startswith("terminated while hot") else ""
        return f"terminated after {events} events: nothing is requested{hot}"
    if outcome == "deadlock":
        return f"deadlock after {events} events: {message}"
    if outcome == "max-events":
        return f"stopped after {events} events (--max-events)"
    return f"{outcome} after {events} events" + (f": {message}" if message else "")


def _summary(agg: Aggregate, plan: Any, seconds: float, new_events: int, single: bool, out: str | None) -> None:
    import json

    if single and agg.n == 1:
        o = next(iter(agg.outcomes))
        print(_describe(o, agg.last_message, agg.events))
        for s, c in agg.violations.items():
            if c:
                print(f"violations (failed assertions, terminated while hot): {printable(s)} {c}")
        return
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # rich is a dependency, but keep a plain fallback
        print(json.dumps({"outcomes": agg.outcomes, "overrides": agg.overrides, "violations": agg.violations}))
        return
    console = Console()
    # headings as lines of their own: a table's title wraps at the table's width (`file.bp: 10\nepisodes`)
    console.print(f"{printable(plan.program.file)}: {agg.n} episode{'' if agg.n == 1 else 's'}", markup=False, soft_wrap=True)
    t = Table()
    t.add_column("outcome")
    t.add_column("episodes", justify="right")
    t.add_column("share", justify="right")
    for o, c in sorted(agg.outcomes.items(), key=lambda x: (-x[1], x[0])):
        t.add_row(printable(o), str(c), f"{c / max(agg.n, 1):.0%}")
    console.print(t)
    rows = [(s, c) for s, c in agg.overrides.items()]
    if rows:
        console.print("overrides per rule")
        t2 = Table()
        t2.add_column("rule")
        t2.add_column("overrides", justify="right")
        t2.add_column("per episode", justify="right")
        for s, c in rows:
            t2.add_row(printable(s), str(c), f"{c / max(agg.n, 1):.2f}")
        console.print(t2)
    if any(agg.violations.values()):
        console.print("violations (failed assertions, terminated while hot)")
        t3 = Table()
        t3.add_column("scenario / property")
        t3.add_column("violations", justify="right")
        for s, c in agg.violations.items():
            t3.add_row(printable(s), str(c))
        console.print(t3)
    if agg.first_failure is not None:          # what went wrong, without opening episodes.csv
        ep, outcome, message = agg.first_failure
        more = f" (and {agg.failed - 1} more failed episodes" + (", see episodes.csv)" if out else ")") \
            if agg.failed > 1 else ""
        console.print(f"first failed episode {ep}, {printable(outcome)}{more}:", markup=False)
        for part in message.split("; "):
            console.print(f"  {printable(part)}", markup=False, soft_wrap=True)
    speed = f", {seconds:.2f} s ({new_events / seconds:,.0f} events/s)" if new_events and seconds > 0 else ""
    console.print(f"{agg.events} events, {agg.env_steps} environment steps{speed}"
                  + (f"; results in {printable(out)}" if out else ""), markup=False, soft_wrap=True)
