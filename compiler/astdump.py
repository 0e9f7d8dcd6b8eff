"""A readable, stable text dump of the AST, for golden tests and debugging.

One line per declaration, statement or clause, indented by two spaces per level; expressions,
patterns and types are printed back as source-like text with every nested operator in
parentheses, so the dump shows how the parser grouped them.  Spans are never printed.

    >>> print(dump(parse("event A\\nscenario S { loop { request A } }")))
    event A
    scenario S
      loop
        sync
          request A
"""

from __future__ import annotations

from collections.abc import Iterable

from . import ast as A

__all__ = ["dump", "expr", "pattern", "type_text"]


# ---------------------------------------------------------------- expressions

_ATOMS = (A.Num, A.Bool, A.Str, A.Name, A.Attr, A.Index, A.Call)


def _quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _sub(e: A.Expr) -> str:
    """An operand: parenthesized unless it is an atom."""
    text = expr(e)
    atomic = isinstance(e, _ATOMS) and not (isinstance(e, A.Num) and text.startswith("-"))
    return text if atomic else f"({text})"


def expr(e: A.Expr) -> str:
    """Source-like text of an expression; nested operators are parenthesized."""
    if isinstance(e, A.Num):
        return e.text
    if isinstance(e, A.Bool):
        return "true" if e.value else "false"
    if isinstance(e, A.Str):
        return _quote(e.value)
    if isinstance(e, A.Name):
        return e.id
    if isinstance(e, A.Attr):
        return f"{_sub(e.obj)}.{e.name}"
    if isinstance(e, A.Index):
        return f"{_sub(e.obj)}[{expr(e.index)}]"
    if isinstance(e, A.Call):
        return f"{e.func}({', '.join(expr(a) for a in e.args)})"
    if isinstance(e, A.Unary):
        return f"not {_sub(e.operand)}" if e.op == "not" else f"-{_sub(e.operand)}"
    if isinstance(e, A.BinOp):
        return f"{_sub(e.left)} {e.op} {_sub(e.right)}"
    if isinstance(e, A.Cond):
        return f"if {_sub(e.test)} then {_sub(e.then)} else {_sub(e.orelse)}"
    if isinstance(e, A.Is):
        return f"{_sub(e.value)} is {pattern(e.pattern)}"
    raise TypeError(f"not an expression: {e!r}")  # pragma: no cover


# ---------------------------------------------------------------- patterns and types

def _arg(a: A.PatArg) -> str:
    value = "_" if a.value is None else expr(a.value)
    return value if a.field is None else f"{a.field}={value}"


def pattern(p: A.Pattern) -> str:
    if isinstance(p, A.AnyPattern):
        return "any" + (" except " + ", ".join(pattern(x) for x in p.excepts) if p.excepts else "")
    if not p.has_args:
        return p.name
    return f"{p.name}({', '.join(_arg(a) for a in p.args)})"


def patterns(ps: Iterable[A.Pattern]) -> str:
    return ", ".join(pattern(p) for p in ps)


def type_text(t: A.TypeExpr) -> str:
    if isinstance(t, A.BoolType):
        return "bool"
    if isinstance(t, A.IntType):
        return f"int {expr(t.lo)}..{expr(t.hi)}"
    if isinstance(t, A.RealType):
        out = "real" if t.size is None else f"real[{expr(t.size)}]"
        if t.lo is not None or t.hi is not None:
            lo = "?" if t.lo is None else expr(t.lo)
            hi = "?" if t.hi is None else expr(t.hi)
            out += f" {lo}..{hi}"
        return out
    return t.name


# ---------------------------------------------------------------- statements and declarations

class _Out:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def emit(self, depth: int, text: str) -> None:
        self.lines.append("  " * depth + text)


def _binder(name: str | None) -> str:
    return f" as {name}" if name is not None else ""


def _guard(g: A.Expr | None) -> str:
    return f" if {expr(g)}" if g is not None else ""


def _sync(out: _Out, depth: int, p: A.SyncPoint) -> None:
    head = "sync" + _binder(p.binder)
    if p.priority is not None:
        head += f" priority {expr(p.priority)}"
    if p.hot:
        head += " hot"
    out.emit(depth, head)
    if p.requests:
        if p.request_guards:
            for i, r in enumerate(p.requests):
                out.emit(depth + 1, "request " + patterns((r,)) + (" replay" if p.replay else "")
                         + _guard(p.request_guard(i)))
        else:
            out.emit(depth + 1, "request " + patterns(p.requests) + (" replay" if p.replay else ""))
    for w in p.waits:
        out.emit(depth + 1, "wait " + patterns(w.patterns) + _guard(w.guard))
    if p.blocks:
        if p.block_guards:
            for i, b in enumerate(p.blocks):
                out.emit(depth + 1, "block " + patterns((b,)) + _guard(p.block_guard(i)))
        else:
            out.emit(depth + 1, "block " + patterns(p.blocks))


def _stmts(out: _Out, depth: int, body: Iterable[A.Stmt]) -> None:
    for s in body:
        _stmt(out, depth, s)


def _stmt(out: _Out, depth: int, s: A.Stmt) -> None:
    if isinstance(s, A.Sync):
        _sync(out, depth, s.point)
    elif isinstance(s, A.Assign):
        out.emit(depth, f"{s.name} = {expr(s.value)}")
    elif isinstance(s, A.VarDecl):
        out.emit(depth, f"var {s.name}: {type_text(s.type)} = {expr(s.init)}")
    elif isinstance(s, A.Loop):
        out.emit(depth, "loop")
        _stmts(out, depth + 1, s.body)
    elif isinstance(s, A.Repeat):
        out.emit(depth, f"repeat {expr(s.count)}")
        _stmts(out, depth + 1, s.body)
    elif isinstance(s, A.If):
        out.emit(depth, f"if {expr(s.test)}")
        _stmts(out, depth + 1, s.then)
        if s.orelse:
            out.emit(depth, "else")
            _stmts(out, depth + 1, s.orelse)
    elif isinstance(s, A.Break):
        out.emit(depth, "break")
    elif isinstance(s, A.Assert):
        out.emit(depth, f"assert {expr(s.test)}" + (f", {_quote(s.message)}" if s.message is not None else ""))
    else:  # pragma: no cover
        raise TypeError(f"not a statement: {s!r}")


def replacement(r: A.Replacement) -> str:
    if isinstance(r, A.Replace):
        return pattern(r.event)
    text = "pick " + patterns(r.patterns) + _binder(r.binder) + _guard(r.guard)
    if r.orelse is not None:
        text += " else " + replacement(r.orelse)
    return text


def _modify(out: _Out, depth: int, m: A.Modify) -> None:
    out.emit(depth, "modify " + patterns(m.patterns) + _binder(m.binder) + _guard(m.guard)
             + " -> " + replacement(m.replacement))


def _on(out: _Out, depth: int, on: A.On) -> None:
    text = "on " + patterns(on.patterns) + _binder(on.binder) + _guard(on.guard)
    if on.updates:
        text += " do " + ", ".join(f"{u.name} = {expr(u.value)}" for u in on.updates)
    out.emit(depth, text + f" -> {on.target}")


def _state(out: _Out, depth: int, st: A.State) -> None:
    out.emit(depth, f"state {st.name}")
    for p in st.points:
        _sync(out, depth + 1, p)
    for m in st.modifies:
        _modify(out, depth + 1, m)
    for on in st.ons:
        _on(out, depth + 1, on)
    for a in st.asserts:
        _stmt(out, depth + 1, a)


def _params(ps: tuple[A.Param, ...]) -> str:
    return "(" + ", ".join(f"{p.name}: {type_text(p.type)}" for p in ps) + ")" if ps else ""


def _decl(out: _Out, d: A.Decl) -> None:
    if isinstance(d, A.Import):
        out.emit(0, f'import "{d.path}"')
    elif isinstance(d, A.Environment):
        out.emit(0, f"environment {d.name}")
    elif isinstance(d, A.Const):
        out.emit(0, f"const {d.name} = {expr(d.value)}")
    elif isinstance(d, A.Strategy):
        out.emit(0, f"strategy {d.name}")
    elif isinstance(d, A.EnumDecl):
        out.emit(0, f"enum {d.name} {{ {', '.join(d.members)} }}")
    elif isinstance(d, A.EventDecl):
        prefix = "" if d.direction == "internal" else d.direction + " "
        fields = "(" + ", ".join(f"{f.name}: {type_text(f.type)}" for f in d.fields) + ")" if d.fields else ""
        out.emit(0, f"{prefix}event {d.name}{fields}")
    elif isinstance(d, A.SetDecl):
        out.emit(0, f"set {d.name} = {patterns(d.patterns)}")
    elif isinstance(d, A.ScenarioDecl):
        out.emit(0, f"{d.kind} {d.name}{_params(d.params)}")
        _stmts(out, 1, d.body)
        for st in d.states:
            _state(out, 1, st)
    elif isinstance(d, A.RuleDecl):
        out.emit(0, f"rule {d.name}{_params(d.params)}")
        if d.when is not None:
            out.emit(1, "when " + patterns(d.when.patterns) + _binder(d.when.binder) + _guard(d.when.guard))
        if d.blocks:
            out.emit(1, "block " + patterns(d.blocks))
        for m in d.modifies:
            _modify(out, 1, m)
    elif isinstance(d, A.DnnDecl):
        out.emit(0, f"dnn {d.name}: {d.input} -> {', '.join(d.outputs)}")
        for opt in d.options:
            out.emit(1, f"{opt.name} {', '.join(expr(v) for v in opt.values)}")
    else:  # pragma: no cover
        raise TypeError(f"not a declaration: {d!r}")


def dump(module: A.Module) -> str:
    """The whole module, one declaration after another (no trailing newline)."""
    out = _Out()
    for d in module.decls:
        _decl(out, d)
    return "\n".join(out.lines)
