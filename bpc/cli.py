"""The `bpc` command line.  Exit codes: 0 ok, 1 violation, 2 input error, 3 incomplete, 70 internal."""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from collections.abc import Sequence
from typing import Any

from . import __version__
from .compiler.check import parse_override
from .compiler.diagnostics import CompileError, Diagnostic, Sources, render_all
from .compiler.types import Value

EXIT_OK, EXIT_VIOLATION, EXIT_INPUT, EXIT_INCOMPLETE, EXIT_INTERNAL = 0, 1, 2, 3, 70

EPILOG = """exit codes (bpc check; `bpc run` uses 1 for an episode that deadlocked or violated something):
  0   checked, no violation
  1   a violation was found (deadlock, assertion, range, hot, stall, livelock, blocked modification,
      dead rule), replayed concretely
  2   usage or input error (bad .bp file, bad option)
  3   incomplete: a bound (--max-states, --timeout, --max-memory, --max-classes) was hit in some
      phase, or every violation found is possibly spurious (its concrete replay diverged)
  70  internal error (a bug in bpc: please report it)
"""


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # argparse would exit 2 with its own text; keep the code, improve the words
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n  help: run `{self.prog} --help` for the options\n")
        raise SystemExit(EXIT_INPUT)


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
    out: dict[str, Value] = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"--set expects NAME=VALUE, got `{item}`")
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = parse_override(value)
        except ValueError as exc:
            raise UsageError(f"--set {name}: {exc}") from None
    return out


def emit_diagnostics(diags: Sequence[Diagnostic], sources: Sources, as_json: bool, file: str) -> None:
    ordered = sorted(diags, key=lambda d: (d.span.file, d.span.line, d.span.column))
    if as_json:
        json.dump({"version": 1, "file": file, "complete": False, "result": "error", "stop_reason": None,
                   "possibly_spurious": False, "stats": {}, "violations": [], "warnings": [], "imprecision": [],
                   "diagnostics": [d.to_json() for d in ordered]}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif ordered:
        sys.stderr.write(render_all(ordered, sources) + "\n")


def cmd_check(args: argparse.Namespace) -> int:
    from .compiler.frontend import load

    sources = Sources()
    overrides = parse_sets(args.set)
    if args.max_states is not None and args.max_states < 1:
        raise UsageError(f"--max-states must be at least 1, got {args.max_states}")
    if args.timeout is not None and not 0 < args.timeout < 1e9:
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if args.max_classes is not None and args.max_classes < 1:
        raise UsageError(f"--max-classes must be at least 1, got {args.max_classes}")
    if args.max_memory is not None:
        from .compiler.budget import parse_size

        try:
            args.max_memory = parse_size(args.max_memory)
        except ValueError as exc:
            raise UsageError(f"--max-memory: {exc}") from None
    from .compiler.budget import Budget, Exhausted, memory_error

    budget = Budget(timeout=args.timeout, max_states=args.max_states, max_memory=args.max_memory,
                    max_classes=args.max_classes)
    try:
        text, checked = load(args.file, overrides)
    except (Exhausted, MemoryError) as exc:
        hit = exc if isinstance(exc, Exhausted) else memory_error("reading and type-checking the program", budget)
        return _bound_exit(args, hit)
    except CompileError as exc:
        for name, src in exc.sources.items():      # every file the front end read (imports too)
            sources.add(name, src)
        emit_diagnostics(exc.diagnostics, sources, args.json, args.file)
        return EXIT_INPUT
    for name, src in checked.sources.items():
        sources.add(name, src)
    sources.add(args.file, text)
    if args.front_end_only or not _has_verifier():
        emit_diagnostics(checked.warnings, sources, args.json, args.file)
        if not args.json:
            n = len(checked.scenarios) + len(checked.rules) + len(checked.dnns)
            print(f"{args.file}: front end ok ({len(checked.events)} events, {n} scenarios, rules and dnns)")
        return EXIT_OK
    from .verify.report import run_check  # the verifier issue plugs in here

    return int(run_check(args, checked, sources, budget))


def _bound_exit(args: argparse.Namespace, hit: Any) -> int:
    """A bound hit before the verifier started: exit 3 with which bound, where, and how to raise it."""
    if args.json:
        from .verify.report import error_json

        json.dump(error_json(args.file, "incomplete", exit_code=EXIT_INCOMPLETE,
                             bound={"reason": hit.reason, "phase": hit.phase, "message": hit.message,
                                    "help": hit.hint}), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"{args.file}: INCOMPLETE: {hit.message}" + (f"\n  help: {hit.hint}" if hit.hint else ""))
    return EXIT_INCOMPLETE


def cmd_fmt(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .compiler.fmt import format_source
    from .compiler.frontend import read_source

    sources = Sources()
    try:
        text = read_source(args.file)
        sources.add(args.file, text)
        out = format_source(text, args.file)
    except CompileError as exc:
        emit_diagnostics(exc.diagnostics, sources, False, args.file)
        return EXIT_INPUT
    if args.check:
        if out != text:
            sys.stderr.write(f"{args.file}: would be reformatted (run `bpc fmt --write {args.file}`)\n")
            return EXIT_VIOLATION
        return EXIT_OK
    if args.write:
        if out != text:
            Path(args.file).write_text(out, encoding="utf-8")
        return EXIT_OK
    sys.stdout.write(out)
    return EXIT_OK


def _has_verifier() -> bool:
    try:
        import importlib

        importlib.import_module("bpc.verify.report")
        return True
    except ImportError:
        return False


def _subparser(parser: argparse.ArgumentParser, command: str | None) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            sub: argparse.ArgumentParser = action.choices[command]
            return sub
    return None


def _error_json(file: str | None, error: str, result: str, code: int) -> None:
    """`bpc check --json` prints one valid document even on a usage or internal error."""
    doc: dict[str, Any] = {"version": 1, "file": file, "complete": False, "result": result, "verdict": result,
                           "exit_code": code, "stop_reason": None, "possibly_spurious": False, "stats": {},
                           "violations": [], "warnings": [], "imprecision": [], "diagnostics": [], "error": error}
    try:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    except (OSError, ValueError):
        pass


def _internal_json(args: argparse.Namespace, exc: BaseException) -> None:
    _error_json(getattr(args, "file", None), f"{type(exc).__name__}: {exc}", "internal-error", EXIT_INTERNAL)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:       # say it with the command's own usage, not the top-level one
            sub = _subparser(parser, getattr(args, "command", None))
            (sub or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:
        code = int(exc.code or 0)
        raw = list(sys.argv[1:] if argv is None else argv)
        if code == EXIT_INPUT and raw[:1] == ["check"] and "--json" in raw:
            _error_json(next((a for a in raw[1:] if not a.startswith("-")), None), "bad command line (see stderr)",
                        "error", EXIT_INPUT)
        return code
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    try:
        if args.command == "check":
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
        sys.stderr.write(f"bpc: error: {exc}\n")
        if args.command == "check" and getattr(args, "json", False):
            _error_json(getattr(args, "file", None), str(exc), "error", EXIT_INPUT)
        return EXIT_INPUT
    except BrokenPipeError:  # `bpc check ... | head`: the reader left; not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        except OSError:
            pass
        return EXIT_OK
    except KeyboardInterrupt:
        sys.stderr.write("bpc: interrupted\n")
        return 130
    except Exception as exc:  # a bug in bpc, never the user's input
        sys.stderr.write(f"bpc: internal error: {type(exc).__name__}: {exc}\n"
                         "  this is a bug in bpc; please report it with the input file\n")
        if args.command == "check" and getattr(args, "json", False):
            _internal_json(args, exc)
        if os.environ.get("BPC_DEBUG"):
            traceback.print_exc()
        return EXIT_INTERNAL
    parser.print_help()
    return EXIT_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
