"""What hover shows for a symbol: its declaration as written, what it is, its type (the checker's,
where the program checks), where it is declared, and for a `const` its value with the `--set`
override in force (from the editor's settings or `bpc.toml`) and the value written in the file."""

from __future__ import annotations

from ..compiler import ast as A
from ..compiler.diagnostics import Span
from ..compiler.semantics import show
from .analysis import Analysis
from .index import Symbol, contains, source_text

#: the most lines of a declaration quoted (a scenario's header and its first lines)
QUOTED_LINES = 6


def _quote(a: Analysis, sym: Symbol) -> str:
    text = source_text(dict(a.sources), sym.decl)
    lines = text.split("\n")
    if len(lines) > QUOTED_LINES:
        lines = lines[:QUOTED_LINES] + ["  ..."]
    return "```bp\n" + "\n".join(lines) + "\n```"


def _where(a: Analysis, sym: Symbol) -> str:
    return f"declared at `{sym.span}`" if sym.span.file != a.file else f"declared on line {sym.span.line}"


def describe(a: Analysis, sym: Symbol) -> str:
    """Markdown for the symbol ``sym`` of the analysis ``a``."""
    parts = [_quote(a, sym)]
    kind, key = sym.kind, sym.key
    c = a.checked
    if key[0] == "event":
        info = c.events.get(sym.name) if c else None
        if info is not None:
            fields = ", ".join(f"`{f.name}: {f.type}`" for f in info.fields) or "no fields"
            what = {"input": "comes from the environment", "output": "goes to the environment (a controller's "
                    "output)", "internal": "internal to the program"}[info.direction.value]
            parts.append(f"**{kind}** `{sym.name}`: {what}; {fields}"
                         + ("; a finite family" if info.finite and info.fields else ""))
        else:
            parts.append(f"**{kind}** `{sym.name}`")
    elif key[0] == "field":
        info = c.events.get(key[1]) if c else None
        f = info.field(sym.name) if info else None
        parts.append(f"**field** `{key[1]}.{sym.name}`: `{f.type if f else sym.type}`")
    elif key[0] == "const":
        parts.append(_const(a, sym))
    elif key[0] == "member":
        parts.append(f"**enum member** `{key[1]}.{sym.name}`")
    elif key[0] == "set":
        events = sorted({o.key[1] for o in (a.index.occurrences if a.index else [])
                         if o.key[0] == "event" and _inside(o.span, sym.decl)})
        parts.append(f"**set** `{sym.name}`" + (f" of {', '.join(f'`{e}`' for e in events)} events" if events else ""))
    elif key[0] == "local":
        parts.append(f"**{kind}** `{sym.name}` of `{key[1]}`: `{sym.type}`")
    elif key[0] == "enum":
        parts.append(f"**enum** `{sym.name}`: " + ", ".join(f"`{k[2]}`" for k in sym.children))
    elif key[0] == "dnn":
        info = next((d for d in c.dnns if d.decl.name == sym.name), None) if c else None
        if info is not None:
            outs = ", ".join(f"`{o}`" for o in info.outputs)
            model = f"model `{info.model}`" if info.model else "no model (a black box to the checker)"
            parts.append(f"**dnn** `{sym.name}`: reads `{info.input}`, decides {outs}; {model}; select "
                         f"`{info.select.value}`" + (f"; a classifier of `{info.classifier.label}`"
                                                     if info.classifier else ""))
        else:
            parts.append(f"**dnn** `{sym.name}`")
    elif key[0] in ("scenario", "rule"):
        params = [a.index.symbols[k] for k in sym.children if k[0] == "local" and a.index and
                  a.index.symbols[k].kind == "template parameter"] if a.index else []
        states = [k[2] for k in sym.children if k[0] == "state"]
        line = f"**{kind}** `{sym.name}`"
        if params:
            line += ": a template, one instance per value of " + ", ".join(f"`{p.name}: {p.type}`" for p in params)
        if states:
            line += ("; " if params else ": ") + f"state form, {len(states)} states (initial `{states[0]}`)"
        parts.append(line)
    else:
        parts.append(f"**{kind}** `{sym.name}`")
    parts.append(_where(a, sym))
    return "\n\n".join(parts)


def _const(a: Analysis, sym: Symbol) -> str:
    written = ""
    for d in (a.module.decls if a.module else ()):
        if isinstance(d, A.Const) and d.name_span == sym.span:
            written = source_text(dict(a.sources), d.value.span)
    value = a.checked.consts.get(sym.name) if a.checked else None
    line = f"**const** `{sym.name}`"
    if value is not None:
        line += f" = `{'true' if value is True else 'false' if value is False else show(value)}`"
    if sym.name in a.settings.sets:
        line += f" (set by {a.settings.origin.get(sym.name, 'the settings')}; the file says `{written}`)"
    elif value is None and written:
        line += f" = `{written}`"
    return line


def _inside(inner: Span, outer: Span) -> bool:
    return contains(outer, inner.file, inner.line, inner.column) and contains(
        outer, inner.file, inner.end_line, inner.end_column)
