"""A Pygments lexer for `.bp` files (behavioral programs and DNN override rules).

Registered through the ``pygments.lexers`` entry point, so ``pygmentize -l bpc file.bp`` and
``pygmentize file.bp`` work once bpc is installed. The keyword lists below mirror the quoted word
terminals of ``grammar/bp.lark``; ``tests/test_editors.py`` checks that they cannot drift apart.
"""

from __future__ import annotations

import re
from typing import Any, ClassVar

from pygments.lexer import RegexLexer, bygroups, default, include, words
from pygments.token import (
    Comment,
    Error,
    Keyword,
    Name,
    Number,
    Operator,
    Punctuation,
    String,
    Whitespace,
)

__all__ = [
    "BUILTIN_FUNCTIONS",
    "CONSTANT_KEYWORDS",
    "DECLARATION_KEYWORDS",
    "KEYWORDS",
    "OPERATOR_WORDS",
    "STATEMENT_KEYWORDS",
    "TYPE_KEYWORDS",
    "BpLexer",
]

#: Keywords that start (or qualify) a declaration.
DECLARATION_KEYWORDS: tuple[str, ...] = (
    "import", "environment", "const", "strategy", "enum", "event", "input", "output", "set",
    "scenario", "property", "modifier", "rule", "dnn", "state", "var",
)
#: Keywords of clauses and statements.
STATEMENT_KEYWORDS: tuple[str, ...] = (
    "request", "wait", "block", "until", "as", "priority", "hot", "replay", "any", "except",
    "loop", "repeat", "break", "if", "then", "else", "assert", "on", "do", "modify", "pick", "when",
)
#: Keywords that are operators.
OPERATOR_WORDS: tuple[str, ...] = ("and", "or", "not", "is")
#: Keywords that name field types.
TYPE_KEYWORDS: tuple[str, ...] = ("bool", "int", "real")
#: Keyword literals.
CONSTANT_KEYWORDS: tuple[str, ...] = ("true", "false")
#: Every reserved word of the language.
KEYWORDS: frozenset[str] = frozenset(
    DECLARATION_KEYWORDS + STATEMENT_KEYWORDS + OPERATOR_WORDS + TYPE_KEYWORDS + CONSTANT_KEYWORDS
)
#: Functions built into expressions (ordinary names, highlighted when called).
BUILTIN_FUNCTIONS: tuple[str, ...] = ("min", "max", "abs", "exp", "log", "clip", "len")

# Keywords after which an `on` clause cannot go on: seeing one (on this line or a later one) means
# the clause had no `-> target` and the lexer leaves it.
_CLAUSE_ENDERS: tuple[str, ...] = tuple(
    sorted(KEYWORDS - {"and", "or", "not", "is", "then", "else", "if", "as", "do", "any", "except",
                       "true", "false", "bool", "int", "real"})
)

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_NOTHING = bygroups()  # the action of a lookahead rule: change state, emit no (empty) token
_SP = r"([ \t]+)"


def _kw(names: tuple[str, ...]) -> Any:
    """A `words` pattern matching any of ``names`` as a whole word."""
    return words(names, prefix=r"\b", suffix=r"\b")


class BpLexer(RegexLexer):
    """Lexer for the `.bp` language of bpc."""

    name = "bp"
    aliases: ClassVar[list[str]] = ["bp", "bpc"]
    filenames: ClassVar[list[str]] = ["*.bp"]
    mimetypes: ClassVar[list[str]] = ["text/x-bp"]
    flags = re.MULTILINE

    tokens: ClassVar[dict[str, list[Any]]] = {
        "root": [
            include("common"),
        ],
        "whitespace": [
            (r"\n", Whitespace),
            (r"[ \t\f\r]+", Whitespace),
            (r"#[^\n]*", Comment.Single),
        ],
        "common": [
            include("whitespace"),
            (r'"', String.Double, "string"),
            # declarations: highlight the declared name
            (rf"\b(scenario|property|modifier|rule){_SP}({_NAME})",
             bygroups(Keyword.Declaration, Whitespace, Name.Class)),
            (rf"\b(enum){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Class), "enum-header"),
            (rf"\b(event|set){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Class)),
            (rf"\b(dnn){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Function), "dnn-header"),
            (rf"\b(state){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Label)),
            (rf"\b(const){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Constant)),
            (rf"\b(var){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Variable)),
            (rf"\b(environment){_SP}({_NAME})", bygroups(Keyword.Declaration, Whitespace, Name.Namespace)),
            (rf"\b(as){_SP}({_NAME})", bygroups(Keyword, Whitespace, Name.Variable)),
            (r"\bon\b", Keyword, "on-clause"),
            # keywords
            (_kw(DECLARATION_KEYWORDS), Keyword.Declaration),
            (_kw(STATEMENT_KEYWORDS), Keyword),
            (_kw(OPERATOR_WORDS), Operator.Word),
            (_kw(TYPE_KEYWORDS), Keyword.Type),
            (_kw(CONSTANT_KEYWORDS), Keyword.Constant),
            (words(BUILTIN_FUNCTIONS, prefix=r"\b", suffix=r"\b(?=[ \t]*\()"), Name.Builtin),
            # numbers: 3, 0.22, .5, 1e-3 (`0..1` is 0, `..`, 1)
            (r"(\d+\.\d+|\.\d+)([eE][+-]?\d+)?|\d+[eE][+-]?\d+", Number.Float),
            (r"\d+", Number.Integer),
            # operators and punctuation
            (r"->|\*\*|\.\.|<=|>=|==|!=|[-+*/%<>=]", Operator),
            (rf"(\.)({_NAME})", bygroups(Punctuation, Name.Attribute)),
            (r"[(){}\[\],;:.]", Punctuation),
            (_NAME, Name),
            (r".", Error),
        ],
        "string": [
            (r'[^"\\\n]+', String.Double),
            (r"\\.", String.Escape),
            (r'"', String.Double, "#pop"),
            default("#pop"),  # a newline ends an unclosed string (bpc reports it)
        ],
        # `enum Name` seen: the members inside `{ }` are constants
        "enum-header": [
            (r"[ \t\f\r]+", Whitespace),
            (r"\{", Punctuation, ("#pop", "enum-members")),
            default("#pop"),
        ],
        "enum-members": [
            include("whitespace"),
            (_NAME, Name.Constant),
            (r",", Punctuation),
            (r"\}", Punctuation, "#pop"),
            default("#pop"),
        ],
        # `dnn Name` seen: `: In -> Out, Out2` and an optional `{ options }`
        "dnn-header": [
            (r"[ \t\f\r]+", Whitespace),
            (r"#[^\n]*", Comment.Single),
            (r"(:)(\s*)", bygroups(Punctuation, Whitespace)),
            (r"(->)(\s*)", bygroups(Operator, Whitespace)),
            (r"(,)(\s*)", bygroups(Punctuation, Whitespace)),
            (_NAME, Name),
            (r"\{", Punctuation, ("#pop", "dnn-body")),
            default("#pop"),
        ],
        "dnn-body": [
            include("whitespace"),
            (r";", Punctuation),
            (r"\}", Punctuation, "#pop"),
            (_NAME, Name.Attribute, "dnn-value"),
            include("common"),
        ],
        "dnn-value": [
            (r"[ \t\f\r]+", Whitespace),
            (r"#[^\n]*", Comment.Single),
            (r"(?=[\n;}])", _NOTHING, "#pop"),
            (r"(,)(\s*)", bygroups(Punctuation, Whitespace)),
            include("common"),
        ],
        # `on Pattern [as x] [if g] [do ...] -> target`: the target is a state
        "on-clause": [
            (rf"(->)(\s*)({_NAME})", bygroups(Operator, Whitespace, Name.Label), "#pop"),
            (r"(?=[;{}])", _NOTHING, "#pop"),
            (rf"(?=\s*{_kw(_CLAUSE_ENDERS).get()})", _NOTHING, "#pop"),
            include("common"),
        ],
    }

    def analyse_text(text: str) -> float:  # Pygments turns this into a static method
        """Recognise `.bp` text by its declarations."""
        if re.search(r"^\s*(scenario|rule|modifier|property)\s+[A-Za-z_]\w*[^\n]*\{", text, re.MULTILINE):
            return 0.3
        return 0.0
