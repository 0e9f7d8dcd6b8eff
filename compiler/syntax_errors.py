"""lark's syntax errors rewritten as diagnostics a person can act on.

lark reports a syntax error as the token it could not use and the terminals it would have
accepted.  Token names mean nothing to a user, so the message is rebuilt from the tokens around
the error: what was found, what was wanted (in words, from the expected set and the token
before), the bracket left open, and a hint for the usual slips (`=` for `==`, `&&`, a missing
`->`, a keyword used as a name...).  After the first error, recovery blanks out the declaration
that holds it and parses again, for one diagnostic per broken top-level declaration.
"""

from __future__ import annotations

import re
from difflib import get_close_matches
from typing import NamedTuple

from lark import Token
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from ..grammar import parse_tree, parser
from .diagnostics import Diagnostic, Label, Span, error

_PUNCT = {
    "LBRACE": "{", "RBRACE": "}", "LPAR": "(", "RPAR": ")", "LSQB": "[", "RSQB": "]", "COMMA": ",",
    "COLON": ":", "SEMICOLON": ";", "EQUAL": "=", "DOT": ".", "DOTDOT": "..", "ARROW": "->", "PLUS": "+",
    "MINUS": "-", "STAR": "*", "SLASH": "/", "PERCENT": "%", "POW": "**",
}
_KEYWORDS = frozenset({
    "IMPORT", "ENVIRONMENT", "CONST", "STRATEGY", "ENUM", "EVENT", "INPUT", "OUTPUT", "SET", "SCENARIO", "PROPERTY",
    "MODIFIER", "RULE", "DNN", "STATE", "ON", "DO", "MODIFY", "PICK", "ELSE", "AS", "IF", "THEN", "REQUEST",
    "WAIT", "BLOCK", "UNTIL", "VAR", "LOOP", "REPEAT", "BREAK", "ASSERT", "WHEN", "EXCEPT", "OR", "AND",
    "NOT", "IS", "PRIORITY", "HOT", "REPLAY", "ANY", "BOOL", "INT", "REAL", "TRUE", "FALSE",
})
_DECL_KEYWORDS = frozenset({"IMPORT", "ENVIRONMENT", "CONST", "STRATEGY", "ENUM", "EVENT", "INPUT", "OUTPUT", "SET",
                            "SCENARIO", "PROPERTY", "MODIFIER", "RULE", "DNN"})
_CLAUSE_KEYWORDS = frozenset({"REQUEST", "WAIT", "BLOCK", "AS", "PRIORITY", "HOT", "REPLAY", "UNTIL", "IF", "DO"})
_EXPR_START = frozenset({"NAME", "NUMBER", "STRING", "TRUE", "FALSE", "LPAR", "MINUS", "NOT", "IF"})
_OPERATORS = frozenset({"COMP_OP", "PLUS", "MINUS", "STAR", "SLASH", "PERCENT", "POW", "AND", "OR", "IS",
                        "DOT", "LSQB", "LPAR"})
_END = frozenset({"_NL", "SEMICOLON", "$END"})
_OPENERS = {"LBRACE": "RBRACE", "LPAR": "RPAR", "LSQB": "RSQB"}
_CLOSERS = {v: k for k, v in _OPENERS.items()}
#: keywords that start a statement (or a state item, a rule clause), in the order messages list them
_STATEMENT_WORDS = ("REQUEST", "WAIT", "BLOCK", "IF", "LOOP", "REPEAT", "VAR", "STATE", "ASSERT", "BREAK")
_STMT_START = frozenset({"VAR", "LOOP", "REPEAT", "IF", "BREAK", "ASSERT", "STATE", "ON", "MODIFY", "WHEN"})
_NAMED = {"SCENARIO", "PROPERTY", "MODIFIER", "RULE", "STATE", "ENUM", "DNN", "EVENT", "CONST", "SET"}

#: what a name is for, by the token just before it
_NAME_AFTER = {
    "REQUEST": "an event to request", "WAIT": "an event to wait for", "BLOCK": "an event to block",
    "UNTIL": "an event", "ON": "an event", "MODIFY": "an event", "PICK": "an event", "WHEN": "an event",
    "EXCEPT": "an event", "IS": "an event pattern", "AS": "a name for the event",
    "SCENARIO": "a name for the scenario", "PROPERTY": "a name for the property",
    "MODIFIER": "a name for the modifier", "RULE": "a name for the rule", "STATE": "a name for the state",
    "ENUM": "a name for the enum", "EVENT": "a name for the event", "CONST": "a name for the constant",
    "SET": "a name for the set", "DNN": "a name for the dnn", "VAR": "a name for the variable",
    "ENVIRONMENT": "the name of an environment", "STRATEGY": "`uniform` or `priority`",
    "DO": "a variable to assign",
}

_CHAR_HINTS = {
    "→": ("`→` is not an operator", "write `->`"), "≤": ("`≤` is not an operator", "write `<=`"),
    "≥": ("`≥` is not an operator", "write `>=`"), "≠": ("`≠` is not an operator", "write `!=`"),
    "×": ("`×` is not an operator", "write `*`"), "÷": ("`÷` is not an operator", "write `/`"),
    "−": ("`−` (a Unicode minus) is not an operator", "write `-`"),
    "“": ("curly quotes do not make a string", 'use straight double quotes: "..."'),
    "”": ("curly quotes do not make a string", 'use straight double quotes: "..."'),
    "‘": ("curly quotes do not make a string", 'use straight double quotes: "..."'),
    "’": ("curly quotes do not make a string", 'use straight double quotes: "..."'),
}


class _Ctx(NamedTuple):
    """The tokens around a syntax error, as the parser saw them."""

    tokens: list[Token]         # significant tokens before the error (newlines that end statements kept)
    open: list[Token]           # brackets still open at the error, outermost first
    after: list[Token]          # the token the parser choked on and a few after it

    @property
    def prev(self) -> Token | None:
        return self.tokens[-1] if self.tokens else None

    def statement(self) -> list[Token]:
        """The tokens of the statement the error is in (since the last newline, `;`, `{` or `}`)."""
        out: list[Token] = []
        depth = 0
        for tok in reversed(self.tokens):
            if tok.type in ("RPAR", "RSQB"):
                depth += 1
            elif tok.type in ("LPAR", "LSQB"):
                if depth == 0:
                    out.append(tok)
                    continue
                depth -= 1
            elif depth == 0 and tok.type in ("_NL", "SEMICOLON", "LBRACE", "RBRACE"):
                break
            out.append(tok)
        return out[::-1]

    def starts_with(self, *types: str) -> bool:
        st = self.statement()
        return bool(st) and st[0].type in types

    def has(self, *types: str) -> bool:
        return any(t.type in types for t in self.statement())

    def block_kind(self) -> str | None:
        """The keyword that opened the innermost `{` still open (`ENUM`, `SCENARIO`, `STATE`...)."""
        braces = [o for o in self.open if o.type == "LBRACE"]
        if not braces:
            return None
        i = next(k for k, t in enumerate(self.tokens) if t is braces[-1])
        j = i
        while j > 0 and self.tokens[j - 1].type not in ("_NL", "SEMICOLON", "LBRACE", "RBRACE"):
            j -= 1
        head = [t for t in self.tokens[j:i] if t.type not in ("INPUT", "OUTPUT")]
        return head[0].type if head else None

    def last_clause(self) -> str | None:
        """The last clause keyword of the statement so far (`REQUEST` in `request A, `)."""
        return next((t.type for t in reversed(self.statement()) if t.type in _NAME_AFTER), None)

    def at_statement_start(self) -> bool:
        return self.prev is None or self.prev.type in ("_NL", "SEMICOLON", "LBRACE", "RBRACE")


def _context(text: str, upto: int) -> _Ctx:
    tokens: list[Token] = []
    opened: list[Token] = []
    after: list[Token] = []
    try:
        for tok in parser().lex(text):
            if tok.start_pos is not None and tok.start_pos >= upto:
                after.append(tok)
                if len(after) >= 3:
                    break
                continue
            tokens.append(tok)
            if tok.type in _OPENERS:
                opened.append(tok)
            elif tok.type in _CLOSERS and opened and opened[-1].type == _CLOSERS[tok.type]:
                opened.pop()
    except UnexpectedInput:
        pass
    return _Ctx(tokens, opened, after)


def _show(tok: Token) -> str:
    """A token as a user reads it in a message."""
    if tok.type == "_NL":
        return "the end of the line"
    if tok.type == "$END":
        return "the end of the file"
    if tok.type == "SEMICOLON":
        return "`;`"
    if tok.type == "NAME":
        return f"the name `{tok}`"
    if tok.type == "NUMBER":
        return f"the number `{tok}`"
    if tok.type == "STRING":
        return "a string"
    if tok.type in _KEYWORDS:
        return f"the keyword `{tok}`"
    return f"`{tok}`"


def _join_words(words: list[str]) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " or " + words[-1]


def _expected_words(expected: set[str], ctx: _Ctx) -> list[str]:
    """The expected terminals in words, most useful first, at most four."""
    exp = set(expected) - {"WS", "COMMENT"}
    prev = ctx.prev.type if ctx.prev is not None else None
    at_start = _statement_start_words(exp, ctx)
    if at_start is not None:
        return at_start
    words: list[str] = []
    ends = bool(exp & {"_NL", "SEMICOLON"})
    # closing brackets and the arrow are the likeliest thing missing: name them first (but after an
    # opening bracket or a comma, what comes first is the next item)
    first_items = prev in ("LPAR", "COMMA", "LSQB")
    for term in ("RPAR", "RSQB", "ARROW", "COLON", "DOTDOT", "EQUAL", "LBRACE"):
        if term in exp and not (first_items and term in ("RPAR", "RSQB")):
            words.append(f"`{_PUNCT[term]}`")
    if {"NUMBER", "TRUE", "LPAR"} <= exp:
        header = ctx.block_kind() is None
        if prev == "COLON" and header and ctx.has("SCENARIO", "PROPERTY", "MODIFIER", "RULE"):
            words.append("a type or a range (`0..N-1`)")
        else:
            words.append("an expression")
    elif "NAME" in exp:
        word, covered = _name_wanted(ctx, prev, first_items)
        words.append(word)
        exp -= covered
    elif "STRING" in exp:
        words.append("a string")
    elif "NUMBER" in exp:
        words.append("a number")
    if "ANY" in exp and "NAME" in exp:
        words.append("`any`")
    if "PICK" in exp:
        words.append("`pick`")
    if ends or "$END" in exp:
        words.append("the end of the statement" if ends or prev not in (None, "_NL", "SEMICOLON")
                     else "the end of the file")
    elif "RBRACE" in exp:
        words.append("`}`")
    if "COMMA" in exp and not ends and exp & {"RPAR", "RSQB", "RBRACE"}:
        words.insert(0, "`,`")             # inside a list: `,` or the closing bracket
    if first_items:
        for term in ("RPAR", "RSQB"):
            if term in exp:
                words.append(f"`{_PUNCT[term]}`")
    if len(exp & _DECL_KEYWORDS) >= 5:
        words.append("a declaration (`event`, `scenario`, `rule`, `const`, ...)")
    clauses = sorted(exp & _CLAUSE_KEYWORDS - {"IF", "DO", "REPLAY"})
    if not words and clauses:
        words.append(_join_words([f"`{c.lower()}`" for c in clauses]))
    others = sorted(exp & _KEYWORDS - _CLAUSE_KEYWORDS - _EXPR_START
                    - {"ANY", "PICK", "PRIORITY", "BOOL", "INT", "REAL", "OR", "AND", "IS", "NOT"}
                    - (_DECL_KEYWORDS if len(exp & _DECL_KEYWORDS) >= 5 else set()))
    for kw in others:
        if len(words) < 4:
            words.append(f"`{kw.lower()}`")
    if not words and exp & _OPERATORS:
        words.append("an operator")
    if not words:
        words.extend(sorted(f"`{_PUNCT[t]}`" for t in exp if t in _PUNCT))
    return list(dict.fromkeys(words))[:4]


def _statement_start_words(exp: set[str], ctx: _Ctx) -> list[str] | None:
    """At the start of a statement (or a state item, a rule clause, a dnn option): "a statement" and
    its first keywords, not a list of a dozen keywords; None elsewhere."""
    words: list[str] = []
    kind = ctx.block_kind()
    order = {"STATE": ("ON", "REQUEST", "BLOCK", "MODIFY", "HOT", "PRIORITY", "ASSERT"),
             "RULE": ("WHEN", "BLOCK", "MODIFY")}.get(kind or "", _STATEMENT_WORDS)
    starters = [k for k in order if k in exp]
    if kind == "DNN" and "NAME" in exp and ctx.at_statement_start():
        words.append("a dnn option (`model`, `select`, `layers`, ...)")
        if "RBRACE" in exp:
            words.append("`}`")
        return words
    if len(starters) >= 3 and ctx.at_statement_start():
        what = {"STATE": "a state item", "RULE": "a rule clause", "DNN": "a dnn option"}.get(kind or "", "a statement")
        listed = ", ".join(f"`{k.lower()}`" for k in starters[:4])
        words.append(f"{what} ({listed}{', ...' if len(starters) > 4 else ''})")
        if "RBRACE" in exp:
            words.append("`}`")
        return words
    return None


def _name_wanted(ctx: _Ctx, prev: str | None, first_items: bool) -> tuple[str, frozenset[str]]:
    """What an expected name is for, in words, from the tokens before it; and the expected keywords
    that word already covers (not to be listed again)."""
    header = ctx.block_kind() is None           # in a declaration's head, before its `{`
    if first_items and header and ctx.has("EVENT"):
        return "a field name", frozenset()
    if first_items and header and ctx.has("SCENARIO", "PROPERTY", "MODIFIER", "RULE"):
        return "a parameter name", frozenset()
    if ctx.block_kind() == "ENUM":
        return "a member name", frozenset()
    if prev == "ARROW" and ctx.has("MODIFY"):
        return "a replacement event", frozenset()
    if prev == "ARROW" and ctx.starts_with("ON"):
        return "the name of the next state", frozenset()
    if prev == "ARROW" and ctx.starts_with("DNN"):
        return "an output event", frozenset()
    if prev == "COLON" and ctx.starts_with("DNN"):
        return "the input event", frozenset()
    if prev == "COMMA" and ctx.last_clause() in _NAME_AFTER:
        return _NAME_AFTER[ctx.last_clause() or ""], frozenset()
    if prev == "COLON":
        return "a type (`bool`, `int LO..HI`, `real`, `real[K]` or an enum)", frozenset({"BOOL", "INT", "REAL"})
    if prev in _NAME_AFTER:
        return _NAME_AFTER[prev], frozenset({"PRIORITY", "ANY"})
    return "a name", frozenset()


def _opener_owner(ctx: _Ctx, opener: Token) -> str:
    """`scenario S`, `loop`, `state go`...: what a `{` belongs to, for messages."""
    i = next(k for k, t in enumerate(ctx.tokens) if t is opener)
    j = i
    while j > 0 and ctx.tokens[j - 1].type not in ("_NL", "SEMICOLON", "LBRACE", "RBRACE"):
        j -= 1
    head = ctx.tokens[j:i]
    if not head:
        return "this block"
    first = head[0]
    if first.type in ("INPUT", "OUTPUT") and len(head) > 1:
        first, head = head[1], head[1:]
    if first.type in _NAMED and len(head) > 1 and head[1].type == "NAME":
        return f"`{first} {head[1]}`"
    if first.type in _KEYWORDS:
        return f"the `{first}` block"
    return "this block"


def _after(tok: Token, file: str) -> Span:
    """The one-character span just after a token (where something is missing)."""
    line = tok.end_line or tok.line or 1
    col = tok.end_column or ((tok.column or 1) + len(str(tok)))
    return Span(file, line, col, line, col + 1)


def _tok_span(tok: Token, file: str) -> Span:
    line0, col0 = tok.line or 1, tok.column or 1
    end_line = tok.end_line or line0
    end_col = tok.end_column or (col0 + len(str(tok)))
    if end_line != line0:               # a newline token: mark one column
        end_line, end_col = line0, col0 + 1
    return Span(file, line0, col0, end_line, end_col)


def _eof_span(text: str, file: str) -> Span:
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    if len(lines) > 1 and lines[-1] == "":
        lines.pop()
    line = len(lines)
    while line > 1 and not lines[line - 1].strip():
        line -= 1
    src = lines[line - 1]
    code = src.split("#", 1)[0].rstrip() if '"' not in src else src.rstrip()
    col = len(code) + 1
    return Span(file, line, col, line, col + 1)


def _char_diagnostic(exc: UnexpectedCharacters, text: str, file: str) -> Diagnostic:
    pos = exc.pos_in_stream or 0
    ch = text[pos] if pos < len(text) else "?"
    nxt = text[pos + 1] if pos + 1 < len(text) else ""
    span = Span(file, exc.line, exc.column, exc.line, exc.column + 1)
    if ch == "'":
        end = text.find("'", pos + 1)
        nl = text.find("\n", pos)
        if end != -1 and (nl == -1 or end < nl):
            span = Span(file, exc.line, exc.column, exc.line, exc.column + end - pos + 1)
        return error("syntax", "single quotes do not make a string", span, label="use double quotes",
                     help='write strings in double quotes: "..."')
    if ch == '"':
        return error("syntax", "this string is never closed", span, label="the string starts here",
                     help='end it with `"` on the same line (write `\\"` for a quote inside it)')
    if ch in "&|" and nxt == ch:
        word = "and" if ch == "&" else "or"
        return error("syntax", f"`{ch * 2}` is not an operator in `.bp`",
                     Span(file, exc.line, exc.column, exc.line, exc.column + 2), label=f"write `{word}`",
                     help="logical operators are words: `and`, `or`, `not`")
    if ch in "&|":
        word = "and" if ch == "&" else "or"
        return error("syntax", f"`{ch}` is not an operator in `.bp`", span, label=f"write `{word}`",
                     help="logical operators are words: `and`, `or`, `not`")
    if ch == "!":
        return error("syntax", "`!` is not an operator in `.bp`", span, label="write `not`",
                     help="negate with `not x`; `!=` means not equal")
    if ch in _CHAR_HINTS:
        msg, hint = _CHAR_HINTS[ch]
        return error("syntax", msg, span, label="not valid here", help=hint)
    if ch == "`":
        return error("syntax", "unexpected backtick", span, label="not part of the language",
                     help="names are written without quotes: remove the backticks")
    shown = f"`{ch}`" if ch.isprintable() and not ch.isspace() else f"U+{ord(ch):04X}"
    return error("syntax", f"unexpected character {shown}", span, label="not part of the language",
                 help="remove it (comments start with `#`)")


def syntax_diagnostic(exc: UnexpectedInput, text: str, file: str) -> Diagnostic:
    """One diagnostic for a lark syntax error: what was found, what was expected, in words."""
    if isinstance(exc, UnexpectedCharacters):
        return _char_diagnostic(exc, text, file)
    assert isinstance(exc, UnexpectedToken | UnexpectedEOF)
    tok: Token = exc.token if isinstance(exc, UnexpectedToken) else Token("$END", "")
    at_end = tok.type == "$END" or getattr(tok, "start_pos", None) is None
    expected = set(getattr(exc, "accepts", None) or getattr(exc, "expected", None) or ())
    ctx = _context(text, len(text) if at_end else tok.start_pos or 0)
    special = _special_case(tok, at_end, expected, ctx, text, file)
    if special is not None:
        return special
    prev = ctx.prev

    # where to point: at the token, or just after the previous one when the token is on a later line
    later_line = False
    if at_end or tok.type == "_NL" or (prev is not None and tok.line is not None and prev.end_line is not None
                                       and tok.line > prev.end_line and prev.type != "LBRACE"):
        span = _after(prev, file) if prev is not None and prev.type != "_NL" else (
            _eof_span(text, file) if at_end else _tok_span(tok, file))
        found = "the end of the file" if at_end else (
            "the end of the line" if tok.type == "_NL" else f"{_show(tok)} on line {tok.line}")
        later_line = True
    else:
        span = _tok_span(tok, file)
        found = _show(tok)
    words = _expected_words(expected, ctx)
    after = ""
    if prev is not None and (prev.type in _KEYWORDS or prev.type in _PUNCT) and prev.type not in (
            "RPAR", "RSQB", "RBRACE", "TRUE", "FALSE", "BREAK", "HOT", "REPLAY", "ANY", "SEMICOLON"):
        after = f" after `{prev}`"
    msg = f"expected {_join_words(words)}{after}, found {found}" if words else f"unexpected {found}"
    label = f"expected {words[0]}" if words else "unexpected here"
    hints = _hints(tok, expected, ctx, words, later_line)
    labels: list[Label] = []
    if ctx.open and ctx.open[-1].type in ("LPAR", "LSQB"):
        inner = ctx.open[-1]
        closer = f"`{_PUNCT[_OPENERS[inner.type]]}`"
        if later_line and closer in words:
            labels.append(Label(_tok_span(inner, file), f"this `{inner}` is not closed"))
    return error("syntax", msg, span, label=label, labels=labels, help=hints)


def _hints(tok: Token, expected: set[str], ctx: _Ctx, words: list[str], later_line: bool) -> list[str]:
    """The `help:` lines of a general syntax error: the usual slips that fit the token, what was expected
    (``words``) and the tokens around it (``later_line``: the error is reported after the previous line)."""
    hints: list[str] = []
    prev = ctx.prev
    nxt = ctx.after[1] if len(ctx.after) > 1 else None
    if tok.type == "NAME":
        keywords = sorted(str(t).lower() for t in expected if t in _KEYWORDS)
        close = get_close_matches(str(tok).lower(), keywords, n=1, cutoff=0.7)
        if not close and len(str(tok)) > 4:           # `requestTake`: a keyword run into the next word
            close = [k for k in keywords if str(tok).lower().startswith(k) and len(k) >= 4][:1]
        if close:
            hints.append(f"did you mean the keyword `{close[0]}`?")
    st = ctx.statement()
    if len(st) == 1 and st[0].type == "NAME" and "EQUAL" in expected:
        word = str(st[0])
        starts = [k.lower() for k in _STATEMENT_WORDS + ("ON", "MODIFY", "WHEN", "HOT", "PRIORITY")]
        run_on = [k for k in starts if word.lower().startswith(k) and len(word) > len(k)]
        close = get_close_matches(word.lower(), starts, n=1, cutoff=0.7)
        if run_on:
            hints.append(f"did you mean `{run_on[0]} {word[len(run_on[0]):]}`?")
        elif close:
            hints.append(f"did you mean the keyword `{close[0]}`?")
        else:
            hints.append(f"a statement that starts with a name assigns to it: `{word} = ...`")
    if tok.type in _KEYWORDS and "NAME" in expected and not later_line and (
            any("name" in w or "event" in w for w in words) or prev is not None and prev.type in _NAME_AFTER):
        hints.append(f"`{tok}` is a reserved word, so it cannot be a name; choose another name (docs/language.md "
                     "lists the reserved words)")
    if "ARROW" in expected:
        if ctx.starts_with("ON"):
            hints.append("an `on` clause ends with the state to go to: `on E -> next`")
        elif ctx.starts_with("MODIFY"):
            hints.append("a `modify` clause ends with its replacement: `modify E -> E2` or `modify E -> pick P`")
        elif ctx.starts_with("DNN"):
            hints.append("a dnn binding reads `dnn NAME: INPUT -> OUTPUT { ... }`")
    if tok.type == "COLON" and "LBRACE" in expected:
        hints.append("blocks are written in braces: `if c { ... }`, `loop { ... }`")
    elif tok.type == "LBRACE" and "THEN" in expected:
        hints.append("an `if` inside an expression reads `if c then a else b`")
    if prev is not None and prev.type == "COLON" and tok.type in ("NUMBER", "MINUS") and "DOTDOT" not in expected:
        hints.append("a range needs its type in front: `int 0..10` or `real 0..10`")
    if "COLON" in expected and ctx.block_kind() is None and ctx.has("EVENT"):
        hints.append("a field is written `name: type`, e.g. `phil: int 0..N-1`")
    if "DOTDOT" in expected and prev is not None and prev.type == "NUMBER" and "." in str(prev):
        hints.append(f"`{prev}` is one number; a range is written with two dots, `LO..HI`")
    if ctx.starts_with("CONST") and prev is not None and prev.type == "EQUAL":
        hints.append("a constant needs a value: `const N = 5`")
    if tok.type == "NAME" and "COMMA" in expected and "RBRACE" in expected and ctx.block_kind() == "ENUM":
        hints.append("separate enum members with `,`")
    elif tok.type in ("NAME", "NUMBER") and "COMMA" in expected and "RPAR" in expected:
        hints.append("separate arguments with `,`")
    if not hints and expected & {"_NL", "SEMICOLON"} and not later_line and (
            tok.type in ("NAME", "NUMBER", "STRING", "LPAR") or tok.type in _STMT_START | _DECL_KEYWORDS):
        new_statement = tok.type in _STMT_START | _DECL_KEYWORDS or (tok.type == "NAME" and nxt is not None and nxt.type == "EQUAL")
        if not new_statement and prev is not None and prev.type in ("NAME", "NUMBER", "RPAR", "RSQB"):
            hints.append(f"is an operator missing between `{prev}` and `{tok}`?")
        else:
            hints.append("end the statement before it: start a new line or write `;`")
    return hints


def _special_case(tok: Token, at_end: bool, expected: set[str], ctx: _Ctx, text: str,
                  file: str) -> Diagnostic | None:
    """The syntax errors that deserve their own message; None for the general one."""
    prev = ctx.prev
    # a bracket left open: the commonest syntax error, and the one lark explains worst
    if at_end and ctx.open:
        opener = ctx.open[-1]
        closer = _PUNCT[_OPENERS[opener.type]]
        owner = _opener_owner(ctx, opener) if opener.type == "LBRACE" else "this expression"
        return error("syntax", f"the file ends before this `{opener}` is closed", _tok_span(opener, file),
                     label=f"this `{opener}` has no matching `{closer}`",
                     labels=[Label(_eof_span(text, file), "the file ends here")],
                     help=f"add `{closer}` to end {owner}")
    line_start = text.rfind("\n", 0, tok.start_pos or 0) + 1
    first_on_line = not text[line_start:tok.start_pos or 0].strip()
    if tok.type in _DECL_KEYWORDS and ctx.open and ctx.open[-1].type == "LBRACE" and first_on_line:
        opener = ctx.open[-1]
        owner = _opener_owner(ctx, opener)
        last = next((t for t in reversed(ctx.tokens) if t.type != "_NL"), opener)
        return error("syntax", f"missing `}}` before `{tok}`: {owner} is not closed", _tok_span(tok, file),
                     label=f"a new declaration starts here, but {owner} is still open",
                     labels=[Label(_tok_span(opener, file), "this `{` is not closed")],
                     help=f"add `}}` to end {owner} (after line {last.end_line or last.line})")
    if tok.type in _CLOSERS:
        want = _CLOSERS[tok.type]
        if not ctx.open or all(o.type != want for o in ctx.open):
            return error("syntax", f"this `{tok}` has no matching `{_PUNCT[want]}`", _tok_span(tok, file),
                         label="closes nothing", help="remove it, or add the missing opening bracket before it")
        if ctx.open[-1].type != want:
            inner = ctx.open[-1]
            close = _PUNCT[_OPENERS[inner.type]]
            return error("syntax", f"expected `{close}` before `{tok}`", _tok_span(tok, file),
                         label=f"`{close}` expected before this",
                         labels=[Label(_tok_span(inner, file), f"this `{inner}` is not closed")],
                         help=f"add `{close}` to close the `{inner}`")
    if at_end:
        return None
    span = _tok_span(tok, file)
    if tok.type == "EQUAL":
        rest = text[(tok.end_pos or 0):(tok.end_pos or 0) + 1]
        if rest == ">":
            return error("syntax", "`=>` is not an arrow in `.bp`", Span(file, span.line, span.column, span.line,
                         span.column + 2), label="write `->`", help="arrows are written `->`: `on E -> next`")
        in_expr = ctx.has("IF", "WHEN", "ASSERT", "UNTIL", "AND", "OR", "NOT", "COMP_OP", "THEN", "ELSE") or (
            ctx.starts_with("CONST") and ctx.has("EQUAL"))
        if in_expr and prev is not None and prev.type in ("NAME", "NUMBER", "RPAR", "RSQB", "TRUE", "FALSE", "STRING"):
            return error("syntax", "`=` assigns; to compare two values, write `==`", span, label="write `==`",
                         help="a single `=` only assigns (`x = e`), binds (`e = wait E`) or names a field "
                         "(`E(f = v)`)")
    if tok.type == "ELSE" and not ctx.has("MODIFY", "PICK") and not ctx.has("IF"):
        return error("syntax", "`else` without an `if`", span, label="nothing to be the `else` of",
                     help="`else` follows the `}` of an `if` statement: `if c { ... } else { ... }`")
    if ctx.block_kind() is None and ctx.at_statement_start() and tok.type not in _DECL_KEYWORDS \
            and tok.type not in ("_NL", "SEMICOLON"):
        what = _show(tok)
        if tok.type in _CLAUSE_KEYWORDS | _STMT_START | {"LOOP", "REPEAT", "VAR", "BREAK", "ASSERT"}:
            return error("syntax", f"expected a declaration, found {what}", span,
                         label="a statement outside any scenario",
                         help=f"statements such as `{tok}` go inside a scenario: `scenario NAME {{ ... }}`")
        decl_words = [k.lower() for k in sorted(_DECL_KEYWORDS)]
        near = get_close_matches(str(tok).lower(), decl_words, n=1, cutoff=0.7) if tok.type == "NAME" else []
        return error("syntax", f"expected a declaration, found {what}", span, label="expected a declaration",
                     help=[f"did you mean `{near[0]}`?"] if near else
                     "a file is a list of declarations: `import`, `event`, `enum`, `const`, `set`, `scenario`, "
                     "`property`, `modifier`, `rule`, `dnn`, `strategy`, `environment`")
    return None


#: how many syntax errors one file reports at most
MAX_SYNTAX_ERRORS = 10
_DECL_START = re.compile(r"^(?:import|environment|const|strategy|enum|input|output|event|set|scenario|rule|modifier|dnn|"
                         r"property)\b")


def decl_lines(text: str) -> list[int]:
    """0-based numbers of the lines that start a top-level declaration (a keyword in column 1); the
    recovery below and the language server's incremental parse (bpc/lsp/incremental.py) split by them."""
    return [i for i, line in enumerate(text.split("\n")) if _DECL_START.match(line)]


def more_syntax_errors(text: str, file: str, first: UnexpectedInput, diag: Diagnostic) -> list[Diagnostic]:
    """Further syntax errors, one per top-level declaration: blank out the declaration that holds the
    last error (up to the next line that starts one) and parse again.

    Recovery stops where it could only guess: when the error sits on a declaration's first token
    (an earlier declaration is probably not closed), at the end of the file, or when the next error
    is not further down."""
    out: list[Diagnostic] = []
    exc: UnexpectedInput = first
    line = diag.span.line
    while len(out) + 1 < MAX_SYNTAX_ERRORS:
        lines = text.split("\n")
        starts = decl_lines(text)
        if line <= 0 or isinstance(exc, UnexpectedEOF) or getattr(getattr(exc, "token", None), "type", "") == "$END":
            break
        row = line - 1
        begin = max((i for i in starts if i <= row), default=None)
        end = min((i for i in starts if i > row), default=None)
        if begin is None or end is None or begin == row and lines[row].strip() and \
                _DECL_START.match(lines[row]) and getattr(exc, "column", 2) == 1:
            break
        text = "\n".join([*lines[:begin], *("" for _ in range(begin, end)), *lines[end:]])
        try:
            parse_tree(text)
            break
        except UnexpectedInput as nxt:
            d = syntax_diagnostic(nxt, text, file)
            if d.span.line <= line:
                break
            out.append(d)
            exc, line = nxt, d.span.line
    return out
