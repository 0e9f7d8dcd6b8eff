"""`bpc lsp`: the language server on stdin/stdout (bpc/lsp/, docs/editors.md).

pygls is an optional dependency (`pip install 'bpc[lsp]'`), imported only here, when the command
runs: `bpc --version` and the other commands never load it."""

from __future__ import annotations

import argparse
from typing import Any

from ..compiler.errors import EXIT_OK, UsageError


def add_parser(sub: Any) -> None:
    p = sub.add_parser("lsp", help="run the language server (diagnostics, hover, completion, check on save)",
                       description="Run the bpc language server on stdin/stdout for an editor: diagnostics as you "
                       "type, hover, go to definition, references, completion, the outline, formatting, and "
                       "the model check on save.  Setting up VS Code, Neovim or Emacs: docs/editors.md.")
    p.add_argument("--stdio", action="store_true",
                   help="talk over stdin/stdout (the default and only transport; accepted because clients pass it)")


def execute(args: argparse.Namespace) -> int:
    try:
        from ..lsp.server import serve
    except ImportError as exc:
        if (exc.name or "").partition(".")[0] not in ("pygls", "lsprotocol", "cattrs"):
            raise
        missing = (exc.name or "pygls").partition(".")[0]
        raise UsageError(f"`bpc lsp` needs pygls, which is not installed (no module `{missing}`)",
                         help="install bpc[lsp]: pip install 'bpc[lsp]' (pygls 2.1.1)") from None

    serve()
    return EXIT_OK
