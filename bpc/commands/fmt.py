"""`bpc fmt FILE.bp`: print, rewrite (`--write`) or test (`--check`) the canonical layout (compiler/fmt.py)."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, NamedTuple

from ..compiler.errors import EXIT_INPUT, EXIT_OK, EXIT_VIOLATION


def add_parser(sub: Any) -> None:
    f = sub.add_parser("fmt", help="print a .bp file in canonical layout (comments kept)",
                       description="Print FILE.bp in canonical layout: spacing, indentation and blank lines; "
                       "comments and the program itself are never changed.")
    f.add_argument("file", metavar="FILE.bp")
    mode = f.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the file in place")
    mode.add_argument("--check", action="store_true", help="exit 1 if the file is not formatted (CI)")


class FmtRequest(NamedTuple):
    """`bpc fmt`'s command line: the file, and at most one of rewriting it or testing it."""

    file: str
    write: bool = False
    check: bool = False


def execute(args: argparse.Namespace) -> int:
    return fmt(FmtRequest(args.file, write=args.write, check=args.check))


def fmt(req: FmtRequest) -> int:
    """`bpc fmt`; with `--write` the file is replaced atomically (see `safeio`): on a full disk, a
    file-size limit or a read-only folder the source stays byte for byte as it was, no temp file is
    left, and the error is exit 2.  The permission bits are kept.  A symlink is resolved first and its
    target rewritten, so the link stays a link (replacing it would turn it into a copy).  A file with
    several hard links gets a new inode: the other names keep the old text."""
    from ..compiler.diagnostics import CompileError, Sources, render_all
    from ..compiler.fmt import format_source
    from ..compiler.frontend import read_source
    from ..compiler.safeio import atomic_write_text, printable

    sources = Sources()
    try:
        text = read_source(req.file)
        sources.add(req.file, text)
        out = format_source(text, req.file)
    except CompileError as exc:
        for name, src in exc.sources.items():
            sources.add(name, src)
        sys.stderr.write(render_all(exc.diagnostics, sources) + "\n")
        return EXIT_INPUT
    if req.check:
        if out != text:
            shown = printable(req.file)
            sys.stderr.write(f"{shown}: would be reformatted (run `bpc fmt --write {shown}`)\n")
            return EXIT_VIOLATION
        return EXIT_OK
    if req.write:
        if out != text:
            atomic_write_text(os.path.realpath(req.file), out)
        return EXIT_OK
    sys.stdout.write(out)
    return EXIT_OK
