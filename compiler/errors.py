"""The one root of every exception bpc defines, and the exit code each one means.

Why one root: the CLI maps an escaped exception to an exit code in one place (``except BpcError as
exc: return exc.exit_code``) instead of listing every class, and a caller of the Python API can catch
everything bpc raises on purpose with one ``except BpcError``.  A class keeps its older base too where
code (or a user) catches it by that base, e.g. ``DomainTooLarge(InputError, ValueError)``.

The hierarchy (``exit_code`` is a class attribute; see docs/cli.md for what each code promises)::

    BpcError                      70  internal: a bpc exception that escaped to the CLI is a bug
    ├── InputError                 2  the input or the command line is refused, with a reason
    │   ├── compiler.diagnostics.CompileError   the program has errors (file:line:col, help:)
    │   ├── compiler.safeio.OutputError         a file bpc writes could not be written
    │   ├── compiler.types.DomainTooLarge       a finite type too large to enumerate (also ValueError)
    │   ├── runtime.plan.PlanError              the runtime cannot run what the program uses
    │   ├── runtime.dnn.ModelError              a model file that cannot serve a dnn binding
    │   ├── runtime.env.EnvNotFound             no such environment (also LookupError)
    │   ├── runtime.runfolder.FolderError       an --out folder that cannot be used as asked
    │   └── UsageError                          a bad option value or combination (any command)
    ├── IncompleteError            3  a bound was hit or a question is undecided: an honest "incomplete"
    │   ├── compiler.budget.Exhausted           time, memory, states or classes bound hit
    │   ├── verify.report.BoundHit              Exhausted, with the statistics gathered so far
    │   ├── verify.cubes.TooManyCubes           more abstract cubes than the bound
    │   └── verify.replay.Undecided             the replay of a witness cannot tell
    └── (internal, 70)            control flow inside one module, caught there; never reach the CLI
        runtime.exprs.RunError, ExprError       an expression failed: becomes an episode outcome
        compiler.semantics.FoldError            a constant that cannot be folded: becomes a diagnostic
        runtime.exprs.Unsupported, runtime.vm._Unfit   the fast path declines; the slower one runs
        runtime.shield.ShieldDeadlock           every output is blocked (Python API; also RuntimeError)
        verify.cubes._Undecided, verify.abstraction._NoZ3, verify.replay._Diverged, bpc.commands.graph._DotFailed

``bpc run`` uses exit 1 for an episode that failed; that is a result, not an exception.
tests/test_errors.py checks that every exception class in the package derives from ``BpcError`` and
that the CLI's exit codes are the ones named here.
"""

from __future__ import annotations

# The exit codes of every command, in one place (docs/cli.md lists them for users).
EXIT_OK = 0            # checked and nothing found; every episode ended normally
EXIT_VIOLATION = 1     # a violation (check), a failed episode (run), a file not formatted (fmt --check)
EXIT_INPUT = 2         # usage or input error: a bad .bp file, option, model or folder
EXIT_INCOMPLETE = 3    # a bound was hit, or every violation found is possibly spurious
EXIT_INTERNAL = 70     # a bug in bpc
EXIT_INTERRUPTED = 130 # SIGINT, as shells report it


class BpcError(Exception):
    """Root of bpc's exceptions; ``exit_code`` is what the CLI returns if one reaches it."""

    exit_code: int = EXIT_INTERNAL


class InputError(BpcError):
    """The input or the command line is refused with a reason: exit 2."""

    exit_code = EXIT_INPUT


class IncompleteError(BpcError):
    """A bound was hit or a question could not be decided: exit 3, never a wrong answer."""

    exit_code = EXIT_INCOMPLETE


class UsageError(InputError):
    """A bad option value or combination, in any command: exit 2 with the message and a ``help:`` line.

    One class for every command (the runtime raises it for `bpc run`'s options too), so the CLI has one
    handler; ``help`` None means "run `bpc COMMAND --help`", filled in by the CLI."""

    def __init__(self, message: str, help: str | None = None) -> None:
        super().__init__(message)
        self.help = help
