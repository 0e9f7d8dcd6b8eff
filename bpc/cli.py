"""The `bpc` command line.  Exit codes: 0 ok, 1 violation, 2 input error, 3 incomplete, 70 internal."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import __version__
from .compiler.errors import (
    EXIT_INCOMPLETE,
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_VIOLATION,
    IncompleteError,
    InputError,
)

if TYPE_CHECKING:
    from .compiler.diagnostics import Diagnostic
    from .compiler.types import Value
    from .verify.report import Outcome

# Start-up: `bpc --version` and `bpc --help` import this module, argparse and the parsers of the other
# commands (runtime/cli_run.py, experiments.py), nothing else; every compiler, verifier and runtime
# module is imported inside the command that needs it (tests/test_startup.py holds this).


EPILOG = """exit codes (bpc check; `bpc run` uses 1 for an episode that deadlocked or violated something):
  0   checked, no violation
  1   a violation was found (deadlock, assertion, range, hot, stall, livelock, blocked modification,
      dead rule), replayed concretely
  2   usage or input error (bad .bp file, bad option)
  3   incomplete: a bound (--max-states, --timeout, --max-memory, --max-classes) was hit in some
      phase, or every violation found is possibly spurious (its concrete replay diverged)
  70  internal error (a bug in bpc: please report it)
"""


class UsageError(InputError):
    """A bad option value: exit 2 with the message and a `help:` line."""

    def __init__(self, message: str, help: str | None = None) -> None:
        super().__init__(message)
        self.help = help          # None: "run `bpc COMMAND --help`", filled in by main()


class _ArgError(SystemExit):
    """argparse could not read the command line (unknown option, missing value): exit 2, message kept."""

    def __init__(self, message: str, prog: str) -> None:
        super().__init__(EXIT_INPUT)
        self.message = message
        self.help = f"run `{prog} --help` for the options"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # argparse would exit 2 with its own text; keep the code, improve the words
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n  help: run `{self.prog} --help` for the options\n")
        raise _ArgError(message, self.prog)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bpc", description="Compile, model-check and run scenario-based override rules "
                "(.bp files) that guard neural-network controllers.  Start with "
                "`bpc check rules/examples/hot_cold.bp`; the guide is docs/index.md.",
                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"bpc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    c = sub.add_parser("check", help="prove a .bp program free of deadlocks and violations, or show a counterexample",
                       description="Parse and check a .bp program, abstract its event payloads with z3 and explore "
                       "every reachable state.  Reports deadlocks, assertion, range, hot, stall, livelock and modifier "
                       "violations and dead rules, each with a shortest trace and concrete witness payloads; every "
                       "trace is replayed concretely before it is called definite.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("file", metavar="FILE.bp", help="the program to check")
    c.add_argument("--json", action="store_true", help="print the report as JSON (schema in docs/) on stdout")
    c.add_argument("--sarif", metavar="FILE", help="also write the report as SARIF 2.1.0 to FILE")
    c.add_argument("--dot", metavar="DIR", help="write the product graph (small programs) as DOT into DIR")
    c.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="override a `const` (repeatable), e.g. --set FRONT=0.3")
    c.add_argument("--max-states", type=int, metavar="N", help="stop after N states (exit 3)")
    c.add_argument("--timeout", type=float, metavar="S",
                   help="stop after S seconds, in every phase: lowering, cube enumeration, search (exit 3)")
    c.add_argument("--max-memory", metavar="SIZE",
                   help="stop when the process's resident memory reaches SIZE, e.g. 4G or 512M (exit 3); default: "
                   "the smallest of 80%% of the available memory, 85%% of the cgroup's memory.max and of the "
                   "address-space limit (ulimit -v)")
    c.add_argument("--max-classes", type=int, metavar="N",
                   help="stop when the guards on one event type split it into more than N abstract events (exit 3)")
    c.add_argument("--all", action="store_true", help="report every violating state, not the first of each kind")
    c.add_argument("--reduce", action="store_true",
                   help="merge states with identical behaviour in each automaton first (counts then differ "
                   "from the program as written; the report says so)")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    c.add_argument("--front-end-only", action="store_true", help="only parse and type-check (no exploration)")

    from .runtime.cli_run import add_run_parser

    add_run_parser(sub)
    from .experiments import add_parsers

    add_parsers(sub)

    f = sub.add_parser("fmt", help="print a .bp file in canonical layout (comments kept)",
                       description="Print FILE.bp in canonical layout: spacing, indentation and blank lines; "
                       "comments and the program itself are never changed.")
    f.add_argument("file", metavar="FILE.bp")
    mode = f.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the file in place")
    mode.add_argument("--check", action="store_true", help="exit 1 if the file is not formatted (CI)")

    g = sub.add_parser("graph", help="draw each scenario's automaton as DOT (and PNG when graphviz is installed)")
    g.add_argument("file", metavar="FILE.bp")
    g.add_argument("--out", metavar="DIR", default="graphs", help="output folder (default: graphs)")
    g.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="override a `const` (repeatable)")
    g.add_argument("--reduce", action="store_true", help="merge states with identical behaviour first")
    return p


def parse_sets(items: Sequence[str]) -> dict[str, Value]:
    from .compiler.semantics import parse_sets as parse

    try:
        return parse(items)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_check(args: argparse.Namespace) -> int:
    from .compiler.budget import Budget, Exhausted, memory_error, parse_size
    from .compiler.diagnostics import CompileError, Sources
    from .compiler.frontend import load
    from .compiler.safeio import printable
    from .verify.report import diagnostics_outcome, run_check

    overrides = parse_sets(args.set)
    if args.max_states is not None and args.max_states < 1:
        raise UsageError(f"--max-states must be at least 1, got {args.max_states}")
    if args.timeout is not None and not 0 < args.timeout < 1e9:
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if args.max_classes is not None and args.max_classes < 1:
        raise UsageError(f"--max-classes must be at least 1, got {args.max_classes}")
    if args.max_memory is not None:
        try:
            args.max_memory = parse_size(args.max_memory)
        except ValueError as exc:
            raise UsageError(f"--max-memory: {exc}") from None
    preflight(args)            # an unwritable --sarif or --dot is found before the work, not after the report
    budget = Budget(timeout=args.timeout, max_states=args.max_states, max_memory=args.max_memory,
                    max_classes=args.max_classes)
    sources = Sources()
    outcome: Outcome
    try:
        text, checked = load(args.file, overrides)
    except (Exhausted, MemoryError) as exc:
        hit = exc if isinstance(exc, Exhausted) else memory_error("reading and type-checking the program", budget)
        outcome = _bound_outcome(args, hit)
    except CompileError as exc:
        for name, src in exc.sources.items():      # every file the front end read (imports too)
            sources.add(name, src)
        outcome = diagnostics_outcome(args.file, exc.diagnostics, sources)
    else:
        for name, src in checked.sources.items():
            sources.add(name, src)
        sources.add(args.file, text)
        if args.front_end_only:
            outcome = diagnostics_outcome(args.file, checked.warnings, sources)
            n = len(checked.scenarios) + len(checked.rules) + len(checked.dnns)
            outcome.text = (f"{printable(args.file)}: front end ok ({len(checked.events)} events, {n} scenarios, "
                            "rules and dnns)")
        else:
            outcome = run_check(args, checked, sources, budget)
    return _finish(args, outcome)


def _finish(args: argparse.Namespace, outcome: Outcome) -> int:
    """Write the SARIF (atomically), then show the report: a write that fails is exit 2 before anything
    was printed, and `--json` prints exactly one document."""
    import json

    from .compiler.safeio import atomic_write_text

    if outcome.doc.get("exit_code") != outcome.exit_code:   # pragma: no cover - a bug in the report layer
        raise AssertionError(f"JSON exit_code {outcome.doc.get('exit_code')} != exit code {outcome.exit_code}")
    if args.sarif and outcome.sarif is not None:
        atomic_write_text(args.sarif, json.dumps(outcome.sarif, indent=2) + "\n")
    if args.json:
        print_json(outcome.doc)
    else:
        if outcome.errors:
            sys.stderr.write(outcome.errors)
        if outcome.text:
            print(outcome.text)
    return outcome.exit_code


def _bound_outcome(args: argparse.Namespace, hit: Any) -> Outcome:
    """A bound hit before the verifier started: exit 3 with which bound, where, and how to raise it."""
    from .compiler.diagnostics import check_envelope
    from .compiler.safeio import printable
    from .verify.report import Outcome, sarif_document

    bound = {"reason": hit.reason, "phase": hit.phase, "message": hit.message, "help": hit.hint}
    text = (f"{printable(args.file)}: INCOMPLETE: {printable(hit.message)}"
            + (f"\n  help: {printable(hit.hint)}" if hit.hint else ""))
    return Outcome(EXIT_INCOMPLETE, check_envelope(args.file, "incomplete", EXIT_INCOMPLETE, bound=bound), text,
                   sarif=sarif_document([], exit_code=EXIT_INCOMPLETE, success=True,
                                        notes=[("warning", hit.message)]))


def probe_writable(path: Path) -> None:
    """Create and remove a temp file beside `path`: the one honest test that it can be written (a
    read-only file system, a full quota or a missing folder all fail here; `os.access` misses some)."""
    from .compiler.safeio import OutputError, os_reason, temp_name

    tmp = temp_name(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise OutputError(path, os_reason(exc)) from None
    os.close(fd)
    try:
        os.unlink(tmp)
    except OSError:
        pass


def sarif_refusal(path: str, source: str | None) -> str | None:
    """Why `path` must not be replaced by a SARIF file (it is a folder, the program, a `.bp` source), or None."""
    p = Path(path)
    if p.is_dir():
        return "it is a directory"
    if p.exists():
        if source is not None and os.path.exists(source) and os.path.samefile(p, source):
            return "it is the program being checked"
        if p.suffix == ".bp":
            return "it is a `.bp` source; a SARIF file is not written over one"
    return None


def preflight(args: argparse.Namespace) -> None:
    """Check that `--sarif FILE` and `--dot DIR` can be written, before any work is done."""
    from .compiler.safeio import OutputError, make_dir

    if args.sarif:
        reason = sarif_refusal(args.sarif, args.file)
        if reason:
            raise UsageError(f"--sarif {args.sarif}: {reason}",
                             help="name a new file for the SARIF report, e.g. --sarif report.sarif")
        folder = Path(args.sarif).parent
        if not folder.is_dir():
            raise OutputError(args.sarif, f"its folder {folder} does not exist")
        probe_writable(Path(args.sarif))
    if args.dot:
        make_dir(Path(args.dot))
        probe_writable(Path(args.dot) / "product.dot")


class _Stdout:
    """Whether this process already printed its `--json` document (so an error after it adds none)."""

    printed = False


def print_json(doc: dict[str, Any]) -> None:
    """The one JSON document on stdout: built first, written at once; ASCII, so a control character in
    program text is an escape (`\\u001b`) and never reaches the terminal raw."""
    import json

    sys.stdout.write(json.dumps(doc, indent=2, ensure_ascii=True) + "\n")
    sys.stdout.flush()
    _Stdout.printed = True


def cmd_fmt(args: argparse.Namespace) -> int:
    """`bpc fmt`; with `--write` the file is replaced atomically (see `safeio`): on a full disk, a
    file-size limit or a read-only folder the source stays byte for byte as it was, no temp file is
    left, and the error is exit 2.  The permission bits are kept.  A symlink is resolved first and its
    target rewritten, so the link stays a link (replacing it would turn it into a copy).  A file with
    several hard links gets a new inode: the other names keep the old text."""
    from .compiler.diagnostics import CompileError, Sources, render_all
    from .compiler.fmt import format_source
    from .compiler.frontend import read_source
    from .compiler.safeio import atomic_write_text, printable

    sources = Sources()
    try:
        text = read_source(args.file)
        sources.add(args.file, text)
        out = format_source(text, args.file)
    except CompileError as exc:
        for name, src in exc.sources.items():
            sources.add(name, src)
        sys.stderr.write(render_all(exc.diagnostics, sources) + "\n")
        return EXIT_INPUT
    if args.check:
        if out != text:
            shown = printable(args.file)
            sys.stderr.write(f"{shown}: would be reformatted (run `bpc fmt --write {shown}`)\n")
            return EXIT_VIOLATION
        return EXIT_OK
    if args.write:
        if out != text:
            atomic_write_text(os.path.realpath(args.file), out)
        return EXIT_OK
    sys.stdout.write(out)
    return EXIT_OK


def _subparser(parser: argparse.ArgumentParser, command: str | None) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            sub: argparse.ArgumentParser = action.choices[command]
            return sub
    return None


def _is_json_check(raw: Sequence[str]) -> bool:
    """`bpc check ... --json` as typed (argparse also takes a unique prefix such as `--js`)."""
    return raw[:1] == ["check"] and any(len(a) >= 3 and "--json".startswith(a) for a in raw[1:])


def _scan_check(parser: argparse.ArgumentParser, raw: Sequence[str]) -> tuple[str | None, str | None]:
    """FILE.bp and the `--sarif` value of a `bpc check` command line that argparse could not read: the
    first word that is neither an option nor an option's value, and the word after `--sarif` (or a
    unique prefix of it) when that is not an option itself."""
    sub = _subparser(parser, "check")
    actions = [a for a in (sub._actions if sub else []) if a.option_strings]
    takes_value = {o for a in actions if a.nargs != 0 for o in a.option_strings}
    names = [o for a in actions for o in a.option_strings if o.startswith("--")]

    def full(tok: str) -> str:
        hits = [o for o in names if o.startswith(tok)]
        return tok if tok in names or len(hits) != 1 else hits[0]

    file = sarif = None
    pending: str | None = None
    for a in raw[1:]:
        if pending is not None:
            was, pending = pending, None
            if not a.startswith("-") or a[1:2].isdigit():      # a value (argparse takes `-1` as one too)
                if was == "--sarif":
                    sarif = a
                continue
        if a.startswith("-"):
            opt, eq, value = a.partition("=")
            opt = full(opt)
            if eq:
                if opt == "--sarif":
                    sarif = value
            elif opt in takes_value:
                pending = opt
        elif file is None:
            file = a
    return file, sarif


def _ignore_sigxfsz() -> None:
    """A file-size limit (`ulimit -f`) must be an error we report, not a kill: with SIGXFSZ ignored a
    write past the limit fails with EFBIG, which the atomic writers turn into exit 2, the old file kept.
    CPython ignores it at start-up too; this holds when bpc is embedded in a program that does not."""
    if hasattr(signal, "SIGXFSZ") and threading.current_thread() is threading.main_thread():
        try:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        except (OSError, ValueError):
            pass


def _fail(args: argparse.Namespace | None, file: str | None, as_json: bool, code: int, result: str,
          diag: Diagnostic, *, error: str | None = None, sarif: bool = True) -> int:
    """One exit for every failure of a command: the JSON envelope (`bpc check --json`, unless the report
    was already printed) and, for `bpc check --sarif FILE`, a SARIF saying the run did not succeed (so a
    previous run's file never survives naming a run that did not happen)."""
    import json

    from .compiler.diagnostics import check_envelope
    from .compiler.safeio import OutputError, atomic_write_text, printable

    if as_json and not _Stdout.printed:
        try:
            print_json(check_envelope(file, result, code, diagnostics=[diag], error=error or diag.message))
        except (OSError, ValueError):
            pass
    target = getattr(args, "sarif", None) if args is not None and args.command == "check" else None
    if sarif and target and sarif_refusal(target, file) is None:
        from .verify.report import sarif_from_diagnostics

        try:
            doc = sarif_from_diagnostics([], code, success=False, message=diag.message)   # no findings: a failed run
            atomic_write_text(target, json.dumps(doc, indent=2) + "\n")
        except OutputError as exc:
            sys.stderr.write(f"bpc: error: {printable(str(exc))}\n")
    return code


_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _numpy_without_blas_threads() -> None:
    """Import numpy with a one-thread OpenBLAS, for a `bpc check` process.

    The checker never calls BLAS (the explorer is integer and bit arithmetic), but OpenBLAS starts a
    thread per core as numpy loads: 0.08 s of `bpc check`'s start-up on a 2-core machine, more with
    more cores.  Only when this process is the `bpc` command (not a program calling :func:`main`,
    whose own numpy work would stay single-threaded), numpy is not loaded yet and the user chose no
    thread count; the variable is removed again at once, so nothing started later inherits it."""
    if "numpy" in sys.modules or any(name in os.environ for name in _BLAS_THREADS):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        import numpy  # noqa: F401
    finally:
        os.environ.pop("OPENBLAS_NUM_THREADS", None)


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 ok, 1 violation, 2 usage/input/output error, 3 incomplete, 70 a bug in bpc, 130
    interrupted.  `bpc check --json` prints exactly one JSON document for every one of them."""
    _ignore_sigxfsz()
    _Stdout.printed = False
    parser = build_parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    try:
        args, extra = parser.parse_known_args(raw)
        if extra:       # say it with the command's own usage, not the top-level one
            sub = _subparser(parser, getattr(args, "command", None))
            (sub or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    except _ArgError as exc:         # the command line could not be read
        if raw[:1] == ["check"]:
            from .compiler.diagnostics import file_diagnostic

            file, sarif = _scan_check(parser, raw)
            _fail(argparse.Namespace(command="check", sarif=sarif), file, _is_json_check(raw), EXIT_INPUT,
                  "error", file_diagnostic("usage", exc.message, exc.help))
        return EXIT_INPUT
    except SystemExit as exc:        # --help, --version
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    from .compiler.diagnostics import file_diagnostic
    from .compiler.safeio import OutputError, printable

    file = getattr(args, "file", None)
    as_json = args.command == "check" and bool(getattr(args, "json", False))
    try:
        if args.command == "check":
            if argv is None:
                _numpy_without_blas_threads()
            return cmd_check(args)
        if args.command == "run":
            from .runtime.cli_run import cmd_run

            return cmd_run(args)
        if args.command == "experiment":
            from .experiments import cmd_experiment

            return cmd_experiment(args)
        if args.command == "train":
            from .experiments import cmd_train

            return cmd_train(args)
        if args.command == "fmt":
            return cmd_fmt(args)
        if args.command == "graph":
            from .graphcmd import cmd_graph

            return cmd_graph(args)
    except UsageError as exc:
        hint = exc.help or f"run `bpc {args.command} --help` for the options"
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        return _fail(args, file, as_json, EXIT_INPUT, "error", file_diagnostic("usage", str(exc), hint))
    except OutputError as exc:       # any file bpc writes: the old one is untouched, no temp file is left
        hint = (f"nothing was replaced at {exc.path}; check the free space, the file-size limit (`ulimit -f`) "
                "and the folder's permissions, or name another path")
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        same = getattr(args, "sarif", None) is not None and os.path.abspath(args.sarif) == os.path.abspath(exc.path)
        return _fail(args, file, as_json, EXIT_INPUT, "error", file_diagnostic("output", str(exc), hint, exc.path),
                     sarif=not same)
    except (InputError, IncompleteError) as exc:   # any other refusal or bound: its class names the code
        code = exc.exit_code
        hint = getattr(exc, "help", None) or f"run `bpc {args.command} --help` for the options"
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        return _fail(args, file, as_json, code, "error" if code == EXIT_INPUT else "incomplete",
                     file_diagnostic("usage" if code == EXIT_INPUT else "incomplete", str(exc), hint))
    except BrokenPipeError:  # `bpc check ... | head`: the reader left; not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        except OSError:
            pass
        return EXIT_OK
    except KeyboardInterrupt:
        sys.stderr.write("bpc: interrupted\n")
        return _fail(args, file, as_json, 130, "interrupted",
                     file_diagnostic("interrupted", "interrupted (SIGINT)", "run it again to finish", file))
    except Exception as exc:  # a bug in bpc, never the user's input
        what = f"{type(exc).__name__}: {exc}"
        hint = "this is a bug in bpc; please report it with the input file (BPC_DEBUG=1 shows the traceback)"
        sys.stderr.write(f"bpc: internal error: {printable(what)}\n  {hint}\n")
        if os.environ.get("BPC_DEBUG"):
            import traceback

            traceback.print_exc()
        return _fail(args, file, as_json, EXIT_INTERNAL, "internal-error",
                     file_diagnostic("internal-error", f"internal error: {what}", hint, file), error=what)
    parser.print_help()
    return EXIT_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
