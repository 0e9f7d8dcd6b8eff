"""Renaming a symbol: every place the index says it is named, in the file and the files it imports.

Refused, with the reason, when the new name is not an identifier, is a keyword, or is taken where
it would clash (a top-level name anywhere in the program, since names are global; a field of the
same event, a member of the same enum, a state of the same scenario, a local of the same scenario or
rule); and when any of the places does not read the old name (the index would be wrong there, so
nothing is changed rather than something broken).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

from ..compiler.diagnostics import Span
from ..compiler.errors import InputError
from .complete import keywords
from .index import Index, Key, source_text

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
#: symbols in one global namespace (docs/language.md: "names are global")
GLOBAL = ("event", "const", "enum", "set", "scenario", "rule", "dnn")


class RenameError(InputError, ValueError):
    """Why a rename is refused (the client shows the message)."""


def _clashes(ix: Index, key: Key, new: str) -> Key | None:
    if key[0] in GLOBAL:
        return next((k for k in ix.symbols if k[0] in GLOBAL and k[1] == new), None)
    candidate = (*key[:-1], new)
    return candidate if candidate in ix.symbols else None


def places(ix: Index, key: Key, new: str, sources: Mapping[str, str]) -> list[Span]:
    """The spans to replace by ``new`` (raises :class:`RenameError`)."""
    sym = ix.symbols[key]
    if not _IDENT.match(new):
        raise RenameError(f"`{new}` is not a name (letters, digits and `_`, not starting with a digit)")
    if new in keywords():
        raise RenameError(f"`{new}` is a keyword of the language")
    if new == sym.name:
        return []
    taken = _clashes(ix, key, new)
    if taken is not None:
        raise RenameError(f"`{new}` is already the name of {ix.symbols[taken].kind} `{new}` "
                          f"(line {ix.symbols[taken].span.line} of {ix.symbols[taken].span.file})")
    spans = ix.references(key)
    wrong = [s for s in spans if source_text(dict(sources), s) != sym.name]
    if wrong:
        raise RenameError(f"cannot rename `{sym.name}` safely: {wrong[0]} does not read `{sym.name}`")
    return spans
