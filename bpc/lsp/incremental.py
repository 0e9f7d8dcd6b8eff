"""Parsing a document as it is typed: one top-level declaration at a time, each kept while its text
and its first line stay the same, so a keystroke re-parses one declaration, not the file.

The file is cut where a line starts a declaration (a keyword in column 1, as the syntax-error
recovery cuts it: compiler/syntax_errors.py's ``decl_lines``).  Each piece is parsed on its own, after
as many blank lines as precede it in the file, so every span is the one the whole file's parse gives
(a run of newlines is one token: the padding costs nothing).  The module is the pieces' declarations
in order.  Whenever anything is not plain (a byte order mark, a piece that does not parse on its
own), the whole file is parsed instead, so the diagnostics are always exactly the CLI's;
tests/test_lsp_incremental.py compares both ways on every `.bp` file of the repository.
"""

from __future__ import annotations

from ..compiler import ast as A
from ..compiler.diagnostics import CompileError
from ..compiler.parse import parse
from ..compiler.syntax_errors import decl_lines


class IncrementalParser:
    """The parse of one document's successive versions; keeps the pieces of the latest one."""

    def __init__(self) -> None:
        self._pieces: dict[tuple[int, str], tuple[A.Decl, ...]] = {}
        #: pieces parsed by the last call, and pieces taken from the previous one (for the tests)
        self.parsed = 0
        self.reused = 0

    def parse(self, text: str, file: str) -> A.Module:
        """The module of ``text`` (raises CompileError exactly as compiler/parse.py's ``parse``)."""
        self.parsed = self.reused = 0
        if text.startswith("\ufeff"):
            return parse(text, file)
        lines = text.split("\n")
        starts = sorted({0, *decl_lines(text)})
        pieces: dict[tuple[int, str], tuple[A.Decl, ...]] = {}
        decls: list[A.Decl] = []
        for begin, end in zip(starts, [*starts[1:], len(lines)], strict=True):
            key = (begin, "\n".join(lines[begin:end]))
            got = self._pieces.get(key)
            if got is None:
                try:
                    got = parse("\n" * begin + key[1], file).decls
                except CompileError:
                    self._pieces = {}
                    return parse(text, file)       # the whole file's diagnostics, as the CLI gives them
                self.parsed += 1
            else:
                self.reused += 1
            pieces[key] = got
            decls.extend(got)
        self._pieces = pieces
        return A.Module(file, tuple(decls))
