"""The LALR parser for `.bp` and the post-lexer that makes newlines mean "end of statement".

Newlines are significant only where a statement could end.  The post-lexer drops a newline
inside brackets, after a token that cannot end a statement (an operator, `,`, `{`, `->`...), at
the start of the file, and before a token that cannot start one (`}`, `else`, `then`, `->`, `and`,
`or`).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import stat
import sys
from collections.abc import Iterator
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import lark
from lark import Lark, Token, Tree

NEWLINE = "_NL"

#: tokens after which a newline continues the statement
_CONTINUES = frozenset({
    "LBRACE", "LPAR", "LSQB", "COMMA", "COLON", "EQUAL", "PLUS", "MINUS", "STAR", "SLASH", "PERCENT",
    "COMP_OP", "DOTDOT", "DOT", "ARROW", "POW", "AND", "OR", "NOT", "IS", "IF", "THEN", "ELSE",
    "DO", "AS", "EXCEPT", "UNTIL", "WHEN", "ON", "MODIFY", "PICK",
})
#: tokens that never start a statement: a newline before one continues the statement
_NEVER_START = frozenset({"RBRACE", "RPAR", "RSQB", "ELSE", "THEN", "ARROW", "AND", "OR"})
_OPEN = frozenset({"LPAR", "LSQB"})
_CLOSE = frozenset({"RPAR", "RSQB"})


class StatementLexer:
    """lark post-lexer: keeps only the newlines that end a statement, collapsed to one."""

    always_accept = (NEWLINE,)

    def process(self, stream: Iterator[Token]) -> Iterator[Token]:
        depth = 0
        prev: Token | None = None
        pending: Token | None = None
        for tok in stream:
            if tok.type == NEWLINE:
                if depth == 0 and prev is not None and prev.type not in _CONTINUES and pending is None:
                    pending = tok
                continue
            if pending is not None:
                if tok.type not in _NEVER_START:
                    yield pending
                pending = None
            if tok.type in _OPEN:
                depth += 1
            elif tok.type in _CLOSE:
                depth = max(0, depth - 1)
            yield tok
            prev = tok
        # a trailing newline is never needed by the grammar


@lru_cache(maxsize=1)
def grammar_text() -> str:
    return resources.files(__package__).joinpath("bp.lark").read_text(encoding="utf-8")


def _cache_dir() -> Path | None:
    """Where the parser tables are cached, or None when there is no safe place.

    Next to bpc's own byte code (``grammar/__pycache__``), as Python keeps its ``.pyc`` files and
    numba its kernels: bpc writes nothing outside the install and the folders a user names.
    ``BPC_CACHE_DIR`` names another folder (tests, read-only installs).  lark's cache is a pickle, so
    the folder is used only when no one else may write it and it belongs to whoever owns this file
    (then it is exactly as trusted as the code that reads it) or, for ``BPC_CACHE_DIR``, to this user.
    A read-only install whose folder does not exist yet caches nothing: every process builds the
    tables again (0.4 s) and writes nothing."""
    named = os.environ.get("BPC_CACHE_DIR")
    folder = Path(named) if named else Path(__file__).resolve().parent / "__pycache__"
    try:
        if named:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        elif not folder.is_dir():
            folder.mkdir(exist_ok=True)
        st = folder.lstat()
        owner = os.getuid() if named and hasattr(os, "getuid") else Path(__file__).stat().st_uid
    except (OSError, RuntimeError):         # a read-only install, a file in the way
        return None
    private = stat.S_ISDIR(st.st_mode) and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    return folder if private and st.st_uid == owner else None


def _build(kind: str, **options: Any) -> Lark:
    """``Lark(grammar, **options)``, its LALR tables cached on disk.

    Building the tables takes about 0.4 s, more than a whole `bpc check` of a small program; loading
    them takes 0.03 s.  The file (lark's own ``save``, after a line with the digest) is named by a
    digest of the grammar, the options and lark's and Python's versions, so a changed grammar gets a
    file of its own; it is written atomically, so a concurrent reader never sees half of one, and a
    file that does not load for any reason is rebuilt and replaced.  Without a cache folder nothing
    is written."""
    text = grammar_text()
    folder = _cache_dir()
    if folder is None:
        return Lark(text, **options)
    key = repr((text, sorted((k, repr(v) if k != "postlex" else type(v).__qualname__) for k, v in options.items()),
                lark.__version__, sys.version_info[:2], kind))
    digest = hashlib.sha256(key.encode()).hexdigest()
    path = folder / f"parser-{kind}-{digest[:24]}.lark"
    header = f"bpc-parser {digest}\n".encode()
    try:
        with open(path, "rb") as fh:
            if fh.readline() == header:
                loaded = Lark.load(fh)
                if isinstance(loaded, Lark):
                    return loaded
    except Exception:  # noqa: BLE001 - missing, unreadable or damaged: build it again
        pass
    built = Lark(text, **options)
    from bpc.compiler.safeio import OutputError, atomic_open

    try:
        with atomic_open(path, "wb") as out:
            out.write(header)
            built.save(out)
    except (OutputError, OSError, pickle.PicklingError):
        pass                                    # a full disk or a read-only cache: no cache, same parser
    return built


@lru_cache(maxsize=1)
def parser() -> Lark:
    """The shared LALR parser (built once per process, its tables cached on disk: see :func:`_build`)."""
    return _build(
        "bp",
        parser="lalr",
        lexer="basic",
        postlex=StatementLexer(),
        propagate_positions=True,
        maybe_placeholders=True,
    )


@lru_cache(maxsize=1)
def raw_lexer() -> Lark:
    """The same grammar without the newline post-lexer: for tools that need every token (`bpc fmt`)."""
    return _build("raw", parser="lalr", lexer="basic")


def raw_tokens(text: str) -> list[Token]:
    """Every token, comments, blanks and newlines included."""
    return list(raw_lexer().lex(text, dont_ignore=True))


def parse_tree(text: str) -> Tree:
    """Parse `.bp` source into a lark tree; lark exceptions propagate to the caller."""
    return parser().parse(text)
