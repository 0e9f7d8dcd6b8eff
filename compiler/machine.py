"""Scenarios -> automata: flatten to instructions, then find the states by running the code.

Both forms go through the same machine.  The sequential form flattens its statements (loops,
`repeat` counters, `if`, `break`, `assert`); the state form becomes one sync instruction per state
whose `on` clauses continue at their own `do` code followed by a jump to the target state.

A lowered state is (sync instruction, values of the finite locals live there, bound family
events live there).  From each state, every clause is run on every event it matches:

- a test on the triggering event's payload becomes a guard on the edge (the checker splits it
  into abstract events; the runtime evaluates it);
- a test on a real-valued local cannot be decided here: both branches are kept, each carrying a
  :class:`Require` step the runtime checks (the checker explores both);
- assignments to real locals become :class:`SetLocal` steps, which only the runtime executes;
- an assignment outside a finite local's declared domain goes to an error state of kind `range`
  (``AState.error_kind``), directly for a known value, through a guarded (or Require) branch for a
  computed one: no state ever holds a value outside a declared domain;
- a *wide* int local (``is_wide``: more than ``WIDE_INT`` values) is never expanded value by value,
  nor is a wide payload field split into its values.  Assigned a known value it is exact (only its
  reachable values become states).  Assigned a computed one, it becomes a :class:`SetLocal` (the
  runtime tracks it) with its range check as a guarded or `Require` branch.  A value over payloads
  only stays symbolic (:class:`_Sym`): ``n = p.i; if n > 100`` is an exact edge guard z3 splits, and
  across a sync point ``n`` becomes ``p.i`` over the captured event, whose class the state carries
  (``carries``, ``Edge.bind``), so later tests are `Require` steps decided per class.  Rebinding ``p``,
  or a value that reads an untracked local, leaves the local untracked like a real one (listed in
  ``Automaton.locals``, reported as imprecision, tests taken both ways, settled by the replay).

Declared `var` locals stay in the state key from their declaration on (liveness drops only the
compiler's own temporaries), so state counts are those of the program as written.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction
from typing import NamedTuple

from . import ast as A
from .budget import Budget, default_memory_limit, rss_bytes
from .check import Checker
from .diagnostics import CompileError, Diagnostic, Span, error, warning
from .ir import (
    EVENT,
    AState,
    Automaton,
    AutomatonKind,
    Branch,
    Edge,
    ErrorKind,
    EventRef,
    EvField,
    IExpr,
    IsEvent,
    IsMatch,
    Lit,
    Local,
    Match,
    ModifyRule,
    Op,
    Replacement,
    ReplacementKind,
    Request,
    Require,
    SetLocal,
    Step,
    map_children,
    walk,
)
from .program import Checked
from .semantics import (
    DIVISION_BY_ZERO,
    EXP_LIMIT,
    EXP_OVERFLOWS,
    LOG_NOT_POSITIVE,
    MODULO_BY_ZERO,
    NEGATIVE_TO_FRACTION,
    ZERO_TO_NEGATIVE,
    FoldError,
    failure_message,
    fold,
)
from .types import BoolT, EnumT, EventT, IntT, Type, Value, contains, domain, is_finite, is_wide, show

MAX_STEPS = 10_000          # instructions run between two sync points before we call it a livelock
MAX_STATES = 1_000_000      # local states of one automaton when no Budget bounds the lowering
RANGE = "#range"            # key of the marker (a RangeMarker) that makes a lowered state a range violation
EXPR = "#expr"              # key of the marker (an ExprMarker) that makes a lowered state an expression error
EXPAND_LIMIT = 4096         # a guarded request of a family event is expanded into members up to this many
CASE_LIMIT = 100_000        # a bound family event is split into at most this many concrete cases per edge


def _values(t: Type) -> Iterable[Value]:
    """The values of a finite type, lazily (an `int 0..10**12` is never materialised: the state bounds
    stop the lowering long before)."""
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
        return range(t.lo, t.hi + 1)
    return domain(t)


def domain_size(t: Type) -> int:
    """How many values a finite type has, without listing them."""
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
        return max(0, t.hi - t.lo + 1)
    if isinstance(t, EnumT):
        return len(t.members)
    return 2 if isinstance(t, BoolT) else 1


class RangeMarker(NamedTuple):
    """In a lowered state's key: the assignment to ``local`` of ``value`` (None: one computed from a
    payload) fell outside the local's domain."""

    local: str
    value: Value | None


class ExprMarker(NamedTuple):
    """In a lowered state's key: a partial operation failed (``message``; ``span``: where it stands)."""

    message: str
    span: Span | None


class _Unknown:
    """A value the lowering does not track (real locals, payloads of earlier data events)."""

    def __repr__(self) -> str:
        return "?"


UNKNOWN = _Unknown()


@dataclass(frozen=True)
class _Sym:
    """A wide local's value inside one run between two sync points: an expression over the triggering
    event's payload only (`n = p.i` for `p = wait Pick`).  A test on the local there is a test on the
    payload, an edge guard the checker splits exactly; at the next sync point the local is untracked."""

    expr: IExpr


def _symbolic(ev: object) -> bool:
    """Whether an event has fields the checker splits into classes (reals, vectors, wide ints): a
    captured one read at a later sync point is carried as its class."""
    return not getattr(ev, "finite", True) or any(is_wide(f.type) for f in getattr(ev, "fields", ()))


def _pure(x: IExpr) -> bool:
    """Literals, payload fields and arithmetic on them: a value that cannot change before its event is
    rebound (a symbolic wide local)."""
    return all(isinstance(y, Lit | EvField | Op) for y in walk(x))


def _sym_binders(x: IExpr) -> set[str]:
    """The events a symbolic value reads (:data:`EVENT`: the triggering one)."""
    return {y.var for y in walk(x) if isinstance(y, EvField)}


def _rename_event(x: IExpr, binder: str) -> IExpr:
    if isinstance(x, EvField):
        return EvField(x.field, x.index, binder) if x.var == EVENT else x
    return map_children(x, lambda a: _rename_event(a, binder))


def _tracked(v: object) -> bool:
    """Whether a value in the environment is part of the lowered state (not unknown, not symbolic)."""
    return v is not UNKNOWN and not isinstance(v, _Sym)


@dataclass
class Ctx:
    """What names mean inside one scenario instance."""

    checked: Checked
    params: dict[str, Value]
    locals: dict[str, Type] = field(default_factory=dict)
    binders: dict[str, EventT] = field(default_factory=dict)
    diags: list[Diagnostic] = field(default_factory=list)


# ---------------------------------------------------------------- instructions

@dataclass(frozen=True)
class Clause:
    """One way to leave a sync point: the events of ``patterns`` (with ``guard``) continue at ``cont``."""

    patterns: tuple[A.Pattern, ...]
    guard: A.Expr | None
    binder: str | None
    cont: int
    span: Span


@dataclass(frozen=True)
class SyncSpec:
    requests: tuple[A.EventPattern, ...]
    replay: bool
    blocks: tuple[A.Pattern, ...]
    clauses: tuple[Clause, ...]
    hot: bool
    priority: A.Expr | None
    modifies: tuple[A.Modify, ...]
    span: Span
    request_span: Span | None
    block_span: Span | None
    name: str | None = None          # the state's name in state form
    request_guards: tuple[A.Expr | None, ...] = ()     # parallel to requests (empty: none guarded)
    block_guards: tuple[A.Expr | None, ...] = ()       # parallel to blocks
    binder: str | None = None        # the `as` name the guards use for the candidate event

    def request_guard(self, i: int) -> A.Expr | None:
        return self.request_guards[i] if i < len(self.request_guards) else None

    def block_guard(self, i: int) -> A.Expr | None:
        return self.block_guards[i] if i < len(self.block_guards) else None


class Opcode(StrEnum):
    """The instructions a scenario body is flattened to (loops, branches and sync points)."""

    SYNC = "sync"            # a = SyncSpec: the sync point of a `request`/`wait`/`block` statement
    ASSIGN = "assign"        # a = local name, b = value
    INC = "inc"              # a = the counter of a `repeat`
    BRANCH = "branch"        # a = test, b = target when true, c = target when false
    REPEAT = "repeat"        # a = counter, b = count, c = the target when done
    JUMP = "jump"            # a = target
    ASSERT = "assert"        # a = test, b = message
    END = "end"              # the thread finishes


@dataclass(frozen=True)
class Ins:
    kind: Opcode
    a: object = None
    b: object = None
    c: object = None
    span: Span | None = None


class Flattener:
    def __init__(self, ctx: Ctx):
        self.ctx = ctx
        self.code: list[Ins] = []
        self.counter = itertools.count()

    def emit(self, ins: Ins) -> int:
        self.code.append(ins)
        return len(self.code) - 1

    def patch(self, at: int, ins: Ins) -> None:
        self.code[at] = ins

    # -- sequential form
    def sequential(self, body: tuple[A.Stmt, ...]) -> list[Ins]:
        self.block(body, None)
        self.emit(Ins(Opcode.END))
        return self.code

    def block(self, stmts: tuple[A.Stmt, ...], breaks: list[int] | None) -> None:
        for s in stmts:
            self.stmt(s, breaks)

    def stmt(self, s: A.Stmt, breaks: list[int] | None) -> None:
        if isinstance(s, A.Sync):
            p = s.point
            at = len(self.code)
            clauses = [Clause((r,), p.request_guard(i), p.binder, at + 1, r.span) for i, r in enumerate(p.requests)]
            clauses += [Clause(w.patterns, w.guard, p.binder, at + 1, w.span) for w in p.waits]
            self.emit(Ins(Opcode.SYNC, SyncSpec(p.requests, p.replay, p.blocks, tuple(clauses), p.hot, p.priority, (),
                                           p.span, p.request_span, p.block_span, None, p.request_guards,
                                           p.block_guards, p.binder), span=p.span))
        elif isinstance(s, A.VarDecl):
            self.emit(Ins(Opcode.ASSIGN, s.name, s.init, span=s.span))
        elif isinstance(s, A.Assign):
            self.emit(Ins(Opcode.ASSIGN, s.name, s.value, span=s.span))
        elif isinstance(s, A.Assert):
            self.emit(Ins(Opcode.ASSERT, s.test, s.message, span=s.span))
        elif isinstance(s, A.Break):
            if breaks is not None:
                breaks.append(self.emit(Ins(Opcode.JUMP, None, span=s.span)))
        elif isinstance(s, A.Loop):
            top = len(self.code)
            inner: list[int] = []
            self.block(s.body, inner)
            self.emit(Ins(Opcode.JUMP, top, span=s.span))
            self._close(inner)
        elif isinstance(s, A.Repeat):
            name = f"#rep{next(self.counter)}"
            try:
                n = fold(s.count, {**self.ctx.checked.consts, **self.ctx.params}, self.ctx.checked.enums)
            except (FoldError, TypeError):
                self.ctx.diags.append(error("not-constant", "`repeat` count must be known at compile time",
                                            s.count.span))
                n = 0
            count = n if isinstance(n, int) and not isinstance(n, bool) and n > 0 else 0
            self.ctx.locals[name] = IntT(0, count)
            self.emit(Ins(Opcode.ASSIGN, name, A.Num(Fraction(0), "0", s.span), span=s.span))
            top = self.emit(Ins(Opcode.REPEAT, name, count, None, span=s.span))
            inner2: list[int] = []
            self.block(s.body, inner2)
            self.emit(Ins(Opcode.INC, name, span=s.span))
            self.emit(Ins(Opcode.JUMP, top, span=s.span))
            self.patch(top, Ins(Opcode.REPEAT, name, count, len(self.code), span=s.span))
            self._close(inner2)
        elif isinstance(s, A.If):
            at = self.emit(Ins(Opcode.BRANCH, s.test, None, None, span=s.span))
            self.block(s.then, breaks)
            if s.orelse:
                j = self.emit(Ins(Opcode.JUMP, None, span=s.span))
                self.patch(at, Ins(Opcode.BRANCH, s.test, at + 1, len(self.code), span=s.span))
                self.block(s.orelse, breaks)
                self.patch(j, Ins(Opcode.JUMP, len(self.code), span=s.span))
            else:
                self.patch(at, Ins(Opcode.BRANCH, s.test, at + 1, len(self.code), span=s.span))

    def _close(self, breaks: list[int]) -> None:
        for b in breaks:
            self.patch(b, Ins(Opcode.JUMP, len(self.code), span=self.code[b].span))

    # -- state form
    def states(self, decl: A.ScenarioDecl) -> tuple[list[Ins], dict[str, int]]:
        for s in decl.body:
            if isinstance(s, A.VarDecl):
                self.emit(Ins(Opcode.ASSIGN, s.name, s.init, span=s.span))
        start = self.emit(Ins(Opcode.JUMP, None))
        entry: dict[str, int] = {}
        pending: list[tuple[int, str]] = []
        for st in decl.states:
            entry[st.name] = len(self.code)
            for a in st.asserts:
                self.emit(Ins(Opcode.ASSERT, a.test, a.message, span=a.span))
            at = self.emit(Ins(Opcode.SYNC, None))
            clauses = []
            for on in st.ons:
                cont = len(self.code)
                for u in on.updates:
                    self.emit(Ins(Opcode.ASSIGN, u.name, u.value, span=u.span))
                pending.append((self.emit(Ins(Opcode.JUMP, None, span=on.span)), on.target))
                clauses.append(Clause(on.patterns, on.guard, on.binder, cont, on.span))
            reqs = tuple(r for p in st.points for r in p.requests)
            rguards = tuple(p.request_guard(i) for p in st.points for i in range(len(p.requests)))
            blocks = tuple(b for p in st.points for b in p.blocks)
            bguards = tuple(p.block_guard(i) for p in st.points for i in range(len(p.blocks)))
            prio = next((p.priority for p in st.points if p.priority is not None), None)
            binders = [p.binder for p in st.points if p.binder]
            if len(set(binders)) > 1:
                self.ctx.diags.append(error("duplicate-clause", f"state `{st.name}` names its candidate events "
                                            "with two `as` names", st.name_span,
                                            help=f"use one name in every guard of the state, e.g. `as {binders[0]}`"))
            self.patch(at, Ins(Opcode.SYNC, SyncSpec(
                reqs, any(p.replay for p in st.points), blocks, tuple(clauses), any(p.hot for p in st.points), prio,
                st.modifies, st.span, next((p.request_span for p in st.points if p.request_span), None),
                next((p.block_span for p in st.points if p.block_span), None), st.name,
                rguards if any(g is not None for g in rguards) else (),
                bguards if any(g is not None for g in bguards) else (),
                binders[0] if binders else None), span=st.span))
        for at, target in pending:
            self.patch(at, Ins(Opcode.JUMP, entry[target], span=self.code[at].span))
        first = decl.states[0].name
        self.patch(start, Ins(Opcode.JUMP, entry[first]))
        self.emit(Ins(Opcode.END))
        return self.code, entry


# ---------------------------------------------------------------- liveness

def reads(x: object) -> set[str]:
    """Names an AST fragment reads."""
    out: set[str] = set()

    def walk(n: object) -> None:
        if isinstance(n, A.Name):
            out.add(n.id)
        elif isinstance(n, tuple | list):
            for c in n:
                walk(c)
        elif hasattr(n, "__dataclass_fields__"):
            for f in n.__dataclass_fields__:
                if f not in ("span", "name_span", "target_span"):
                    walk(getattr(n, f))
    walk(x)
    return out


def successors(code: list[Ins], i: int) -> list[int]:
    ins = code[i]
    if ins.kind == Opcode.JUMP:
        return [ins.a] if isinstance(ins.a, int) else []
    if ins.kind == Opcode.BRANCH:
        return [x for x in (ins.b, ins.c) if isinstance(x, int)]
    if ins.kind == Opcode.REPEAT:
        return [i + 1] + ([ins.c] if isinstance(ins.c, int) else [])
    if ins.kind == Opcode.SYNC:
        spec = ins.a
        assert isinstance(spec, SyncSpec)
        return list(dict.fromkeys(c.cont for c in spec.clauses))
    if ins.kind == Opcode.END:
        return []
    return [i + 1]


def liveness(code: list[Ins]) -> list[set[str]]:
    """live[i]: names read at or after instruction i before being written (backward dataflow)."""
    live: list[set[str]] = [set() for _ in code]
    changed = True
    while changed:
        changed = False
        for i in range(len(code) - 1, -1, -1):
            ins = code[i]
            out: set[str] = set()
            for s in successors(code, i):
                out |= live[s]
            if ins.kind == Opcode.ASSIGN:
                new = (out - {str(ins.a)}) | reads(ins.b)
            elif ins.kind in (Opcode.INC, Opcode.REPEAT):
                new = out | {str(ins.a)}
            elif ins.kind in (Opcode.BRANCH, Opcode.ASSERT):
                new = out | reads(ins.a)
            elif ins.kind == Opcode.SYNC:
                spec = ins.a
                assert isinstance(spec, SyncSpec)
                binders = {c.binder for c in spec.clauses if c.binder}
                own = reads((spec.requests, spec.blocks, spec.priority, spec.modifies,
                             tuple((c.patterns, c.guard) for c in spec.clauses)))
                own |= reads((spec.request_guards, spec.block_guards)) - ({spec.binder} if spec.binder else set())
                new = (out - binders) | (own - binders)
            else:
                new = out
            if new != live[i]:
                live[i] = new
                changed = True
    return live


# ---------------------------------------------------------------- expressions over the state

def simplify(e: IExpr) -> IExpr:
    from .lower import simplify as _s

    return _s(e)


def compile_expr(e: A.Expr, ctx: Ctx, expected: Type | None = None) -> IExpr:
    from .lower import compile_expr as _c

    return _c(e, ctx, expected)


def compile_patterns(pats: Iterable[A.Pattern], ctx: Ctx, var: str | None, guard: A.Expr | None = None
                     ) -> list[Match]:
    from .lower import compile_patterns as _cp

    return _cp(pats, ctx, var, guard)


def event_only(x: IExpr) -> bool:
    """True when an expression depends only on the triggering event's payload (it becomes an edge guard)."""
    return all(not isinstance(y, Local | EventRef) and (not isinstance(y, EvField) or y.var == EVENT)
               for y in walk(x))


def concrete_in(m: Match, name: str, payload: Mapping[str, Value]) -> bool:
    if m.event is not None and m.event != name:
        return False
    if m.event is None:
        return not any(concrete_in(x, name, payload) for x in m.excepts)
    return all(_same(payload.get(k), v) for k, v in m.fixed) and m.guard is None


def decidable(m: Match, known: Mapping[str, Value]) -> bool:
    """Whether `is m` is decided by the event name and the known (finite) field values alone."""
    if m.event is None:
        return all(decidable(x, known) for x in m.excepts)
    return m.guard is None and all(k in known for k, _ in m.fixed)


def _same(a: object, b: object) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, int | Fraction) or not isinstance(b, int | Fraction):
        return a == b
    return Fraction(a) == Fraction(b)


def subst(x: IExpr, env: Mapping[str, object], binder: str | None, event: tuple[str, dict[str, Value]] | None
          ) -> IExpr:
    """Replace known locals, captured family events and the concrete triggering event by literals."""
    return simplify(_subst(x, env, binder, event))


def _subst(x: IExpr, env: Mapping[str, object], binder: str | None, event: tuple[str, dict[str, Value]] | None
           ) -> IExpr:
    if isinstance(x, EventRef):
        if x.var in (binder, EVENT):
            return EventRef(EVENT)
        v = env.get(x.var, UNKNOWN)
        if isinstance(v, _Sym):
            return v.expr
        return x if v is UNKNOWN or isinstance(v, tuple) else Lit(v)  # type: ignore[arg-type]
    if isinstance(x, Local):
        if x.name == binder:
            return EventRef(EVENT)
        v = env.get(x.name, UNKNOWN)
        if isinstance(v, _Sym):
            return v.expr
        return x if v is UNKNOWN or isinstance(v, tuple) else Lit(v)  # type: ignore[arg-type]
    if isinstance(x, EvField):
        if x.var in (binder, EVENT):
            if event is not None and x.field in event[1] and x.index is None:
                return Lit(event[1][x.field])
            return EvField(x.field, x.index, EVENT)
        v = env.get(x.var, UNKNOWN)
        if isinstance(v, tuple) and x.index is None and x.field in dict(v[1]):
            return Lit(dict(v[1])[x.field])
        return x
    if isinstance(x, IsEvent):
        m = x.match
        if x.var in (binder, EVENT):
            if event is not None and decidable(m, event[1]):
                return Lit(concrete_in(m, event[0], event[1]))
            return IsMatch(m)  # decided on the payload: an edge guard
        v = env.get(x.var, UNKNOWN)
        if isinstance(v, tuple) and decidable(m, dict(v[1])):
            return Lit(concrete_in(m, v[0], dict(v[1])))
        return x  # needs the kept event's real fields: a run-time test
    if isinstance(x, Op):
        return Op(x.op, tuple(_subst(a, env, binder, event) for a in x.args), x.span)
    return x


def _and(a: IExpr | None, b: IExpr | None) -> IExpr | None:
    if a is None:
        return b
    if b is None:
        return a
    return simplify(Op("and", (a, b)))


# ---------------------------------------------------------------- partial operations (expression errors)

def _conditions(x: Op) -> list[tuple[IExpr, str]]:
    """When the partial operation ``x`` fails, given its arguments evaluated (docs/language.md, "Partial
    operators"): conditions over its arguments and what the message says."""
    op, args = x.op, x.args
    if op in ("/", "%") and len(args) == 2:
        return [(Op("==", (args[1], Lit(0))), DIVISION_BY_ZERO if op == "/" else MODULO_BY_ZERO)]
    if op == "log" and len(args) == 1:
        return [(Op("<=", (args[0], Lit(0))), LOG_NOT_POSITIVE)]
    if op == "exp" and len(args) == 1:
        return [(Op(">", (args[0], Lit(EXP_LIMIT))), EXP_OVERFLOWS)]
    if op == "**" and len(args) == 2:
        a, b = args
        zero = ZERO_TO_NEGATIVE
        neg = NEGATIVE_TO_FRACTION
        if isinstance(b, Lit) and isinstance(b.value, int | Fraction) and not isinstance(b.value, bool):
            c = Fraction(b.value)
            out: list[tuple[IExpr, str]] = []
            if c < 0:
                out.append((Op("==", (a, Lit(0))), zero))
            if c.denominator != 1:
                out.append((Op("<", (a, Lit(0))), neg))
            return out
        return [(Op("and", (Op("==", (a, Lit(0))), Op("<", (b, Lit(0))))), zero),
                (Op("and", (Op("<", (a, Lit(0))), Op("!=", (Op("%", (b, Lit(1))), Lit(0))))), neg)]
    return []


def failures(x: IExpr | None) -> list[tuple[IExpr, str, Span | None]]:
    """The ways evaluating ``x`` can fail, in evaluation order: (condition, message) per partial
    operation, the condition including where the operation is reached at all (``a and b`` evaluates
    ``b`` only where ``a`` holds; ``if`` one branch).  Each condition may itself be evaluated only
    where the earlier ones are false (it may contain the earlier operations).  Conditions that
    simplify to false are dropped, so `x / 2` costs nothing."""
    out: list[tuple[IExpr, str, Span | None]] = []

    # ``reach`` is a tuple of conjuncts, joined (and simplified) once per failure: a long `a and b and
    # ...` chain stays linear, not one simplification of the whole prefix per operand
    def walk(e: IExpr, reach: tuple[IExpr, ...]) -> None:
        if not isinstance(e, Op):
            return
        a = e.args
        if e.op == "and" and len(a) >= 2:
            r = reach
            for arg in a:
                walk(arg, r)
                r = r + (arg,)
            return
        if e.op == "or" and len(a) >= 2:
            r = reach
            for arg in a:
                walk(arg, r)
                r = r + (Op("not", (arg,)),)
            return
        if e.op == "if" and len(a) == 3:
            walk(a[0], reach)
            walk(a[1], reach + (a[0],))
            walk(a[2], reach + (Op("not", (a[0],)),))
            return
        for arg in a:
            walk(arg, reach)
        for cond, what in _conditions(e):
            c = simplify(cond)
            if isinstance(c, Lit) and not c.value:
                continue
            c2 = simplify(Op("and", reach + (c,))) if reach else c
            if isinstance(c2, Lit) and not c2.value:
                continue
            out.append((c2, failure_message(what, e.op, e.span), e.span))

    if x is not None:
        walk(x, ())
    return out


def may_fail(x: IExpr | None) -> bool:
    """Whether evaluating ``x`` may raise an expression error (some failure is not ruled out by folding)."""
    return bool(failures(x))


def _reads_real_local(x: IExpr | None) -> bool:
    """Whether ``x`` reads a real local or a whole event kept at an earlier sync (values the checker
    does not track)."""
    return any(isinstance(y, Local) or (isinstance(y, EventRef) and y.var != EVENT) for y in walk(x))


def _ir_locals(x: IExpr | None) -> set[str]:
    """The locals and kept events a compiled expression reads."""
    return {y.name if isinstance(y, Local) else y.var for y in walk(x)
            if isinstance(y, Local) or (isinstance(y, EventRef) and y.var != EVENT)}


def _unalias(env: dict[str, object], binder: str | None) -> dict[str, object]:
    """The environment for a pattern whose own event is named ``binder``: a symbolic local over an
    earlier event of that name is read as a local there (the name now means the candidate event)."""
    if binder is None or not any(isinstance(v, _Sym) and binder in _sym_binders(v.expr) for v in env.values()):
        return env
    return {k: UNKNOWN if isinstance(v, _Sym) and binder in _sym_binders(v.expr) else v for k, v in env.items()}


def _reads_kept(x: IExpr | None, binder: str | None) -> bool:
    """Whether a guard reads an event captured at an earlier sync point (`on Tick if p.i > 100` for a
    symbolic `n = p.i`): the edge's events are not decided by their own class, so later clauses still
    get them (``may_skip``; only for a guard on a symbolic local, other kept-event guards as before)."""
    return any(isinstance(y, EvField) and y.var not in (EVENT, binder) for y in walk(x))


# ---------------------------------------------------------------- the machine

_LIMIT: list[int] = []


def _memory_limit() -> int:
    """The default resident-memory bound (computed once), for a lowering that has no Budget."""
    if not _LIMIT:
        _LIMIT.append(default_memory_limit()[0])
    return _LIMIT[0]


Out = list[tuple[IExpr | None, tuple[Step, ...], int]]
#: requests, blocks, priority, modifications, and per clause (clause, kept binder, [(match, may skip, cases)])
_Shape = tuple[tuple[Request, ...], tuple[Match, ...], int, tuple[ModifyRule, ...],
               list[tuple["Clause", str | None, list[tuple[Match, bool, list[Match]]]]]]


class Machine:
    """Finds the reachable (instruction, live finite locals) states of one scenario instance."""

    def __init__(self, decl: A.ScenarioDecl, name: str, kind: AutomatonKind, ctx: Ctx, budget: Budget | None = None):
        self.decl, self.name, self.kind, self.ctx = decl, name, kind, ctx
        self.budget = budget
        self._exprs: dict[tuple[int, Type | None], IExpr] = {}
        self._patterns: dict[tuple[tuple[int, ...], str | None, int], list[Match]] = {}
        self._pargs: dict[int, tuple[tuple[tuple[str, Value], ...], list[tuple[str, IExpr]]]] = {}
        self._mods: dict[int, ModifyRule] = {}
        self._flow: dict[tuple[int, str, int], bool] = {}
        self._own: dict[int, tuple[str, ...]] = {}
        self._shapes: dict[tuple[int, tuple[object, ...]], _Shape] = {}
        self.diags = ctx.diags
        self._collect_locals()
        flat = Flattener(ctx)
        if decl.states:
            self.code, _ = flat.states(decl)
        else:
            self.code = flat.sequential(decl.body)
        self.live = liveness(self.code)
        # A local that some expression reads is part of the state wherever it may still be read (so
        # a value that can no longer matter never splits states: the Aurora rules at the paper's
        # thresholds are 17,000 lowered states this way and 370,000 when every local stays).  A
        # declared `var` that nothing ever reads stays part of the state once assigned, as in BPjs
        # and BPpy, where a b-thread's locals stay in scope: such a program counts as written.
        ever_read = frozenset().union(*self.live) if self.live else frozenset()
        self.declared = frozenset(n for n, t in ctx.locals.items()
                                  if not n.startswith("#") and is_finite(t) and n not in ever_read)
        self.keys: dict[tuple[int, tuple[tuple[str, object], ...]], int] = {}
        self.states: list[AState | None] = []
        self.work: list[tuple[int, int, tuple[tuple[str, object], ...]]] = []
        self.clause_seen: set[Span] = set()
        self.clause_used: set[Span] = set()
        self.untracked: set[str] = set()     # wide int locals some assignment left to the runtime (SetLocal)
        self.alias_binders: dict[int, set[str]] = {}   # state -> captured events its symbolic locals read
        self._initial = False                # running the code before the first sync point

    def _collect_locals(self) -> None:
        ck = Checker(self.ctx.checked.module, self.ctx.checked.overrides)
        ck.consts, ck.enums = dict(self.ctx.checked.consts), dict(self.ctx.checked.enums)
        for s in _walk_stmts(self.decl.body):
            if isinstance(s, A.VarDecl):
                t = ck.resolve_type(s.type, s.name)
                if t is not None:
                    self.ctx.locals[s.name] = t
            elif isinstance(s, A.Sync) and s.point.binder:
                self.ctx.binders[s.point.binder] = EventT(())
        for st in self.decl.states:
            for on in st.ons:
                if on.binder:
                    self.ctx.binders[on.binder] = EventT(())
            for m in st.modifies:
                for b in _modify_binders(m):
                    self.ctx.binders[b] = EventT(())

    # Compiling an AST expression or pattern does not depend on the state being built (the context is
    # fixed once the scenario is set up), only substituting the state's values does: compile once.
    def expr(self, e: A.Expr, expected: Type | None = None) -> IExpr:
        key = (id(e), expected)
        got = self._exprs.get(key)
        if got is None:
            got = self._exprs[key] = compile_expr(e, self.ctx, expected)
        return got

    def patterns(self, pats: Sequence[A.Pattern], var: str | None, guard: A.Expr | None = None) -> list[Match]:
        key = (tuple(id(p) for p in pats), var, id(guard))
        got = self._patterns.get(key)
        if got is None:
            got = self._patterns[key] = compile_patterns(pats, self.ctx, var, guard)
        return got

    def finite(self, name: str) -> bool:
        if name in self.ctx.binders:
            return True
        t = self.ctx.locals.get(name)
        return t is not None and is_finite(t)

    def key(self, pc: int, env: dict[str, object], binder: str | None = None, case: Match | None = None) -> int:
        live = self.live[pc]
        declared = self.declared if self.code[pc].kind == Opcode.SYNC else frozenset()   # a finished thread has none
        aliases = self._aliases(pc, env, binder, case) if self.code[pc].kind == Opcode.SYNC else {}
        needs = {b for v in aliases.values() for b in _sym_binders(v.expr)}
        kept = tuple(sorted([(k, v) for k, v in env.items()
                             if (k in live or k in declared or k in needs) and _tracked(v) and self.finite(k)]
                            + list(aliases.items()), key=lambda kv: kv[0]))
        k = (pc, kept)
        if k not in self.keys:
            self._grow()
            self.keys[k] = len(self.states)
            self.states.append(None)
            self.work.append((self.keys[k], pc, kept))
            if needs:
                self.alias_binders[self.keys[k]] = needs
        return self.keys[k]

    def _aliases(self, pc: int, env: dict[str, object], binder: str | None, case: Match | None
                 ) -> dict[str, _Sym]:
        """The wide locals that stay symbolic across this sync point: a value over the triggering event's
        payload becomes one over the captured event (`n = p.i` reads `p.i` later, decided per class of
        `p`, which the state then carries); one over an event captured earlier stays as it is."""
        out: dict[str, _Sym] = {}
        ck = self.ctx.checked
        for k, v in env.items():
            if not isinstance(v, _Sym) or not (k in self.live[pc] or k in self.declared):
                continue
            expr = v.expr
            if EVENT in _sym_binders(expr):
                ev = ck.events.get(case.event or "") if case is not None else None
                if binder is None or ev is None or not _symbolic(ev) or not isinstance(env.get(binder), tuple):
                    continue
                expr = _rename_event(expr, binder)
            if all(isinstance(env.get(b), tuple) for b in _sym_binders(expr)):
                out[k] = _Sym(expr)
        return out

    def range_key(self, pc: int, name: str, value: Value | None) -> int:
        """The error state for assigning ``value`` (None: a value computed from a payload) to ``name``
        outside its declared domain at instruction ``pc``: a violation of kind `range`."""
        return self._error_state(pc, ((RANGE, RangeMarker(name, value)),))

    def error_key(self, pc: int, message: str, span: Span | None) -> int:
        """The error state for an expression that fails at instruction ``pc`` (``message`` says which
        operation, ``span`` where it stands): a violation of kind `expression-error`."""
        return self._error_state(pc, ((EXPR, ExprMarker(message, span)),))

    def _error_state(self, pc: int, marker: tuple[tuple[str, object], ...]) -> int:
        """The state keyed ``(pc, marker)``, made and queued the first time it is asked for."""
        k = (pc, marker)
        if k not in self.keys:
            self._grow()
            self.keys[k] = len(self.states)
            self.states.append(None)
            self.work.append((self.keys[k], pc, marker))
        return self.keys[k]

    def _fail_paths(self, pc: int, x: IExpr | None, guard: IExpr | None, steps: tuple[Step, ...], out: Out
                    ) -> tuple[IExpr | None, tuple[Step, ...]] | None:
        """A branch to an expression-error state for each way evaluating ``x`` can fail (a guarded one
        over the payload, a `Require` one over untracked locals, a direct one when it always fails);
        the guard and steps of the path where it does not fail, None when there is none."""
        for cond, msg, span in failures(x):
            if self._initial and not isinstance(cond, Lit):
                continue    # before the first sync point there is no edge to branch on: the runtime's own check
            key = self.error_key(pc, msg, span)
            if isinstance(cond, Lit):
                out.append((guard, steps, key))
                return None
            if event_only(cond):
                out.append((_and(guard, cond), steps, key))
                guard = _and(guard, simplify(Op("not", (cond,))))
                if isinstance(guard, Lit) and not guard.value:
                    return None
            else:
                out.append((guard, steps + (Require(cond, True),), key))
                steps = steps + (Require(cond, False),)
        return guard, steps

    def _sync_failures(self, pc: int, env: dict[str, object], binder: str | None,
                       event: tuple[str, dict[str, Value]] | None) -> list[IExpr]:
        """The payload expressions a sync point computes on entry (its requests' computed fields), with
        this path's values substituted: reaching the sync point evaluates them."""
        spec = self.code[pc].a
        if not isinstance(spec, SyncSpec):
            return []
        ck = self.ctx.checked
        out: list[IExpr] = []
        for r in spec.requests:
            if r.name not in ck.events:
                continue
            got = self._pargs.get(id(r))
            if got is None:
                from .lower import pattern_args

                got = self._pargs[id(r)] = pattern_args(r, ck.events[r.name], self.ctx)
            out.extend(subst(e, env, binder, event) for _, e in got[1])
        genv = _unalias(env, spec.binder)
        for i, r in enumerate(spec.requests):
            if spec.request_guard(i) is None or r.name not in ck.events:
                continue
            # `request Tap as t if 3 / t.x > 1`: the guard is evaluated for every member requested
            for req in self.request(r, genv, spec.replay, spec.request_guard(i), spec.binder):
                out.extend(self._member_guards(req))
        return out

    def _member_guards(self, req: Request) -> list[IExpr]:
        """A guarded request of a finite family event: its guard for each member (what entering the
        sync point evaluates); none for an event with a real field (the run picks one payload)."""
        ev = self.ctx.checked.events.get(req.event)
        if req.guard is None or ev is None or not ev.finite or req.computed or not may_fail(req.guard):
            return []
        fixed = dict(req.fixed)
        free = [f for f in ev.fields if f.name not in fixed]
        size = 1
        for f in free:
            size *= domain_size(f.type)
            if size > EXPAND_LIMIT:
                return []
        out = []
        for combo in itertools.product(*(domain(f.type) for f in free)):
            payload = {**fixed, **{f.name: v for f, v in zip(free, combo, strict=True)}}
            out.append(subst(req.guard, {}, EVENT, (req.event, payload)))
        return out

    def _grow(self) -> None:
        """Called before each new local state: the bounds of the lowering."""
        n = len(self.keys)
        b = self.budget
        if b is None:
            if n & 4095 == 4095 and rss_bytes() > _memory_limit():
                raise CompileError([error(
                    "too-many-states", f"scenario `{self.name}` needs more memory than this machine allows "
                    f"({n:,} local states so far)", self.decl.span, label="too many states",
                    help="check it with `bpc check`, which takes `--max-states`, `--timeout` and `--max-memory`; "
                    "or count less (a smaller `repeat`, a narrower `var` range)")])
            if n >= MAX_STATES:
                raise CompileError([error(
                    "too-many-states", f"scenario `{self.name}` has more than {MAX_STATES:,} local states",
                    self.decl.span, label="too many states",
                    notes=["a local state is a sync point together with the values of the locals and `repeat` "
                           "counters live there"],
                    help="check it with `bpc check`, which takes `--max-states`, `--timeout` and `--max-memory`; "
                    "or count less (a smaller `repeat`, a narrower `var` range)")])
            return
        if n & 255 == 0:
            b.check(f"lowering scenario `{self.name}`")
        if b.max_states is not None and n >= b.max_states:
            raise b.exhausted("max_states", f"lowering scenario `{self.name}`",
                              f"scenario `{self.name}` alone has more than {b.max_states:,} local states")

    def run(self) -> Automaton:
        init: Out = []
        self._initial = True
        self._run(0, {}, None, None, None, (), init, 0)
        self._initial = False
        if len({t for _, _, t in init}) != 1:
            self.diags.append(warning("nondeterministic-start", f"scenario `{self.name}` starts with a test on a "
                                      "real-valued local; the checker explores every branch", self.decl.span))
        initial_steps = init[0][1]
        while self.work:
            idx, pc, kept = self.work.pop(0)
            self.states[idx] = self.make_state(pc, dict(kept))
        first = init[0][2]
        states = [s for s in self.states if s is not None]
        if first != 0:
            order = [first] + [i for i in range(len(states)) if i != first]
            remap = {old: new for new, old in enumerate(order)}
            states = [remap_state(states[o], remap) for o in order]
        for span in sorted(self.clause_seen - self.clause_used, key=lambda sp: (sp.line, sp.column)):
            self.diags.append(warning("dead-clause", "this clause can never fire", span,
                                      label="an earlier clause always takes these events, or its guard is false",
                                      help="reorder the `on` clauses (the first matching one fires) or fix the guard"))
        reals = tuple(n for n, t in self.ctx.locals.items() if not is_finite(t) or n in self.untracked)
        init_vals = tuple((s.name, s.value) for s in initial_steps if isinstance(s, SetLocal))
        return Automaton(self.name, self.kind, tuple(states), self.decl.name, self.decl.span, reals,
                         init_vals)

    # -- one state
    def make_state(self, pc: int, env: dict[str, object]) -> AState:
        ins = self.code[pc]
        if EXPR in env:
            marker_e = env[EXPR]
            assert isinstance(marker_e, ExprMarker)
            msg = marker_e.message
            at: Span | None = marker_e.span or ins.span or self.decl.span
            where = f"{at.line}:{at.column}" if at is not None and at.line else f"@{pc}"
            return AState(f"expression-error@{where}", error=str(msg), span=at, error_kind=ErrorKind.EXPRESSION)
        if RANGE in env:
            marker = env[RANGE]
            assert isinstance(marker, RangeMarker)
            name, value = marker.local, marker.value
            ltype = self.ctx.locals.get(name)
            shown = name.lstrip("#")
            got = f"the value `{show(value)}`" if value is not None else "a value"
            where = f"{ins.span.line}:{ins.span.column}" if ins.span is not None and ins.span.line else f"@{pc}"
            return AState(f"range@{where} [{shown}={show(value) if value is not None else '?'}]",
                          error=f"`{shown}` gets {got} outside its domain `{ltype}`", span=ins.span or self.decl.span,
                          error_kind=ErrorKind.RANGE)
        label = self.label(pc, env)
        if ins.kind == Opcode.END:
            return AState(label, span=self.decl.span)
        if ins.kind == Opcode.ASSERT:
            return AState(label, error=str(ins.b or "assertion failed"), span=ins.span)
        spec = ins.a
        assert isinstance(spec, SyncSpec)
        shape = self._shape(pc, spec, env)
        reqs, blocks, prio, mods, plans = shape
        # the requests' computed payloads were checked on the way in (_sync_failures): an implicit wait
        # for such a request (`e.v == log(o.x)`) cannot fail on them here
        checked = {c for r in reqs for _, x in r.computed for c, _, _ in failures(x)}
        edges: list[Edge] = []
        for cl, keep, alternatives in plans:
            self.clause_seen.add(cl.span)
            n_before = len(edges)
            for m, may_skip, cases in alternatives:
                if any(_covers(e.match, m) for e in edges if not e.may_skip):
                    continue  # an earlier clause always takes these events first
                for case in cases:
                    ok: IExpr | None = None      # the clause's guard fails: an edge to the error, first
                    for cond, msg, span in failures(case.guard):
                        if cond in checked:
                            continue
                        err = _and(ok, cond)
                        edges.append(Edge(Match(case.event, case.fixed, case.excepts, err),
                                          (Branch(self.error_key(pc, msg, span)),), cl.span, may_skip, None))
                        ok = _and(ok, simplify(Op("not", (cond,))))
                    outs: Out = []
                    self._run(cl.cont, dict(env), cl.binder, case, None, (), outs, 0)
                    by_guard: dict[IExpr | None, list[Branch]] = {}
                    for g, steps, t in outs:
                        br = Branch(t, steps)
                        if br not in by_guard.setdefault(g, []):
                            by_guard[g].append(br)
                    bind = keep
                    if bind is None and cl.binder is not None and any(
                            cl.binder in self.alias_binders.get(t, ()) for _, _, t in outs):
                        bind = cl.binder        # a symbolic local reads the event later: keep its class
                    for g, branches in by_guard.items():
                        mm = Match(case.event, case.fixed, case.excepts, _and(case.guard, g))
                        edges.append(Edge(mm, tuple(branches), cl.span, may_skip, bind))
            if len(edges) > n_before:
                self.clause_used.add(cl.span)
        ck = self.ctx.checked
        carried = set(self.live[pc]) | {b for v in env.values() if isinstance(v, _Sym) for b in _sym_binders(v.expr)}
        carries = tuple((b, str(v[0])) for b in sorted(carried) if b in self.ctx.binders
                        for v in [env.get(b)] if isinstance(v, tuple) and _symbolic(ck.events[str(v[0])]))
        return AState(label, reqs, blocks, tuple(edges), spec.hot, prio, None, mods, False, spec.span,
                      spec.request_span, spec.block_span, carries)

    def _shape(self, pc: int, spec: SyncSpec, env: dict[str, object]) -> _Shape:
        """What a sync point's state holds apart from its label and edge targets: requests, blocks,
        priority, modifications and, per clause, the matches and cases it reacts to.  It depends on the
        state only through the names the sync point itself reads, so states that differ elsewhere (a
        `repeat` counter, a local read later) share it: computed once per (pc, those values)."""
        names = self._own.get(pc)
        if names is None:
            names = self._own[pc] = tuple(sorted(reads((
                spec.requests, spec.blocks, spec.priority, spec.modifies, spec.request_guards, spec.block_guards,
                tuple((c.patterns, c.guard) for c in spec.clauses)))))
        key = (pc, tuple(env.get(n, UNKNOWN) for n in names))
        got = self._shapes.get(key)
        if got is not None:
            return got
        reqs: list[Request] = []
        genv = _unalias(env, spec.binder)
        for i, r in enumerate(spec.requests):
            reqs.extend(self.request(r, genv if spec.request_guard(i) is not None else env, spec.replay,
                                     spec.request_guard(i), spec.binder))
        blocks: list[Match] = []
        for i, b in enumerate(spec.blocks):
            bg = spec.block_guard(i)
            for bm in self.patterns((b,), spec.binder if bg is not None else None, bg):
                bm = self.subst_match(bm, genv if bg is not None else env)
                if not (isinstance(bm.guard, Lit) and bm.guard.value is False):
                    blocks.append(bm)
        plans: list[tuple[Clause, str | None, list[tuple[Match, bool, list[Match]]]]] = []
        for cl in spec.clauses:
            binder_read = cl.binder is not None and (cl.binder in self.live[cl.cont]
                                                     or self._read_before_sync(cl.cont, cl.binder))
            keep = cl.binder if cl.binder is not None and self._binder_used_later(cl) else None
            alternatives: list[tuple[Match, bool, list[Match]]] = []
            cenv = _unalias(env, cl.binder)
            for m in self.patterns(cl.patterns, cl.binder, cl.guard):
                aliased = m.guard is not None and any(isinstance(cenv.get(x), _Sym) for x in _ir_locals(m.guard))
                m = self.subst_match(m, cenv)
                if isinstance(m.guard, Lit) and m.guard.value is False:
                    continue
                skip = _reads_real_local(m.guard) or (aliased and _reads_kept(m.guard, cl.binder))
                alternatives.append((m, skip, self.cases(m, binder_read)))
            plans.append((cl, keep, alternatives))
        prio = 0
        if spec.priority is not None:
            v = subst(self.expr(spec.priority), env, None, None)
            prio = int(v.value) if isinstance(v, Lit) and isinstance(v.value, int) else 0
        mods = tuple(self.modify(m, env) for m in spec.modifies)
        shape: _Shape = (tuple(reqs), tuple(blocks), prio, mods, plans)
        self._shapes[key] = shape
        return shape

    def label(self, pc: int, env: dict[str, object]) -> str:
        ins = self.code[pc]
        spec = ins.a if ins.kind == Opcode.SYNC else None
        if ins.kind == Opcode.END:
            where = "end"
        elif isinstance(spec, SyncSpec) and spec.name:
            where = spec.name
        elif ins.span is not None and ins.span.line:
            where = f"{ins.span.line}:{ins.span.column}"
        else:
            where = f"@{pc}"
        if ins.kind == Opcode.ASSERT:
            where = f"assert@{where}"
        shown = [f"{k.lstrip('#')}={_show_env(v)}" for k, v in sorted(env.items())
                 if (k in self.live[pc] or (k in self.declared and ins.kind == Opcode.SYNC))
                 and (_tracked(v) or isinstance(v, _Sym)) and self.finite(k)]
        return where + (" [" + ", ".join(shown) + "]" if shown else "")

    def request(self, r: A.EventPattern, env: dict[str, object], replay: bool, guard: A.Expr | None = None,
                binder: str | None = None) -> list[Request]:
        """The requests of one pattern.  A guarded request of a family event with a small domain is
        expanded into the members that satisfy the guard; otherwise the guard stays on the Request."""
        from .lower import _bind, pattern_args

        ck = self.ctx.checked
        g: IExpr | None = None
        if guard is not None:
            bound = _bind(self.expr(guard), binder)
            assert bound is not None
            g = subst(bound, env, None, None)
            if isinstance(g, Lit):
                if not g.value:
                    return []
                g = None
        if r.name not in ck.events:
            out = []
            for m in self.patterns((r,), binder if guard is not None else None, guard):
                if m.event:
                    mg = subst(m.guard, env, None, None) if m.guard is not None else None
                    if isinstance(mg, Lit) and not mg.value:
                        continue
                    out.extend(self._expand(Request(m.event, m.fixed, (), replay,
                                                    None if isinstance(mg, Lit) else mg)))
            return out
        got = self._pargs.get(id(r))
        if got is None:         # compiled once per pattern: only the substitution depends on the state
            got = self._pargs[id(r)] = pattern_args(r, ck.events[r.name], self.ctx)
        fixed, computed = got
        if not computed and g is None:
            return [Request(r.name, fixed, (), replay)]
        comp = tuple((k, subst(e, env, None, None)) for k, e in computed)
        lits = tuple((k, e.value) for k, e in comp if isinstance(e, Lit))
        rest = tuple((k, e) for k, e in comp if not isinstance(e, Lit))
        return self._expand(Request(r.name, fixed + lits, rest, replay, g))

    def _expand(self, req: Request) -> list[Request]:
        """A guarded request of a family event whose free fields have at most EXPAND_LIMIT value
        combinations: the concrete members that satisfy the guard (exact, and what every consumer
        already understands).  Anything else keeps its guard."""
        ev = self.ctx.checked.events.get(req.event)
        if req.guard is None or ev is None or not ev.finite or req.computed:
            return [req]
        fixed = dict(req.fixed)
        free = [f for f in ev.fields if f.name not in fixed]
        size = 1
        for f in free:
            size *= domain_size(f.type)
            if size > EXPAND_LIMIT:
                return [req]
        out = []
        for combo in itertools.product(*(domain(f.type) for f in free)):
            payload = {**fixed, **{f.name: v for f, v in zip(free, combo, strict=True)}}
            test = subst(req.guard, {}, EVENT, (req.event, payload))
            if not isinstance(test, Lit):
                return [req]            # reads a real local: the guard stays
            if test.value:
                out.append(Request(req.event, tuple((f.name, payload[f.name]) for f in ev.fields), (), req.replay))
        return out

    def modify(self, m: A.Modify, env: dict[str, object]) -> ModifyRule:
        from .lower import lower_modify

        rule = self._mods.get(id(m))
        if rule is None:
            rule = self._mods[id(m)] = lower_modify(m, self.ctx)
        return ModifyRule(tuple(self.subst_match(x, env) for x in rule.matches),
                          _subst_replacement(rule.replacement, env, self), rule.span)

    def subst_match(self, m: Match, env: Mapping[str, object]) -> Match:
        if m.guard is None:
            return m
        g = subst(m.guard, env, None, None)
        return Match(m.event, m.fixed, m.excepts, None if isinstance(g, Lit) and g.value is True else g)

    def cases(self, m: Match, concrete: bool) -> list[Match]:
        """Split a match into concrete family members when the continuation reads the event."""
        ck = self.ctx.checked
        if not concrete:
            return [m]
        names = [m.event] if m.event is not None else list(ck.events)
        out = []
        for n in names:
            ev = ck.events[n]
            fixed = dict(m.fixed)
            # a data event splits on its finite fields only; its real fields stay symbolic (edge guards).
            # So do wide int fields (more than WIDE_INT values, split by z3 as the abstraction does): never enumerated.
            doms: list[tuple[str, tuple[Value, ...]]] = []
            size = 1
            symbolic = False
            for f in ev.fields:
                if not is_finite(f.type):
                    continue
                if f.name in fixed:
                    doms.append((f.name, (fixed[f.name],)))
                    continue
                k = domain_size(f.type)
                if is_wide(f.type) or size * k > CASE_LIMIT:
                    symbolic = True
                    continue
                size *= k
                doms.append((f.name, domain(f.type)))
            if not ev.finite or symbolic:
                for combo in itertools.product(*(d for _, d in doms)):
                    part = dict(m.fixed)
                    part.update({f: v for (f, _), v in zip(doms, combo, strict=True)})
                    g = subst(m.guard, {}, EVENT, (n, part)) if m.guard is not None else None
                    if isinstance(g, Lit) and not g.value:
                        continue
                    out.append(Match(n, tuple(part.items()), (), None if isinstance(g, Lit) else g))
                continue
            for combo in itertools.product(*(d for _, d in doms)):
                payload = {f: v for (f, _), v in zip(doms, combo, strict=True)}
                if m.event is None and any(concrete_in(x, n, payload) for x in m.excepts):
                    continue
                g = subst(m.guard, {}, EVENT, (n, payload)) if m.guard is not None else None
                if isinstance(g, Lit) and not g.value:
                    continue
                out.append(Match(n, tuple(payload.items()), (), None if isinstance(g, Lit) else g))
        return out

    def _until_sync(self, pc: int, rebinds: str | None = None) -> Iterator[tuple[int, Ins]]:
        """The instructions reachable from ``pc`` up to and including the next sync points (which are
        not crossed); an assignment to ``rebinds`` ends its path."""
        seen: set[int] = set()
        stack = [pc]
        while stack:
            i = stack.pop()
            if i in seen or i >= len(self.code):
                continue
            seen.add(i)
            ins = self.code[i]
            yield i, ins
            if ins.kind == Opcode.SYNC or (ins.kind == Opcode.ASSIGN and str(ins.a) == rebinds):
                continue
            stack.extend(successors(self.code, i))

    def _binder_used_later(self, cl: Clause) -> bool:
        """Whether the run time must keep the bound event: a sync point after this one reads it."""
        if cl.binder is None:
            return False
        key = (cl.cont, cl.binder, -1)
        got = self._flow.get(key)
        if got is None:
            got = self._flow[key] = any(ins.kind == Opcode.SYNC and cl.binder in self.live[i]
                                        for i, ins in self._until_sync(cl.cont, rebinds=cl.binder))
        return got

    def _read_before_sync(self, pc: int, name: str) -> bool:
        """Whether the code between here and the next sync point reads ``name`` (a property of the code:
        computed once per place)."""
        key = (pc, name, 0)
        got = self._flow.get(key)
        if got is None:
            got = self._flow[key] = any(
                (ins.kind in (Opcode.BRANCH, Opcode.ASSERT) and name in reads(ins.a))
                or (ins.kind == Opcode.ASSIGN and name in reads(ins.b)) for _, ins in self._until_sync(pc))
        return got

    # -- running the code between sync points
    def _run(self, pc: int, env: dict[str, object], binder: str | None, case: Match | None, guard: IExpr | None,
             steps: tuple[Step, ...], out: Out, count: int) -> None:
        """Run the code from ``pc`` until every path reaches a sync point (or the end, or an error), for
        the triggering ``case``; each path adds (edge guard, steps, target state key) to ``out``."""
        if binder is not None and case is not None and count == 0:
            self._bind_case(env, binder, case)
        event = None if case is None or case.event is None else (case.event, dict(case.fixed))
        while True:
            count += 1
            if count > MAX_STEPS:
                raise CompileError([error("livelock", f"scenario `{self.name}` can loop forever without reaching "
                                          "a synchronization point", self.code[pc].span or self.decl.span,
                                          help="every `loop` needs a `request`, `wait` or `block` on each path")])
            ins = self.code[pc]
            if ins.kind in (Opcode.SYNC, Opcode.END):
                if ins.kind == Opcode.SYNC:
                    for x in self._sync_failures(pc, env, binder, event):
                        got = self._fail_paths(pc, x, guard, steps, out)
                        if got is None:
                            return
                        guard, steps = got
                out.append((guard, steps, self.key(pc, env, binder, case)))
                return
            if ins.kind == Opcode.JUMP:
                pc = int(ins.a)  # type: ignore[call-overload]
                continue
            if ins.kind == Opcode.INC:
                cur = env.get(str(ins.a))
                env[str(ins.a)] = cur + 1 if isinstance(cur, int) and not isinstance(cur, bool) else UNKNOWN
                pc += 1
                continue
            if ins.kind == Opcode.REPEAT:
                cur = env.get(str(ins.a))
                pc = pc + 1 if isinstance(cur, int) and cur < int(ins.b) else int(ins.c)  # type: ignore[call-overload]
                continue
            if ins.kind == Opcode.ASSIGN:
                got = self._assign(pc, ins, env, binder, case, event, guard, steps, out, count)
                if got is None:
                    return
                guard, steps = got
                pc += 1
                continue
            if ins.kind in (Opcode.BRANCH, Opcode.ASSERT):
                moved = self._branch(pc, ins, env, binder, case, event, guard, steps, out, count)
                if moved is None:
                    return
                pc, guard, steps = moved
                continue
            raise AssertionError(ins.kind)

    def _bind_case(self, env: dict[str, object], binder: str, case: Match) -> None:
        """The event this run binds as ``binder``: its finite fields are known for this case, real ones are
        read symbolically; a symbolic local that read the event this run rebinds becomes untracked."""
        for k, v in list(env.items()):
            if isinstance(v, _Sym) and binder in _sym_binders(v.expr):
                env[k] = UNKNOWN
        ev = self.ctx.checked.events.get(case.event or "")
        if ev is None:
            env[binder] = UNKNOWN
        else:
            fin = {f.name for f in ev.fields if is_finite(f.type) and not is_wide(f.type)}
            known = tuple((k, v) for k, v in case.fixed if k in fin)
            env[binder] = (case.event, known) if len(known) == len(fin) else UNKNOWN

    def _assign(self, pc: int, ins: Ins, env: dict[str, object], binder: str | None, case: Match | None,
                event: tuple[str, dict[str, Value]] | None, guard: IExpr | None, steps: tuple[Step, ...],
                out: Out, count: int) -> tuple[IExpr | None, tuple[Step, ...]] | None:
        """``x = e``: a known value updates ``env``; a real local becomes a run-time step; a wide int stays
        symbolic; a finite local computed from the payload splits the run, one path per value (then
        this run is done: None, as for a path that ends here)."""
        name = str(ins.a)
        val = subst(self.expr(ins.b, self.ctx.locals.get(name)), env, binder, event)  # type: ignore[arg-type]
        got = self._fail_paths(pc, val, guard, steps, out)
        if got is None:
            return None
        guard, steps = got
        t = self.ctx.locals.get(name)
        if t is None or not is_finite(t):
            env[name] = UNKNOWN
            return guard, steps + (SetLocal(name, val),)
        if isinstance(val, Lit):
            if not contains(t, val.value):      # a range violation: never a value outside the domain
                out.append((guard, steps, self.range_key(pc, name, val.value)))
                return None
            env[name] = val.value
            return guard, steps
        if is_wide(t):
            return self._assign_wide(pc, name, t, val, env, guard, steps, out)
        self._assign_cases(pc, name, t, val, env, binder, case, guard, steps, out, count)
        return None

    def _assign_wide(self, pc: int, name: str, t: Type, val: IExpr, env: dict[str, object], guard: IExpr | None,
                     steps: tuple[Step, ...], out: Out) -> tuple[IExpr | None, tuple[Step, ...]] | None:
        """A wide int local computed from a payload or an untracked local: never one branch per value.
        The runtime tracks it (SetLocal); the range check is a guarded (or Require) branch; within this
        run a payload-only value stays symbolic (exact edge guards)."""
        self.untracked.add(name)
        assert isinstance(t, IntT) and t.lo is not None and t.hi is not None
        outside = simplify(Op("or", (Op("<", (val, Lit(t.lo))), Op(">", (val, Lit(t.hi))))))
        inside: IExpr = simplify(Op("not", (outside,)))
        if not (isinstance(outside, Lit) and not outside.value):
            key = self.range_key(pc, name, None)
            if event_only(outside):
                out.append((_and(guard, outside), steps, key))
                guard = _and(guard, inside)
            else:
                out.append((guard, steps + (Require(outside, True),), key))
                steps = steps + (Require(outside, False),)
        if isinstance(guard, Lit) and not guard.value:
            return None
        env[name] = _Sym(val) if _pure(val) else UNKNOWN
        return guard, steps + (SetLocal(name, val),)

    def _assign_cases(self, pc: int, name: str, t: Type, val: IExpr, env: dict[str, object], binder: str | None,
                      case: Match | None, guard: IExpr | None, steps: tuple[Step, ...], out: Out, count: int) -> None:
        """A finite local computed from the payload or from a real local: one branch per value, and one
        to the range violation where the value can fall outside the domain."""
        if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
            outside = simplify(Op("or", (Op("<", (val, Lit(t.lo))), Op(">", (val, Lit(t.hi))))))
            if not (isinstance(outside, Lit) and not outside.value):
                key = self.range_key(pc, name, None)
                if event_only(outside):
                    out.append((_and(guard, outside), steps, key))
                else:
                    out.append((guard, steps + (Require(outside, True),), key))
        for n_v, v in enumerate(_values(t)):
            if self.budget is not None and n_v & 1023 == 1023:
                self.budget.check(f"lowering scenario `{self.name}`")
            test = simplify(Op("==", (val, Lit(v))))
            if isinstance(test, Lit) and not test.value:
                continue
            env2 = dict(env)
            env2[name] = v
            if event_only(test):
                self._run(pc + 1, env2, binder, case, _and(guard, test), steps, out, count)
            else:
                self._run(pc + 1, env2, binder, case, guard, steps + (Require(test, True),), out, count)

    def _branch(self, pc: int, ins: Ins, env: dict[str, object], binder: str | None, case: Match | None,
                event: tuple[str, dict[str, Value]] | None, guard: IExpr | None, steps: tuple[Step, ...],
                out: Out, count: int) -> tuple[int, IExpr | None, tuple[Step, ...]] | None:
        """`if` / `assert`: a decided test moves on (the new pc, guard and steps); an undecided one runs
        both ways (a guard on the event, or a Require on real locals), and this run is done (None)."""
        test = subst(self.expr(ins.a), env, binder, event)  # type: ignore[arg-type]
        got = self._fail_paths(pc, test, guard, steps, out)
        if got is None:
            return None
        guard, steps = got
        yes, no = (int(ins.b), int(ins.c)) if ins.kind == Opcode.BRANCH else (pc + 1, -1)  # type: ignore[call-overload]
        if isinstance(test, Lit):
            if test.value:
                return yes, guard, steps
            if ins.kind == Opcode.ASSERT:
                out.append((guard, steps, self.key(pc, env, binder, case)))
                return None
            return no, guard, steps
        for outcome, target in ((True, yes), (False, no)):
            if event_only(test):
                g2 = _and(guard, test if outcome else simplify(Op("not", (test,))))
                s2 = steps
            else:
                g2, s2 = guard, steps + (Require(test, outcome),)
            if target == -1:
                out.append((g2, s2, self.key(pc, env, binder, case)))
            else:
                self._run(target, dict(env), binder, case, g2, s2, out, count)
        return None


def _covers(first: Match, later: Match) -> bool:
    """Whether every event of ``later`` is already taken by the unguarded match ``first``."""
    if first.guard is not None:
        return False
    if first.event is None:
        return not first.excepts
    return first.event == later.event and set(first.fixed) <= set(later.fixed)


def _modify_binders(m: A.Modify) -> list[str]:
    out = [m.binder] if m.binder else []
    r: A.Replacement | None = m.replacement
    while isinstance(r, A.Pick):
        if r.binder:
            out.append(r.binder)
        r = r.orelse
    return out


def _subst_replacement(r: Replacement, env: Mapping[str, object], machine: Machine) -> Replacement:
    if r.kind == ReplacementKind.PICK:
        return Replacement(ReplacementKind.PICK, None, tuple(machine.subst_match(m, env) for m in r.pick),
                           _subst_replacement(r.orelse, env, machine) if r.orelse else None)
    if r.kind == ReplacementKind.EVENT and r.request is not None:
        comp = tuple((k, subst(e, env, None, None)) for k, e in r.request.computed)
        lits = tuple((k, e.value) for k, e in comp if isinstance(e, Lit))
        rest = tuple((k, e) for k, e in comp if not isinstance(e, Lit))
        return Replacement(ReplacementKind.EVENT, Request(r.request.event, r.request.fixed + lits, rest, r.request.replay))
    return r


def _show_env(v: object) -> str:
    if isinstance(v, _Sym):
        return str(v.expr)
    if isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], str):
        return v[0] + ("(" + ", ".join(show(x) for _, x in v[1]) + ")" if v[1] else "")
    return show(v)  # type: ignore[arg-type]


def _walk_stmts(body: tuple[A.Stmt, ...]) -> Iterable[A.Stmt]:
    for s in body:
        yield s
        if isinstance(s, A.Loop | A.Repeat):
            yield from _walk_stmts(s.body)
        elif isinstance(s, A.If):
            yield from _walk_stmts(s.then)
            yield from _walk_stmts(s.orelse)


def remap_state(s: AState, remap: dict[int, int]) -> AState:
    edges = tuple(dataclasses.replace(e, branches=tuple(Branch(remap[b.target], b.steps) for b in e.branches))
                  for e in s.edges)
    return dataclasses.replace(s, edges=edges)
