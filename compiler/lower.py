"""Lowering: checked AST -> automata of the IR, by a fixed, named sequence of passes.

The passes, in order: instantiate, compile_expressions, lower_scenarios, lower_rules, lower_dnns,
add_environment, drop_unreachable.

A lowered state is a sync point plus the finite locals that are live there.  The sequential form is
first flattened to a small instruction list (sync, assign, branch, jump, assert, end); the states
are then found by running that code from every reached state on every event the state reacts to.
A branch on the triggering event's payload becomes a guard on the edge; a branch on a real-valued
local cannot be decided, so the edge gets both targets (the abstraction says so).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from fractions import Fraction

from . import ast as A
from .budget import Budget, memory_error
from .diagnostics import CompileError, Diagnostic, Span, error, warning
from .gcpause import without_gc
from .ir import (
    ACT_STATE,
    DNN_DECIDE_STATE,
    DNN_WAIT_STATE,
    EVENT,
    SENSE_STATE,
    SOURCE,
    AState,
    Automaton,
    AutomatonKind,
    Branch,
    DnnBinding,
    Edge,
    EventRef,
    EvField,
    IExpr,
    IsEvent,
    Lit,
    Local,
    Match,
    ModifyRule,
    Op,
    Program,
    Replacement,
    ReplacementKind,
    Request,
    map_children,
)
from .machine import UNKNOWN, Ctx, Machine, domain_size, remap_state
from .program import Checked, Direction, EventInfo
from .semantics import FoldError, apply
from .types import EnumT, EnumVal, EventT, Type, Value, contains, domain, is_finite, show

# ---------------------------------------------------------------- pass 1-2: instances and expressions

#: the most instances one template may have
MAX_INSTANCES = 100_000


def instances(params: tuple[A.Param, ...], checked: Checked, base: str, budget: Budget | None = None
              ) -> list[tuple[str, dict[str, Value]]]:
    """Pass `instantiate`: one (name, parameter values) per combination of the template's parameters."""
    if not params:
        return [(base, {})]
    from .check import Checker

    ck = Checker(checked.module, checked.overrides)
    ck.consts = dict(checked.consts)
    ck.enums = dict(checked.enums)
    types: list[Type | None] = [ck.resolve_type(p.type, p.name) for p in params]
    count = 1
    for t in types:
        count *= domain_size(t) if t is not None and is_finite(t) else 1
    if count > MAX_INSTANCES:
        first = params[0].span
        raise CompileError([error("too-many-instances", f"`{base}` has {count:,} instances (one per combination "
                                  f"of its parameters); at most {MAX_INSTANCES:,}", first, label="these parameters",
                                  help="narrow the parameters' ranges (`i: 0..N-1` with a smaller `N`)")])
    doms: list[tuple[Value, ...]] = [domain(t) if t is not None and is_finite(t) else (0,) for t in types]
    out = []
    for combo in itertools.product(*doms):
        if budget is not None:
            budget.check(f"instantiating `{base}`")
        label = base + "[" + ", ".join(show(v) for v in combo) + "]"
        out.append((label, {p.name: v for p, v in zip(params, combo, strict=True)}))
    return out


def compile_expr(e: A.Expr, ctx: Ctx, expected: Type | None = None) -> IExpr:
    """Pass `compile_expressions`: resolve names (enum literals by the expected type) and fold constants."""
    out = _compile(e, ctx, expected)
    return simplify(out)


def _compile(e: A.Expr, ctx: Ctx, expected: Type | None = None) -> IExpr:
    ck = ctx.checked
    if isinstance(e, A.Cond):
        return Op("if", (_compile(e.test, ctx), _compile(e.then, ctx, expected), _compile(e.orelse, ctx, expected)))
    if isinstance(e, A.Num):
        return Lit(int(e.value) if e.value.denominator == 1 else e.value)
    if isinstance(e, A.Bool):
        return Lit(e.value)
    if isinstance(e, A.Str):
        return Lit(e.value)
    if isinstance(e, A.Name):
        if e.id in ctx.binders:
            return EventRef(e.id)
        if e.id in ctx.locals:
            return Local(e.id)
        if e.id in ctx.params:
            return Lit(ctx.params[e.id])
        if e.id in ck.consts:
            return Lit(ck.consts[e.id])
        owners = [t for t in ck.enums.values() if e.id in t.members]
        if isinstance(expected, EnumT) and expected in owners:
            return Lit(EnumVal(expected.name, e.id))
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
        return Op(e.func, tuple(_compile(a, ctx) for a in e.args), e.span)
    if isinstance(e, A.Unary):
        return Op("not" if e.op == "not" else "neg", (_compile(e.operand, ctx),), e.span)
    if isinstance(e, A.BinOp):
        return Op(e.op, (_compile(e.left, ctx), _compile(e.right, ctx)), e.span)
    if isinstance(e, A.Is):
        var = e.value.id if isinstance(e.value, A.Name) else EVENT
        ms = compile_patterns((e.pattern,), ctx, var)
        parts: list[IExpr] = [IsEvent(var, m) for m in ms]
        out: IExpr = parts[0] if parts else Lit(False)
        for p in parts[1:]:
            out = Op("or", (out, p))
        return out
    raise CompileError([error("unsupported", "unsupported expression", getattr(e, "span", Span("?", 0, 0, 0, 0)))])


#: the span of an operation folded while lowering (its failure, if any, is reported where it stands)
_NOWHERE = Span("<ir>", 0, 0, 0, 0)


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
    if all(isinstance(a, Lit) for a in args) and e.op != "len":
        vals = [a.value for a in args if isinstance(a, Lit)]
        try:
            return Lit(apply(e.op, vals, _NOWHERE))
        except (FoldError, TypeError, ZeroDivisionError):
            return Op(e.op, args, e.span)
    return Op(e.op, args, e.span)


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
        fixed, computed = pattern_args(p, ev, ctx)
        extra: IExpr | None = None
        for fname, ex in computed:
            cond = Op("==", (EvField(fname, None, EVENT), ex))
            extra = cond if extra is None else Op("and", (extra, cond))
        out.append(Match(p.name, fixed, (), _and(extra, _bind(g, var))))
    return out


def pattern_args(p: A.EventPattern, ev: EventInfo, ctx: Ctx) -> tuple[tuple[tuple[str, Value], ...], list[tuple[str, IExpr]]]:
    fixed: list[tuple[str, Value]] = []
    computed: list[tuple[str, IExpr]] = []
    for i, a in enumerate(p.args):
        fname = a.field if a.field is not None else ev.fields[i].name
        if a.value is None:
            continue
        finfo = ev.field(fname)
        v = compile_expr(a.value, ctx, finfo.type if finfo is not None else None)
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
    """Guards name the matched event by its `as` name; the IR calls it :data:`EVENT`."""
    if g is None or var is None:
        return g
    return _rename(g, var, EVENT)


def _rename(x: IExpr, old: str, new: str) -> IExpr:
    if isinstance(x, EvField) and x.var == old:
        return EvField(x.field, x.index, new)
    if isinstance(x, EventRef) and x.var == old:
        return EventRef(new)
    if isinstance(x, IsEvent) and x.var == old:
        return IsEvent(new, x.match)
    return map_children(x, lambda a: _rename(a, old, new))


def _and(a: IExpr | None, b: IExpr | None) -> IExpr | None:
    if a is None:
        return b
    if b is None:
        return a
    return simplify(Op("and", (a, b)))


# ---------------------------------------------------------------- pass 3b: modifiers

def lower_modify(m: A.Modify, ctx: Ctx) -> ModifyRule:
    if m.binder:
        ctx.binders[m.binder] = EventT(())
    matches = tuple(compile_patterns(m.patterns, ctx, m.binder, m.guard))
    return ModifyRule(matches, _lower_replacement(m.replacement, ctx, m.binder), m.span)


def _lower_replacement(r: A.Replacement, ctx: Ctx, source: str | None) -> Replacement:
    if isinstance(r, A.Replace):
        if source is not None and r.event.name == source and not r.event.has_args:
            return Replacement(ReplacementKind.SELF)
        ev = ctx.checked.events[r.event.name]
        fixed, computed = pattern_args(r.event, ev, ctx)
        comp = tuple((k, _rename(e, source, SOURCE) if source else e) for k, e in computed)
        return Replacement(ReplacementKind.EVENT, Request(r.event.name, fixed, comp))
    if r.binder:
        ctx.binders[r.binder] = EventT(())
    picks = tuple(compile_patterns(r.patterns, ctx, r.binder, r.guard))
    if source is not None:  # the modified event is SOURCE everywhere in a replacement
        picks = tuple(Match(m.event, m.fixed, m.excepts, _rename(m.guard, source, SOURCE) if m.guard else None)
                      for m in picks)
    orelse = _lower_replacement(r.orelse, ctx, source) if r.orelse is not None else None
    return Replacement(ReplacementKind.PICK, None, picks, orelse)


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
        sorted({n for n in guarded if ck.events.get(n) and ck.events[n].direction == Direction.OUTPUT}) or \
        [n for n, e in ck.events.items() if e.direction == Direction.OUTPUT]
    if rule.when is not None and rule.when.binder:
        ctx.binders[rule.when.binder] = EventT(())
    release = tuple(Match(o) for o in outputs) if outputs else (Match(None),)
    blocks = tuple(compile_patterns(rule.blocks, ctx, None))
    block_span = rule.name_span
    if rule.blocks:
        first, last = rule.blocks[0].span, rule.blocks[-1].span
        block_span = Span(first.file, first.line, first.column, last.end_line, last.end_column)
    mods = tuple(lower_modify(m, ctx) for m in rule.modifies)
    kind = AutomatonKind.MODIFIER if mods else AutomatonKind.RULE
    if rule.when is None:
        armed = AState("armed", blocks=blocks, modifies=mods, span=rule.span, block_span=block_span)
        return Automaton(name, kind, (armed,), rule.name, rule.span)
    arm = tuple(Edge(m, (Branch(1),), rule.when.span, False, rule.when.binder)
                for m in compile_patterns(rule.when.patterns, ctx, rule.when.binder, rule.when.guard))
    idle = AState("idle", edges=arm, span=rule.when.span)
    armed = AState("armed", blocks=blocks, modifies=mods, span=rule.span,
                   edges=tuple(Edge(m, (Branch(0),), rule.span) for m in release),
                   block_span=block_span)
    return Automaton(name, kind, (idle, armed), rule.name, rule.span)


# ---------------------------------------------------------------- pass 5-6: dnns and the environment

def lower_dnn(d: DnnBinding, events: Mapping[str, EventInfo]) -> Automaton:
    """O_DNN: wait for the input; then request the outputs, blocking all but inputs and outputs."""
    inputs = tuple(Match(n) for n, e in events.items() if e.direction == Direction.INPUT)
    keep = inputs + tuple(Match(o) for o in d.outputs)
    wait = AState("wait-input", edges=(Edge(Match(d.input), (Branch(DNN_DECIDE_STATE),)),), span=d.span)
    decide = AState("decide", requests=tuple(Request(o) for o in d.outputs), blocks=(Match(None, (), keep),),
                    edges=tuple(Edge(Match(o), (Branch(DNN_WAIT_STATE),)) for o in d.outputs), dnn_choice=True,
                    span=d.span)
    states = {DNN_WAIT_STATE: wait, DNN_DECIDE_STATE: decide}
    return Automaton(d.name, AutomatonKind.DNN, tuple(states[i] for i in sorted(states)), d.name, d.span)


def environment(events: Mapping[str, EventInfo]) -> Automaton | None:
    """The implicit sensor/actuator loop: sense requests every input; act waits for an output."""
    ins = [n for n, e in events.items() if e.direction == Direction.INPUT]
    outs = [n for n, e in events.items() if e.direction == Direction.OUTPUT]
    if not ins:
        return None
    if not outs:
        sense = AState("sense", requests=tuple(Request(n) for n in ins))
        return Automaton("environment", AutomatonKind.ENVIRONMENT, (sense,), "environment")
    sense = AState("sense", requests=tuple(Request(n) for n in ins),
                   edges=tuple(Edge(Match(n), (Branch(ACT_STATE),)) for n in ins))
    act = AState("act", edges=tuple(Edge(Match(n), (Branch(SENSE_STATE),)) for n in outs))
    states = {SENSE_STATE: sense, ACT_STATE: act}
    return Automaton("environment", AutomatonKind.ENVIRONMENT, tuple(states[i] for i in sorted(states)), "environment")


# ---------------------------------------------------------------- the pipeline

@without_gc
def lower(checked: Checked, budget: Budget | None = None) -> Program:
    """Run every pass in order; raises CompileError with the lowering's own errors.

    With a ``budget`` the lowering checks its time and memory inside its loops and counts each
    automaton's local states against ``max_states``, raising :class:`compiler.budget.Exhausted`
    when a bound is hit (the report makes that exit 3); a ``MemoryError`` becomes the same.
    """
    try:
        return _lower(checked, budget)
    except MemoryError:
        raise memory_error("lowering the scenarios", budget) from None


def _lower(checked: Checked, budget: Budget | None) -> Program:
    diags: list[Diagnostic] = list(checked.warnings)
    dnns = tuple(DnnBinding(d.decl.name, d.input, d.outputs, d.model, d.select, d.classifier, d.options,
                            d.decl.name_span, d.check, d.check_span) for d in checked.dnns)
    automata: list[Automaton] = []
    modifiers: list[Automaton] = []
    for decl in checked.module.decls:
        if isinstance(decl, A.ScenarioDecl) and decl in checked.scenarios:
            for name, params in instances(decl.params, checked, decl.name, budget):
                ctx = Ctx(checked, params, diags=diags)
                a = Machine(decl, name, AutomatonKind(decl.kind), ctx, budget).run()
                (modifiers if a.kind == AutomatonKind.MODIFIER else automata).append(a)
        elif isinstance(decl, A.RuleDecl) and decl in checked.rules:
            for name, params in instances(decl.params, checked, decl.name, budget):
                ctx = Ctx(checked, params, diags=diags)
                a = lower_rule(decl, name, ctx, dnns)
                (modifiers if a.kind == AutomatonKind.MODIFIER else automata).append(a)
    for d in dnns:
        automata.append(lower_dnn(d, checked.events))
    env = environment(checked.events)
    if env is not None:
        automata.append(env)
    errors = [d for d in diags if d.severity == "error"]
    if errors:
        raise CompileError(diags)
    automata = [_drop_unreachable(a, diags) for a in automata]
    unique: dict[tuple[str, str, Span], Diagnostic] = {}
    for diag in diags:  # template instances repeat their warnings
        unique.setdefault((diag.code, diag.message, diag.span), diag)
    diags = list(unique.values())
    return Program(checked.module.file, checked.events, checked.consts, tuple(automata), tuple(modifiers), dnns,
                   checked.strategy, checked.environment, tuple(diags))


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
        if i not in seen and s.span is not None and a.kind in (AutomatonKind.SCENARIO, AutomatonKind.MODIFIER, AutomatonKind.PROPERTY):
            diags.append(warning("unreachable-state", f"state `{s.name}` of `{a.name}` can never be reached",
                                 s.span, help="no `on` clause leads here; remove it or add a transition"))
    order = sorted(seen)
    remap = {old: new for new, old in enumerate(order)}
    return Automaton(a.name, a.kind, tuple(remap_state(a.states[o], remap) for o in order), a.source, a.span,
                     a.locals, a.initial_locals)


__all__ = ["lower", "UNKNOWN", "EnumT"]
