"""What several commands share: the exit codes' text under `--help`, `--set` (one option, one parser, one usage error), the probe that an
output path can be written before the work starts, and where the shipped rules and models live."""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..compiler.errors import UsageError

if TYPE_CHECKING:
    from ..compiler.types import Value

EXIT_CODES = """exit codes (bpc check; `bpc run` uses 1 for an episode that deadlocked or violated something):
  0   checked, no violation
  1   a violation was found (deadlock, assertion, range, hot, stall, livelock, blocked modification,
      dead rule), replayed concretely
  2   usage or input error (bad .bp file, bad option)
  3   incomplete: a bound (--max-states, --timeout, --max-memory, --max-classes) was hit in some
      phase, or every violation found is possibly spurious (its concrete replay diverged)
  70  internal error (a bug in bpc: please report it)
"""


def add_set_option(parser: argparse.ArgumentParser, help: str) -> None:
    """`--set NAME=VALUE` (repeatable): override a `const` of the program."""
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[], help=help)


def parse_sets(items: Sequence[str]) -> dict[str, Value]:
    """The `--set` values, parsed by the front end's own reader; a bad one is a usage error (exit 2)."""
    from ..compiler.semantics import parse_sets as parse

    try:
        return parse(items)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def probe_writable(path: Path) -> None:
    """Create and remove a temp file beside `path`: the one honest test that it can be written (a
    read-only file system, a full quota or a missing folder all fail here; `os.access` misses some)."""
    from ..compiler.safeio import OutputError, os_reason, temp_name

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


def claim_out(out: Path, first: str) -> None:
    """Find an output folder that cannot be written (a file in the way, read-only, full) before the
    minutes of work, not after them; every file is then replaced atomically (an OutputError is exit 2)."""
    from ..compiler.safeio import make_dir

    make_dir(out)
    probe_writable(out / first)


def package_root() -> Path:
    """Where rules/ and models/ live: the checkout when run from one, else the installed package data."""
    here = Path(__file__).resolve().parent.parent.parent
    if (here / "rules").is_dir() and (here / "models").is_dir():
        return here
    from importlib import resources

    return Path(str(resources.files("bpc")))
