"""`bpc check FILE.bp`: its options, the one record they become, and the command's body around the
verifier (verify/report.py's :func:`~bpc.verify.report.run_check`): read and check the program, make
the report, write the SARIF, print the text or the one `--json` document.

A failure that stops the command (a usage error, an unwritable output, an interrupt, a bug) still
owes a `--json` reader one document and a `--sarif` reader a file that says the run failed:
:func:`fail` writes both, for every such path (bpc/cli.py calls it)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ..compiler.errors import UsageError
from .common import EXIT_CODES, add_set_option, parse_sets, probe_writable

if TYPE_CHECKING:
    from ..compiler.budget import Budget
    from ..compiler.diagnostics import Diagnostic, Sources
    from ..compiler.types import Value
    from ..verify.report import Outcome


def add_parser(sub: Any) -> None:
    c = sub.add_parser("check", help="prove a .bp program free of deadlocks and violations, or show a counterexample",
                       description="Parse and check a .bp program, abstract its event payloads with z3 and explore "
                       "every reachable state.  Reports deadlocks, assertion, range, hot, stall, livelock and modifier "
                       "violations and dead rules, each with a shortest trace and concrete witness payloads; every "
                       "trace is replayed concretely before it is called definite.",
                       epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("file", metavar="FILE.bp", help="the program to check")
    c.add_argument("--json", action="store_true", help="print the report as JSON (schema in docs/) on stdout")
    c.add_argument("--sarif", metavar="FILE", help="also write the report as SARIF 2.1.0 to FILE")
    c.add_argument("--html", metavar="FILE",
                   help="also write the report as one self-contained HTML page to FILE: each trace step by step "
                   "beside the source, the automata drawn (docs/check.md)")
    c.add_argument("--dot", metavar="DIR", help="write the product graph (small programs) as DOT into DIR")
    add_set_option(c, "override a `const` (repeatable), e.g. --set FRONT=0.3")
    c.add_argument("--max-states", type=int, metavar="N", help="stop after N states (exit 3)")
    c.add_argument("--timeout", type=float, metavar="S",
                   help="stop after S seconds, in every phase: lowering, cube enumeration, search (exit 3)")
    c.add_argument("--max-memory", metavar="SIZE",
                   help="stop when the process's resident memory reaches SIZE, e.g. 4G or 512M (exit 3); default: "
                   "the smallest of 80%% of the available memory, 85%% of the cgroup's memory.max and of the "
                   "address-space limit (ulimit -v)")
    c.add_argument("--max-classes", type=int, metavar="N",
                   help="stop when the guards on one event type split it into more than N abstract events (exit 3)")
    c.add_argument("--fingerprint", action="store_true",
                   help="keep only a 64-bit fingerprint of each state in memory (about 11-16 bytes a state) and the "
                   "search's frontier and trace links on disk; the report gives the probability that a state was "
                   "missed (docs/check.md, \"Fingerprint mode\")")
    c.add_argument("--spill-dir", metavar="DIR",
                   help="with --fingerprint: the existing folder under which the states are spilled to disk (a "
                   "temporary folder, removed at the end; default: the system's temporary folder, $TMPDIR)")
    c.add_argument("--all", action="store_true", help="report every violating state, not the first of each kind")
    c.add_argument("--reduce", action="store_true",
                   help="merge states with identical behaviour in each automaton first (counts then differ "
                   "from the program as written; the report says so)")
    c.add_argument("--dnn", action="store_true",
                   help="check against the real networks: per input class, only the outputs the model file can "
                   "produce (classifier MLPs of Linear + ReLU/tanh layers; docs/check.md); the default for a dnn "
                   "whose binding says `check network`")
    c.add_argument("--no-dnn", action="store_true",
                   help="the black-box check for every dnn, even one whose binding says `check network`")
    c.add_argument("--dnn-timeout", metavar="S[,TOTAL]",
                   help="with --dnn: seconds per network query (default 10; an undecided query keeps the output "
                   "and marks what rests on it possibly spurious) and, after a comma, seconds for all the queries "
                   "of the run (--models: over every model), which stop it with exit 3 and what was decided")
    c.add_argument("--dnn-cache", metavar="DIR",
                   help="with --dnn: keep the network's answers in DIR/nn-cache.json (per model hash, input class "
                   "and output condition), so a re-check asks only what changed")
    c.add_argument("--models", metavar="[DNN=]GLOB",
                   help="with --dnn: check the program once per model file GLOB matches (in place of the dnn's "
                   "model; DNN= names the dnn when the program has several) and print one table")
    c.add_argument("--workers", type=int, metavar="N",
                   help="spread the search over N Ray workers (a local Ray with N CPUs, or N actors on the "
                   "cluster of --ray); the same report as one process (docs/check.md, \"Distributed checking\")")
    c.add_argument("--ray", metavar="ADDRESS",
                   help="run the search on the Ray cluster at ADDRESS (e.g. 10.0.0.1:6379, or auto), one worker "
                   "per CPU unless --workers says how many; needs bpc[ray]")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    c.add_argument("--front-end-only", action="store_true", help="only parse and type-check (no exploration)")


class CheckRequest(NamedTuple):
    """`bpc check`'s command line, read and validated: what the body runs on (never a Namespace, so the
    body can be called from Python with the same meaning, and a misspelt option is a type error)."""

    file: str
    sets: Mapping[str, Value]
    json: bool = False
    sarif: str | None = None
    dot: str | None = None
    max_states: int | None = None
    timeout: float | None = None
    max_memory: int | None = None          # bytes; None: the default bound (see compiler/budget.py)
    max_classes: int | None = None
    all: bool = False
    reduce: bool = False
    quiet: bool = False
    front_end_only: bool = False
    dnn: bool = False
    no_dnn: bool = False                   # --no-dnn: black box even where a binding says `check network`
    dnn_timeout: float | None = None       # seconds per network query; None: the default
    dnn_total: float | None = None         # seconds for every network query of the run (--dnn-timeout S,TOTAL)
    dnn_cache: str | None = None           # folder of the answers kept between checks
    models: str | None = None              # --models [DNN=]GLOB: one check per model file
    html: str | None = None                # --html FILE: the report as one page
    workers: int | None = None             # --workers N: the search over N Ray actors
    ray: str | None = None                 # --ray ADDRESS: on that Ray cluster
    fingerprint: bool = False              # --fingerprint: fingerprints in memory, the BFS tree on disk
    spill_dir: str | None = None           # --spill-dir: the folder fingerprint mode spills under

    def budget(self) -> Budget:
        """One Budget for every phase; its clock starts now."""
        from ..compiler.budget import Budget

        return Budget(timeout=self.timeout, max_states=self.max_states, max_memory=self.max_memory,
                      max_classes=self.max_classes)


def request(args: argparse.Namespace) -> CheckRequest:
    """The record of a parsed command line; a bad value is a :class:`UsageError` (exit 2)."""
    from ..compiler.budget import parse_size

    sets = parse_sets(args.set)
    if args.max_states is not None and args.max_states < 1:
        raise UsageError(f"--max-states must be at least 1, got {args.max_states}")
    if args.timeout is not None and not 0 < args.timeout < 1e9:
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if args.max_classes is not None and args.max_classes < 1:
        raise UsageError(f"--max-classes must be at least 1, got {args.max_classes}")
    dnn_timeout, dnn_total = _dnn_seconds(args.dnn_timeout)
    if args.dnn and args.no_dnn:
        raise UsageError("--dnn and --no-dnn contradict each other", help="give one of them")
    for _, name in _dnn_only(args):
        if args.no_dnn:
            raise UsageError(f"{name} cannot be combined with --no-dnn", help="drop --no-dnn to check against the "
                             "networks")
    if args.spill_dir is not None and not args.fingerprint:
        raise UsageError("--spill-dir needs --fingerprint", help="add --fingerprint to spill the search's states to disk")
    if args.fingerprint and (args.workers is not None or args.ray is not None):
        raise UsageError("--fingerprint cannot be combined with --workers/--ray (the workers keep exact visited sets)",
                         help="drop --fingerprint to distribute the search, or drop --workers/--ray")
    if args.models is not None:
        for given, name in ((args.sarif, "--sarif"), (args.html, "--html"), (args.dot, "--dot"),
                            (args.front_end_only or None,
                                                                            "--front-end-only")):
            if given:
                raise UsageError(f"{name} cannot be combined with --models",
                                 help="check one model (drop --models) for a SARIF file or the product graph")
        if not args.models.split("=", 1)[-1].strip():
            raise UsageError("--models needs a file pattern, e.g. --models 'models/turtlebot/agent-*.pt'")
    distributed_options(args)
    max_memory = None
    if args.max_memory is not None:
        try:
            max_memory = parse_size(args.max_memory)
        except ValueError as exc:
            raise UsageError(f"--max-memory: {exc}") from None
    return CheckRequest(file=args.file, sets=sets, json=args.json, sarif=args.sarif, html=args.html, dot=args.dot,
                        max_states=args.max_states, timeout=args.timeout, max_memory=max_memory,
                        max_classes=args.max_classes, all=args.all, reduce=args.reduce, quiet=args.quiet,
                        front_end_only=args.front_end_only, dnn=args.dnn, no_dnn=args.no_dnn,
                        dnn_timeout=dnn_timeout, dnn_total=dnn_total,
                        dnn_cache=args.dnn_cache, models=args.models, workers=args.workers, ray=args.ray,
                        fingerprint=args.fingerprint, spill_dir=args.spill_dir)


def distributed_options(args: argparse.Namespace) -> None:
    """`--workers` and `--ray` checked before any work: a count of at least 1, a search to distribute,
    Ray installed (looked up, not imported: bpc's start-up stays as it is)."""
    import importlib.util

    if args.workers is None and args.ray is None:
        return
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.ray is not None and not args.ray.strip():
        raise UsageError("--ray needs the cluster's address, e.g. --ray 10.0.0.1:6379 or --ray auto")
    if args.front_end_only:
        raise UsageError("--workers/--ray cannot be combined with --front-end-only (there is no search to spread)",
                         help="drop --front-end-only, or drop --workers and --ray")
    if importlib.util.find_spec("ray") is None:
        raise UsageError("--workers and --ray need Ray, which is not installed",
                         help='install bpc[ray] (pip install "bpc[ray]"), or check without --workers')


def _dnn_seconds(text: str | None) -> tuple[float | None, float | None]:
    """`--dnn-timeout S[,TOTAL]` read: (seconds per query, seconds for all of them); either may be left
    out (`--dnn-timeout ,600` keeps the default per query)."""
    if text is None:
        return None, None
    per, _, total = text.partition(",")
    out: list[float | None] = []
    for part, what in ((per, "S"), (total, "TOTAL")):
        if not part.strip():
            out.append(None)
            continue
        try:
            v = float(part)
        except ValueError:
            v = float("nan")
        if not 0 < v < 1e9:
            raise UsageError(f"--dnn-timeout must be a positive number of seconds, got {text!r} ({what} is "
                             f"{part.strip()!r})", help="e.g. --dnn-timeout 10 (per query) or --dnn-timeout 10,600 "
                             "(and 600 s for all of them)")
        out.append(v)
    if out[0] is None and out[1] is None:
        raise UsageError(f"--dnn-timeout needs seconds, got {text!r}", help="e.g. --dnn-timeout 10 or 10,600")
    return out[0], out[1]


def _dnn_only(args: argparse.Namespace | CheckRequest) -> list[tuple[object, str]]:
    """The options that mean something only in a DNN-aware check, as given."""
    timeout = getattr(args, "dnn_total", None) or args.dnn_timeout
    return [(v, n) for v, n in ((timeout, "--dnn-timeout"), (args.dnn_cache, "--dnn-cache"),
                                (args.models, "--models")) if v is not None]


def _needs_dnn(req: CheckRequest, checked: Any) -> None:
    """A DNN-only option on a check that stays black box (no --dnn, no `check network`) is a usage error."""
    from ..compiler.program import CheckMode

    if req.dnn or any(d.check is CheckMode.NETWORK for d in checked.dnns):
        return
    for _, name in _dnn_only(req):
        raise UsageError(f"{name} needs --dnn (or `check network` in a dnn binding)",
                         help="add --dnn to check against the networks")


def execute(args: argparse.Namespace) -> int:
    return check(request(args))


def check(req: CheckRequest) -> int:
    """The body of `bpc check`; returns the exit code."""
    from ..compiler.budget import Exhausted, memory_error
    from ..compiler.diagnostics import CompileError, Sources
    from ..compiler.frontend import load
    from ..compiler.safeio import printable
    from ..verify.report import BoundHit, CheckOptions, diagnostics_outcome, incomplete_outcome, run_check

    preflight(req)            # an unwritable --sarif or --dot is found before the work, not after the report
    budget = req.budget()
    sources = Sources()
    outcome: Outcome
    try:
        text, checked = load(req.file, req.sets)
    except (Exhausted, MemoryError) as exc:
        hit = exc if isinstance(exc, Exhausted) else memory_error("reading and type-checking the program", budget)
        outcome = incomplete_outcome(BoundHit(hit, {}, req.file))
    except CompileError as exc:
        for name, src in exc.sources.items():      # every file the front end read (imports too)
            sources.add(name, src)
        outcome = diagnostics_outcome(req.file, exc.diagnostics, sources)
    else:
        for name, src in checked.sources.items():
            sources.add(name, src)
        sources.add(req.file, text)
        if req.front_end_only:
            outcome = diagnostics_outcome(req.file, checked.warnings, sources)
            n = len(checked.scenarios) + len(checked.rules) + len(checked.dnns)
            outcome.text = (f"{printable(req.file)}: front end ok ({len(checked.events)} events, {n} scenarios, "
                            "rules and dnns)")
        else:
            _needs_dnn(req, checked)
            from ..verify.dnnaware import QueryClock

            options = CheckOptions(collect_all=req.all, progress=not req.quiet, reduce=req.reduce, dot_dir=req.dot,
                                   dnn=req.dnn, dnn_cache=req.dnn_cache, html=req.html is not None,
                                   dnn_off=req.no_dnn, dnn_clock=QueryClock(req.dnn_total),
                                   fingerprint=req.fingerprint, spill_dir=req.spill_dir)
            if req.workers is not None or req.ray is not None:
                from ..verify.distributed import Cluster

                options = dataclasses.replace(options, cluster=Cluster(workers=req.workers, address=req.ray))
            if req.dnn_timeout is not None:
                options = dataclasses.replace(options, dnn_timeout=req.dnn_timeout)
            if req.models is not None:
                outcome = check_models(req, checked, sources, options)
            else:
                outcome = run_check(checked, sources, options, budget)
    return _finish(req, outcome, sources)


def models_target(spec: str, dnns: list[str]) -> tuple[str, str]:
    """`--models [DNN=]GLOB` read against the program's dnns: (the dnn whose model is replaced, the glob).
    Without DNN= the program must have exactly one dnn (which of several is meant is not guessed)."""
    name, sep, pattern = spec.partition("=")
    if sep and name in dnns:
        return name, pattern
    if sep and name.isidentifier():
        raise UsageError(f"--models {spec}: the program has no dnn `{name}`",
                         help="its dnns: " + (", ".join(dnns) or "none"))
    if len(dnns) != 1:
        raise UsageError(f"--models {spec}: the program has {len(dnns)} dnns, so which model to replace is not "
                         "clear" if dnns else f"--models {spec}: the program has no dnn binding",
                         help="name the dnn: --models DNN=GLOB" if dnns else "drop --models")
    return dnns[0], spec


def check_models(req: CheckRequest, checked: Any, sources: Any, options: Any) -> Outcome:
    """`--models`: the program checked once per matching model file (each with its own bounds, so
    --timeout is per model), one answer cache shared across them by model hash, one line per model on
    stderr, and one table (verify/report.py's :func:`~bpc.verify.report.models_outcome`)."""
    import glob
    import time

    from ..compiler.diagnostics import check_envelope
    from ..compiler.errors import InputError
    from ..compiler.safeio import printable
    from ..verify.nn.cache import QueryCache
    from ..verify.report import RUN_BOUNDS, ModelRow, Outcome, models_outcome, run_check

    assert req.models is not None
    dnn, pattern = models_target(req.models, [d.decl.name for d in checked.dnns])
    paths = sorted(glob.glob(pattern))
    if not paths:
        raise UsageError(f"--models {req.models}: no file matches {pattern!r}",
                         help="quote the pattern so the shell leaves it to bpc, e.g. 'models/turtlebot/agent-*.pt'")
    shared = QueryCache(Path(req.dnn_cache) if req.dnn_cache else None)
    options = dataclasses.replace(options, progress=False, dnn_cache=None, dnn_query_cache=shared,
                                  dnn_progress=not req.quiet, interrupt_stops=True)
    rows: list[ModelRow] = []
    for k, path in enumerate(paths, 1):
        t0 = time.perf_counter()
        model = os.path.abspath(path)
        try:
            out = run_check(checked, sources, dataclasses.replace(options, dnn_models=((dnn, model),)),
                            req.budget())
        except InputError as exc:     # this model does not load: its row says why, the others still run
            out = Outcome(exc.exit_code, check_envelope(req.file, "error", exc.exit_code, error=str(exc)),
                          errors=f"bpc: error: {printable(path)}: {printable(str(exc))}\n")
        rows.append(ModelRow(path, out, dnn))
        shared.save()
        if not req.quiet:
            row = rows[-1]
            sys.stderr.write(f"bpc: model {k}/{len(paths)} {printable(path)}: {row.verdict()} "
                             f"({time.perf_counter() - t0:.1f} s)\n")
            sys.stderr.flush()
        if out.doc.get("bound", {}).get("reason") in RUN_BOUNDS:   # the whole run's bound: the rest is not checked
            return models_outcome(req.file, rows, paths[k:])
    return models_outcome(req.file, rows)


def _finish(req: CheckRequest, outcome: Outcome, sources: Sources | None = None) -> int:
    """Write the SARIF and the HTML page (atomically), then show the report: a write that fails is exit 2
    before anything was printed, and `--json` prints exactly one document."""
    import json

    from ..compiler.safeio import atomic_write_text

    if outcome.doc.get("exit_code") != outcome.exit_code:   # pragma: no cover - a bug in the report layer
        raise AssertionError(f"JSON exit_code {outcome.doc.get('exit_code')} != exit code {outcome.exit_code}")
    if req.sarif and outcome.sarif is not None:
        atomic_write_text(req.sarif, json.dumps(outcome.sarif, indent=2) + "\n")
    if req.html:
        from ..verify.html_report import write_page

        write_page(req.html, outcome.doc, outcome.views, sources)
    if req.json:
        print_json(outcome.doc)
    else:
        if outcome.errors:
            sys.stderr.write(outcome.errors)
        if outcome.text:
            print(outcome.text)
    return outcome.exit_code


def sarif_refusal(path: str, source: str | None) -> str | None:
    """Why `path` must not be replaced by a SARIF file (it is a folder, a device, the program, a `.bp`
    source), or None."""
    from ..compiler.safeio import special_file

    p = Path(path)
    if p.is_dir():
        return "it is a directory"
    if special_file(p):
        return "it is not a regular file (a device, a pipe or a socket)"
    if p.exists():
        if source is not None and os.path.exists(source) and os.path.samefile(p, source):
            return "it is the program being checked"
        if p.suffix == ".bp":
            return "it is a `.bp` source; a SARIF file is not written over one"
    return None


def preflight(req: CheckRequest) -> None:
    """Check that `--sarif FILE`, `--html FILE`, `--dot DIR`, `--dnn-cache DIR` and `--spill-dir DIR` can be
    written, before any work is done."""
    from ..compiler.safeio import make_dir

    if req.sarif:
        _preflight_file(req.sarif, "--sarif", sarif_refusal(req.sarif, req.file),
                        "name a new file for the SARIF report, e.g. --sarif report.sarif")
    if req.html:
        reason = sarif_refusal(req.html, req.file)
        if reason is None and req.sarif and Path(req.html).resolve() == Path(req.sarif).resolve():
            reason = "it is the --sarif file too"
        _preflight_file(req.html, "--html", reason and reason.replace("a SARIF file", "a report"),
                        "name a new file for the page, e.g. --html report.html")
    if req.dot:
        make_dir(Path(req.dot))
        probe_writable(Path(req.dot) / "product.dot")
    if req.dnn_cache:
        make_dir(Path(req.dnn_cache))
        probe_writable(Path(req.dnn_cache) / "nn-cache.json")
    if req.spill_dir:
        if not Path(req.spill_dir).is_dir():
            raise UsageError(f"--spill-dir {req.spill_dir}: no such folder",
                             help="name an existing folder with room for the states (about 24 bytes each), "
                             "or leave --spill-dir out to use the system's temporary folder")
        probe_writable(Path(req.spill_dir) / "bpc-fingerprint-probe")


def _preflight_file(path: str, flag: str, refusal: str | None, help: str) -> None:
    """One output file of `bpc check`: refused (``refusal``), or its folder must exist and take it."""
    from ..compiler.safeio import OutputError

    if refusal:
        raise UsageError(f"{flag} {path}: {refusal}", help=help)
    folder = Path(path).parent
    if not folder.is_dir():
        raise OutputError(path, f"its folder {folder} does not exist")
    probe_writable(Path(path))


class _Stdout:
    """Whether this process already printed its `--json` document (so an error after it adds none)."""

    printed = False


def start() -> None:
    """A new command line in this process: nothing printed yet (main() calls it first)."""
    _Stdout.printed = False


def print_json(doc: dict[str, Any]) -> None:
    """The one JSON document on stdout: built first, written at once; ASCII, so a control character in
    program text is an escape (`\\u001b`) and never reaches the terminal raw."""
    import json

    sys.stdout.write(json.dumps(doc, indent=2, ensure_ascii=True) + "\n")
    sys.stdout.flush()
    _Stdout.printed = True


def fail(file: str | None, sarif: str | None, as_json: bool, code: int, result: str, diag: Diagnostic, *,
         error: str | None = None, write_sarif: bool = True) -> int:
    """One exit for every failure of `bpc check`: the JSON error envelope (with `--json`, unless the
    report was already printed) and, with `--sarif FILE`, a SARIF saying the run did not succeed (so a
    previous run's file never survives naming a run that did not happen).  Returns ``code``."""
    import json

    from ..compiler.diagnostics import check_envelope
    from ..compiler.safeio import OutputError, atomic_write_text, printable

    if as_json and not _Stdout.printed:
        try:
            print_json(check_envelope(file, result, code, diagnostics=[diag], error=error or diag.message))
        except (OSError, ValueError):
            pass
    if write_sarif and sarif and sarif_refusal(sarif, file) is None:
        from ..verify.report import sarif_from_diagnostics

        try:
            doc = sarif_from_diagnostics([], code, success=False, message=diag.message)   # no findings: a failed run
            atomic_write_text(sarif, json.dumps(doc, indent=2) + "\n")
        except OutputError as exc:
            sys.stderr.write(f"bpc: error: {printable(str(exc))}\n")
    return code
