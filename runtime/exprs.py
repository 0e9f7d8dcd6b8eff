"""IR expressions and matches compiled once into Python closures: a scalar backend and a numpy backend.

Nothing here evaluates user text: the IR tree is walked once and turned into nested closures.

Scalar closures take ``(ev, loc, caps, src)``: the event being matched (the IR's ``e``), the
automaton's real locals, its kept (``Edge.bind``) events, and the source event of a ``modify``
(the IR's ``src``).  Numpy closures take the same four, but ``ev``/``src``/``caps[x]`` are *views*:
dicts from field name to an array over the batch (or a scalar), with the event-type code under
``"@type"``; ``loc`` maps local names to arrays.

Both backends implement the same IEEE-754 arithmetic (:func:`div`, :func:`mod`, :func:`power`,
:func:`exp`, :func:`log`, NaN-propagating min/max), and the numpy backend computes ``exp``, ``log``
and ``**`` through the very same scalar functions, so the two engines give bit-identical payloads.
Where a partial operation fails the lowering has put a branch to an ``expression-error`` state
before it (:func:`bpc.compiler.machine.failures`), so neither engine uses the IEEE value there; the
scalar closures also raise :class:`ExprError` themselves, for the few places without such a branch.

Name resolution of ``EvField(var=x)`` / ``is@x``: ``e`` is the matched event, ``src`` the modify
source; a name kept by one of the automaton's edges (``Edge.bind``) is read from ``caps``; inside a
``modify`` any other name is the source event (the IR keeps the source's binder name in ``pick``
guards).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import reduce
from typing import Any

import numpy as np

from bpc.compiler.errors import BpcError
from bpc.compiler.ir import EvField, IExpr, IsMatch, Lit, Local, Match, Op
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


# ---------------------------------------------------------------- IEEE helpers shared by both backends

def div(a: Any, b: Any) -> float:
    if b == 0:
        if a == 0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return float(a / b)


def mod(a: Any, b: Any) -> Any:
    if b == 0:
        return math.nan
    return a % b


def power(a: Any, b: Any) -> Any:
    try:
        r = a ** b
    except ZeroDivisionError:
        return math.inf
    except OverflowError:
        return math.inf
    if isinstance(r, complex):
        return math.nan
    return r


def exp(x: Any) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def log(x: Any) -> float:
    if x != x:
        return math.nan
    if x > 0:
        return math.log(x)
    return -math.inf if x == 0 else math.nan


def smin(*xs: Any) -> Any:
    r = xs[0]
    if r != r:
        return r
    for x in xs[1:]:
        if x != x:
            return x
        if x < r:
            r = x
    return r


def smax(*xs: Any) -> Any:
    r = xs[0]
    if r != r:
        return r
    for x in xs[1:]:
        if x != x:
            return x
        if x > r:
            r = x
    return r


_BIN: dict[str, Callable[[Any, Any], Any]] = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b, "/": div, "%": mod,
    "**": power, "<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b, "==": lambda a, b: a == b, "!=": lambda a, b: a != b,
}


# ---------------------------------------------------------------- scalar backend

def _get_source(var: str, scope: Scope) -> str:
    """Which argument an event name refers to: "e", "src" or "cap"."""
    if var == "e":
        return "e"
    if var == "src":
        return "src"
    if var in scope.captures:
        return "cap"
    return "src" if scope.modify else "cap"


def _cap(caps: Any, var: str) -> Any:
    try:
        return caps[var]
    except KeyError:
        raise RunError(f"the event bound as `{var}` is read before it was bound") from None


def compile_scalar(e: IExpr, scope: Scope) -> SFn:
    """A closure computing the expression for concrete events (see the module docstring)."""
    if isinstance(e, Lit):
        v = lit(e.value)
        return lambda ev, loc, caps, src: v
    if isinstance(e, EvField):
        f, i, where = e.field, e.index, _get_source(e.var, scope)
        var = e.var
        if where == "e":
            if i is None:
                return lambda ev, loc, caps, src: ev.p[f]
            return lambda ev, loc, caps, src: ev.p[f][i]
        if where == "src":
            if i is None:
                return lambda ev, loc, caps, src: src.p[f]
            return lambda ev, loc, caps, src: src.p[f][i]
        if i is None:
            return lambda ev, loc, caps, src: _cap(caps, var).p[f]
        return lambda ev, loc, caps, src: _cap(caps, var).p[f][i]
    if isinstance(e, Local):
        name = e.name
        if name in scope.locals:
            return lambda ev, loc, caps, src: loc[name]
        if name == "@e":
            return lambda ev, loc, caps, src: ev.key
        return lambda ev, loc, caps, src: _cap(caps, name).key
    if isinstance(e, IsMatch):
        m = compile_match_scalar(e.match, scope)
        return lambda ev, loc, caps, src: ev is not None and m(ev, loc, caps, src)
    op = e.op
    if op in _CHECKED:
        return _compile_checked(e, scope)
    if op.startswith("is@"):
        inner = e.args[0]
        assert isinstance(inner, IsMatch)
        m = compile_match_scalar(inner.match, scope)
        where = _get_source(op[3:], scope)
        var = op[3:]
        if where == "e":
            return lambda ev, loc, caps, src: m(ev, loc, caps, src)
        if where == "src":
            return lambda ev, loc, caps, src: m(src, loc, caps, src)
        return lambda ev, loc, caps, src: var in caps and m(caps[var], loc, caps, src)
    args = [compile_scalar(a, scope) for a in e.args]
    if op == "not":
        a0 = args[0]
        return lambda ev, loc, caps, src: not a0(ev, loc, caps, src)
    if op == "neg":
        a0 = args[0]
        return lambda ev, loc, caps, src: -a0(ev, loc, caps, src)
    if op == "and":
        a0, a1 = args
        return lambda ev, loc, caps, src: bool(a0(ev, loc, caps, src)) and bool(a1(ev, loc, caps, src))
    if op == "or":
        a0, a1 = args
        return lambda ev, loc, caps, src: bool(a0(ev, loc, caps, src)) or bool(a1(ev, loc, caps, src))
    if op == "if":
        c, t, o = args
        return lambda ev, loc, caps, src: t(ev, loc, caps, src) if c(ev, loc, caps, src) else o(ev, loc, caps, src)
    if op == "len":
        a0 = args[0]
        return lambda ev, loc, caps, src: len(a0(ev, loc, caps, src))
    if op in ("min", "max"):
        fn = smin if op == "min" else smax
        if len(args) == 3:
            x, y, z = args
            return lambda ev, loc, caps, src: fn(x(ev, loc, caps, src), y(ev, loc, caps, src), z(ev, loc, caps, src))
        return lambda ev, loc, caps, src: fn(*(a(ev, loc, caps, src) for a in args))
    if op == "abs":
        a0 = args[0]
        return lambda ev, loc, caps, src: abs(a0(ev, loc, caps, src))
    if op == "clip":
        x, lo, hi = args
        return lambda ev, loc, caps, src: smin(smax(x(ev, loc, caps, src), lo(ev, loc, caps, src)),
                                               hi(ev, loc, caps, src))
    fn2 = _BIN.get(op)
    if fn2 is None or len(args) != 2:
        raise RunError(f"the runtime does not know the operator `{op}`")
    a0, a1 = args
    if op == "<":
        return lambda ev, loc, caps, src: a0(ev, loc, caps, src) < a1(ev, loc, caps, src)
    if op == "<=":
        return lambda ev, loc, caps, src: a0(ev, loc, caps, src) <= a1(ev, loc, caps, src)
    if op == ">":
        return lambda ev, loc, caps, src: a0(ev, loc, caps, src) > a1(ev, loc, caps, src)
    if op == ">=":
        return lambda ev, loc, caps, src: a0(ev, loc, caps, src) >= a1(ev, loc, caps, src)
    if op == "==":
        return lambda ev, loc, caps, src: a0(ev, loc, caps, src) == a1(ev, loc, caps, src)
    return lambda ev, loc, caps, src: fn2(a0(ev, loc, caps, src), a1(ev, loc, caps, src))


_CHECKED = ("/", "%", "**", "exp", "log")


def _compile_checked(e: Op, scope: Scope) -> SFn:
    """A partial operation of the scalar engine: its IEEE value, or :class:`ExprError` where it fails
    (the conditions of :func:`bpc.compiler.machine.failures`, evaluated on the same doubles)."""
    from bpc.compiler.machine import EXP_LIMIT, EXP_LIMIT_TEXT, failure_message

    args = [compile_scalar(a, scope) for a in e.args]
    op, span = e.op, e.span

    def fail(what: str) -> ExprError:
        return ExprError(failure_message(what, op, span))

    if op in ("exp", "log"):
        if len(args) != 1:
            raise RunError(f"`{op}` takes one argument")
        a0 = args[0]
        if op == "exp":
            limit = float(EXP_LIMIT)

            def fexp(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
                x = a0(ev, loc, caps, src)
                if x > limit:
                    raise fail(f"`exp` of a number above {EXP_LIMIT_TEXT} (the result overflows)")
                return exp(x)

            return fexp

        def flog(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
            x = a0(ev, loc, caps, src)
            if x <= 0:
                raise fail("`log` of a number that is not positive")
            return log(x)

        return flog
    if len(args) != 2:
        raise RunError(f"`{op}` takes two operands")
    a0, a1 = args
    if op in ("/", "%"):
        what = "division by zero" if op == "/" else "modulo by zero"
        fn = div if op == "/" else mod

        def fdiv(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
            a = a0(ev, loc, caps, src)
            b = a1(ev, loc, caps, src)
            if b == 0:
                raise fail(what)
            return fn(a, b)

        return fdiv

    def fpow(ev: Any, loc: Any, caps: Any, src: Any) -> Any:
        a = a0(ev, loc, caps, src)
        b = a1(ev, loc, caps, src)
        if a == 0 and b < 0:
            raise fail("zero to a negative power")
        if a < 0 and b % 1 != 0:
            raise fail("a negative number to a power that is not an integer")
        return power(a, b)

    return fpow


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
    if e is None or isinstance(e, Lit):
        return out
    if isinstance(e, EvField):
        out.add(e.var if e.var in ("e", "src") else "cap:" + e.var)
    elif isinstance(e, Local):
        out.add("e" if e.name == "@e" else "local:" + e.name)
    elif isinstance(e, IsMatch):
        out.add("e")
        match_reads(e.match, out)
    else:
        if e.op.startswith("is@"):
            v = e.op[3:]
            out.add(v if v in ("e", "src") else "cap:" + v)
            inner = e.args[0]
            if isinstance(inner, IsMatch):
                match_reads(inner.match, out)
            return out
        for a in e.args:
            reads(a, out)
    return out


def match_reads(m: Match, out: set[str] | None = None) -> set[str]:
    out = set() if out is None else out
    reads(m.guard, out)
    for x in m.excepts:
        match_reads(x, out)
    return out


def event_only(m: Match) -> bool:
    """Whether a match depends on the event alone (so its result can be cached per concrete event)."""
    return match_reads(m) <= {"e"}


# ---------------------------------------------------------------- numpy backend

VFn = Callable[[Any, Any, Any, Any], Any]


class Unsupported(BpcError):
    """A construct the batched engine does not vectorize; the runner falls back to the scalar engine."""


_VPOW = np.frompyfunc(power, 2, 1)
_VEXP = np.frompyfunc(exp, 1, 1)
_VLOG = np.frompyfunc(log, 1, 1)


def _vfloat(x: Any) -> Any:
    """frompyfunc gives object arrays; bring them back to float64."""
    if isinstance(x, np.ndarray):
        return x.astype(np.float64)
    return float(x)


def vdiv(a: Any, b: Any) -> Any:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.true_divide(a, b)


def vmod(a: Any, b: Any) -> Any:
    with np.errstate(divide="ignore", invalid="ignore"):
        bz = np.equal(b, 0)
        r = np.mod(a, np.where(bz, 1, b))
        return np.where(bz, np.nan, r) if np.any(bz) else r


def vmin(*xs: Any) -> Any:
    return reduce(np.minimum, xs)


def vmax(*xs: Any) -> Any:
    return reduce(np.maximum, xs)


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


def compile_vec(e: IExpr, scope: Scope, codes: Codes) -> VFn:
    """The numpy twin of :func:`compile_scalar`; raises :class:`Unsupported` for what it cannot batch."""
    if isinstance(e, Lit):
        v = codes.code(e.value)
        return lambda ev, loc, caps, src: v
    if isinstance(e, EvField):
        f, i, where, var = e.field, e.index, _get_source(e.var, scope), e.var
        if where == "e":
            if i is None:
                return lambda ev, loc, caps, src: ev[f]
            return lambda ev, loc, caps, src: ev[f][..., i]
        if where == "src":
            if i is None:
                return lambda ev, loc, caps, src: src[f]
            return lambda ev, loc, caps, src: src[f][..., i]
        if i is None:
            return lambda ev, loc, caps, src: caps[var][f]
        return lambda ev, loc, caps, src: caps[var][f][..., i]
    if isinstance(e, Local):
        if e.name in scope.locals:
            name = e.name
            return lambda ev, loc, caps, src: loc[name]
        raise Unsupported(f"`{e.name}` used as a value")
    if isinstance(e, IsMatch):
        return compile_vmatch(e.match, scope, codes)
    op = e.op
    if op.startswith("is@"):
        inner = e.args[0]
        assert isinstance(inner, IsMatch)
        m = compile_vmatch(inner.match, scope, codes)
        where, var = _get_source(op[3:], scope), op[3:]
        if where == "e":
            return m
        if where == "src":
            return lambda ev, loc, caps, src: m(src, loc, caps, src)
        return lambda ev, loc, caps, src: m(caps[var], loc, caps, src)
    args = [compile_vec(a, scope, codes) for a in e.args]
    if op == "not":
        a0 = args[0]
        return lambda ev, loc, caps, src: np.logical_not(a0(ev, loc, caps, src))
    if op == "neg":
        a0 = args[0]
        return lambda ev, loc, caps, src: np.negative(a0(ev, loc, caps, src))
    if op in ("and", "or"):
        fn = np.logical_and if op == "and" else np.logical_or
        a0, a1 = args
        return lambda ev, loc, caps, src: fn(a0(ev, loc, caps, src), a1(ev, loc, caps, src))
    if op == "if":
        c, t, o = args
        return lambda ev, loc, caps, src: np.where(c(ev, loc, caps, src), t(ev, loc, caps, src),
                                                   o(ev, loc, caps, src))
    if op == "len":            # the size of a vector field: its last axis, whatever the batch
        a0 = args[0]
        return lambda ev, loc, caps, src: np.shape(a0(ev, loc, caps, src))[-1]
    if op in ("min", "max"):
        fnm = vmin if op == "min" else vmax
        return lambda ev, loc, caps, src: fnm(*(a(ev, loc, caps, src) for a in args))
    if op == "abs":
        a0 = args[0]
        return lambda ev, loc, caps, src: np.abs(a0(ev, loc, caps, src))
    if op == "clip":
        x, lo, hi = args
        return lambda ev, loc, caps, src: np.minimum(np.maximum(x(ev, loc, caps, src), lo(ev, loc, caps, src)),
                                                     hi(ev, loc, caps, src))
    if op == "exp":
        a0 = args[0]
        return lambda ev, loc, caps, src: _vfloat(_VEXP(a0(ev, loc, caps, src)))
    if op == "log":
        a0 = args[0]
        return lambda ev, loc, caps, src: _vfloat(_VLOG(a0(ev, loc, caps, src)))
    a0, a1 = args
    if op == "**":
        return lambda ev, loc, caps, src: _vfloat(_VPOW(a0(ev, loc, caps, src), a1(ev, loc, caps, src)))
    if op == "/":
        return lambda ev, loc, caps, src: vdiv(a0(ev, loc, caps, src), a1(ev, loc, caps, src))
    if op == "%":
        return lambda ev, loc, caps, src: vmod(a0(ev, loc, caps, src), a1(ev, loc, caps, src))
    ufunc = {"+": np.add, "-": np.subtract, "*": np.multiply, "<": np.less, "<=": np.less_equal,
             ">": np.greater, ">=": np.greater_equal, "==": np.equal, "!=": np.not_equal}.get(op)
    if ufunc is None:
        raise Unsupported(f"operator `{op}`")
    u = ufunc
    return lambda ev, loc, caps, src: u(a0(ev, loc, caps, src), a1(ev, loc, caps, src))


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
