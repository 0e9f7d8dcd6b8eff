"""Lowering: checked AST -> automata of the IR, by a fixed, named sequence of passes.

PASSES = (instantiate, compile_expressions, lower_scenarios, lower_rules, lower_dnns, add_environment)

A lowered state is a sync point plus the finite locals that are live there.  The sequential form is
first flattened to a small instruction list (sync, assign, branch, jump, assert, end); the states
are then found by running that code from every reached state on every event the state reacts to.
A branch on the triggering event's payload becomes a guard on the edge; a branch on a real-valued
local cannot be decided, so the edge gets both targets (the abstraction says so).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction

from . import ast as A
from .check import Checked, EventInfo, FoldError, apply_binop, apply_call, num
from .diagnostics import CompileError, Diagnostic, Span, error, warning
from .ir import (
    AState,
    Automaton,
    DnnBinding,
    Edge,
    EvField,
    IExpr,
    IsMatch,
    Lit,
    Local,
    Match,
    ModifyRule,
    Op,
    Program,
    Replacement,
    Request,
)
from .types import EnumT, EnumVal, EventT, Type, Value, contains, domain, is_finite, show

MAX_STEPS = 10_000          # instructions run between two sync points before we call it a livelock
MAX_STATES = 200_000        # local states of one automaton


class _Unknown:
    """A value the lowering does not track (real locals, payloads of earlier data events)."""

    def __repr__(self) -> str:
        return "?"


UNKNOWN = _Unknown()


# ---------------------------------------------------------------- pass 1-2: instances and expressions

@dataclass
class Ctx:
    """What names mean inside one scenario instance."""

    checked: Checked
    params: dict[str, Value]
    locals: dict[str, Type] = field(default_factory=dict)
    binders: dict[str, EventT] = field(default_factory=dict)
    diags: list[Diagnostic] = field(default_factory=list)


def instances(params: tuple[A.Param, ...], checked: Checked, base: str) -> list[tuple[str, dict[str, Value]]]:
    """Pass `instantiate`: one (name, parameter values) per combination of the template's parameters."""
    if not params:
        return [(base, {})]
    from .check import Checker

    ck = Checker(checked.module, checked.overrides)
    ck.consts = dict(checked.consts)
    ck.enums = dict(checked.enums)
    doms: list[tuple[Value, ...]] = []
    for p in params:
        t = ck.resolve_type(p.type, p.name)
        doms.append(domain(t) if t is not None and is_finite(t) else (0,))
    out = []
    for combo in itertools.product(*doms):
        label = base + "[" + ", ".join(show(v) for v in combo) + "]"
        out.append((label, {p.name: v for p, v in zip(params, combo, strict=True)}))
    return out


def compile_expr(e: A.Expr, ctx: Ctx) -> IExpr:
    """Pass `compile_expressions`: resolve names and fold what is constant."""
    out = _compile(e, ctx)
    return simplify(out)


def _compile(e: A.Expr, ctx: Ctx) -> IExpr:
    ck = ctx.checked
    if isinstance(e, A.Num):
        return Lit(int(e.value) if e.value.denominator == 1 else e.value)
    if isinstance(e, A.Bool):
        return Lit(e.value)
    if isinstance(e, A.Str):
        return Lit(e.value)
    if isinstance(e, A.Name):
        if e.id in ctx.binders:
            return Local(e.id)
        if e.id in ctx.locals:
            return Local(e.id)
        if e.id in ctx.params:
            return Lit(ctx.params[e.id])
        if e.id in ck.consts:
            return Lit(ck.consts[e.id])
        owners = [t for t in ck.enums.values() if e.id in t.members]
        if owners:
            return Lit(EnumVal(owners[0].name, e.id))
        raise CompileError([error("unknown-name", f"unknown name `{e.id}`", e.span)])
    if isinstance(e, A.Attr):
        if isinstance(e.obj, A.Name) and e.obj.id in ck.enums and e.obj.id not in ctx.binders:
            return Lit(EnumVal(e.obj.id, e.name))
        if isinstance(e.obj, A.Name):
            return EvField(e.name, None, e.obj.id)
        raise CompileError([error("unsupported", "field access on this expression is not supported", e.span)])
    if isinstance(e, A.Index):
        base = _compile(e.obj, ctx)
        idx = simplify(_compile(e.index, ctx))
        if isinstance(base, EvField) and isinstance(idx, Lit) and isinstance(idx.value, int):
            return EvField(base.field, idx.value, base.var)
        raise CompileError([error("unsupported", "vector indices must be constants", e.index.span,
                                  help="index with a number, a `const` or a parameter")])
    if isinstance(e, A.Call):
        return Op(e.func, tuple(_compile(a, ctx) for a in e.args))
    if isinstance(e, A.Unary):
        return Op("not" if e.op == "not" else "neg", (_compile(e.operand, ctx),))
    if isinstance(e, A.BinOp):
        return Op(e.op, (_compile(e.left, ctx), _compile(e.right, ctx)))
    if isinstance(e, A.Cond):
        return Op("if", (_compile(e.test, ctx), _compile(e.then, ctx), _compile(e.orelse, ctx)))
    if isinstance(e, A.Is):
        var = e.value.id if isinstance(e.value, A.Name) else "e"
        ms = compile_patterns((e.pattern,), ctx, var)
        parts: list[IExpr] = [IsMatch(m) for m in ms]
        out: IExpr = parts[0] if parts else Lit(False)
        for p in parts[1:]:
            out = Op("or", (out, p))
        return _retarget(out, var)
    raise CompileError([error("unsupported", "unsupported expression", getattr(e, "span", Span("?", 0, 0, 0, 0)))])


def _retarget(e: IExpr, var: str) -> IExpr:
    """`x is P`: the pattern's own guard refers to x."""
    if isinstance(e, IsMatch):
        return Op("is@" + var, (e,))
    if isinstance(e, Op):
        return Op(e.op, tuple(_retarget(a, var) for a in e.args))
    return e


def simplify(e: IExpr) -> IExpr:
    """Fold operators whose arguments are all literals."""
    if not isinstance(e, Op):
        return e
    args = tuple(simplify(a) for a in e.args)
    if e.op == "and":
        if any(isinstance(a, Lit) and a.value is False for a in args):
            return Lit(False)
        rest = tuple(a for a in args if not (isinstance(a, Lit) and a.value is True))
        return Lit(True) if not rest else rest[0] if len(rest) == 1 else Op("and", rest)
    if e.op == "or":
        if any(isinstance(a, Lit) and a.value is True for a in args):
            return Lit(True)
        rest = tuple(a for a in args if not (isinstance(a, Lit) and a.value is False))
        return Lit(False) if not rest else rest[0] if len(rest) == 1 else Op("or", rest)
    if e.op == "if" and isinstance(args[0], Lit):
        return args[1] if args[0].value else args[2]
    if all(isinstance(a, Lit) for a in args) and not e.op.startswith("is@") and e.op != "len":
        vals = [a.value for a in args if isinstance(a, Lit)]
        try:
            if e.op == "not":
                return Lit(not vals[0])
            if e.op == "neg":
                v = -num(vals[0])
                return Lit(int(v) if v.denominator == 1 else v)
            if e.op in ("min", "max", "abs", "clip", "exp", "log"):
                return Lit(apply_call(e.op, vals, Span("<ir>", 0, 0, 0, 0)))
            return Lit(apply_binop(e.op, vals[0], vals[1], Span("<ir>", 0, 0, 0, 0)))
        except (FoldError, TypeError, ZeroDivisionError):
            return Op(e.op, args)
    return Op(e.op, args)


def compile_patterns(pats: Iterable[A.Pattern], ctx: Ctx, var: str | None, guard: A.Expr | None = None,
                     seen: tuple[str, ...] = ()) -> list[Match]:
    """Patterns -> Matches; sets expand; a guard applies to every match of the list."""
    ck = ctx.checked
    g = compile_expr(guard, ctx) if guard is not None else None
    out: list[Match] = []
    for p in pats:
        if isinstance(p, A.AnyPattern):
            exc = tuple(m for x in p.excepts for m in compile_patterns((x,), ctx, None, None, seen))
            out.append(Match(None, (), exc, _bind(g, var)))
            continue
        if p.name in ck.sets and p.name not in seen:
            for m in compile_patterns(ck.sets[p.name], ctx, None, None, seen + (p.name,)):
                out.append(Match(m.event, m.fixed, m.excepts, _and(m.guard, _bind(g, var))))
            continue
        ev = ck.events[p.name]
        fixed, computed = _args(p, ev, ctx)
        extra: IExpr | None = None
        for fname, ex in computed:
            cond = Op("==", (EvField(fname, None, "e"), ex))
            extra = cond if extra is None else Op("and", (extra, cond))
        out.append(Match(p.name, fixed, (), _and(extra, _bind(g, var))))
    return out


def _args(p: A.EventPattern, ev: EventInfo, ctx: Ctx) -> tuple[tuple[tuple[str, Value], ...], list[tuple[str, IExpr]]]:
    fixed: list[tuple[str, Value]] = []
    computed: list[tuple[str, IExpr]] = []
    for i, a in enumerate(p.args):
        fname = a.field if a.field is not None else ev.fields[i].name
        if a.value is None:
            continue
        v = compile_expr(a.value, ctx)
        finfo = ev.field(fname)
        if isinstance(v, Lit):
            if finfo is not None and not contains(finfo.type, v.value):
                ctx.diags.append(error("domain", f"`{show(v.value)}` is outside the domain `{finfo.type}` of "
                                       f"`{ev.name}.{fname}`", a.value.span,
                                       help="this instance of the template names an event that does not exist"))
            val = v.value
            if finfo is not None and isinstance(val, int | Fraction) and not isinstance(val, bool) \
                    and not is_finite(finfo.type):
                val = Fraction(val)
            fixed.append((fname, val))
        else:
            computed.append((fname, v))
    return tuple(fixed), computed


def _bind(g: IExpr | None, var: str | None) -> IExpr | None:
    """Guards name the matched event by its `as` name; the IR calls it `e`."""
    if g is None or var is None:
        return g
    return _rename(g, var, "e")


def _rename(x: IExpr, old: str, new: str) -> IExpr:
    if isinstance(x, EvField) and x.var == old:
        return EvField(x.field, x.index, new)
    if isinstance(x, Local) and x.name == old:
        return Local("@" + new)
    if isinstance(x, Op):
        op = x.op
        if op == "is@" + old:
            op = "is@" + new
        return Op(op, tuple(_rename(a, old, new) for a in x.args))
    return x


def _and(a: IExpr | None, b: IExpr | None) -> IExpr | None:
    if a is None:
        return b
    if b is None:
        return a
    return simplify(Op("and", (a, b)))


# ---------------------------------------------------------------- pass 3: scenarios (sequential form)

@dataclass(frozen=True)
class _Ins:
    kind: str                  # sync | assign | branch | jump | assert | end
    a: object = None
    b: object = None
    c: object = None
    span: Span | None = None


def flatten(body: tuple[A.Stmt, ...], ctx: Ctx, diags: list[Diagnostic]) -> list[_Ins]:
    """Structured statements -> instructions with explicit jumps (loops, repeat counters, break)."""
    code: list[_Ins] = []
    counter = itertools.count()

    def emit(ins: _Ins) -> int:
        code.append(ins)
        return len(code) - 1

    def block(stmts: tuple[A.Stmt, ...], breaks: list[int] | None) -> None:
        for s in stmts:
            stmt(s, breaks)

    def stmt(s: A.Stmt, breaks: list[int] | None) -> None:
        if isinstance(s, A.Sync):
            emit(_Ins("sync", s.point, span=s.point.span))
        elif isinstance(s, A.VarDecl):
            emit(_Ins("assign", s.name, s.init, span=s.span))
        elif isinstance(s, A.Assign):
            emit(_Ins("assign", s.name, s.value, span=s.span))
        elif isinstance(s, A.Assert):
            emit(_Ins("assert", s.test, s.message, span=s.span))
        elif isinstance(s, A.Break):
            if breaks is not None:
                breaks.append(emit(_Ins("jump", None, span=s.span)))
        elif isinstance(s, A.Loop):
            top = len(code)
            inner: list[int] = []
            block(s.body, inner)
            emit(_Ins("jump", top, span=s.span))
            for b in inner:
                code[b] = _Ins("jump", len(code), span=code[b].span)
        elif isinstance(s, A.Repeat):
            name = f"#rep{next(counter)}"
            try:
                from .check import fold

                n = fold(s.count, {**ctx.checked.consts, **ctx.params}, ctx.checked.enums)
            except (FoldError, TypeError):
                diags.append(error("not-constant", "`repeat` count must be known at compile time", s.count.span))
                n = 0
            count = int(n) if isinstance(n, int) else 0
            ctx.locals[name] = _IntRange(0, max(count, 0))
            emit(_Ins("assign", name, A.Num(Fraction(0), "0", s.span), span=s.span))
            top = emit(_Ins("branch", ("repeat", name, count), None, None, span=s.span))
            inner2: list[int] = []
            block(s.body, inner2)
            emit(_Ins("assign", name, ("inc", name), span=s.span))
            emit(_Ins("jump", top, span=s.span))
            code[top] = _Ins("branch", ("repeat", name, count), top + 1, len(code), span=s.span)
            for b in inner2:
                code[b] = _Ins("jump", len(code), span=code[b].span)
        elif isinstance(s, A.If):
            at = emit(_Ins("branch", s.test, None, None, span=s.span))
            block(s.then, breaks)
            if s.orelse:
                j = emit(_Ins("jump", None, span=s.span))
                code[at] = _Ins("branch", s.test, at + 1, len(code), span=s.span)
                block(s.orelse, breaks)
                code[j] = _Ins("jump", len(code), span=s.span)
            else:
                code[at] = _Ins("branch", s.test, at + 1, len(code), span=s.span)

    block(body, None)
    emit(_Ins("end"))
    return code


def _IntRange(lo: int, hi: int) -> Type:
    from .types import IntT

    return IntT(lo, hi)


def _reads(x: object) -> set[str]:
    """Names an AST expression (or a sync point) reads."""
    out: set[str] = set()

    def walk(n: object) -> None:
        if isinstance(n, A.Name):
            out.add(n.id)
        elif isinstance(n, tuple):
            for c in n:
                walk(c)
        elif hasattr(n, "__dataclass_fields__"):
            for f in n.__dataclass_fields__:
                if f != "span":
                    walk(getattr(n, f))
    walk(x)
    return out


def liveness(code: list[_Ins]) -> list[set[str]]:
    """live[i]: names read at or after instruction i before being written (backward dataflow)."""
    n = len(code)
    live: list[set[str]] = [set() for _ in range(n + 1)]

    def succs(i: int) -> list[int]:
        ins = code[i]
        if ins.kind == "jump":
            return [ins.a] if isinstance(ins.a, int) else []
        if ins.kind == "branch":
            return [x for x in (ins.b, ins.c) if isinstance(x, int)]
        if ins.kind == "end":
            return []
        return [i + 1]

    changed = True
    while changed:
        changed = False
        for i in range(n - 1, -1, -1):
            ins = code[i]
            out: set[str] = set()
            for s in succs(i):
                out |= live[s]
            if ins.kind == "assign":
                val = ins.b
                reads = {val[1]} if isinstance(val, tuple) else _reads(val)
                new = (out - {str(ins.a)}) | reads
            elif ins.kind == "branch":
                t = ins.a
                new = out | ({t[1]} if isinstance(t, tuple) else _reads(t))
            elif ins.kind == "assert":
                new = out | _reads(ins.a)
            elif ins.kind == "sync":
                p = ins.a
                assert isinstance(p, A.SyncPoint)
                new = (out - ({p.binder} if p.binder else set())) | _reads((p.requests, p.waits, p.blocks))
            else:
                new = out
            if new != live[i]:
                live[i] = new
                changed = True
    return live


Env = tuple[tuple[str, object], ...]


class SeqLowering:
    """Finds the reachable (sync point, live finite locals) states of one sequential scenario."""

    def __init__(self, decl: A.ScenarioDecl, name: str, kind: str, ctx: Ctx):
        self.decl, self.name, self.kind, self.ctx = decl, name, kind, ctx
        self.diags = ctx.diags
        self._collect_locals(decl.body)
        self.code = flatten(decl.body, ctx, self.diags)
        self.live = liveness(self.code)
        self.keys: dict[tuple[int, Env], int] = {}
        self.states: list[AState | None] = []
        self.work: list[tuple[int, int, Env]] = []

    def _collect_locals(self, body: tuple[A.Stmt, ...]) -> None:
        from .check import Checker

        ck = Checker(self.ctx.checked.module, self.ctx.checked.overrides)
        ck.consts, ck.enums = dict(self.ctx.checked.consts), dict(self.ctx.checked.enums)
        for s in _walk_stmts(body):
            if isinstance(s, A.VarDecl):
                t = ck.resolve_type(s.type, s.name)
                if t is not None:
                    self.ctx.locals[s.name] = t
            elif isinstance(s, A.Sync) and s.point.binder:
                names = [p.name for w in s.point.waits for p in w.patterns if isinstance(p, A.EventPattern)]
                names += [r.name for r in s.point.requests]
                self.ctx.binders[s.point.binder] = EventT(tuple(dict.fromkeys(names)))

    def key(self, pc: int, env: dict[str, object]) -> int:
        live = self.live[pc]
        finite = tuple(sorted((k, v) for k, v in env.items() if k in live and v is not UNKNOWN
                              and (k in self.ctx.binders or is_finite(self.ctx.locals.get(k, _REAL)))))
        k = (pc, finite)
        if k not in self.keys:
            if len(self.keys) >= MAX_STATES:
                raise CompileError([error("too-many-states", f"scenario `{self.name}` has more than {MAX_STATES} "
                                          "local states", self.decl.span, help="shrink the ranges of its locals")])
            self.keys[k] = len(self.states)
            self.states.append(None)
            self.work.append((self.keys[k], pc, finite))
        return self.keys[k]

    def run(self) -> Automaton:
        init_targets = self.cont(0, {}, None, None)
        # the initial state must be index 0: the continuation from the start can only lead to one state
        # unless the start branches on an undecidable local; then an extra "start" state would be needed
        if len(init_targets) != 1:
            self.diags.append(warning("nondeterministic-start", f"scenario `{self.name}` starts with a test "
                                      "on a real-valued local; both branches are explored", self.decl.span))
        while self.work:
            idx, pc, env_t = self.work.pop(0)
            self.states[idx] = self.make_state(pc, dict(env_t))
        first = init_targets[0][1]
        states = [s for s in self.states if s is not None]
        if first != 0:
            order = [first] + [i for i in range(len(states)) if i != first]
            remap = {old: new for new, old in enumerate(order)}
            states = [_remap_state(states[o], remap) for o in order]
        return Automaton(self.name, self.kind, tuple(states), self.decl.name, self.decl.span,
                         tuple(n for n, t in self.ctx.locals.items() if not is_finite(t)))

    def make_state(self, pc: int, env: dict[str, object]) -> AState:
        ins = self.code[pc]
        label = self._label(pc, env)
        if ins.kind == "end":
            return AState(label, span=self.decl.span)
        if ins.kind == "assert":
            return AState(label, error=str(ins.b or "assertion failed"), span=ins.span)
        p = ins.a
        assert isinstance(p, A.SyncPoint)
        ctx = self.ctx
        reqs: list[Request] = []
        for r in p.requests:
            reqs.extend(self.request(r, env, p.replay))
        blocks = [self.subst_match(m, env) for m in compile_patterns(p.blocks, ctx, None)]
        edges: list[Edge] = []
        clauses: list[tuple[list[Match], A.Expr | None]] = []
        for r in p.requests:
            clauses.append((compile_patterns((r,), ctx, None), None))
        for w in p.waits:
            clauses.append((compile_patterns(w.patterns, ctx, p.binder, w.guard), w.guard))
        binder_read = p.binder is not None and p.binder in self.live[pc + 1]
        binder_read = binder_read or (p.binder is not None and self._read_before_sync(pc + 1, p.binder))
        for matches, _ in clauses:
            for m in matches:
                m = self.subst_match(m, env)
                if m.guard is not None and isinstance(m.guard, Lit) and m.guard.value is False:
                    continue
                for case in self.cases(m, binder_read):
                    outs = self.cont(pc + 1, env, p.binder, case)
                    by_guard: dict[IExpr | None, list[int]] = {}
                    for g, t in outs:
                        by_guard.setdefault(g, []).append(t)
                    for g, ts in by_guard.items():
                        mm = Match(case.event, case.fixed, case.excepts, _and(case.guard, g))
                        edges.append(Edge(mm, tuple(dict.fromkeys(ts)), (), p.span))
        prio = 0
        if p.priority is not None:
            v = simplify(compile_expr(p.priority, ctx))
            prio = int(v.value) if isinstance(v, Lit) and isinstance(v.value, int) else 0
        return AState(label, tuple(reqs), tuple(blocks), tuple(edges), p.hot, prio, None, (), False, p.span,
                      p.request_span, p.block_span)

    def _read_before_sync(self, pc: int, name: str) -> bool:
        seen: set[int] = set()
        stack = [pc]
        while stack:
            i = stack.pop()
            if i in seen or i >= len(self.code):
                continue
            seen.add(i)
            ins = self.code[i]
            if ins.kind == "sync":
                continue
            if ins.kind in ("branch", "assert", "assign") and name in _reads(ins.a if ins.kind != "assign" else ins.b):
                return True
            if ins.kind == "jump" and isinstance(ins.a, int):
                stack.append(ins.a)
            elif ins.kind == "branch":
                stack.extend(x for x in (ins.b, ins.c) if isinstance(x, int))
            elif ins.kind != "end":
                stack.append(i + 1)
        return False

    def _label(self, pc: int, env: dict[str, object]) -> str:
        ins = self.code[pc]
        where = f"{ins.span.line}:{ins.span.column}" if ins.span is not None and ins.span.line else "end"
        if ins.kind == "end":
            where = "end"
        elif ins.kind == "assert":
            where = f"assert@{where}"
        shown = [f"{k.lstrip('#')}={_show_env(v)}" for k, v in sorted(env.items())
                 if k in self.live[pc] and v is not UNKNOWN]
        return where + (" [" + ", ".join(shown) + "]" if shown else "")

    def request(self, r: A.EventPattern, env: dict[str, object], replay: bool) -> list[Request]:
        ck = self.ctx.checked
        names = [r.name] if r.name in ck.events else [m.event for m in compile_patterns((r,), self.ctx, None) if m.event]
        out = []
        for n in names:
            ev = ck.events[n]
            if n == r.name:
                fixed, computed = _args(r, ev, self.ctx)
            else:
                fixed, computed = (), []
            comp = tuple((k, self.subst(e, env, None, None)) for k, e in computed)
            lits = tuple((k, e.value) for k, e in comp if isinstance(e, Lit))
            rest = tuple((k, e) for k, e in comp if not isinstance(e, Lit))
            out.append(Request(n, fixed + lits, rest, replay))
        return out

    def cases(self, m: Match, concrete: bool) -> list[Match]:
        """Split a match into concrete family members when the continuation reads the event."""
        ck = self.ctx.checked
        if not concrete:
            return [m]
        names = [m.event] if m.event is not None else list(ck.events)
        out = []
        for n in names:
            ev = ck.events[n]
            if not ev.finite:
                out.append(Match(n, m.fixed, (), m.guard) if m.event is None else m)
                continue
            fixed = dict(m.fixed)
            doms = [(f.name, (fixed[f.name],) if f.name in fixed else domain(f.type)) for f in ev.fields]
            for combo in itertools.product(*(d for _, d in doms)):
                payload = {f: v for (f, _), v in zip(doms, combo, strict=True)}
                cm = Match(n, tuple(payload.items()), (), None)
                if m.event is None and any(_concrete_in(x, n, payload) for x in m.excepts):
                    continue
                g = self.subst(m.guard, {}, "e", (n, payload)) if m.guard is not None else None
                if isinstance(g, Lit) and not g.value:
                    continue
                out.append(Match(n, cm.fixed, (), None if isinstance(g, Lit) else g))
        return out

    # -- running the code between sync points
    def cont(self, pc: int, env: dict[str, object], binder: str | None, case: Match | None
             ) -> list[tuple[IExpr | None, int]]:
        """Targets reached from pc: (guard on the triggering event, state index) pairs."""
        env = dict(env)
        ev_value: object = UNKNOWN
        if binder is not None and case is not None:
            ev = self.ctx.checked.events.get(case.event or "")
            if ev is not None and ev.finite and len(case.fixed) == len(ev.fields) and case.guard is None:
                ev_value = (case.event, tuple(case.fixed))
            env[binder] = ev_value
        out: list[tuple[IExpr | None, int]] = []
        self._run(pc, env, binder, case, None, out, 0)
        return out

    def _run(self, pc: int, env: dict[str, object], binder: str | None, case: Match | None,
             guard: IExpr | None, out: list[tuple[IExpr | None, int]], steps: int) -> None:
        while True:
            steps += 1
            if steps > MAX_STEPS:
                raise CompileError([error("livelock", f"scenario `{self.name}` can loop forever without reaching "
                                          "a synchronization point", self.code[pc].span or self.decl.span,
                                          help="every `loop` needs a `request`, `wait` or `block` on each path")])
            ins = self.code[pc]
            if ins.kind in ("sync", "end"):
                out.append((guard, self.key(pc, env)))
                return
            if ins.kind == "jump":
                pc = int(ins.a)  # type: ignore[call-overload]
                continue
            if ins.kind == "assign":
                name = str(ins.a)
                if isinstance(ins.b, tuple):
                    cur = env.get(ins.b[1])
                    env[name] = cur + 1 if isinstance(cur, int) else UNKNOWN
                else:
                    val = self.value(ins.b, env, binder, case)  # type: ignore[arg-type]
                    t = self.ctx.locals.get(name)
                    if isinstance(val, Lit):
                        if t is not None and is_finite(t) and not contains(t, val.value):
                            self.diags.append(error("domain", f"`{name}` gets the value `{show(val.value)}`, "
                                                    f"outside its domain `{t}`", ins.span or self.decl.span,
                                                    help="keep the value in range, e.g. with `if` or `%`"))
                            env[name] = UNKNOWN
                        else:
                            env[name] = val.value
                    elif t is not None and is_finite(t) and _is_event_only(val):
                        # a finite local computed from the payload: one branch per value
                        for v in domain(t):
                            g2 = simplify(Op("==", (val, Lit(v))))
                            env2 = dict(env)
                            env2[name] = v
                            self._run(pc + 1, env2, binder, case, _and(guard, g2), out, steps)
                        return
                    elif t is not None and is_finite(t):
                        for v in domain(t):
                            env2 = dict(env)
                            env2[name] = v
                            self._run(pc + 1, env2, binder, case, guard, out, steps)
                        return
                    else:
                        env[name] = UNKNOWN
                pc += 1
                continue
            if ins.kind == "branch":
                cond: object = ins.a
                if isinstance(cond, tuple):
                    cur = env.get(cond[1])
                    taken = isinstance(cur, int) and cur < cond[2]
                    pc = int(ins.b if taken else ins.c)  # type: ignore[call-overload]
                    continue
                val = self.value(cond, env, binder, case)  # type: ignore[arg-type]
                if isinstance(val, Lit):
                    pc = int(ins.b if val.value else ins.c)  # type: ignore[call-overload]
                    continue
                if _is_event_only(val):
                    self._run(int(ins.b), dict(env), binder, case, _and(guard, val), out, steps)  # type: ignore[call-overload]
                    self._run(int(ins.c), dict(env), binder, case, _and(guard, simplify(Op("not", (val,)))), out,  # type: ignore[call-overload]
                              steps)
                    return
                self._run(int(ins.b), dict(env), binder, case, guard, out, steps)  # type: ignore[call-overload]
                self._run(int(ins.c), dict(env), binder, case, guard, out, steps)  # type: ignore[call-overload]
                return
            if ins.kind == "assert":
                val = self.value(ins.a, env, binder, case)  # type: ignore[arg-type]
                if isinstance(val, Lit):
                    if not val.value:
                        out.append((guard, self.key(pc, env)))
                        return
                    pc += 1
                    continue
                fail_guard = simplify(Op("not", (val,))) if _is_event_only(val) else None
                out.append((_and(guard, fail_guard), self.key(pc, env)))
                ok_guard = val if _is_event_only(val) else None
                self._run(pc + 1, dict(env), binder, case, _and(guard, ok_guard), out, steps)
                return
            raise AssertionError(ins.kind)

    def value(self, e: A.Expr, env: dict[str, object], binder: str | None, case: Match | None) -> IExpr:
        return self.subst(compile_expr(e, self.ctx), env, binder, _case_event(case))

    def subst(self, x: IExpr | None, env: Mapping[str, object], binder: str | None,
              event: tuple[str, dict[str, Value]] | None) -> IExpr:
        """Replace known locals (and the concrete triggering event) by literals, then fold."""
        assert x is not None
        return simplify(_subst(x, env, binder, event, self.ctx.checked))

    def subst_match(self, m: Match, env: Mapping[str, object]) -> Match:
        if m.guard is None:
            return m
        return Match(m.event, m.fixed, m.excepts, simplify(_subst(m.guard, env, None, None, self.ctx.checked)))


_REAL: Type = EventT(())


def _show_env(v: object) -> str:
    if isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], str):
        return v[0] + ("(" + ", ".join(show(x) for _, x in v[1]) + ")" if v[1] else "")
    return show(v)  # type: ignore[arg-type]


def _case_event(case: Match | None) -> tuple[str, dict[str, Value]] | None:
    return None if case is None or case.event is None else (case.event, dict(case.fixed))


def _concrete_in(m: Match, name: str, payload: Mapping[str, Value]) -> bool:
    if m.event is not None and m.event != name:
        return False
    return all(payload.get(k) == v for k, v in m.fixed) and m.guard is None


def _is_event_only(x: IExpr) -> bool:
    """True when an expression depends only on the triggering event's payload (becomes an edge guard)."""
    if isinstance(x, Lit):
        return True
    if isinstance(x, EvField):
        return x.var == "e"
    if isinstance(x, Local):
        return False
    if isinstance(x, IsMatch):
        return True
    return all(_is_event_only(a) for a in x.args)


def _subst(x: IExpr, env: Mapping[str, object], binder: str | None, event: tuple[str, dict[str, Value]] | None,
           ck: Checked) -> IExpr:
    if isinstance(x, Local):
        name = x.name
        if name == binder or name == "@e":
            return Local("@e")
        v = env.get(name, UNKNOWN)
        return x if v is UNKNOWN or isinstance(v, tuple) else Lit(v)  # type: ignore[arg-type]
    if isinstance(x, EvField):
        if x.var == binder or x.var == "e":
            if event is not None and x.field in event[1] and x.index is None:
                return Lit(event[1][x.field])
            return EvField(x.field, x.index, "e")
        v = env.get(x.var, UNKNOWN)
        if isinstance(v, tuple) and x.index is None:
            return Lit(dict(v[1])[x.field])
        return x
    if isinstance(x, Op):
        if x.op.startswith("is@"):
            var = x.op[3:]
            inner = x.args[0]
            assert isinstance(inner, IsMatch)
            m = inner.match
            if var == binder or var == "e":
                if event is not None:
                    return Lit(_concrete_in(m, event[0], event[1]) if m.event is not None else
                               not any(_concrete_in(e, event[0], event[1]) for e in m.excepts))
                return IsMatch(m)
            v = env.get(var, UNKNOWN)
            if isinstance(v, tuple):
                pl = dict(v[1])
                return Lit(_concrete_in(m, v[0], pl) if m.event is not None else
                           not any(_concrete_in(e, v[0], pl) for e in m.excepts))
            return Local(var)  # undecidable: an earlier data event
        return Op(x.op, tuple(_subst(a, env, binder, event, ck) for a in x.args))
    return x


def _walk_stmts(body: tuple[A.Stmt, ...]) -> Iterable[A.Stmt]:
    for s in body:
        yield s
        if isinstance(s, A.Loop | A.Repeat):
            yield from _walk_stmts(s.body)
        elif isinstance(s, A.If):
            yield from _walk_stmts(s.then)
            yield from _walk_stmts(s.orelse)


def _remap_state(s: AState, remap: dict[int, int]) -> AState:
    edges = tuple(Edge(e.match, tuple(remap[t] for t in e.targets), e.updates, e.span) for e in s.edges)
    return AState(s.name, s.requests, s.blocks, edges, s.hot, s.priority, s.error, s.modifies, s.dnn_choice, s.span,
                  s.request_span, s.block_span)


# ---------------------------------------------------------------- pass 3b: state form and modifiers

def lower_state_form(decl: A.ScenarioDecl, name: str, kind: str, ctx: Ctx) -> Automaton:
    index = {s.name: i for i, s in enumerate(decl.states)}
    states: list[AState] = []
    for st in decl.states:
        reqs: list[Request] = []
        blocks: list[Match] = []
        hot = False
        prio = 0
        req_span = blk_span = None
        for p in st.points:
            for r in p.requests:
                ev = ctx.checked.events[r.name] if r.name in ctx.checked.events else None
                if ev is not None:
                    fixed, computed = _args(r, ev, ctx)
                    reqs.append(Request(r.name, fixed, tuple(computed), p.replay))
                else:
                    reqs.extend(Request(m.event, m.fixed) for m in compile_patterns((r,), ctx, None) if m.event)
            blocks.extend(compile_patterns(p.blocks, ctx, None))
            hot = hot or p.hot
            if p.priority is not None:
                v = compile_expr(p.priority, ctx)
                prio = int(v.value) if isinstance(v, Lit) and isinstance(v.value, int) else 0
            req_span = req_span or p.request_span
            blk_span = blk_span or p.block_span
        edges: list[Edge] = []
        for on in st.ons:
            if on.binder:
                ctx.binders[on.binder] = EventT(())
            updates = tuple((u.name, _bind(compile_expr(u.value, ctx), on.binder) or Lit(0)) for u in on.updates)
            for m in compile_patterns(on.patterns, ctx, on.binder, on.guard):
                edges.append(Edge(m, (index[on.target],), updates, on.span))
        mods = tuple(_lower_modify(m, ctx) for m in st.modifies)
        error_msg = None
        states.append(AState(st.name, tuple(reqs), tuple(blocks), tuple(edges), hot, prio, error_msg, mods, False,
                             st.span, req_span, blk_span))
    return Automaton(name, kind, tuple(states), decl.name, decl.span)


def _lower_modify(m: A.Modify, ctx: Ctx) -> ModifyRule:
    if m.binder:
        ctx.binders[m.binder] = EventT(())
    matches = tuple(compile_patterns(m.patterns, ctx, m.binder, m.guard))
    return ModifyRule(matches, _lower_replacement(m.replacement, ctx, m.binder), m.span)


def _lower_replacement(r: A.Replacement, ctx: Ctx, source: str | None) -> Replacement:
    if isinstance(r, A.Replace):
        if source is not None and r.event.name == source and not r.event.has_args:
            return Replacement("self")
        ev = ctx.checked.events[r.event.name]
        fixed, computed = _args(r.event, ev, ctx)
        comp = tuple((k, _rename(e, source, "src") if source else e) for k, e in computed)
        return Replacement("event", Request(r.event.name, fixed, comp))
    if r.binder:
        ctx.binders[r.binder] = EventT(())
    picks = tuple(compile_patterns(r.patterns, ctx, r.binder, r.guard))
    orelse = _lower_replacement(r.orelse, ctx, source) if r.orelse is not None else None
    return Replacement("pick", None, picks, orelse)


# ---------------------------------------------------------------- pass 4: rules

def lower_rule(rule: A.RuleDecl, name: str, ctx: Ctx, prog_dnns: tuple[DnnBinding, ...]) -> Automaton:
    """⟨P, Q, α⟩ -> a scenario armed by P that blocks α until the DNN's next output; ⟨P, Q, f⟩ -> a modifier."""
    ck = ctx.checked
    guarded: list[str] = []
    for p in rule.blocks:
        if isinstance(p, A.EventPattern):
            guarded.extend(m.event for m in compile_patterns((p,), ctx, None) if m.event)
    for m in rule.modifies:
        guarded.extend(p.name for p in m.patterns if isinstance(p, A.EventPattern))
    outputs = sorted({o for d in prog_dnns for o in d.outputs if o in guarded}) or \
        sorted({n for n in guarded if ck.events.get(n) and ck.events[n].direction == "output"}) or \
        [n for n, e in ck.events.items() if e.direction == "output"]
    if rule.when is not None and rule.when.binder:
        ctx.binders[rule.when.binder] = EventT(())
    release = tuple(Match(o) for o in outputs) if outputs else (Match(None),)
    blocks = tuple(compile_patterns(rule.blocks, ctx, None))
    mods = tuple(_lower_modify(m, ctx) for m in rule.modifies)
    kind = "modifier" if mods else "rule"
    if rule.when is None:
        armed = AState("armed", blocks=blocks, modifies=mods, span=rule.span)
        return Automaton(name, kind, (armed,), rule.name, rule.span)
    arm = tuple(Edge(m, (1,), (), rule.when.span)
                for m in compile_patterns(rule.when.patterns, ctx, rule.when.binder, rule.when.guard))
    idle = AState("idle", edges=arm, span=rule.when.span)
    armed = AState("armed", blocks=blocks, modifies=mods, span=rule.span,
                   edges=tuple(Edge(m, (0,), (), rule.span) for m in release),
                   block_span=rule.span)
    return Automaton(name, kind, (idle, armed), rule.name, rule.span)


# ---------------------------------------------------------------- pass 5-6: dnns and the environment

def lower_dnn(d: DnnBinding, events: Mapping[str, EventInfo]) -> Automaton:
    """O_DNN: wait for the input; then request the outputs, blocking all but inputs and outputs."""
    inputs = tuple(Match(n) for n, e in events.items() if e.direction == "input")
    keep = inputs + tuple(Match(o) for o in d.outputs)
    wait = AState("wait-input", edges=(Edge(Match(d.input), (1,)),), span=d.span)
    decide = AState("decide", requests=tuple(Request(o) for o in d.outputs), blocks=(Match(None, (), keep),),
                    edges=tuple(Edge(Match(o), (0,)) for o in d.outputs), dnn_choice=True, span=d.span)
    return Automaton(d.name, "dnn", (wait, decide), d.name, d.span)


def environment(events: Mapping[str, EventInfo]) -> Automaton | None:
    """The implicit sensor/actuator loop: sense requests every input; act waits for an output."""
    ins = [n for n, e in events.items() if e.direction == "input"]
    outs = [n for n, e in events.items() if e.direction == "output"]
    if not ins:
        return None
    if not outs:
        sense = AState("sense", requests=tuple(Request(n) for n in ins))
        return Automaton("environment", "environment", (sense,), "environment")
    sense = AState("sense", requests=tuple(Request(n) for n in ins), edges=tuple(Edge(Match(n), (1,)) for n in ins))
    act = AState("act", edges=tuple(Edge(Match(n), (0,)) for n in outs))
    return Automaton("environment", "environment", (sense, act), "environment")


# ---------------------------------------------------------------- the pipeline

def lower(checked: Checked) -> Program:
    """Run every pass in order; raises CompileError with the lowering's own errors."""
    diags: list[Diagnostic] = list(checked.warnings)
    dnns = tuple(DnnBinding(d.decl.name, d.input, d.outputs, d.model, d.select, d.classifier, d.options,
                            d.decl.span) for d in checked.dnns)
    automata: list[Automaton] = []
    modifiers: list[Automaton] = []
    for decl in checked.module.decls:
        if isinstance(decl, A.ScenarioDecl) and decl in checked.scenarios:
            for name, params in instances(decl.params, checked, decl.name):
                ctx = Ctx(checked, params, diags=diags)
                if decl.states:
                    a = lower_state_form(decl, name, decl.kind, ctx)
                else:
                    a = SeqLowering(decl, name, decl.kind, ctx).run()
                (modifiers if decl.kind == "modifier" else automata).append(a)
        elif isinstance(decl, A.RuleDecl) and decl in checked.rules:
            for name, params in instances(decl.params, checked, decl.name):
                ctx = Ctx(checked, params, diags=diags)
                a = lower_rule(decl, name, ctx, dnns)
                (modifiers if a.kind == "modifier" else automata).append(a)
    for d in dnns:
        automata.append(lower_dnn(d, checked.events))
    env = environment(checked.events)
    if env is not None:
        automata.append(env)
    errors = [d for d in diags if d.severity == "error"]
    if errors:
        raise CompileError(diags)
    automata = [_drop_unreachable(a, diags) for a in automata]
    return Program(checked.module.file, checked.events, checked.consts, tuple(automata), tuple(modifiers), dnns,
                   checked.strategy, checked.environment, tuple(diags))


PASSES = ("instantiate", "compile_expressions", "lower_scenarios", "lower_rules", "lower_dnns", "add_environment",
          "drop_unreachable")


def _drop_unreachable(a: Automaton, diags: list[Diagnostic]) -> Automaton:
    """Drop states no edge leads to (inside one automaton), warning about written states that go."""
    seen = {0}
    stack = [0]
    while stack:
        i = stack.pop()
        for e in a.states[i].edges:
            for t in e.targets:
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
    if len(seen) == len(a.states):
        return a
    for i, s in enumerate(a.states):
        if i not in seen and s.span is not None and a.kind in ("scenario", "modifier", "property"):
            diags.append(warning("unreachable-state", f"state `{s.name}` of `{a.name}` can never be reached",
                                 s.span, help="no `on` clause leads here; remove it or add a transition"))
    order = sorted(seen)
    remap = {old: new for new, old in enumerate(order)}
    return Automaton(a.name, a.kind, tuple(_remap_state(a.states[o], remap) for o in order), a.source, a.span,
                     a.locals, a.initial_locals)


__all__ = ["lower", "PASSES", "UNKNOWN", "EnumT"]
