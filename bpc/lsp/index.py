"""The symbols of a program and every place each one is named, built from the AST's spans.

The language server answers hover, go to definition, find references, completion and the outline
from this one index.  It is built from the module with its imports resolved (every declaration keeps
the span of the file it was written in), so a name used in one file and declared in another resolves
across the `import`.  Names resolve the way the checker resolves them (compiler/check.py): a pattern's
name is an event or a set; a name in an expression is a scenario's parameter or local, else a `const`,
else an enum member (by the field it is compared with where a pattern says, else when exactly one enum
has it); `o.f` is field `f` of the event bound to `o` (`as o`, `o = wait ...`), `Action.Left` a member.
A name the checker would reject is simply not indexed: the diagnostics say what is wrong with it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from ..compiler import ast as A
from ..compiler.diagnostics import Span

#: what a symbol is, as a tuple: ("event", E), ("field", E, f), ("const", C), ("enum", T),
#: ("member", T, m), ("set", S), ("scenario", S), ("rule", R), ("dnn", D), ("state", S, s),
#: ("local", S, x) (a parameter or `var` of scenario or rule S)
Key = tuple[str, ...]


@dataclass(frozen=True)
class Symbol:
    """One declared name: where its name is written (``span``), the whole declaration (``decl``), what
    it is in words (``kind``: `input event`, `field`, `const`, ...) and its type as written (``type``)."""

    key: Key
    name: str
    kind: str
    span: Span
    decl: Span
    type: str = ""
    children: tuple[Key, ...] = ()


@dataclass(frozen=True)
class Occurrence:
    """One place a symbol is named (its declaration included, ``is_decl``)."""

    key: Key
    span: Span
    is_decl: bool = False


@dataclass(frozen=True)
class Binder:
    """`as x` / `x = wait ...`: the name of a bound event, the event it binds (when one event type is
    matched) and where the binding's statement starts (a later binding of the same name wins)."""

    name: str
    event: str | None
    at: tuple[int, int]


@dataclass
class Index:
    """Every symbol by key, every occurrence in source order, and per scenario or rule its binders."""

    symbols: dict[Key, Symbol] = field(default_factory=dict)
    occurrences: list[Occurrence] = field(default_factory=list)
    binders: dict[Key, list[Binder]] = field(default_factory=dict)
    #: the top-level declarations in source order (the outline)
    top: list[Key] = field(default_factory=list)
    #: each set's patterns (a binder over a set binds its events)
    sets: dict[str, tuple[A.Pattern, ...]] = field(default_factory=dict)

    def at(self, file: str, line: int, column: int) -> Occurrence | None:
        """The occurrence under a position (1-based line and column, as spans count)."""
        best: Occurrence | None = None
        for occ in self.occurrences:
            if contains(occ.span, file, line, column) and (best is None or _size(occ.span) < _size(best.span)):
                best = occ
        return best

    def references(self, key: Key, *, include_declaration: bool = True) -> list[Span]:
        """Every place ``key`` is named, in file and source order."""
        spans = {o.span for o in self.occurrences if o.key == key and (include_declaration or not o.is_decl)}
        return sorted(spans, key=lambda s: (s.file, s.line, s.column))

    def enclosing(self, file: str, line: int, column: int) -> Symbol | None:
        """The scenario, rule, dnn, event or enum declaration around a position."""
        for key in self.top:
            sym = self.symbols[key]
            if contains(sym.decl, file, line, column, inclusive_end=True):
                return sym
        return None

    def binder(self, owner: Key, name: str, line: int, column: int) -> Binder | None:
        """The binding of ``name`` in force at a position of scenario or rule ``owner``."""
        found = [b for b in self.binders.get(owner, []) if b.name == name]
        before = [b for b in found if b.at <= (line, column)]
        chosen = before or found
        return chosen[-1] if chosen else None

    def of_kind(self, *kinds: str) -> list[Symbol]:
        return [s for s in self.symbols.values() if s.key[0] in kinds]

    def fields(self, event: str) -> list[Symbol]:
        sym = self.symbols.get(("event", event))
        return [self.symbols[k] for k in sym.children] if sym else []

    def members(self, enum: str) -> list[Symbol]:
        sym = self.symbols.get(("enum", enum))
        return [self.symbols[k] for k in sym.children] if sym else []


def contains(span: Span, file: str, line: int, column: int, *, inclusive_end: bool = True) -> bool:
    """Whether a position lies in ``span`` (its end counts: a cursor just after a name is on it)."""
    if span.file != file or span.line <= 0:
        return False
    if (line, column) < (span.line, span.column):
        return False
    end = (span.end_line, span.end_column)
    return (line, column) <= end if inclusive_end else (line, column) < end


def _size(span: Span) -> tuple[int, int]:
    return (span.end_line - span.line, span.end_column - span.column)


def head(span: Span, name: str) -> Span:
    """The first ``len(name)`` characters of ``span`` (a field's name in `name: type`)."""
    return Span(span.file, span.line, span.column, span.line, span.column + len(name))


def tail(span: Span, name: str) -> Span:
    """The last ``len(name)`` characters of ``span`` (the `f` of `o.f`)."""
    return Span(span.file, span.end_line, span.end_column - len(name), span.end_line, span.end_column)


def source_text(sources: dict[str, str], span: Span) -> str:
    """The text a span covers, or ''."""
    text = sources.get(span.file)
    if text is None or span.line <= 0:
        return ""
    lines = text.split("\n")
    if span.line > len(lines):
        return ""
    if span.line == span.end_line:
        return lines[span.line - 1][span.column - 1:span.end_column - 1]
    part = [lines[span.line - 1][span.column - 1:]] + lines[span.line:span.end_line - 1]
    if span.end_line <= len(lines):
        part.append(lines[span.end_line - 1][:span.end_column - 1])
    return "\n".join(part)


_KINDS = {"internal": "event", "input": "input event", "output": "output event"}


def build(module: A.Module, sources: dict[str, str]) -> Index:
    """The index of a module (imports resolved or not)."""
    ix = Index()
    _declare(ix, module.decls, sources)
    for d in module.decls:
        _Refs(ix, d).decl(d)
    ix.occurrences.sort(key=lambda o: (o.span.file, o.span.line, o.span.column))
    return ix


def _add(ix: Index, sym: Symbol, *, top: bool = False) -> None:
    if sym.key in ix.symbols:          # a duplicate: the checker reports it; the first one stays
        return
    ix.symbols[sym.key] = sym
    ix.occurrences.append(Occurrence(sym.key, sym.span, is_decl=True))
    if top:
        ix.top.append(sym.key)


def _declare(ix: Index, decls: Iterable[A.Decl], sources: dict[str, str]) -> None:
    for d in decls:
        if isinstance(d, A.EventDecl):
            keys = tuple(("field", d.name, f.name) for f in d.fields)
            _add(ix, Symbol(("event", d.name), d.name, _KINDS.get(d.direction, "event"), d.name_span, d.span,
                            children=keys), top=True)
            for f, k in zip(d.fields, keys, strict=True):
                _add(ix, Symbol(k, f.name, "field", head(f.span, f.name), f.span,
                                type=source_text(sources, f.type.span)))
        elif isinstance(d, A.EnumDecl):
            keys = tuple(("member", d.name, m) for m in d.members)
            _add(ix, Symbol(("enum", d.name), d.name, "enum", d.name_span, d.span, children=keys), top=True)
            for m, sp, k in zip(d.members, d.member_spans, keys, strict=True):
                _add(ix, Symbol(k, m, "enum member", sp, sp, type=d.name))
        elif isinstance(d, A.Const):
            _add(ix, Symbol(("const", d.name), d.name, "const", d.name_span, d.span), top=True)
        elif isinstance(d, A.SetDecl):
            _add(ix, Symbol(("set", d.name), d.name, "set", d.name_span, d.span), top=True)
            ix.sets.setdefault(d.name, d.patterns)
        elif isinstance(d, A.ScenarioDecl):
            key: Key = ("scenario", d.name)
            states = tuple(("state", d.name, s.name) for s in d.states)
            locals_ = [(p.name, p.span, p.type.span) for p in d.params]
            locals_ += [(v.name, v.span, v.type.span) for v in _vars(d.body)]
            lkeys = tuple(("local", d.name, n) for n, _, _ in locals_)
            _add(ix, Symbol(key, d.name, d.kind, d.name_span, d.span, children=states + lkeys), top=True)
            for s, k in zip(d.states, states, strict=True):
                _add(ix, Symbol(k, s.name, "state", s.name_span, s.span))
            _locals(ix, d.name, locals_, sources, {p.name for p in d.params})
        elif isinstance(d, A.RuleDecl):
            locals_ = [(p.name, p.span, p.type.span) for p in d.params]
            lkeys = tuple(("local", d.name, n) for n, _, _ in locals_)
            _add(ix, Symbol(("rule", d.name), d.name, "rule", d.name_span, d.span, children=lkeys), top=True)
            _locals(ix, d.name, locals_, sources, {p.name for p in d.params})
        elif isinstance(d, A.DnnDecl):
            _add(ix, Symbol(("dnn", d.name), d.name, "dnn", d.name_span, d.span), top=True)


def _locals(ix: Index, owner: str, names: list[tuple[str, Span, Span]], sources: dict[str, str],
            params: set[str]) -> None:
    for name, sp, type_span in names:
        what = "template parameter" if name in params else "local"
        at = head(sp, name) if what != "local" else _var_name(sp, name, sources)
        _add(ix, Symbol(("local", owner, name), name, what, at, sp, type=source_text(sources, type_span)))


def _var_name(span: Span, name: str, sources: dict[str, str]) -> Span:
    """`var x: T = e`: the span of `x` (after the keyword and however many blanks)."""
    m = re.match(rf"var\s+{re.escape(name)}\b", source_text(sources, span))
    col = span.column + (m.end() - len(name) if m else len("var "))
    return Span(span.file, span.line, col, span.line, col + len(name))


def _vars(body: Iterable[A.Stmt]) -> Iterator[A.VarDecl]:
    for s in body:
        if isinstance(s, A.VarDecl):
            yield s
        elif isinstance(s, (A.Loop, A.Repeat)):
            yield from _vars(s.body)
        elif isinstance(s, A.If):
            yield from _vars(s.then)
            yield from _vars(s.orelse)


class _Refs:
    """The references inside one top-level declaration."""

    def __init__(self, ix: Index, d: A.Decl) -> None:
        self.ix = ix
        name = getattr(d, "name", "")
        self.owner: Key = ("scenario", name) if isinstance(d, A.ScenarioDecl) else ("rule", name)
        self.locals = {k[2] for k in ix.symbols if k[0] == "local" and k[1] == name} if isinstance(
            d, (A.ScenarioDecl, A.RuleDecl)) else set()
        self.binder_names: set[str] = set()
        self.state_owner = name if isinstance(d, A.ScenarioDecl) else ""

    def ref(self, key: Key, span: Span) -> None:
        if key in self.ix.symbols and span.line > 0:
            self.ix.occurrences.append(Occurrence(key, span))

    # -- declarations

    def decl(self, d: A.Decl) -> None:
        if isinstance(d, A.EventDecl):
            for f in d.fields:
                self.type(f.type)
        elif isinstance(d, A.Const):
            self.expr(d.value)
        elif isinstance(d, A.SetDecl):
            for p in d.patterns:
                self.pattern(p)
        elif isinstance(d, A.ScenarioDecl):
            for p in d.params:
                self.type(p.type)
            self.stmts(d.body)
            for st in d.states:
                for pt in st.points:
                    self.point(pt)
                for on in st.ons:
                    self.bind(on.binder, on.patterns, on.span)
                    for p in on.patterns:
                        self.pattern(p)
                    self.opt(on.guard)
                    for u in on.updates:
                        self.ref(("local", d.name, u.name), head(u.span, u.name))
                        self.expr(u.value)
                    self.ref(("state", d.name, on.target), on.target_span)
                for m in st.modifies:
                    self.modify(m)
                for a in st.asserts:
                    self.expr(a.test)
        elif isinstance(d, A.RuleDecl):
            for p in d.params:
                self.type(p.type)
            if d.when is not None:
                self.bind(d.when.binder, d.when.patterns, d.when.span)
                for p in d.when.patterns:
                    self.pattern(p)
                self.opt(d.when.guard)
            for p in d.blocks:
                self.pattern(p)
            for m in d.modifies:
                self.modify(m)
        elif isinstance(d, A.DnnDecl):
            self.ref(("event", d.input), d.input_span)
            for o, sp in zip(d.outputs, d.output_spans, strict=True):
                self.ref(("event", o), sp)
            for opt in d.options:
                for v in opt.values:
                    self.expr(v)

    def type(self, t: A.TypeExpr) -> None:
        if isinstance(t, A.NamedType):
            self.ref(("enum", t.name), t.span)
        elif isinstance(t, A.IntType):
            self.expr(t.lo)
            self.expr(t.hi)
        elif isinstance(t, A.RealType):
            for e in (t.size, t.lo, t.hi):
                self.opt(e)

    # -- statements

    def stmts(self, body: Iterable[A.Stmt]) -> None:
        for s in body:
            if isinstance(s, A.Sync):
                self.point(s.point)
            elif isinstance(s, A.Assign):
                self.ref(("local", self.owner[1], s.name), head(s.span, s.name))
                self.expr(s.value)
            elif isinstance(s, A.VarDecl):
                self.type(s.type)
                self.expr(s.init)
            elif isinstance(s, A.Loop):
                self.stmts(s.body)
            elif isinstance(s, A.Repeat):
                self.expr(s.count)
                self.stmts(s.body)
            elif isinstance(s, A.If):
                self.expr(s.test)
                self.stmts(s.then)
                self.stmts(s.orelse)
            elif isinstance(s, A.Assert):
                self.expr(s.test)

    def point(self, pt: A.SyncPoint) -> None:
        matched: list[A.Pattern] = list(pt.requests) + [p for w in pt.waits for p in w.patterns]
        self.bind(pt.binder, matched or list(pt.blocks), pt.span)
        for p in pt.requests:
            self.pattern(p)
        for w in pt.waits:
            for p in w.patterns:
                self.pattern(p)
            self.opt(w.guard)
        for p in pt.blocks:
            self.pattern(p)
        for g in (*pt.request_guards, *pt.block_guards, pt.priority):
            self.opt(g)

    def modify(self, m: A.Modify) -> None:
        self.bind(m.binder, m.patterns, m.span)
        for p in m.patterns:
            self.pattern(p)
        self.opt(m.guard)
        self.replacement(m.replacement)

    def replacement(self, r: A.Replacement | None) -> None:
        if isinstance(r, A.Replace):
            self.pattern(r.event)
        elif isinstance(r, A.Pick):
            self.bind(r.binder, r.patterns, r.span)
            for p in r.patterns:
                self.pattern(p)
            self.opt(r.guard)
            self.replacement(r.orelse)

    def bind(self, binder: str | None, patterns: Iterable[A.Pattern], at: Span) -> None:
        if binder is None:
            return
        events = {e for p in patterns for e in self.events_of(p)}
        self.binder_names.add(binder)
        self.ix.binders.setdefault(self.owner, []).append(
            Binder(binder, events.pop() if len(events) == 1 else None, (at.line, at.column)))

    def events_of(self, p: A.Pattern, seen: frozenset[str] = frozenset()) -> set[str]:
        """The event types a pattern matches (a set's, recursively); none for `any`."""
        if isinstance(p, A.AnyPattern):
            return set()
        if ("event", p.name) in self.ix.symbols:
            return {p.name}
        if p.name in seen:
            return set()
        return {e for q in self.ix.sets.get(p.name, ()) for e in self.events_of(q, seen | {p.name})}

    # -- patterns and expressions

    def pattern(self, p: A.Pattern) -> None:
        if isinstance(p, A.AnyPattern):
            for e in p.excepts:
                self.pattern(e)
            return
        if ("event", p.name) in self.ix.symbols:
            self.ref(("event", p.name), p.name_span)
            fields = self.ix.fields(p.name)
            for i, arg in enumerate(p.args):
                f = next((x for x in fields if x.name == arg.field), None) if arg.field else (
                    fields[i] if i < len(fields) else None)
                if arg.field and f is not None:
                    self.ref(f.key, head(arg.span, arg.field))
                if arg.value is not None:
                    self.expr(arg.value, expected=f.type if f is not None else "")
        else:
            self.ref(("set", p.name), p.name_span)

    def opt(self, e: A.Expr | None) -> None:
        if e is not None:
            self.expr(e)

    def expr(self, e: A.Expr, expected: str = "") -> None:
        if isinstance(e, A.Name):
            self.name(e, expected)
        elif isinstance(e, A.Attr):
            self.attr(e)
        elif isinstance(e, A.BinOp) and e.op in ("==", "!="):
            self.expr(e.left, self.enum_of(e.right))
            self.expr(e.right, self.enum_of(e.left))
        elif isinstance(e, A.Is):
            self.expr(e.value)
            self.pattern(e.pattern)
        else:
            for c in A.children(e):
                self.expr(c)

    def name(self, e: A.Name, expected: str) -> None:
        if e.id in self.locals:
            self.ref(("local", self.owner[1], e.id), e.span)
        elif e.id in self.binder_names:
            return
        elif ("const", e.id) in self.ix.symbols:
            self.ref(("const", e.id), e.span)
        elif expected and ("member", expected, e.id) in self.ix.symbols:
            self.ref(("member", expected, e.id), e.span)
        else:
            owners = [k[1] for k in self.ix.symbols if k[0] == "member" and k[2] == e.id]
            if len(owners) == 1:
                self.ref(("member", owners[0], e.id), e.span)

    def attr(self, e: A.Attr) -> None:
        if isinstance(e.obj, A.Name):
            obj = e.obj.id
            if ("enum", obj) in self.ix.symbols and obj not in self.locals | self.binder_names:
                self.ref(("enum", obj), e.obj.span)
                self.ref(("member", obj, e.name), tail(e.span, e.name))
                return
            event = self.event_of(obj, e.span)
            if event is not None:
                if ("event", obj) in self.ix.symbols and obj not in self.binder_names:
                    self.ref(("event", obj), e.obj.span)
                self.ref(("field", event, e.name), tail(e.span, e.name))
                return
        self.expr(e.obj)

    def event_of(self, name: str, at: Span) -> str | None:
        """The event a name stands for in `name.field`: a binder's event, or an event named directly."""
        if name in self.binder_names:
            b = self.ix.binder(self.owner, name, at.line, at.column)
            return b.event if b else None
        return name if ("event", name) in self.ix.symbols else None

    def enum_of(self, e: A.Expr) -> str:
        """The enum type of `o.f` when `f` is an enum field (so `o.f == Left` resolves `Left`)."""
        if isinstance(e, A.Attr) and isinstance(e.obj, A.Name):
            event = self.event_of(e.obj.id, e.span)
            sym = self.ix.symbols.get(("field", event, e.name)) if event else None
            if sym is not None and ("enum", sym.type) in self.ix.symbols:
                return sym.type
        return ""

