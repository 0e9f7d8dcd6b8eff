"""IR expressions and matches compiled once into Python closures: a scalar backend and a numpy backend.

Nothing here evaluates user text: the IR tree is walked once and turned into nested closures.

Scalar closures take ``(ev, loc, caps, src)``: the event being matched (the IR's ``e``), the
automaton's real locals, its kept (``Edge.bind``) events, and the source event of a ``modify``
(the IR's ``src``).  Numpy closures take the same four, but ``ev``/``src``/``caps[x]`` are *views*:
dicts from field name to an array over the batch (or a scalar), with the event-type code under
``"@type"``; ``loc`` maps local names to arrays.

Both backends implement the same IEEE-754 arithmetic: the ``ieee`` and ``vector`` columns of the
operator table (:data:`bpc.compiler.semantics.OPERATORS`: IEEE division, NaN-propagating min/max),
and the numpy backend computes ``exp``, ``log`` and ``**`` through the very same scalar functions, so
the two engines give bit-identical payloads.
Where a partial operation fails the lowering has put a branch to an ``expression-error`` state
before it (:func:`bpc.compiler.machine.failures`), so neither engine uses the IEEE value there; the
scalar closures also raise :class:`ExprError` themselves, for the few places without such a branch.

Name resolution of ``EvField(var=x)`` / ``IsEvent(x, ...)``: ``EVENT`` is the matched event,
``SOURCE`` the modify source; a name kept by one of the automaton's edges (``Edge.bind``) is read from ``caps``; inside a
``modify`` any other name is the source event (the IR keeps the source's binder name in ``pick``
guards).
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from functools import reduce
from typing import Any

import numpy as np

from bpc.compiler.errors import BpcError
from bpc.compiler.ir import (
    EVENT,
    SOURCE,
    EventRef,
    EvField,
    IExpr,
    IsEvent,
    IsMatch,
    Lit,
    Local,
    Match,
    Op,
    walk,
)
from bpc.compiler.semantics import OPERATORS, Operator, failure_message
from bpc.compiler.types import EnumVal

from .values import EventSpec, lit

SFn = Callable[[Any, Any, Any, Any], Any]


class RunError(BpcError):
    """An expression could not be evaluated (an unbound event name, a wrong type): an episode outcome."""


class ExprError(RunError):
    """A partial operation failed (division by zero, `log` of a number that is not positive...): the
    episode ends with outcome ``expression-error``.  The lowering puts an explicit branch to an error
    state before every such operation it can see (:func:`bpc.compiler.machine.failures`), so both
    engines end there alike; this is the scalar engine's net for the places it cannot (a block's
    guard on candidate events, a `modify`), where the batched engine hands the program to the scalar one."""


@dataclass(frozen=True)
class Scope:
    """What names mean where an expression is compiled."""

    captures: frozenset[str] = frozenset()
    locals: frozenset[str] = frozenset()
    modify: bool = False


# ---------------------------------------------------------------- scalar backend

class Where(Enum):
    """Which closure argument an event name refers to."""

    EVENT = "ev"         # the event being matched
    SOURCE = "src"       # the source event of a `modify`
    KEPT = "caps"        # an event kept by an edge (``Edge.bind``)


def _get_source(var: str, scope: Scope) -> Where:
    """Which argument an event name refers to (see the module docstring)."""
    if var == EVENT:
        return Where.EVENT
    if var == SOURCE:
        return Where.SOURCE
    if var in scope.captures:
        return Where.KEPT
    return Where.SOURCE if scope.modify else Where.KEPT


def _cap(caps: Any, var: str) -> Any:
    try:
        return caps[var]
    except KeyError:
        raise RunError(f"the event bound as `{var}` is read before it was bound") from None


def _scalar_field(e: EvField, scope: Scope) -> SFn:
    f, i, where = e.field, e.index, _get_source(e.var, scope)
    var = e.var
    if where is Where.EVENT:
        if i is None:
            return lambda ev, loc, caps, src: ev.p[f]
        return lambda ev, loc, caps, src: ev.p[f][i]
    if where is Where.SOURCE:
        if i is None:
            return lambda ev, loc, caps, src: src.p[f]
        return lambda ev, loc, caps, src: src.p[f][i]
    if i is None:
        return lambda ev, loc, caps, src: _cap(caps, var).p[f]
    return lambda ev, loc, caps, src: _cap(caps, var).p[f][i]


def _scalar_is_event(e: IsEvent, scope: Scope) -> SFn:
    m = compile_match_scalar(e.match, scope)
    where, var = _get_source(e.var, scope), e.var
    if where is Where.EVENT:
        return m
    if where is Where.SOURCE:
        return lambda ev, loc, caps, src: m(src, loc, caps, src)
    return lambda ev, loc, caps, src: var in caps and m(caps[var], loc, caps, src)


def compile_scalar(e: IExpr, scope: Scope) -> SFn:
    """A closure computing the expression for concrete events (see the module docstring)."""
    if isinstance(e, Lit):
        v = lit(e.value)
        return lambda ev, loc, caps, src: v
    if isinstance(e, EvField):
        return _scalar_field(e, scope)
    if isinstance(e, Local):
        name = e.name
        if name in scope.locals:
            return lambda ev, loc, caps, src: loc[name]
        return lambda ev, loc, caps, src: _cap(caps, name).key
    if isinstance(e, EventRef):
        var = e.var
        if var == EVENT:
            return lambda ev, loc, caps, src: ev.key
        return lambda ev, loc, caps, src: _cap(caps, var).key
    if isinstance(e, IsMatch):
        m = compile_match_scalar(e.match, scope)
        return lambda ev, loc, caps, src: ev is not None and m(ev, loc, caps, src)
    if isinstance(e, IsEvent):
        return _scalar_is_event(e, scope)
    return _scalar_op(e, scope)


def _scalar_op(e: Op, scope: Scope) -> SFn:
    """An operator: lazy logic and `if` here, every other one by the table's IEEE function."""
    o = OPERATORS.get(e.op)
    if o is None:
        raise RunError(f"the runtime does not know the operator `{e.op}`")
    if o.partial:
        return _compile_checked(e, o, scope)
    args = [compile_scalar(a, scope) for a in e.args]
    if e.op == "and":
        a0, a1 = args
        return lambda ev, loc, caps, src: bool(a0(ev, loc, caps, src)) and bool(a1(ev, loc, caps, src))
    if e.op == "or":
        a0, a1 = args
        return lambda ev, loc, caps, src: bool(a0(ev, loc, caps, src)) or bool(a1(ev, loc, caps, src))
    if e.op == "if":
        c, t, x = args
        return lambda ev, loc, caps, src: t(ev, loc, caps, src) if c(ev, loc, caps, src) else x(ev, loc, caps, src)
    fn = o.ieee
    assert fn is not None
    lo, hi = o.arity
    if len(args) < lo or (hi is not None and len(args) > hi):
        raise RunError(f"`{e.op}` takes {lo if lo == hi else f'at least {lo}'} argument(s)")
    if len(args) == 1:
        a0 = args[0]
        if fn is operator.not_:
            return lambda ev, loc, caps, src: not a0(ev, loc, caps, src)
        if fn is operator.neg:
            return lambda ev, loc, caps, src: -a0(ev, loc, caps, src)
        return lambda ev, loc, caps, src: fn(a0(ev, loc, caps, src))
    if len(args) == 2:
        a0, a1 = args
        inline = _INLINE.get(fn)
        if inline is not None:
            return inline(a0, a1)
        return lambda ev, loc, caps, src: fn(a0(ev, loc, caps, src), a1(ev, loc, caps, src))
    if len(args) == 3:
        x0, x1, x2 = args
        return lambda ev, loc, caps, src: fn(x0(ev, loc, caps, src), x1(ev, loc, caps, src), x2(ev, loc, caps, src))
    return lambda ev, loc, caps, src: fn(*(a(ev, loc, caps, src) for a in args))


#: the table's Python operators written inline (one call less per operation in the scalar engine's
#: hottest closures; `not` and `-` likewise above); keyed by the table's function, so the meaning
#: stays the table's
_INLINE: dict[Callable[..., Any], Callable[[SFn, SFn], SFn]] = {
    operator.lt: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) < a1(ev, loc, caps, src),
    operator.le: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) <= a1(ev, loc, caps, src),
    operator.gt: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) > a1(ev, loc, caps, src),
    operator.ge: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) >= a1(ev, loc, caps, src),
    operator.eq: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) == a1(ev, loc, caps, src),
    operator.ne: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) != a1(ev, loc, caps, src),
    operator.add: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) + a1(ev, loc, caps, src),
    operator.sub: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) - a1(ev, loc, caps, src),
    operator.mul: lambda a0, a1: lambda ev, loc, caps, src: a0(ev, loc, caps, src) * a1(ev, loc, caps, src),
}


def _compile_checked(e: Op, o: Operator, scope: Scope) -> SFn:
    """A partial operation of the scalar engine: its IEEE value, or :class:`ExprError` where the
    table's ``fails`` says it fails (the conditions of :func:`bpc.compiler.machine.failures`,
    evaluated on the same doubles)."""
    args = [compile_scalar(a, scope) for a in e.args]
    op, span = e.op, e.span
    fn, fails = o.ieee, o.fails
    assert fn is not None and fails is not None
    if len(args) != o.arity[0]:
        raise RunError(f"`{op}` takes {'one argument' if o.arity[0] == 1 else 'two operands'}")
    if len(args) == 1:
        a0 = args[0]

        def unary(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
            x = a0(ev, loc, caps, src)
            what = fails(x)
            if what is not None:
                raise ExprError(failure_message(what, op, span))
            return fn(x)

        return unary
    a0, a1 = args

    def binary(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
        a = a0(ev, loc, caps, src)
        b = a1(ev, loc, caps, src)
        what = fails(a, b)
        if what is not None:
            raise ExprError(failure_message(what, op, span))
        return fn(a, b)

    return binary


def compile_match_scalar(m: Match, scope: Scope) -> SFn:
    """A closure ``(ev, loc, caps, src) -> bool``: whether a concrete event is in the match."""
    name = m.event
    fixed = tuple((k, lit(v)) for k, v in m.fixed)
    guard = compile_scalar(m.guard, scope) if m.guard is not None else None
    if name is None:
        excepts = [compile_match_scalar(x, scope) for x in m.excepts]
        if not excepts and guard is None:
            return lambda ev, loc, caps, src: True
        if guard is None:
            return lambda ev, loc, caps, src: not any(x(ev, loc, caps, src) for x in excepts)
        g0 = guard
        return lambda ev, loc, caps, src: (not any(x(ev, loc, caps, src) for x in excepts)
                                           and bool(g0(ev, loc, caps, src)))
    if not fixed and guard is None:
        return lambda ev, loc, caps, src: ev.name == name
    if not fixed:
        g1 = guard
        assert g1 is not None
        return lambda ev, loc, caps, src: ev.name == name and bool(g1(ev, loc, caps, src))
    if len(fixed) == 1:
        (k, v), = fixed
        if guard is None:
            return lambda ev, loc, caps, src: ev.name == name and ev.p[k] == v
        g2 = guard
        return lambda ev, loc, caps, src: ev.name == name and ev.p[k] == v and bool(g2(ev, loc, caps, src))
    g3 = guard

    def fn(ev: Any, loc: Any, caps: Any, src: Any) -> bool:
        if ev.name != name:
            return False
        p = ev.p
        for k, v in fixed:
            if p[k] != v:
                return False
        return g3 is None or bool(g3(ev, loc, caps, src))

    return fn


def reads(e: IExpr | None, out: set[str] | None = None) -> set[str]:
    """Event names and locals an expression reads: ``"e"``, ``"src"``, ``"cap:x"``, ``"local:x"``."""
    out = set() if out is None else out
    for x in walk(e):
        if isinstance(x, EvField):
            out.add(x.var if x.var in (EVENT, SOURCE) else "cap:" + x.var)
        elif isinstance(x, Local):
            out.add("local:" + x.name)
        elif isinstance(x, EventRef):
            out.add(EVENT if x.var == EVENT else "local:" + x.var)
        elif isinstance(x, IsMatch):
            out.add(EVENT)
            match_reads(x.match, out)
        elif isinstance(x, IsEvent):
            out.add(x.var if x.var in (EVENT, SOURCE) else "cap:" + x.var)
            match_reads(x.match, out)
    return out


def match_reads(m: Match, out: set[str] | None = None) -> set[str]:
    out = set() if out is None else out
    reads(m.guard, out)
    for x in m.excepts:
        match_reads(x, out)
    return out


def event_only(m: Match) -> bool:
    """Whether a match depends on the event alone (so its result can be cached per concrete event)."""
    return match_reads(m) <= {EVENT}


# ---------------------------------------------------------------- numpy backend

VFn = Callable[[Any, Any, Any, Any], Any]


class Unsupported(BpcError):
    """A construct the batched engine does not vectorize; the runner falls back to the scalar engine."""


class Codes:
    """Enum members as small ints in the batched engine (member index in its enum)."""

    def __init__(self, specs: dict[str, EventSpec]) -> None:
        self.types = {name: s.code for name, s in specs.items()}    # event name -> type code
        self.index: dict[EnumVal, int] = {}
        for s in specs.values():
            for f in s.fields:
                for i, m in enumerate(f.members):
                    self.index[m] = i

    def code(self, v: Any) -> Any:
        if isinstance(v, EnumVal):
            if v not in self.index:
                raise Unsupported(f"enum value {v} of no event field")
            return self.index[v]
        return lit(v)


def _vec_field(e: EvField, scope: Scope) -> VFn:
    f, i, where, var = e.field, e.index, _get_source(e.var, scope), e.var
    if where is Where.EVENT:
        if i is None:
            return lambda ev, loc, caps, src: ev[f]
        return lambda ev, loc, caps, src: ev[f][..., i]
    if where is Where.SOURCE:
        if i is None:
            return lambda ev, loc, caps, src: src[f]
        return lambda ev, loc, caps, src: src[f][..., i]
    if i is None:
        return lambda ev, loc, caps, src: caps[var][f]
    return lambda ev, loc, caps, src: caps[var][f][..., i]


def compile_vec(e: IExpr, scope: Scope, codes: Codes) -> VFn:
    """The numpy twin of :func:`compile_scalar`; raises :class:`Unsupported` for what it cannot batch."""
    if isinstance(e, Lit):
        v = codes.code(e.value)
        return lambda ev, loc, caps, src: v
    if isinstance(e, EvField):
        return _vec_field(e, scope)
    if isinstance(e, Local):
        if e.name in scope.locals:
            name = e.name
            return lambda ev, loc, caps, src: loc[name]
        raise Unsupported(f"`{e.name}` used as a value")
    if isinstance(e, EventRef):
        raise Unsupported(f"`{e.var}` used as a value")
    if isinstance(e, IsMatch):
        return compile_vmatch(e.match, scope, codes)
    if isinstance(e, IsEvent):
        m = compile_vmatch(e.match, scope, codes)
        where, var = _get_source(e.var, scope), e.var
        if where is Where.EVENT:
            return m
        if where is Where.SOURCE:
            return lambda ev, loc, caps, src: m(src, loc, caps, src)
        return lambda ev, loc, caps, src: m(caps[var], loc, caps, src)
    o = OPERATORS.get(e.op)
    if o is None or o.vector is None:
        raise Unsupported(f"operator `{e.op}`")
    args = [compile_vec(a, scope, codes) for a in e.args]
    fn = o.vector()
    if len(args) == 1:
        a0 = args[0]
        return lambda ev, loc, caps, src: fn(a0(ev, loc, caps, src))
    if len(args) == 2:
        a0, a1 = args
        return lambda ev, loc, caps, src: fn(a0(ev, loc, caps, src), a1(ev, loc, caps, src))
    if len(args) == 3:
        x0, x1, x2 = args
        return lambda ev, loc, caps, src: fn(x0(ev, loc, caps, src), x1(ev, loc, caps, src), x2(ev, loc, caps, src))
    return lambda ev, loc, caps, src: fn(*(a(ev, loc, caps, src) for a in args))


def compile_vguard(e: IExpr, scope: Scope, codes: Codes) -> VFn:
    """A guard for the batched engine: the compiled stack machine (:mod:`.vm`) where it applies and
    the arrays fit, else the numpy closure."""
    from .vm import compile_guard  # here: the scalar engine never loads the stack machine (numba)

    closure = compile_vec(e, scope, codes)
    vm = compile_guard(e, codes)
    if vm is None:
        return closure

    def fn(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
        g = vm(ev, loc, caps, src)
        return closure(ev, loc, caps, src) if g is None else g

    return fn


def compile_vmatch(m: Match, scope: Scope, codes: Codes, type_code: dict[str, int] | None = None) -> VFn:
    """Numpy matcher over one *view* (an event of possibly several types per row, see ``"@type"``)."""
    if m.event is None:
        if m.guard is not None:
            raise Unsupported("a guard on `any`")
        excepts = [compile_vmatch(x, scope, codes, type_code) for x in m.excepts]
        if not excepts:
            return lambda ev, loc, caps, src: True
        return lambda ev, loc, caps, src: np.logical_not(reduce(np.logical_or, (x(ev, loc, caps, src)
                                                                                for x in excepts)))
    code = (type_code or codes.types)[m.event]
    fixed = tuple((k, codes.code(v)) for k, v in m.fixed)
    guard = compile_vguard(m.guard, scope, codes) if m.guard is not None else None

    def fn(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
        masks = getattr(ev, "masks", None)    # a record carries its per-type masks, computed once per sync
        r = masks[code] if masks is not None and code in masks else np.equal(ev["@type"], code)
        for k, v in fixed:
            r = np.logical_and(r, np.equal(ev[k], v))
        if guard is not None:
            r = np.logical_and(r, guard(ev, loc, caps, src))
        return r

    return fn
