"""Parse `.bp` source into the AST, turning lark's errors into diagnostics a person can act on."""

from __future__ import annotations

import re
from difflib import get_close_matches
from fractions import Fraction
from typing import Any, NamedTuple

from lark import Token, Transformer, Tree, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError
from lark.tree import Meta

from ..grammar import parse_tree, parser
from . import ast as A
from .diagnostics import CompileError, Diagnostic, Label, Span, error

# ---------------------------------------------------------------- syntax errors in words
#
# lark reports a syntax error as the token it could not use and the terminals it would have
# accepted.  Token names mean nothing to a user, so the message is rebuilt from the tokens around
# the error: what was found, what was wanted (in words, from the expected set and the token
# before), the bracket left open, and a hint for the usual slips (`=` for `==`, `&&`, a missing
# `->`, a keyword used as a name...).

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
    words: list[str] = []
    ends = bool(exp & {"_NL", "SEMICOLON"})
    # at the start of a statement: say "a statement", not a list of a dozen keywords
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
        header = ctx.block_kind() is None           # in a declaration's head, before its `{`
        if first_items and header and ctx.has("EVENT"):
            words.append("a field name")
        elif first_items and header and ctx.has("SCENARIO", "PROPERTY", "MODIFIER", "RULE"):
            words.append("a parameter name")
        elif ctx.block_kind() == "ENUM":
            words.append("a member name")
        elif prev == "ARROW" and ctx.has("MODIFY"):
            words.append("a replacement event")
        elif prev == "ARROW" and ctx.starts_with("ON"):
            words.append("the name of the next state")
        elif prev == "ARROW" and ctx.starts_with("DNN"):
            words.append("an output event")
        elif prev == "COLON" and ctx.starts_with("DNN"):
            words.append("the input event")
        elif prev == "COMMA" and ctx.last_clause() in _NAME_AFTER:
            words.append(_NAME_AFTER[ctx.last_clause() or ""])
        elif prev == "COLON":
            words.append("a type (`bool`, `int LO..HI`, `real`, `real[K]` or an enum)")
            exp -= {"BOOL", "INT", "REAL"}
        elif prev in _NAME_AFTER:
            words.append(_NAME_AFTER[prev])
            exp -= {"PRIORITY", "ANY"}
        else:
            words.append("a name")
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
    hints: list[str] = []
    labels: list[Label] = []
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
    if ctx.open and ctx.open[-1].type in ("LPAR", "LSQB"):
        inner = ctx.open[-1]
        closer = f"`{_PUNCT[_OPENERS[inner.type]]}`"
        if later_line and closer in words:
            labels.append(Label(_tok_span(inner, file), f"this `{inner}` is not closed"))
    return error("syntax", msg, span, label=label, labels=labels, help=hints)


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


# ---------------------------------------------------------------- tree -> AST

def _span(file: str, meta: Any) -> Span:
    if getattr(meta, "empty", True):
        return Span(file, 0, 0, 0, 0)
    return Span(file, meta.line, meta.column, meta.end_line, meta.end_column)


def _tspan(file: str, tok: Token) -> Span:
    return Span(file, tok.line or 0, tok.column or 0, tok.end_line or tok.line or 0,
                tok.end_column or ((tok.column or 0) + len(str(tok))))


@v_args(meta=True)
class _ToAst(Transformer):
    """Builds AST nodes bottom-up; one method per grammar rule."""

    def __init__(self, file: str):
        super().__init__()
        self.file = file
        self.diags: list[Diagnostic] = []   # structural errors found while building (e.g. two `as`)

    def sp(self, meta: Any) -> Span:
        return _span(self.file, meta)

    def tsp(self, tok: Token) -> Span:
        return _tspan(self.file, tok)

    # -- module
    def start(self, meta: Any, children: list[Any]) -> A.Module:
        return A.Module(self.file, tuple(c for c in children if c is not None))

    def import_decl(self, meta: Any, ch: list[Any]) -> A.Import:
        return A.Import(_unquote(ch[0]), self.sp(meta), self.tsp(ch[0]))

    def environment_decl(self, meta: Any, ch: list[Any]) -> A.Environment:
        return A.Environment(str(ch[0]), self.sp(meta))

    def const_decl(self, meta: Any, ch: list[Any]) -> A.Const:
        return A.Const(str(ch[0]), ch[1], self.sp(meta), self.tsp(ch[0]))

    def strategy_decl(self, meta: Any, ch: list[Any]) -> A.Strategy:
        return A.Strategy(str(ch[0]), self.sp(meta))

    def enum_decl(self, meta: Any, ch: list[Any]) -> A.EnumDecl:
        names = [c for c in ch if isinstance(c, Token) and c.type == "NAME"]
        return A.EnumDecl(str(names[0]), tuple(str(n) for n in names[1:]),
                          tuple(self.tsp(n) for n in names[1:]), self.sp(meta), self.tsp(names[0]))

    def event_decl(self, meta: Any, ch: list[Any]) -> A.EventDecl:
        direction = "internal"
        if ch and isinstance(ch[0], Token) and ch[0].type in ("INPUT", "OUTPUT"):
            direction = str(ch[0])
            ch = ch[1:]
        elif ch and ch[0] is None:
            ch = ch[1:]
        name = ch[0]
        fields = tuple(f for f in ch[1:] if isinstance(f, A.FieldDecl))
        return A.EventDecl(str(name), direction, fields, self.sp(meta), self.tsp(name))

    def field_decl(self, meta: Any, ch: list[Any]) -> A.FieldDecl:
        return A.FieldDecl(str(ch[0]), ch[1], self.sp(meta))

    def set_decl(self, meta: Any, ch: list[Any]) -> A.SetDecl:
        return A.SetDecl(str(ch[0]), ch[1], self.sp(meta), self.tsp(ch[0]))

    # -- types
    def bool_type(self, meta: Any, ch: list[Any]) -> A.BoolType:
        return A.BoolType(self.sp(meta))

    def int_type(self, meta: Any, ch: list[Any]) -> A.IntType:
        return A.IntType(ch[1], ch[2], self.sp(meta))

    def range_type(self, meta: Any, ch: list[Any]) -> A.IntType:
        return A.IntType(ch[0], ch[1], self.sp(meta))

    def real_type(self, meta: Any, ch: list[Any]) -> A.RealType:
        _, size, lo, hi = ch
        return A.RealType(size, lo, hi, self.sp(meta))

    def named_type(self, meta: Any, ch: list[Any]) -> A.NamedType:
        return A.NamedType(str(ch[0]), self.sp(meta))

    # -- scenarios
    def _scenario(self, kind: str, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        name = ch[0]
        params: tuple[A.Param, ...] = ch[1] or ()
        items: list[Any] = ch[2]
        states = tuple(i for i in items if isinstance(i, A.State))
        body = tuple(i for i in items if not isinstance(i, A.State))
        return A.ScenarioDecl(kind, str(name), params, body, states, self.sp(meta), self.tsp(name))

    def scenario_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("scenario", meta, ch)

    def property_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("property", meta, ch)

    def modifier_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("modifier", meta, ch)

    def params(self, meta: Any, ch: list[Any]) -> tuple[A.Param, ...]:
        return tuple(ch)

    def param(self, meta: Any, ch: list[Any]) -> A.Param:
        return A.Param(str(ch[0]), ch[1], self.sp(meta))

    def body(self, meta: Any, ch: list[Any]) -> list[Any]:
        return [c for c in ch if c is not None]

    def block(self, meta: Any, ch: list[Any]) -> tuple[Any, ...]:
        return tuple(c for c in ch if c is not None)

    def state_decl(self, meta: Any, ch: list[Any]) -> A.State:
        name = ch[0]
        items = [c for c in ch[1:] if c is not None]
        return A.State(
            str(name),
            tuple(i.point for i in items if isinstance(i, A.Sync)),
            tuple(i for i in items if isinstance(i, A.On)),
            tuple(i for i in items if isinstance(i, A.Modify)),
            tuple(i for i in items if isinstance(i, A.Assert)),
            self.sp(meta), self.tsp(name))

    def on_clause(self, meta: Any, ch: list[Any]) -> A.On:
        pats, binder, guard, updates, target = ch
        return A.On(pats, _name(binder), guard, updates or (), str(target), self.tsp(target), self.sp(meta))

    def do_clause(self, meta: Any, ch: list[Any]) -> tuple[A.Assign, ...]:
        return tuple(ch)

    def modify_clause(self, meta: Any, ch: list[Any]) -> A.Modify:
        pats, binder, guard, repl = ch
        return A.Modify(pats, _name(binder), guard, repl, self.sp(meta))

    def pick(self, meta: Any, ch: list[Any]) -> A.Pick:
        pats, binder, guard, orelse = ch
        return A.Pick(pats, _name(binder), guard, orelse, self.sp(meta))

    def replace(self, meta: Any, ch: list[Any]) -> A.Replace:
        return A.Replace(ch[0], self.sp(meta))

    def as_clause(self, meta: Any, ch: list[Any]) -> _Binder:
        return _Binder(str(ch[0]), self.sp(meta))

    def guard(self, meta: Any, ch: list[Any]) -> Any:
        return ch[0]

    # -- statements
    def sync(self, meta: Any, ch: list[Any]) -> A.Sync:
        requests: list[A.EventPattern] = []
        request_guards: list[A.Expr | None] = []
        waits: list[A.WaitClause] = []
        blocks: list[A.Pattern] = []
        block_guards: list[A.Expr | None] = []
        replay = False
        binder: _Binder | None = None
        priority: tuple[A.Expr, Span] | None = None
        hot = False
        req_span = blk_span = None
        # the clause a following `if` restricts: ("wait", index in waits) or ("request"/"block", first, end)
        last: tuple[str, int, int] | None = None
        guard_spans: dict[tuple[str, int, int], Span] = {}
        after_block = False                 # an `until` may follow (the block's guard may come between)
        for c in ch:
            if isinstance(c, _Binder):
                if binder is not None:
                    self.duplicate_binder(binder, c)
                binder = c
                continue                    # `wait P as x if g`: the guard still restricts the wait
            kind, value, span = c
            if kind == "guard":
                if last is None:
                    self.diags.append(error(
                        "guard-position", "a guard `if ...` must follow the `request`, `wait` or `block` it "
                        "restricts", span, label="not after a `request`, `wait` or `block`",
                        help="write `wait E if condition` (or `block E as e if condition`); to branch, start a "
                        "new statement with `if c { ... }`"))
                elif last in guard_spans or (last[0] == "wait" and waits[last[1]].guard is not None):
                    first = guard_spans.get(last) or _expr_span(waits[last[1]].guard)
                    self.diags.append(error(
                        "duplicate-clause", f"this `{last[0]}` already has a guard", span,
                        labels=[Label(first, "first guard")], help="combine the conditions with `and`"))
                elif last[0] == "wait":
                    w = waits[last[1]]
                    waits[last[1]] = A.WaitClause(w.patterns, value, _join(w.span, span))
                    guard_spans[last] = _expr_span(value)
                else:
                    target = request_guards if last[0] == "request" else block_guards
                    for i in range(last[1], last[2]):
                        target[i] = value
                    guard_spans[last] = _expr_span(value)
                continue
            last = None
            follows_block, after_block = after_block, False
            if kind == "request":
                last = ("request", len(requests), len(requests) + len(value[0]))
                requests.extend(value[0])
                request_guards.extend(None for _ in value[0])
                replay = replay or value[1]
                req_span = req_span or span
            elif kind == "wait":
                waits.append(value)
                last = ("wait", len(waits) - 1, 0)
            elif kind == "block":
                last = ("block", len(blocks), len(blocks) + len(value[0]))
                blocks.extend(value[0])
                block_guards.extend(None for _ in value[0])
                blk_span = blk_span or span
                after_block = True
                continue
            elif kind == "until":           # `block P [as x if g] until Q [if h]`: `wait Q [if h] block P`
                if not follows_block:
                    self.diags.append(error(
                        "until-position", "`until` must follow the `block` it ends", span,
                        label="not after a `block`", help="write `block P until Q`: P is blocked until Q happens"))
                waits.append(A.WaitClause(value, None, span))
                last = ("wait", len(waits) - 1, 0)
            elif kind == "priority":
                if priority is not None:
                    self.diags.append(error(
                        "duplicate-clause", "this sync point already has a `priority`", span,
                        label="second `priority`", labels=[Label(priority[1], "first `priority`")],
                        help="give one `priority K`"))
                priority = (value, span)
            elif kind == "hot":
                hot = True
        point = A.SyncPoint(tuple(requests), replay, tuple(waits), tuple(blocks),
                            binder.name if binder else None, priority[0] if priority else None, hot,
                            self.sp(meta), req_span, blk_span,
                            tuple(request_guards) if any(g is not None for g in request_guards) else (),
                            tuple(block_guards) if any(g is not None for g in block_guards) else ())
        return A.Sync(point, self.sp(meta))

    def duplicate_binder(self, first: _Binder, again: _Binder) -> None:
        self.diags.append(error(
            "duplicate-clause", f"this sync point already binds its event to `{first.name}`", again.span,
            label="second binding", labels=[Label(first.span, "first bound here")],
            help="a sync point binds the triggered event once: keep one `as x` (or `x = ...`)"))

    def bound_sync(self, meta: Any, ch: list[Any]) -> A.Sync:
        name, sync = ch
        p = sync.point
        if p.binder is not None:
            self.diags.append(error(
                "duplicate-clause", f"this sync point binds its event both to `{name}` and to `{p.binder}`",
                self.tsp(name), label="bound here",
                help=f"keep one: `{name} = wait ...` or `wait ... as {p.binder}`"))
        point = A.SyncPoint(p.requests, p.replay, p.waits, p.blocks, str(name), p.priority, p.hot, p.span,
                            p.request_span, p.block_span, p.request_guards, p.block_guards)
        return A.Sync(point, self.sp(meta))

    def guard_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("guard", ch[0], self.sp(meta))

    def request_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        replay = bool(ch and isinstance(ch[-1], Token) and ch[-1].type == "REPLAY")
        events = tuple(c for c in ch if isinstance(c, A.EventPattern))
        return ("request", (events, replay), self.sp(meta))

    def wait_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("wait", A.WaitClause(ch[0], None, self.sp(meta)), self.sp(meta))

    def block_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("block", (ch[0], None), self.sp(meta))

    def until_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("until", ch[0], self.sp(meta))

    def priority_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("priority", ch[1], self.sp(meta))

    def hot_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("hot", True, self.sp(meta))

    def assign(self, meta: Any, ch: list[Any]) -> A.Assign:
        return A.Assign(str(ch[0]), ch[1], self.sp(meta))

    def var_decl(self, meta: Any, ch: list[Any]) -> A.VarDecl:
        return A.VarDecl(str(ch[0]), ch[1], ch[2], self.sp(meta))

    def loop_stmt(self, meta: Any, ch: list[Any]) -> A.Loop:
        return A.Loop(ch[0], self.sp(meta))

    def repeat_stmt(self, meta: Any, ch: list[Any]) -> A.Repeat:
        return A.Repeat(ch[0], ch[1], self.sp(meta))

    def if_stmt(self, meta: Any, ch: list[Any]) -> A.If:
        test, then, orelse = ch
        if isinstance(orelse, A.If):
            orelse = (orelse,)
        return A.If(test, then, orelse or (), self.sp(meta))

    def break_stmt(self, meta: Any, ch: list[Any]) -> A.Break:
        return A.Break(self.sp(meta))

    def assert_stmt(self, meta: Any, ch: list[Any]) -> A.Assert:
        msg = _unquote(ch[1]) if ch[1] is not None else None
        return A.Assert(ch[0], msg, self.sp(meta))

    # -- rules and dnn
    def rule_decl(self, meta: Any, ch: list[Any]) -> A.RuleDecl:
        name = ch[0]
        params = ch[1] or ()
        when = None
        blocks: list[A.Pattern] = []
        modifies: list[A.Modify] = []
        for item in ch[2:]:
            if isinstance(item, A.When):
                when = item
            elif isinstance(item, A.Modify):
                modifies.append(item)
            elif isinstance(item, tuple) and item and item[0] == "block":
                blocks.extend(item[1][0])
        return A.RuleDecl(str(name), params, when, tuple(blocks), tuple(modifies), self.sp(meta), self.tsp(name))

    def when_clause(self, meta: Any, ch: list[Any]) -> A.When:
        return A.When(ch[0], _name(ch[1]), ch[2], self.sp(meta))

    def dnn_decl(self, meta: Any, ch: list[Any]) -> A.DnnDecl:
        name, inp, *rest = ch
        outs = [r for r in rest if isinstance(r, Token)]
        body = [r for r in rest if isinstance(r, tuple)]
        options = body[0] if body else ()
        return A.DnnDecl(str(name), str(inp), tuple(str(o) for o in outs), options, self.sp(meta),
                         self.tsp(name), self.tsp(inp), tuple(self.tsp(o) for o in outs))

    def dnn_body(self, meta: Any, ch: list[Any]) -> tuple[A.DnnOption, ...]:
        return tuple(ch)

    def dnn_opt(self, meta: Any, ch: list[Any]) -> A.DnnOption:
        return A.DnnOption(str(ch[0]), tuple(ch[1:]), self.sp(meta))

    # -- patterns
    def pattern_list(self, meta: Any, ch: list[Any]) -> tuple[A.Pattern, ...]:
        out: list[A.Pattern] = []
        for item in ch:
            last = out[-1] if out else None
            if isinstance(last, A.AnyPattern) and last.excepts and isinstance(item, A.EventPattern):
                # `any except P, Q`: the rest of the list belongs to the exceptions
                out[-1] = A.AnyPattern(last.excepts + (item,), last.span)
            else:
                out.append(item)
        return tuple(out)

    def any_pat(self, meta: Any, ch: list[Any]) -> A.AnyPattern:
        return A.AnyPattern((), self.sp(meta))

    def any_except(self, meta: Any, ch: list[Any]) -> A.AnyPattern:
        return A.AnyPattern((ch[1],), self.sp(meta))

    def event_pat(self, meta: Any, ch: list[Any]) -> A.EventPattern:
        name = ch[0]
        args = tuple(a for a in ch[1:] if a is not None)
        has_args = len(ch) > 1 and (bool(args) or self._has_parens(meta, name))
        return A.EventPattern(str(name), args, has_args, self.sp(meta), self.tsp(name))

    event_expr = event_pat

    def _has_parens(self, meta: Any, name: Token) -> bool:
        return bool(not getattr(meta, "empty", True) and meta.end_column > (name.end_column or 0))  # noqa: E501

    def pos_arg(self, meta: Any, ch: list[Any]) -> A.PatArg:
        value = ch[0]
        if isinstance(value, A.Name) and value.id == "_":
            return A.PatArg(None, None, self.sp(meta))
        return A.PatArg(None, value, self.sp(meta))

    def kw_arg(self, meta: Any, ch: list[Any]) -> A.PatArg:
        value = ch[1]
        if isinstance(value, A.Name) and value.id == "_":
            value = None
        return A.PatArg(str(ch[0]), value, self.sp(meta))

    # -- expressions
    def cond(self, meta: Any, ch: list[Any]) -> A.Cond:
        return A.Cond(ch[0], ch[1], ch[2], self.sp(meta))

    def or_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("or", ch[0], ch[1], self.sp(meta))

    def and_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("and", ch[0], ch[1], self.sp(meta))

    def not_(self, meta: Any, ch: list[Any]) -> A.Unary:
        return A.Unary("not", ch[0], self.sp(meta))

    def compare(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp(str(ch[1]), ch[0], ch[2], self.sp(meta))

    def is_(self, meta: Any, ch: list[Any]) -> A.Is:
        return A.Is(ch[0], ch[1], self.sp(meta))

    def binop(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp(str(ch[1]), ch[0], ch[2], self.sp(meta))

    def neg(self, meta: Any, ch: list[Any]) -> A.Expr:
        operand = ch[1]
        if isinstance(operand, A.Num) and not operand.text.startswith("-"):
            return A.Num(-operand.value, "-" + operand.text, self.sp(meta))
        return A.Unary("-", operand, self.sp(meta))

    def pow_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("**", ch[0], ch[1], self.sp(meta))

    def getattr(self, meta: Any, ch: list[Any]) -> A.Attr:
        return A.Attr(ch[0], str(ch[1]), self.sp(meta))

    def getitem(self, meta: Any, ch: list[Any]) -> A.Index:
        return A.Index(ch[0], ch[1], self.sp(meta))

    def call(self, meta: Any, ch: list[Any]) -> A.Call:
        args = tuple(a for a in ch[1:] if a is not None)
        return A.Call(str(ch[0]), args, self.sp(meta))

    def number(self, meta: Any, ch: list[Any]) -> A.Num:
        text = str(ch[0])
        mantissa, _, exponent = text.lower().partition("e")
        if len(mantissa) > MAX_DIGITS or (exponent and abs(int(exponent)) > MAX_DIGITS):
            self.diags.append(error("number", f"the number `{text[:20]}{'...' if len(text) > 20 else ''}` is too "
                                    "large to be useful", self.sp(meta), label="too large",
                                    help=f"numbers have at most {MAX_DIGITS} digits and exponents within "
                                    f"±{MAX_DIGITS}"))
            return A.Num(Fraction(0), "0", self.sp(meta))
        return A.Num(Fraction(text), text, self.sp(meta))

    def string(self, meta: Any, ch: list[Any]) -> A.Str:
        return A.Str(_unquote(ch[0]), self.sp(meta))

    def true(self, meta: Any, ch: list[Any]) -> A.Bool:
        return A.Bool(True, self.sp(meta))

    def false(self, meta: Any, ch: list[Any]) -> A.Bool:
        return A.Bool(False, self.sp(meta))

    def name(self, meta: Any, ch: list[Any]) -> A.Name:
        return A.Name(str(ch[0]), self.sp(meta))


class _Binder(NamedTuple):
    """An `as x` clause: the name and where it was written."""

    name: str
    span: Span


def _name(b: _Binder | None) -> str | None:
    return b.name if b is not None else None


def _expr_span(e: Any) -> Span:
    return e.span


def _join(a: Span, b: Span) -> Span:
    return Span(a.file, a.line, a.column, b.end_line, b.end_column)


def _unquote(tok: Any) -> str:
    s = str(tok)[1:-1]
    return s.replace('\\"', '"').replace("\\n", "\n").replace("\\\\", "\\")


#: deeper trees than this are refused (the checker and the lowering recurse over them)
MAX_DEPTH = 100
#: the most digits, and the largest exponent, a number literal may have
MAX_DIGITS = 300


#: chains of one associative operator longer than this are rebuilt as balanced trees
CHAIN_MIN = 16


def _chain_class(node: Any) -> str | None:
    """Which flat chain a tree node continues: `and`, `or`, `sum` (+ and -), `mul` (*), else None."""
    if not isinstance(node, Tree):
        return None
    if node.data in ("and_", "or_"):
        return str(node.data)
    if node.data == "binop" and len(node.children) == 3:
        op = str(node.children[1])
        return "sum" if op in ("+", "-") else "mul" if op == "*" else None
    return None


def _meta(first: Any, last: Any) -> Meta:
    m = Meta()
    a, b = first.meta, last.meta
    m.line, m.column, m.start_pos = a.line, a.column, a.start_pos
    m.end_line, m.end_column, m.end_pos = b.end_line, b.end_column, b.end_pos
    m.empty = False
    return m


def _balanced(data: str, terms: list[Any], op: Token | None) -> Any:
    """``terms`` joined by one associative operator as a tree of depth log2(len(terms)) (recursion depth
    is that logarithm too)."""
    if len(terms) == 1:
        return terms[0]
    mid = len(terms) // 2
    left, right = _balanced(data, terms[:mid], op), _balanced(data, terms[mid:], op)
    children = [left, op, right] if op is not None else [left, right]
    return Tree(data, children, _meta(terms[0], terms[-1]))


def _flatten_chains(tree: Tree) -> None:
    """Rebuild long left-nested chains (`1 + 1 + ... + 1`, `a and b and ...`) as balanced trees, in place.

    A flat chain is not nesting: `a + b + c` is one level to the user, but LALR builds it left-nested,
    and every later pass recurses over it.  `and`, `or`, `+` and `*` are associative over exact numbers,
    and `a - b` is `a + (-b)`, so the balanced tree means the same.  Chains with `/` or `%` stay as
    written (they are not associative) and count as nesting.  Iterative: never recurses on the input.
    """
    stack: list[Tree] = [tree]
    while stack:
        node = stack.pop()
        cls = _chain_class(node)
        if cls is not None and isinstance(node.meta, Meta) and not getattr(node.meta, "empty", True):
            terms: list[Any] = []
            ops: list[str] = []
            n: Any = node
            while _chain_class(n) == cls:
                if cls in ("and_", "or_"):
                    terms.append(n.children[1])
                    ops.append("")
                else:
                    terms.append(n.children[2])
                    ops.append(str(n.children[1]))
                n = n.children[0]
            terms.append(n)
            ops.append("+")
            terms.reverse()
            ops.reverse()
            if len(terms) > CHAIN_MIN and all(isinstance(t, Tree) for t in terms):
                op_tok: Token | None = None
                if cls == "sum":      # ops[i] is the operator before terms[i] (ops[0] stands for the first term)
                    terms = [terms[0]] + [t if o != "-" else Tree("neg", [Token("MINUS", "-"), t], t.meta)
                                          for t, o in zip(terms[1:], ops[1:], strict=True)]
                    op_tok = Token("PLUS", "+")
                elif cls == "mul":
                    op_tok = Token("STAR", "*")
                new = _balanced("binop" if cls in ("sum", "mul") else cls, terms, op_tok)
                node.data, node.children = new.data, new.children
        stack.extend(c for c in node.children if isinstance(c, Tree))


def _too_deep(tree: Tree, file: str) -> Diagnostic | None:
    """A diagnostic at the first node nested deeper than MAX_DEPTH, found without recursion."""
    stack: list[tuple[Tree, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            span = _span(file, node.meta)
            span = Span(file, span.line, span.column, span.line, span.column + 1)
            return error("too-deep", f"this is nested too deeply (more than {MAX_DEPTH} levels)", span,
                         label="too deep", help="split the expression or the nested blocks, e.g. with constants "
                         "or separate scenarios")
        stack.extend((c, depth + 1) for c in node.children if isinstance(c, Tree))
    return None


#: how many syntax errors one file reports at most
MAX_SYNTAX_ERRORS = 10
_DECL_START = re.compile(r"^(?:import|environment|const|strategy|enum|input|output|event|set|scenario|rule|modifier|dnn|"
                         r"property)\b")


def _decl_lines(text: str) -> list[int]:
    """0-based numbers of the lines that start a top-level declaration (a keyword in column 1)."""
    return [i for i, line in enumerate(text.split("\n")) if _DECL_START.match(line)]


def _more_syntax_errors(text: str, file: str, first: UnexpectedInput, diag: Diagnostic) -> list[Diagnostic]:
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
        starts = _decl_lines(text)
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


def parse(text: str, file: str = "<input>") -> A.Module:
    """Parse source text; raises CompileError with the syntax diagnostics of bad input (the first
    error, then one for each later top-level declaration that does not parse either)."""
    text = text.removeprefix("\ufeff")             # a UTF-8 byte order mark is not part of the program
    try:
        tree: Tree = parse_tree(text)
    except UnexpectedInput as exc:
        diag = syntax_diagnostic(exc, text, file)
        raise CompileError([diag, *_more_syntax_errors(text, file, exc, diag)]) from None
    _flatten_chains(tree)
    deep = _too_deep(tree, file)
    if deep is not None:
        raise CompileError([deep])
    builder = _ToAst(file)
    try:
        module = builder.transform(tree)
    except VisitError as exc:  # a bug in the builder, not the user's fault: let it surface
        raise exc.orig_exc from exc
    if builder.diags:
        raise CompileError(builder.diags)
    assert isinstance(module, A.Module)
    return module
