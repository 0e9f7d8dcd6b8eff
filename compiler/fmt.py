"""`bpc fmt`: print a `.bp` file in canonical layout, keeping every comment.

The formatter works on the token stream (comments included), not on the AST, so nothing the
author wrote is lost: it only decides spaces, indentation and blank lines.  It refuses files that
do not parse, and a test checks that formatting is idempotent and never changes the AST.
"""

from __future__ import annotations

from lark import Token

from ..grammar import raw_tokens
from .parse import parse

INDENT = "  "
_OPEN = {"LPAR", "LSQB"}
_CLOSE = {"RPAR", "RSQB"}
_BINARY = {"PLUS", "MINUS", "STAR", "SLASH", "PERCENT", "POW", "COMP_OP", "EQUAL", "ARROW", "AND", "OR"}
_TIGHT_AFTER = {"LPAR", "LSQB", "DOT", "DOTDOT"}          # no space after these
_TIGHT_BEFORE = {"RPAR", "RSQB", "COMMA", "SEMICOLON", "DOT", "DOTDOT", "COLON"}
_CONTINUES = {"COMMA", "EQUAL", "PLUS", "MINUS", "STAR", "SLASH", "PERCENT", "COMP_OP", "DOTDOT", "DOT",
              "ARROW", "POW", "AND", "OR", "NOT", "IS", "IF", "THEN", "ELSE", "DO", "AS", "EXCEPT", "UNTIL",
              "WHEN", "ON", "MODIFY", "PICK", "COLON", "LPAR", "LSQB"}
_STARTS_CONT = {"RBRACE", "RPAR", "RSQB", "ELSE", "THEN", "ARROW", "AND", "OR"}
_VALUE_END = {"NAME", "NUMBER", "STRING", "RPAR", "RSQB", "TRUE", "FALSE"}


def _unary(prev: Token | None) -> bool:
    """A `-` is unary unless it follows something that ends a value."""
    return prev is None or prev.type not in _VALUE_END


def format_source(text: str, file: str = "<input>") -> str:
    """Canonical text of a program (raises CompileError when it does not parse)."""
    parse(text, file)
    toks = [t for t in raw_tokens(text.lstrip("\ufeff")) if t.type != "WS"]
    unary: set[int] = set()
    last: Token | None = None
    for k, t in enumerate(toks):
        if t.type == "MINUS" and _unary(last):
            unary.add(k)
        if t.type not in ("_NL", "COMMENT"):
            last = t
    prev_index = -1
    match: dict[int, int] = {}
    stack: list[int] = []
    for k, t in enumerate(toks):
        if t.type == "LBRACE":
            stack.append(k)
        elif t.type == "RBRACE" and stack:
            match[stack.pop()] = k
    multiline_open = {k for k, j in match.items() if any(x.type == "_NL" for x in toks[k:j])}
    multiline_close = {match[k] for k in multiline_open}
    # braces of `enum E { ... }` hold a list, not statements: items after a comma are not continuations
    list_braces = {k for k in match if k >= 2 and toks[k - 2].type == "ENUM"}
    brace_stack: list[int] = []
    in_range = False
    lines: list[str] = []
    cur = ""
    depth = 0
    paren = 0
    cont = False          # the current line continues a statement
    prev: Token | None = None
    pending_blank = False

    trailing: dict[int, int] = {}     # line index -> length of its code before a trailing comment

    def flush() -> None:
        nonlocal cur
        if cur.strip():
            lines.append(cur.rstrip())
        cur = ""

    skip: set[int] = set()
    for i, t in enumerate(toks):
        if i in skip:
            continue
        nxt = toks[i + 1] if i + 1 < len(toks) else None
        if t.type == "_NL":
            if cur.strip():
                cont = paren > 0 or (prev is not None and prev.type in _CONTINUES) or \
                    (nxt is not None and nxt.type in _STARTS_CONT - {"RBRACE"})
                flush()
                pending_blank = str(t).count("\n") > 1 and not cont
            elif str(t).count("\n") > 1 and lines:
                pending_blank = True
            prev = t if t.type != "_NL" else prev
            continue
        if t.type == "COMMENT":
            text_ = str(t).rstrip()
            if cur.strip():
                trailing[len(lines)] = len(cur.rstrip())
                cur = cur.rstrip() + "  " + text_
            else:
                if pending_blank and lines and lines[-1].strip() and not lines[-1].rstrip().endswith("{"):
                    lines.append("")
                pending_blank = False
                cur = INDENT * depth + text_
            continue
        if t.type == "RBRACE":
            depth = max(0, depth - 1)
            if brace_stack:
                brace_stack.pop()
            if i in multiline_close and cur.strip():
                flush()
                cont = False
        if not cur.strip():
            if pending_blank and lines and lines[-1].strip() and not lines[-1].rstrip().endswith("{") \
                    and t.type != "RBRACE":
                lines.append("")
            pending_blank = False
            in_list = bool(brace_stack) and brace_stack[-1] in list_braces and paren == 0
            extra = 2 if cont and t.type not in ("RBRACE",) and not in_list else 0
            cur = INDENT * (depth + extra)
            cur += str(t)
        else:
            tight = in_range and (t.type in ("PLUS", "MINUS") or (prev is not None and prev.type in ("PLUS", "MINUS")))
            if not tight and _space_before(prev, t, prev_index in unary):
                cur += " "
            cur += str(t)
        if t.type == "DOTDOT":
            in_range = True
        elif t.type not in ("NAME", "NUMBER", "PLUS", "MINUS", "STAR", "SLASH", "PERCENT"):
            in_range = False
        if t.type == "LBRACE":
            depth += 1
            brace_stack.append(i)
            if i in multiline_open:
                if nxt is not None and nxt.type == "COMMENT":      # `state s {  # why`: keep it there
                    continue_comment = str(nxt).rstrip()
                    trailing[len(lines)] = len(cur.rstrip())
                    cur = cur.rstrip() + "  " + continue_comment
                    skip.add(i + 1)
                flush()
                cont = False
        elif t.type in _OPEN:
            paren += 1
        elif t.type in _CLOSE:
            paren = max(0, paren - 1)
        if t.type in ("LBRACE", "RBRACE", "SEMICOLON"):
            cont = False
        prev = t
        prev_index = i
    flush()
    return "\n".join(_align_comments(lines, trailing)) + "\n"


def _align_comments(lines: list[str], trailing: dict[int, int], widest: int = 72) -> list[str]:
    """Trailing comments of consecutive lines start in one column (as gofmt does), unless that column
    would lie past ``widest``; a line without one ends the run."""
    out = list(lines)
    k = 0
    while k < len(lines):
        if k not in trailing:
            k += 1
            continue
        j = k
        while j + 1 < len(lines) and j + 1 in trailing:
            j += 1
        col = max(trailing[x] for x in range(k, j + 1)) + 2
        if j > k and col <= widest:
            for x in range(k, j + 1):
                code, comment = lines[x][: trailing[x]], lines[x][trailing[x]:].lstrip()
                out[x] = code.ljust(col) + comment
        k = j + 1
    return out


def _space_before(prev: Token | None, t: Token, prev_unary: bool) -> bool:
    if prev is None:
        return False
    p, c = prev.type, t.type
    if c in _TIGHT_BEFORE or p in _TIGHT_AFTER:
        return False
    if c in _OPEN and p in ("NAME", "RPAR", "RSQB"):
        return False  # calls `f(`, events `E(`, indexing `x[`
    if c == "LSQB" and p == "REAL":
        return False  # `real[7]`
    return not (p == "MINUS" and prev_unary)
