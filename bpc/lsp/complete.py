"""Completion in context, from the text before the cursor and the index.

- `Action.` -> the enum's members; `o.` (`o` bound by `as o` or `o = wait`) or `Observe.` -> the
  event's fields;
- inside a pattern's parentheses, `Act(` -> the fields not given yet (as `field=`) and, where the
  argument's field is an enum (by position, or after `field=`), its members;
- after `request`, `wait`, `block`, `when`, `on`, `except`, `modify`, `pick`, `is` (and a comma of
  their list) or a `dnn`'s `:` / `->` -> the events and sets;
- after `->` in a state's `on` clause -> the scenario's states;
- after a field's or parameter's `:` -> the types (`bool`, `int`, `real`, the enums);
- anywhere else: the names an expression can use (locals, consts, enum members, events, sets), the
  built-in functions and the keywords.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from importlib import resources

from .index import Index, Symbol

#: functions built into expressions (docs/language.md, "Patterns and expressions")
BUILTINS = ("min", "max", "abs", "exp", "log", "clip", "len")
_PATTERN_KEYWORDS = ("request", "wait", "block", "when", "on", "except", "modify", "pick", "is", "until")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Item:
    """One completion: the text, what it is (the symbol kind or `keyword`), a short detail, and the
    text to insert when it differs from the label."""

    label: str
    kind: str
    detail: str = ""
    insert: str = ""


@cache
def keywords() -> tuple[str, ...]:
    """The language's reserved words, read from the grammar itself (its quoted word terminals)."""
    text = resources.files("bpc.grammar").joinpath("bp.lark").read_text(encoding="utf-8")
    return tuple(sorted(set(re.findall(r'"([a-z]+)"', text))))


def _items(symbols: list[Symbol]) -> list[Item]:
    return [Item(s.name, s.kind, s.type) for s in symbols]


def complete(ix: Index, prefix: str, file: str, line: int, column: int) -> list[Item]:
    """The completions at a position; ``prefix`` is its line's text up to the cursor."""
    owner = ix.enclosing(file, line, column)
    scope = owner.name if owner is not None and owner.key[0] in ("scenario", "rule") else ""
    dot = re.search(r"([A-Za-z_]\w*)\.(\w*)$", prefix)
    if dot:
        return _after_dot(ix, dot[1], scope, line, column)
    stripped = _IDENT.sub("", prefix)
    if re.search(r":\s*$", stripped) and (re.match(r"\s*((input|output)\s+)?event\b", prefix)
                                           or re.search(r"\bvar\b", prefix) or _in_params(prefix)):
        return [Item(t, "type") for t in ("bool", "int", "real")] + _items(ix.of_kind("enum"))
    args = _open_pattern(prefix)
    if args is not None and ("event", args[0]) in ix.symbols:
        return _in_pattern(ix, args[0], args[1])
    if re.search(r"->\s*$", stripped) and re.search(r"\bon\b", prefix) and scope:
        return _items([ix.symbols[k] for k in ix.symbols[("scenario", scope)].children if k[0] == "state"])
    if re.match(r"\s*dnn\s+\w+\s*:", prefix) and re.search(r"(:|->|,)\s*$", stripped):
        return _items(ix.of_kind("event"))
    if _pattern_position(stripped):
        return _items(ix.of_kind("event", "set")) + [Item("any", "keyword")]
    return _expression(ix, scope)


def _after_dot(ix: Index, name: str, scope: str, line: int, column: int) -> list[Item]:
    if ("enum", name) in ix.symbols:
        return _items(ix.members(name))
    if scope:
        b = ix.binder(("scenario", scope), name, line, column) or ix.binder(("rule", scope), name, line, column)
        if b is not None:
            return _items(ix.fields(b.event)) if b.event else []
    if ("event", name) in ix.symbols:
        return _items(ix.fields(name))
    return []


def _open_pattern(prefix: str) -> tuple[str, str] | None:
    """(the name before the innermost unclosed `(`, the text after it), or None."""
    depth = 0
    for i in range(len(prefix) - 1, -1, -1):
        ch = prefix[i]
        if ch == ")":
            depth += 1
        elif ch == "(":
            if depth == 0:
                m = re.search(r"([A-Za-z_]\w*)\s*$", prefix[:i])
                return (m[1], prefix[i + 1:]) if m else None
            depth -= 1
    return None


def _in_pattern(ix: Index, event: str, inside: str) -> list[Item]:
    parts = _top_level_split(inside)
    current = parts[-1]
    fields = ix.fields(event)
    named = re.match(r"\s*(\w+)\s*=\s*\w*$", current)
    if named:
        f = next((x for x in fields if x.name == named[1]), None)
        return _items(ix.members(f.type)) if f is not None and ("enum", f.type) in ix.symbols else []
    given = {m[1] for p in parts[:-1] if (m := re.match(r"\s*(\w+)\s*=", p))}
    out = [Item(f.name, "field", f.type, insert=f"{f.name}=") for f in fields if f.name not in given]
    pos = len(parts) - 1
    if given:            # after a `field=` argument the position says nothing: every enum field left
        out += [m for f in fields if f.name not in given and ("enum", f.type) in ix.symbols
                for m in _items(ix.members(f.type))]
    elif pos < len(fields) and ("enum", fields[pos].type) in ix.symbols:
        out += _items(ix.members(fields[pos].type))
    return out + [Item("_", "keyword", "any value")]


def _top_level_split(text: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return parts + [text[start:]]


def _in_params(prefix: str) -> bool:
    """Inside a scenario's or rule's parameter list."""
    return bool(re.match(r"\s*(scenario|property|modifier|rule)\s+\w+\s*\([^)]*$", prefix))


def _pattern_position(before: str) -> bool:
    """Whether a pattern is expected here: after a pattern keyword, or a comma of its list, with no
    `as`, `if` or `do` since."""
    words = re.findall(r"[A-Za-z_]\w*|,|\(|\)", before)
    if not words:
        return False
    last = words[-1]
    if last in _PATTERN_KEYWORDS:
        return True
    if last != ",":
        return False
    depth = 0
    for w in reversed(words):
        if w == ")":
            depth += 1
        elif w == "(":
            if depth == 0:
                return False
            depth -= 1
        elif depth == 0 and w in ("as", "if", "do", "then", "else"):
            return False
        elif depth == 0 and w in _PATTERN_KEYWORDS:
            return True
    return False


def _expression(ix: Index, scope: str) -> list[Item]:
    local = [s for s in ix.of_kind("local") if s.key[1] == scope]
    binders = sorted({b.name for owner, bs in ix.binders.items() if owner[1] == scope for b in bs})
    out = _items(local) + [Item(b, "bound event") for b in binders]
    out += _items(ix.of_kind("const", "member", "event", "set", "enum"))
    out += [Item(f, "function") for f in BUILTINS] + [Item(k, "keyword") for k in keywords()]
    return out
