"""The `bpc` command line: the parser assembled from every command's options (bpc/commands/) and
:func:`main`, which runs the command and maps what escapes to an exit code.  Exit codes (compiler/errors.py):
0 ok, 1 violation, 2 input error, 3 incomplete, 70 internal, 130 interrupted."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from . import __version__
from .commands import COMMANDS, command_module
from .commands.common import EXIT_CODES
from .compiler.errors import (
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    IncompleteError,
    InputError,
    UsageError,
)

if TYPE_CHECKING:
    from .compiler.diagnostics import Diagnostic

# Start-up: `bpc --version` and `bpc --help` import this module, argparse and the command modules
# (bpc/commands/, their parsers), nothing else; every compiler, verifier and runtime module is
# imported inside the command that needs it (tests/test_startup.py holds this).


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
                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"bpc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        command_module(name).add_parser(sub)
    return p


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


def _fail(args: argparse.Namespace, code: int, result: str, diag: Diagnostic, *, error: str | None = None,
          write_sarif: bool = True) -> int:
    """One exit for every failure of a command: `bpc check` owes its `--json` reader the JSON error
    envelope and its `--sarif` file a run that did not succeed (bpc/commands/check.py's ``fail``);
    the other commands have said it on stderr.  Returns ``code``."""
    if args.command != "check":
        return code
    from .commands.check import fail

    return fail(getattr(args, "file", None), getattr(args, "sarif", None), bool(getattr(args, "json", False)),
                code, result, diag, error=error, write_sarif=write_sarif)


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
    from .commands import check

    _ignore_sigxfsz()
    check.start()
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
            _fail(argparse.Namespace(command="check", file=file, sarif=sarif, json=_is_json_check(raw)),
                  EXIT_INPUT, "error", file_diagnostic("usage", exc.message, exc.help))
        return EXIT_INPUT
    except SystemExit as exc:        # --help, --version
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT
    from .compiler.diagnostics import file_diagnostic
    from .compiler.safeio import OutputError, printable

    file = getattr(args, "file", None)
    try:
        if args.command == "check" and argv is None:
            _numpy_without_blas_threads()
        code: int = command_module(args.command).execute(args)
        return code
    except UsageError as exc:
        hint = exc.help or f"run `bpc {args.command} --help` for the options"
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        return _fail(args, EXIT_INPUT, "error", file_diagnostic("usage", str(exc), hint))
    except OutputError as exc:       # any file bpc writes: the old one is untouched, no temp file is left
        hint = (f"nothing was replaced at {exc.path}; check the free space, the file-size limit (`ulimit -f`) "
                "and the folder's permissions, or name another path")
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        same = getattr(args, "sarif", None) is not None and os.path.abspath(args.sarif) == os.path.abspath(exc.path)
        return _fail(args, EXIT_INPUT, "error", file_diagnostic("output", str(exc), hint, exc.path),
                     write_sarif=not same)
    except (InputError, IncompleteError) as exc:   # any other refusal or bound: its class names the code
        code = exc.exit_code
        hint = getattr(exc, "help", None) or f"run `bpc {args.command} --help` for the options"
        sys.stderr.write(f"bpc: error: {printable(str(exc))}\n  help: {printable(hint)}\n")
        return _fail(args, code, "error" if code == EXIT_INPUT else "incomplete",
                     file_diagnostic("usage" if code == EXIT_INPUT else "incomplete", str(exc), hint))
    except BrokenPipeError:  # `bpc check ... | head`: the reader left; not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        except OSError:
            pass
        return EXIT_OK
    except KeyboardInterrupt:
        sys.stderr.write("bpc: interrupted\n")
        return _fail(args, EXIT_INTERRUPTED, "interrupted",
                     file_diagnostic("interrupted", "interrupted (SIGINT)", "run it again to finish", file))
    except Exception as exc:  # a bug in bpc, never the user's input
        what = f"{type(exc).__name__}: {exc}"
        hint = "this is a bug in bpc; please report it with the input file (BPC_DEBUG=1 shows the traceback)"
        sys.stderr.write(f"bpc: internal error: {printable(what)}\n  {hint}\n")
        if os.environ.get("BPC_DEBUG"):
            import traceback

            traceback.print_exc()
        return _fail(args, EXIT_INTERNAL, "internal-error",
                     file_diagnostic("internal-error", f"internal error: {what}", hint, file), error=what)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
