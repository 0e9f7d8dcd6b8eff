"""The LALR parser for `.bp` and the post-lexer that makes newlines mean "end of statement".

Newlines are significant only where a statement could end.  The post-lexer drops a newline
inside brackets, after a token that cannot end a statement (an operator, `,`, `{`, `->`...), at
the start of the file, and before a token that cannot start one (`}`, `else`, `then`, `->`, `and`,
`or`).
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import lru_cache
from importlib import resources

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


@lru_cache(maxsize=1)
def parser() -> Lark:
    """The shared LALR parser (built once per process; lark caches the tables on disk too)."""
    return Lark(
        grammar_text(),
        parser="lalr",
        lexer="basic",
        postlex=StatementLexer(),
        propagate_positions=True,
        maybe_placeholders=True,
    )


@lru_cache(maxsize=1)
def raw_lexer() -> Lark:
    """The same grammar without the newline post-lexer: for tools that need every token (`bpc fmt`)."""
    return Lark(grammar_text(), parser="lalr", lexer="basic")


def raw_tokens(text: str) -> list[Token]:
    """Every token, comments, blanks and newlines included."""
    return list(raw_lexer().lex(text, dont_ignore=True))


def parse_tree(text: str) -> Tree:
    """Parse `.bp` source into a lark tree; lark exceptions propagate to the caller."""
    return parser().parse(text)
