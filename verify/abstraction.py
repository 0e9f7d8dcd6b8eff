"""Predicate abstraction: the IR's events -> a finite alphabet of abstract events -> numeric tables.

A family event (all fields finite) gives one abstract event per value combination.  A data-carrying
event gives one per combination of its finite fields times each feasible cube of the predicates the
program states over its real fields (z3, see cubes.py).  Every pattern, guard, request and `modify`
then becomes an exact set of abstract event ids, because the cubes partition the payload space.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..compiler.budget import Budget, Exhausted, memory_error
from ..compiler.diagnostics import Span
from ..compiler.errors import BpcError
from ..compiler.ir import (
    EVENT,
    SOURCE,
    AState,
    Automaton,
    AutomatonKind,
    Branch,
    ErrorKind,
    EventRef,
    EvField,
    IExpr,
    IsEvent,
    IsMatch,
    Lit,
    Local,
    Match,
    Op,
    Program,
    Replacement,
    ReplacementKind,
    Request,
    Require,
    Select,
    Strategy,
    evaluate,
    map_children,
    walk,
)
from ..compiler.lazy import lazy_module, when_loaded
from ..compiler.program import EventInfo
from ..compiler.semantics import OPERATORS, Role, apply_binop
from ..compiler.types import (
    BoolT,
    EnumVal,
    IntT,
    RealT,
    Value,
    VecT,
    domain,
    domain_size,
    is_finite,
    is_wide,
    show,
)
from .cubes import Cube, CubeSet, TooManyCubes, enumerate_cubes, feasible_combinations, simplex
from .tables import ModifierTable, ProductTables, ThreadTable, bitset, words

if TYPE_CHECKING:
    import z3
else:
    z3 = lazy_module("z3")          # imported by the first program with payloads to abstract

COMPARE = tuple(k for k, o in OPERATORS.items() if o.role == Role.COMPARE)   # "<", "<=", ..., "!="

# Abstract events per event type when the budget sets no bound (``--max-classes``).  Why 4096: the
# explorer's tables hold one column per abstract event, and z3 finds cubes at roughly 1 ms each, so
# 4096 classes are a few seconds of enumeration and a few MB of tables; 2^20 would be neither.
DEFAULT_MAX_CLASSES = 4096

# A compound guard (`a or b or ...`) whose comparisons occur nowhere else is one predicate, not one
# per comparison, once it has more than this many comparisons.  Exact either way (every guard is still
# a Boolean combination of the predicates); why the bound: below it the split keeps today's classes
# and their readable labels, above it the split costs up to 2^n classes (50 disjuncts: 2^50).
COMPOUND_LEAVES = 6


@dataclass(frozen=True)
class AbstractEvent:
    id: int
    event: str
    finite: tuple[tuple[str, Value], ...]      # values of the finite fields
    cube: int                                  # cube index (-1 for families)
    label: str
    witness: dict[str, object]                 # a concrete payload in this class
    unknown: bool = False                      # feasibility or witness rests on a z3 `unknown`, an
                                               # abstracted function or a witness that left its class


@dataclass
class EventAbstraction:
    info: EventInfo
    variables: dict[str, z3.ArithRef]          # "lidar[3]" -> z3 const
    atoms: list[IExpr]                         # predicates over real fields, in cube order
    cubes: CubeSet | None
    ids: list[int] = field(default_factory=list)
    facts: list[z3.BoolRef] = field(default_factory=list)   # sound facts on abstracted applications
    abstracted: bool = False                   # some predicate uses exp/log/... through facts only
    groups: list[list[int]] = field(default_factory=list)   # atom indices that share variables
    app_vars: list[z3.ArithRef] = field(default_factory=list)  # the fresh reals of abstracted applications
    index: dict[IExpr, int] = field(default_factory=dict)    # atom -> its position (why: O(1) lookups)


@dataclass
class Abstraction:
    program: Program
    events: list[AbstractEvent]
    per_event: dict[str, EventAbstraction]
    tables: ProductTables
    automata: tuple[Automaton, ...]            # aligned with tables.threads
    modifiers: tuple[Automaton, ...]           # aligned with tables.modifiers
    state_of: list[list[AState]]               # per thread: the IR state of each table state
    imprecise: list[str]
    possibly_spurious: bool
    witness_problems: list[str] = field(default_factory=list)   # classes whose witness failed its own class

    def counts(self) -> dict[str, int]:
        return {n: len(a.ids) for n, a in self.per_event.items()}


# ---------------------------------------------------------------- z3 translation

class _NoZ3(BpcError):
    """This term has no z3 form (caught by the callers, which fall back or say undecided)."""


def _symbolic(t: object) -> bool:
    """Whether a field type is abstracted by predicates (reals, vectors, wide ints), not enumerated."""
    return isinstance(t, RealT | VecT) or (isinstance(t, IntT) and (t.lo is None or is_wide(t)))


def _enumerated(t: object) -> bool:
    """Whether a field's values are enumerated (one abstract event per value)."""
    return is_finite(t) and not is_wide(t)


def _real_leaves(e: IExpr, info: EventInfo) -> bool:
    """Whether an expression reads a symbolic (real, vector or wide int) field of the matched event."""
    return any(isinstance(x, EvField) and (f := info.field(x.field)) is not None and _symbolic(f.type)
               for x in walk(e))


def _has_local(e: IExpr) -> bool:
    """Whether an expression reads a local or a whole event (neither is a field of the class)."""
    return any(isinstance(x, Local | EventRef) for x in walk(e))


def _has_match(e: IExpr) -> bool:
    return any(isinstance(x, IsMatch | IsEvent) for x in walk(e))


def _reads_source(e: IExpr) -> bool:
    """Whether an expression reads the modified event of a `modify` (a `pick` guard such as
    ``b.score > a.score``): such a guard relates two events, so it is no predicate of either's class."""
    return any(isinstance(x, EvField) and x.var == SOURCE for x in walk(e))


def to_z3(e: IExpr, vars_: dict[str, z3.ArithRef], fixed: dict[str, Value] | None = None,
          ctx: _Z3Ctx | None = None) -> z3.ExprRef:
    """z3 term of an expression over one event's fields (``vars_`` keyed `field` / `field[k]`)."""
    def resolve(f: EvField) -> z3.ExprRef:
        key = f.field + (f"[{f.index}]" if f.index is not None else "")
        if key in vars_:
            return vars_[key]
        if fixed is not None and f.field in fixed:
            return _lit_z3(fixed[f.field])
        raise _NoZ3(key)
    return to_z3_with(e, resolve, ctx)


def _lit_z3(v: Value) -> z3.ExprRef:
    if isinstance(v, bool):
        return z3.BoolVal(v)
    if isinstance(v, int):
        return z3.IntVal(v)
    if isinstance(v, Fraction):
        f = Fraction(v)
        return z3.RealVal(f"{f.numerator}/{f.denominator}")
    raise _NoZ3(str(v))


def _real(t: z3.ExprRef) -> z3.ExprRef:
    """A term as a real (an Int term divided by `/` must not be integer division)."""
    return z3.ToReal(t) if z3.is_int(t) else t


# Exponents up to this are multiplied out for z3 (exact); beyond, `x ** n` is abstracted.
_MAX_POWER = 16
_ABSTRACTED = ("exp", "log", "**", "%")


@dataclass
class _App:
    op: str                 # "exp" | "log" | "**" | "%"
    arg: IExpr | None       # the argument whose value pins a monotone application (None: opaque)
    term: z3.ExprRef        # its z3 term
    var: z3.ArithRef        # the fresh real standing for the application
    family: object = None   # applications of one monotone function share a family (("**", c) per c)
    incr: bool = True       # increasing (else decreasing) on its domain
    fn: Callable[[Fraction], Fraction | None] | None = None   # the run-time function, None where it fails

    def dom(self, t: z3.ExprRef) -> z3.BoolRef:
        """Where the run-time function is defined and monotone (exp: everywhere; log: t > 0;
        x ** c: t >= 0 for c > 0, t > 0 for c < 0)."""
        if self.op == "exp":
            return z3.BoolVal(True)
        if self.op == "log" or (self.op == "**" and not self.incr):
            return t > 0
        return t >= 0

    def inside(self, x: Fraction) -> bool:
        if self.op == "exp":
            return True
        return x > 0 if self.op == "log" or not self.incr else x >= 0

    def exact_at(self, x: Fraction) -> bool:
        """Whether the run-time double at `x` is the exact value, so a bound there needs no slack:
        exp(0) = 1, log(1) = 0, 0 ** c = 0 (c > 0) and 1 ** c = 1 (why: without this, `log(v) > 0`
        over `v <= 1` keeps a sliver of width 2^-80 that no payload inhabits)."""
        if self.op == "exp":
            return x == 0
        if self.op == "log":
            return x == 1
        return x == 1 or (x == 0 and self.incr)


def _monotone_spec(op: str, args: tuple[IExpr, ...]) -> tuple[object, bool, Callable[[Fraction], Fraction | None]] | None:
    """(family, increasing, run-time function) of a monotone application, None for an opaque one."""
    if op in ("exp", "log"):
        return op, True, lambda x: _runtime(op, (Lit(x),))
    if op == "**" and isinstance(args[1], Lit) and not isinstance(args[1].value, bool) \
            and isinstance(args[1].value, int | Fraction) and args[1].value != 0:
        c = args[1].value
        return ("**", Fraction(c)), c > 0, lambda x: _runtime("**", (Lit(x), Lit(c)))
    return None


class _Z3Ctx:
    """Translation state: applications outside z3's fragment become fresh reals with sound facts.

    A monotone function -- ``exp``, ``log`` and ``x ** c`` for a constant ``c`` that is not a small
    integer -- gets the range of the run-time function (``compiler.semantics.apply_call`` /
    ``apply_binop``, e.g. ``Fraction(math.exp(float(t)))``) over its argument's bounds, widened by
    one part in 2^40, and monotonicity between applications of the same function, each only where
    the run-time function is defined; other powers and ``%`` by a non-constant are uninterpreted.
    Everything that rests on them is checked afterwards on concrete witnesses (``_Alphabet._verify``).
    """

    def __init__(self, prefix: str, bounds: Callable[[IExpr], tuple[Fraction | None, Fraction | None]] | None = None):
        self.prefix = prefix
        self.bounds = bounds
        self.apps: dict[tuple[str, object], _App] = {}
        self.facts: list[z3.BoolRef] = []

    def apply(self, op: str, args: tuple[IExpr, ...], terms: list[z3.ExprRef]) -> z3.ExprRef:
        key = (op, args)
        hit = self.apps.get(key)
        if hit is not None:
            return hit.var
        var = z3.Real(f"{self.prefix}{op}#{len(self.apps)}")
        spec = _monotone_spec(op, args)
        if spec is None:
            app = _App(op, None, terms[0], var)
        else:
            family, incr, fn = spec
            app = _App(op, args[0], terms[0], var, family, incr, fn)
            lo, hi = self.bounds(args[0]) if self.bounds is not None else (None, None)
            self.facts.extend(_range_facts(app, lo, hi))
            for other in self.apps.values():
                if other.family == family:
                    self.facts.extend(_monotone(app, other))
        self.apps[key] = app
        return var

    def refine(self, payload_value: Callable[[IExpr], Value | None]) -> list[z3.BoolRef]:
        """Facts at the concrete argument values of a candidate witness (why: a monotone function is
        pinned between such points, so the next model's value of it is closer to the real one)."""
        out: list[z3.BoolRef] = []
        for app in self.apps.values():
            if app.arg is None or app.fn is None:
                continue
            t0 = payload_value(app.arg)
            if t0 is None or isinstance(t0, bool) or not isinstance(t0, int | Fraction) or not app.inside(Fraction(t0)):
                continue
            v0 = app.fn(Fraction(t0))
            if v0 is None:
                continue
            t, c = _real(app.term), _lit_z3(Fraction(t0))
            d = app.dom(t)
            exact = app.exact_at(Fraction(t0))
            lo, hi = _lit_z3(v0 if exact else _down(v0)), _lit_z3(v0 if exact else _up(v0))
            if app.incr:
                out += [z3.Implies(z3.And(d, t >= c), app.var >= lo), z3.Implies(z3.And(d, t <= c), app.var <= hi)]
            else:
                out += [z3.Implies(z3.And(d, t >= c), app.var <= hi), z3.Implies(z3.And(d, t <= c), app.var >= lo)]
        return out


_SLACK = Fraction(1, 2 ** 40)


def _down(v: Fraction) -> Fraction:
    return v - abs(v) * _SLACK - _SLACK * _SLACK


def _up(v: Fraction) -> Fraction:
    return v + abs(v) * _SLACK + _SLACK * _SLACK


def _runtime(op: str, args: tuple[IExpr, ...] | Fraction | None) -> Fraction | None:
    """The run-time value of an application on the shared evaluator, None where it raises."""
    if args is None:
        return None
    if isinstance(args, Fraction):
        args = (Lit(args),)
    try:
        v = evaluate(Op(op, args), None, lambda n: 0)
    except Exception:  # out of range at run time (overflow, log of 0, a complex power): no fact
        return None
    return None if isinstance(v, bool) or not isinstance(v, int | Fraction) else Fraction(v)


def _range_facts(app: _App, lo: Fraction | None, hi: Fraction | None) -> list[z3.BoolRef]:
    """Bounds of the application for its argument in [lo, hi], rounded outward: a monotone function's
    values at the ends bound it (where the run-time function is defined there)."""
    assert app.fn is not None
    t = _real(app.term)
    d = app.dom(t)
    out: list[z3.BoolRef] = []
    if app.op == "exp":
        out.append(app.var >= 0)  # exp underflows to 0 at run time, never below
    for end, is_lo in ((lo, True), (hi, False)):
        if end is None or not app.inside(end):
            continue
        v = app.fn(end)
        if v is None:
            continue
        exact = app.exact_at(end)
        if is_lo == app.incr:   # increasing from lo / decreasing to hi: a lower bound
            out.append(z3.Implies(d, app.var >= _lit_z3(v if exact else _down(v))))
        else:
            out.append(z3.Implies(d, app.var <= _lit_z3(v if exact else _up(v))))
    return out


def _monotone(a: _App, b: _App) -> list[z3.BoolRef]:
    """``s <= t`` implies ``f(s) <= f(t)`` (or ``>=`` when decreasing), both orders, on the domain."""
    s, t = _real(a.term), _real(b.term)
    both = z3.And(a.dom(s), b.dom(t))
    if a.incr:
        return [z3.Implies(z3.And(both, s <= t), a.var <= b.var), z3.Implies(z3.And(both, t <= s), b.var <= a.var)]
    return [z3.Implies(z3.And(both, s <= t), a.var >= b.var), z3.Implies(z3.And(both, t <= s), b.var >= a.var)]


def _power(base: z3.ExprRef, n: int) -> z3.ExprRef:
    out = base
    for _ in range(n - 1):
        out = out * base
    return out


def to_z3_with(e: IExpr, resolve: Callable[[EvField], z3.ExprRef], ctx: _Z3Ctx | None = None) -> z3.ExprRef:
    """z3 term of an expression; ``resolve`` gives the term of each event field it reads.

    ``x ** n`` with a small integer constant ``n`` is multiplication (exact); ``exp``, ``log``, other
    powers and ``%`` by a non-constant go through ``ctx`` (fresh reals with facts), or raise
    :class:`_NoZ3` without one.
    """
    if isinstance(e, Lit):
        return _lit_z3(e.value)
    if isinstance(e, EvField):
        return resolve(e)
    if isinstance(e, Op):
        a = [to_z3_with(x, resolve, ctx) for x in e.args]
        op = e.op
        if op == "/":
            return _real(a[0]) / _real(a[1])
        if op == "**":
            y = e.args[1]
            if isinstance(y, Lit) and isinstance(y.value, int) and not isinstance(y.value, bool) \
                    and abs(y.value) <= _MAX_POWER:
                if y.value == 0:
                    return z3.IntVal(1) if z3.is_int(a[0]) else z3.RealVal(1)
                p = _power(a[0], abs(y.value))
                return p if y.value > 0 else z3.RealVal(1) / _real(p)
        if op == "%":
            y = e.args[1]
            if isinstance(y, Lit) and not isinstance(y.value, bool) and isinstance(y.value, int | Fraction) \
                    and y.value != 0:
                x, d = _real(a[0]), _real(a[1])
                return x - d * z3.ToReal(z3.ToInt(x / d))
        if op in _ABSTRACTED:
            if ctx is None:
                raise _NoZ3(str(e))
            return ctx.apply(op, e.args, a)
        if op in COMPARE and z3.is_arith(a[0]) and z3.is_arith(a[1]) and z3.is_int(a[0]) != z3.is_int(a[1]):
            a = [_real(a[0]), _real(a[1])]
        o = OPERATORS.get(op)
        if o is not None and o.z3 is not None:      # the table's z3 column: +, -, *, neg, comparisons, logic...
            return o.z3(*a)
    raise _NoZ3(str(e))


def _interval(e: IExpr, box: dict[str, tuple[Fraction | None, Fraction | None]]
              ) -> tuple[Fraction | None, Fraction | None]:
    """Bounds of an expression over the fields' declared ranges (interval arithmetic; None = unbounded).

    Why: the range facts of ``exp(t)`` need ``t``'s range; outward bounds are enough for soundness.
    """
    if isinstance(e, Lit):
        if isinstance(e.value, bool) or not isinstance(e.value, int | Fraction):
            return None, None
        return Fraction(e.value), Fraction(e.value)
    if isinstance(e, EvField):
        return box.get(e.field + (f"[{e.index}]" if e.index is not None else ""), (None, None))
    if not isinstance(e, Op):
        return None, None
    iv = [_interval(x, box) for x in e.args]
    op = e.op
    if op == "neg":
        lo, hi = iv[0]
        return (None if hi is None else -hi), (None if lo is None else -lo)
    if op in ("+", "-"):
        (al, ah), (bl, bh) = iv
        if op == "-":
            bl, bh = (None if bh is None else -bh), (None if bl is None else -bl)
        return (None if al is None or bl is None else al + bl), (None if ah is None or bh is None else ah + bh)
    if op == "*" or (op == "/" and iv[1][0] is not None and iv[1][0] > 0) \
            or (op == "/" and iv[1][1] is not None and iv[1][1] < 0):
        (al, ah), (bl, bh) = iv
        if None in (al, ah, bl, bh):
            return None, None
        assert al is not None and ah is not None and bl is not None and bh is not None
        if op == "/":
            bl, bh = 1 / bh, 1 / bl
        ps = [al * bl, al * bh, ah * bl, ah * bh]
        return min(ps), max(ps)
    if op in ("min", "max"):
        los = [x[0] for x in iv]
        his = [x[1] for x in iv]
        flo = [x for x in los if x is not None]
        fhi = [x for x in his if x is not None]
        if op == "min":
            return (None if len(flo) < len(los) else min(flo)), (min(fhi) if fhi else None)
        return (max(flo) if flo else None), (None if len(fhi) < len(his) else max(fhi))
    if op in ("exp", "log"):
        lo, hi = iv[0]
        vlo = _runtime(op, lo) if lo is not None and (op == "exp" or lo > 0) else None
        vhi = _runtime(op, hi) if hi is not None and (op == "exp" or hi > 0) else None
        if vlo is None and op == "exp":
            vlo = Fraction(0)
        return (None if vlo is None else _down(vlo)), (None if vhi is None else _up(vhi))
    return None, None


def _atoms(e: IExpr | None, info: EventInfo, out: list[IExpr]) -> None:
    """Collect the maximal non-boolean subexpressions over real fields (the predicates)."""
    if e is None:
        return
    if isinstance(e, Op) and e.op in ("and", "or", "not", "if") and not (e.op == "if" and not _is_bool(e)):
        for a in e.args:
            _atoms(a, info, out)
        return
    if isinstance(e, Op) and e.op in COMPARE and _real_leaves(e, info) and not _has_local(e) \
            and not _reads_source(e) and e not in out:
        out.append(e)


def _is_bool(e: Op) -> bool:
    return e.op == "if" and isinstance(e.args[1], Op) and e.args[1].op in COMPARE + ("and", "or", "not")


# ---------------------------------------------------------------- collecting predicates

def _all_matches(p: Program) -> Iterable[Match]:
    for a in p.automata + p.modifiers:
        for s in a.states:
            yield from s.blocks
            for e in s.edges:
                yield e.match
            for m in s.modifies:
                yield from m.matches
                r: Replacement | None = m.replacement
                while r is not None:
                    yield from r.pick
                    r = r.orelse


def _expand(m: Match) -> Iterable[Match]:
    yield m
    for x in m.excepts:
        yield from _expand(x)
    if m.guard is not None:
        yield from _guard_matches(m.guard)


def _guard_matches(e: IExpr) -> Iterable[Match]:
    for x in walk(e):
        if isinstance(x, IsMatch | IsEvent):
            yield from _expand(x.match)


def _all_requests(p: Program) -> Iterable[Request]:
    for a in p.automata + p.modifiers:
        for s in a.states:
            yield from s.requests
            for m in s.modifies:
                r: Replacement | None = m.replacement
                while r is not None:
                    if r.request is not None:
                        yield r.request
                    r = r.orelse


def _real_fields(info: EventInfo) -> list[tuple[str, z3.ArithRef]]:
    """The z3 variables of an event's symbolic fields: reals, vector elements, wide or unbounded ints."""
    out: list[tuple[str, z3.ArithRef]] = []
    for f in info.fields:
        if isinstance(f.type, RealT):
            out.append((f.name, z3.Real(f"{info.name}.{f.name}")))
        elif isinstance(f.type, VecT):
            out.extend((f"{f.name}[{k}]", z3.Real(f"{info.name}.{f.name}[{k}]")) for k in range(f.type.size))
        elif isinstance(f.type, IntT) and _symbolic(f.type):
            out.append((f.name, z3.Int(f"{info.name}.{f.name}")))
    return out


def _fold_len(e: IExpr, info: EventInfo) -> IExpr:
    """``len(o.lidar)`` as the vector's declared size (a constant z3 can use)."""
    if isinstance(e, Op):
        if e.op == "len" and len(e.args) == 1 and isinstance(e.args[0], EvField):
            f = info.field(e.args[0].field)
            if f is not None and isinstance(f.type, VecT):
                return Lit(f.type.size)
        return map_children(e, lambda a: _fold_len(a, info))
    return e


def _box(info: EventInfo) -> dict[str, tuple[Fraction | None, Fraction | None]]:
    """Each symbolic field's declared bounds (`lidar[3]` -> (0, 1))."""
    out: dict[str, tuple[Fraction | None, Fraction | None]] = {}
    for f in info.fields:
        t = f.type
        if isinstance(t, RealT | IntT) and _symbolic(t):
            out[f.name] = (None if t.lo is None else Fraction(t.lo), None if t.hi is None else Fraction(t.hi))
        elif isinstance(t, VecT):
            for k in range(t.size):
                out[f"{f.name}[{k}]"] = (t.lo, t.hi)
    return out


def _domain(info: EventInfo, vars_: dict[str, z3.ArithRef]) -> list[z3.BoolRef]:
    out: list[z3.BoolRef] = []
    for k, (lo, hi) in _box(info).items():
        v = vars_[k]
        if lo is not None:
            out.append(v >= (z3.IntVal(int(lo)) if z3.is_int(v) else _lit_z3(Fraction(lo))))
        if hi is not None:
            out.append(v <= (z3.IntVal(int(hi)) if z3.is_int(v) else _lit_z3(Fraction(hi))))
    return out


def _leaf_count(e: IExpr) -> int:
    if isinstance(e, Op) and e.op in ("and", "or", "not"):
        return sum(_leaf_count(a) for a in e.args)
    return 1


def _fields_symbolic(e: IExpr, info: EventInfo) -> bool:
    """Every field the expression reads is symbolic (so z3 can translate it without fixed values)."""
    def symbolic(x: IExpr) -> bool:
        if isinstance(x, EvField):
            f = info.field(x.field)
            return f is not None and _symbolic(f.type) and x.var == EVENT
        return isinstance(x, Op | Lit)

    return all(symbolic(x) for x in walk(e))


def _compounds(guards: list[IExpr], info: EventInfo, others: list[IExpr]) -> set[int]:
    """The guards used as ONE predicate (by ``id``): Boolean combinations of more than
    :data:`COMPOUND_LEAVES` comparisons over symbolic fields, none of which occurs in any other guard
    or fixed value.  Why ids: guards are large frozen trees whose hash is recomputed on every call."""
    big = [g for g in guards if isinstance(g, Op) and g.op in ("and", "or", "not")
           and _leaf_count(g) > COMPOUND_LEAVES and not _has_local(g) and not _has_match(g)
           and _fields_symbolic(g, info)]
    if not big:
        return set()
    leaves: dict[int, list[IExpr]] = {}
    for g in guards:
        out: list[IExpr] = []
        _atoms(g, info, out)
        leaves[id(g)] = out
    chosen: set[int] = set()
    for g in big:
        mine = leaves[id(g)]
        clash = any(h != g and any(x in mine for x in leaves[id(h)]) for h in guards) \
            or any(x in mine for x in others)
        if not clash:
            chosen.update(id(h) for h in guards if h == g)
    return chosen


def _class_bound(k: int, d: int, linear: bool) -> int:
    """An upper bound on the sign vectors of k predicates over d variables: 2^k, and for linear
    predicates the number of faces of an arrangement of k hyperplanes in R^d,
    Σ_{j<=d} C(k, d-j)·Σ_{i<=j} C(k, i)."""
    bound = 2 ** k
    if linear and d < k:
        faces = sum(math.comb(k, d - j) * sum(math.comb(k, i) for i in range(j + 1)) for j in range(d + 1))
        bound = min(bound, faces)
    return bound


# ---------------------------------------------------------------- 3-valued evaluation over a class

def _eval3(e: IExpr, ev: EventAbstraction, finite: dict[str, Value], signs: tuple[bool, ...] | None,
           ctx: _Alphabet) -> object:
    """True / False / None (cannot tell) for a guard on one abstract event."""
    if isinstance(e, Lit):
        return e.value
    if isinstance(e, EvField):
        return finite.get(e.field) if e.index is None and e.var == EVENT else None
    if isinstance(e, Local | EventRef | IsEvent):
        return None
    if isinstance(e, IsMatch):
        return ctx.contains(e.match, ev.info.name, finite, signs)
    if signs is not None and isinstance(e, Op):
        k = ev.index.get(e)
        if k is not None:
            return signs[k]
    if e.op == "not":
        v = _eval3(e.args[0], ev, finite, signs, ctx)
        return None if v is None else not v
    if e.op in ("and", "or"):
        vals = [_eval3(a, ev, finite, signs, ctx) for a in e.args]
        if e.op == "and":
            return False if any(v is False for v in vals) else (None if any(v is None for v in vals) else True)
        return True if any(v is True for v in vals) else (None if any(v is None for v in vals) else False)
    args = [_eval3(a, ev, finite, signs, ctx) for a in e.args]
    if any(a is None for a in args):
        return None
    from ..compiler.ir import evaluate

    try:
        return evaluate(Op(e.op, tuple(Lit(a) for a in args)), None, lambda n: 0)
    except Exception:
        return None


class _Alphabet:
    def __init__(self, program: Program, timeout_ms: int, budget: Budget | None = None):
        self.program = program
        self.events: list[AbstractEvent] = []
        self.per_event: dict[str, EventAbstraction] = {}
        self.imprecise: list[str] = []
        self.witness_problems: list[str] = []
        self.unknown = False
        self.timeout_ms = timeout_ms
        self.budget = budget
        self.limit = budget.max_classes if budget is not None and budget.max_classes else DEFAULT_MAX_CLASSES
        self._cache: dict[tuple[Match, str], frozenset[int]] = {}
        self._images: dict[tuple[Request, tuple[tuple[str, int], ...]], frozenset[int]] = {}
        self._relations: dict[tuple[IExpr, int, int], bool | None] = {}

    # ---------------------------------------------------------------- bounds

    def _too_many(self, name: str, detail: str) -> Exhausted:
        phase = f"enumerating the abstract events of `{name}`"
        text = f"the guards on `{name}` split it into more than {self.limit:,} classes" + (f" ({detail})" if detail
                                                                                           else "")
        if self.budget is not None and self.budget.max_classes:
            return self.budget.exhausted("max_classes", phase, text)
        return Exhausted("max_classes", phase, f"the bound on abstract events per event type ({self.limit:,}, the "
                         f"default) was reached while {phase}: {text}",
                         "raise --max-classes, or simplify the guards on that event")

    def _check(self, phase: str) -> None:
        if self.budget is not None:
            self.budget.check(phase)

    # ---------------------------------------------------------------- building

    def _collect(self, name: str, info: EventInfo, matches: list[Match], requests: list[Request]) -> list[IExpr]:
        """The predicates over one event's symbolic fields, in a stable order (guards as they occur,
        then fixed values of patterns, then of requests, then request guards)."""
        sym = {f.name for f in info.fields if _symbolic(f.type)}
        mine = [m for m in matches if m.event in (name, None)]
        seen: set[int] = set()   # guards are shared objects: dedupe by identity before hashing trees
        guards_by_id: list[IExpr] = []
        for m in mine:
            if m.guard is not None and id(m.guard) not in seen:
                seen.add(id(m.guard))
                guards_by_id.append(m.guard)
        fixed_atoms: list[IExpr] = []
        for m in mine:
            fixed_atoms.extend(Op("==", (EvField(k), Lit(v))) for k, v in m.fixed if k in sym)
        for r in requests:
            if r.event == name:
                fixed_atoms.extend(Op("==", (EvField(k), Lit(v))) for k, v in r.fixed if k in sym)
        rguards = [g for r in requests if r.event == name for g in [getattr(r, "guard", None)] if g is not None]
        whole = _compounds(guards_by_id + rguards, info, fixed_atoms) if sym else set()
        atoms: list[IExpr] = []
        done: set[int] = set()

        def add(g: IExpr | None) -> None:
            if g is None or id(g) in done:
                return
            done.add(id(g))
            if id(g) in whole:
                if g not in atoms:
                    atoms.append(g)
            else:
                _atoms(g, info, atoms)

        for m in mine:
            add(m.guard)
            for k, v in m.fixed:
                if k in sym:
                    atom = Op("==", (EvField(k), Lit(v)))
                    if atom not in atoms:
                        atoms.append(atom)
        for r in requests:
            if r.event == name:
                for k, v in r.fixed:
                    if k in sym:
                        atom = Op("==", (EvField(k), Lit(v)))
                        if atom not in atoms:
                            atoms.append(atom)
        for g in rguards:
            add(g)
        return atoms

    def build(self) -> None:
        p = self.program
        matches = [x for m in _all_matches(p) for x in _expand(m)]
        requests = list(_all_requests(p))
        for r in requests:
            g = getattr(r, "guard", None)
            if g is not None:
                matches.extend(_guard_matches(g))
        for name, info in p.events.items():
            phase = f"enumerating the abstract events of `{name}`"
            self._check(phase)
            ea = EventAbstraction(info, dict(_real_fields(info)), [], None)
            finite_fields = [f for f in info.fields if _enumerated(f.type)]
            n_combos = 1
            for f in finite_fields:
                n_combos *= domain_size(f.type)
            if n_combos > self.limit:
                raise self._too_many(name, "its finite fields " + ", ".join(f"`{f.name}: {f.type}`" for f in
                                                                             finite_fields)
                                     + f" have {n_combos:,} value combinations")
            if ea.variables:
                ea.atoms = self._collect(name, info, matches, requests)
                ea.index = {a: i for i, a in enumerate(ea.atoms)}
                ea.cubes = self._enumerate(name, info, ea, n_combos)
                self.unknown = self.unknown or ea.cubes.any_unknown
            combos = list(itertools.product(*(domain(f.type) for f in finite_fields)))
            verified: dict[tuple[int, tuple[tuple[str, Value], ...]], tuple[dict[str, object], bool] | None] = {}
            reads_finite = any(not _fields_symbolic(a, info) for a in ea.atoms)
            texts = _atom_texts(ea.atoms)
            for combo in combos:
                self._check(phase)
                fin = tuple((f.name, v) for f, v in zip(finite_fields, combo, strict=True))
                if ea.cubes is None:
                    label = name + ("(" + ", ".join(show(v) for v in combo) + ")" if combo else "")
                    self._add(ea, AbstractEvent(len(self.events), name, fin, -1, label, dict(fin)))
                    continue
                for ci, cube in enumerate(ea.cubes.cubes):
                    key = (ci, fin if reads_finite else ())
                    if key not in verified:
                        verified[key] = self._verify(name, ea, ci, cube, dict(fin))
                    got = verified[key]
                    if got is None:  # proven empty for these finite values: no abstract event
                        continue
                    payload, ok = got
                    desc = _cube_text(ea.atoms, cube.signs, texts)
                    head = ", ".join(show(v) for v in combo)
                    inner = f"{head}{'; ' if head and desc else ''}{desc}"
                    label = f"{name}({inner})" if inner else name
                    wit: dict[str, object] = dict(fin)
                    wit.update(payload)
                    unknown = cube.status == "unknown" or not ok
                    if not ok and cube.status != "unknown":
                        self.unknown = True
                        self.witness_problems.append(
                            f"abstract event `{label}`: no payload inside the class was found "
                            + ("(it rests on an abstraction of " + ", ".join(sorted(_abstract_ops(ea.atoms)))
                               + ")" if ea.abstracted else "(its witness is not a rational point)")
                            + "; results through it are possibly spurious")
                    self._add(ea, AbstractEvent(len(self.events), name, fin, ci, label, wit, unknown))
            self.per_event[name] = ea

    def _enumerate(self, name: str, info: EventInfo, ea: EventAbstraction, n_combos: int) -> CubeSet:
        """The cubes of one event, group by group: predicates that share no variable are enumerated
        apart and combined as a product (exact, since the domain is a box per field)."""
        phase = f"enumerating the abstract events of `{name}`"
        box = _box(info)
        ctx = _Z3Ctx(f"{name}.", lambda a: _interval(a, box))
        preds: list[z3.BoolRef] = []
        for a in ea.atoms:
            try:
                preds.append(to_z3(_fold_len(a, info), ea.variables, ctx=ctx))
            except _NoZ3:
                preds.append(z3.Bool(f"{name}.opaque{len(preds)}"))
                self.imprecise.append(f"predicate `{_expr_text(a)}` on `{name}` is not in z3's fragment")
        ea.facts = list(ctx.facts)
        ea.abstracted = bool(ctx.apps)
        ea.app_vars = [a.var for a in ctx.apps.values()]
        if ea.abstracted:
            self.imprecise.append(f"`{name}`: " + ", ".join(sorted(_abstract_ops(ea.atoms))) + " abstracted by "
                                  "range and monotonicity facts; every class's witness is checked on the "
                                  "program's own evaluator")
        dom = _domain(info, ea.variables)
        from .cubes import _collect_consts
        order, pred_vars, fact_vars = _variable_groups(preds, ea.facts)
        ea.groups = order
        consts_all = _collect_consts([*dom, *preds, *ea.facts])
        named = {n: v for n, v in consts_all.items()}
        parts: list[tuple[list[int], CubeSet]] = []
        total = n_combos
        bounds = []
        for g in order:
            vs = set().union(*(pred_vars[i] for i in g))
            lin = all(_linear(preds[i]) for i in g)
            bounds.append(_class_bound(len(g), len(vs), lin))
        for gi, g in enumerate(order):
            self._check(phase)
            vs = set().union(*(pred_vars[i] for i in g))
            gdom = [d for d in dom if set(_collect_consts([d])) <= vs] + \
                [f for f, fv in zip(ea.facts, fact_vars, strict=True) if fv and fv <= vs]
            gvars = [named[n] for n in sorted(vs) if n in named and z3.is_arith(named[n])]
            cap = max(1, self.limit // total)
            try:
                cs = enumerate_cubes(gdom, [preds[i] for i in g], timeout_ms=self.timeout_ms, variables=gvars,
                                     budget=self.budget, phase=phase, max_cubes=cap)
            except TooManyCubes:
                raise self._too_many(name, _group_detail(ea.atoms, order, bounds, gi, n_combos)) from None
            total *= max(1, len(cs.cubes))
            if total > self.limit and len(cs.cubes) > 0:
                raise self._too_many(name, _group_detail(ea.atoms, order, bounds, gi, n_combos))
            parts.append((g, cs))
            if not cs.cubes:
                break
        all_vars = [v for _, v in sorted(ea.variables.items())] + [a.var for a in ctx.apps.values()]
        if len(parts) == 1 and parts[0][0] == list(range(len(preds))):
            only = parts[0][1]
            if not ea.facts:
                return only
            return CubeSet(dom + ea.facts, preds, all_vars, list(only.cubes), only.n_queries, only.seconds,
                           only.method, only.unknown_reason)
        cubes = _product_cubes(parts, len(preds))
        return CubeSet(dom + ea.facts, preds, all_vars, cubes, sum(cs.n_queries for _, cs in parts),
                       sum(cs.seconds for _, cs in parts), "product",
                       next((cs.unknown_reason for _, cs in parts if cs.unknown_reason), None))

    def _payload(self, info: EventInfo, w: Mapping[str, object]) -> dict[str, object]:
        return _witness_payload(info, w)

    def _verify(self, name: str, ea: EventAbstraction, ci: int, cube: Cube, fin: dict[str, Value]
                ) -> tuple[dict[str, object], bool] | None:
        """The cube's witness payload, checked on the shared evaluator (``compiler.ir.evaluate``, the
        one the runtime uses): ``(payload, True)`` when every predicate has the cube's sign there,
        else a payload found by a refined search, ``(payload, False)`` when none is found, and None
        when z3 proves the class empty for these finite values."""
        info = ea.info
        payload = self._payload(info, cube.witness)
        if cube.status == "unknown":
            return payload, False
        if _holds_all(ea.atoms, cube.signs, name, {**fin, **payload}):
            return payload, True
        return self._search(name, ea, cube, fin, payload)

    def _search(self, name: str, ea: EventAbstraction, cube: Cube, fin: dict[str, Value],
                payload: dict[str, object]) -> tuple[dict[str, object], bool] | None:
        """A payload inside the class: z3 on the class with the finite values fixed, refined by facts at
        each failed candidate's concrete argument values (monotone functions), a few rounds."""
        info = ea.info
        phase = f"checking the witnesses of `{name}`"
        box = _box(info)
        ctx = _Z3Ctx(f"{name}.", lambda a: _interval(a, box))
        solver = z3.Solver()
        solver.set("timeout", self.timeout_ms)
        solver.add(*_domain(info, ea.variables))
        try:
            for atom, sgn in zip(ea.atoms, cube.signs, strict=True):
                t = to_z3(_fold_len(atom, info), ea.variables, fixed=fin, ctx=ctx)
                solver.add(t if sgn else z3.Not(t))
        except _NoZ3:
            return payload, False
        solver.add(*ctx.facts)
        from .cubes import _value_of
        for _ in range(24):
            self._check(phase)
            r = solver.check()
            if r == z3.unsat:
                return None
            if r != z3.sat:
                return payload, False
            m = solver.model()
            w: dict[str, object] = {}
            for v in ea.variables.values():
                val, exact = _value_of(m.eval(v, model_completion=True))
                if not exact or (isinstance(val, Fraction) and val.denominator.bit_length() > 512):
                    break  # the refinement is producing unwieldy numbers: stop and search a grid
                w[str(v.decl().name())] = val
            if len(w) < len(ea.variables):
                break
            cand = self._payload(info, w)
            full = {**fin, **cand}
            if _holds_all(ea.atoms, cube.signs, name, full):
                _nicen_payload(ea.atoms, cube.signs, name, info, fin, cand)
                return cand, True

            def value(e: IExpr, full: dict[str, object] = full) -> Value | None:
                try:
                    return evaluate(e, (name, full), _no_local)
                except Exception:
                    return None

            new = ctx.refine(value)
            block = [v != _lit_z3(w[str(v.decl().name())]) for v in ea.variables.values()
                     if isinstance(w.get(str(v.decl().name())), int | Fraction)]
            if not new:
                if not block:
                    return payload, False
                solver.add(z3.Or(*block))  # a rational point on an irrational boundary: try another
            solver.add(*new)
        found = _grid_search(ea, cube.signs, name, fin, payload)
        if found is None:
            return payload, False
        _nicen_payload(ea.atoms, cube.signs, name, info, fin, found)
        return found, True

    def _add(self, ea: EventAbstraction, a: AbstractEvent) -> None:
        self.events.append(a)
        ea.ids.append(a.id)

    def contains(self, m: Match, name: str, finite: dict[str, Value], signs: tuple[bool, ...] | None) -> object:
        if m.event is not None and m.event != name:
            return False
        ea = self.per_event[name]
        if m.event is None:
            for x in m.excepts:
                if self.contains(x, name, finite, signs) is True:
                    return False
        for k, v in m.fixed:
            if k in finite:
                if finite[k] != v and not (isinstance(v, int | Fraction) and not isinstance(v, bool)
                                           and isinstance(finite[k], int) and Fraction(finite[k]) == Fraction(v)):
                    return False
            else:
                atom = Op("==", (EvField(k), Lit(v)))
                k_ = ea.index.get(atom)
                if signs is not None and k_ is not None and not signs[k_]:
                    return False
        if m.guard is None:
            return True
        return _eval3(m.guard, ea, finite, signs, self)

    def ids(self, m: Match, *, over: bool = True) -> frozenset[int]:
        """Abstract events of a match; a guard that cannot be decided counts as matching when ``over``."""
        key = (m, "o" if over else "u")
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        out = []
        names = [m.event] if m.event is not None else list(self.per_event)
        for n in names:
            ea = self.per_event[n]
            for i in ea.ids:
                a = self.events[i]
                signs = ea.cubes.cubes[a.cube].signs if ea.cubes is not None and a.cube >= 0 else None
                v = self.contains(m, n, dict(a.finite), signs)
                if v is None:
                    self.imprecise.append(f"guard `{m}` cannot be decided from the event alone (it reads a local)")
                    if over:
                        out.append(i)
                elif v:
                    out.append(i)
        res = frozenset(out)
        self._cache[key] = res
        return res

    def pick_candidates(self, picks: tuple[Match, ...], source: int, who: str = ""
                        ) -> tuple[frozenset[int], frozenset[int]]:
        """The classes a `pick` may choose for a modified event of class ``source``, and those among
        them it surely may (every payload pair satisfies the guard): while one of the sure ones is
        enabled the `else` is never taken; otherwise a possible one being enabled leaves both open.

        A guard on the candidate alone is decided per class (undecided, e.g. reading a local: a
        candidate, and the `else` stays possible).  A guard that relates the candidate to the modified
        event (``pick Act as b if b.score > a.score``) is decided per pair of classes with z3: a class
        where it holds for some pair is a candidate; where it holds for some pairs only, the `else`
        stays possible too, so both outcomes are explored (the replay settles a trace through them)."""
        out: set[int] = set()
        sure: set[int] = set()
        for m in picks:
            if m.guard is None or not _reads_source(m.guard):
                out |= self.ids(m)
                sure |= self.ids(m, over=False)
                continue
            for c in sorted(self.ids(Match(m.event, m.fixed, m.excepts, None))):
                holds = self._relation(m.guard, source, c, who)
                if holds is not False:
                    out.add(c)
                if holds is True:
                    sure.add(c)
        return frozenset(out), frozenset(sure)

    def _relation(self, guard: IExpr, source: int, candidate: int, who: str = "") -> bool | None:
        """A guard over a modified event of class ``source`` and a candidate of class ``candidate``:
        True / False when it holds for every / no pair of payloads, None when it depends on them (or
        z3 cannot tell)."""
        key = (guard, source, candidate)
        if key in self._relations:
            return self._relations[key]
        solver, resolve = self._with_sources({SOURCE: source, EVENT: candidate})
        ctx = _Z3Ctx("pick:", None)
        out: bool | None = None
        try:
            g = to_z3_with(guard, resolve, ctx)
        except _NoZ3:
            g = None
        if g is not None and z3.is_bool(g):
            solver.add(*ctx.facts)
            can_hold = solver.check(g)
            if can_hold == z3.unsat:
                out = False
            elif can_hold == z3.sat and solver.check(z3.Not(g)) == z3.unsat:
                out = True
        if out is None:
            self.imprecise.append(f"modifier `{who}`: the pick guard `{guard}` (`{EVENT}` the candidate, `{SOURCE}` "
                                  "the modified event) is not decided by their classes: where no surely matching "
                                  "candidate is enabled, both the pick and its `else` are explored")
        self._relations[key] = out
        return out

    def request_ids(self, r: Request, sources: dict[str, int] | None = None) -> frozenset[int]:
        """Classes a request can produce; a computed payload maps the classes of its sources (the
        carried or modified events) to every target class z3 cannot rule out."""
        base = self.ids(Match(r.event, r.fixed, (), getattr(r, "guard", None)))
        if not r.computed:
            return base
        key = (r, tuple(sorted((sources or {}).items())))
        hit = self._images.get(key)
        if hit is not None:
            return hit
        try:
            out = self._image(r, base, sources or {})
        except _NoZ3:
            self.imprecise.append(f"request `{r}` has a computed payload z3 cannot follow: every class of its "
                                  "domain is assumed")
            out = base
        self._images[key] = out
        return out

    def class_formula(self, i: int, prefix: str) -> tuple[z3.BoolRef, dict[str, z3.ExprRef], dict[str, Value]]:
        """An abstract event's class over fresh copies of its field variables (named prefix:field)."""
        a = self.events[i]
        ea = self.per_event[a.event]
        fresh = {k: (z3.Int if z3.is_int(v) else z3.Real)(f"{prefix}:{k}") for k, v in ea.variables.items()}
        pairs = [(v, fresh[k]) for k, v in ea.variables.items()]
        pairs += [(v, z3.Real(f"{prefix}:{v.decl().name()}")) for v in ea.app_vars]
        parts = [z3.substitute(d, *pairs) if pairs else d for d in _domain(ea.info, ea.variables) + ea.facts]
        if ea.cubes is not None and a.cube >= 0:
            f = ea.cubes.formula(a.cube)
            parts.append(z3.substitute(f, *pairs) if pairs else f)
        return z3.And(*parts) if parts else z3.BoolVal(True), dict(fresh), dict(a.finite)

    def _with_sources(self, sources: dict[str, int]) -> tuple[z3.Solver, Callable[[EvField], z3.ExprRef]]:
        """A solver holding each source event's class over fresh variables, and the resolver that
        maps `var.field` of a source to its variable (or its finite value)."""
        solver = z3.Solver()
        solver.set("timeout", self.timeout_ms)
        envs: dict[str, tuple[dict[str, z3.ExprRef], dict[str, Value]]] = {}
        for var, i in sources.items():
            f, fresh, fin = self.class_formula(i, var)
            solver.add(f)
            envs[var] = (fresh, fin)

        def resolve(x: EvField) -> z3.ExprRef:
            if x.var not in envs:
                raise _NoZ3(str(x))
            fresh, fin = envs[x.var]
            key = x.field + (f"[{x.index}]" if x.index is not None else "")
            if key in fresh:
                return fresh[key]
            if x.field in fin:
                return _lit_z3(fin[x.field])
            raise _NoZ3(key)

        return solver, resolve

    def _image(self, r: Request, base: frozenset[int], sources: dict[str, int]) -> frozenset[int]:
        solver, resolve = self._with_sources(sources)
        out_vars = {k: (z3.Int if z3.is_int(v) else z3.Real)(f"out:{k}")
                    for k, v in self.per_event[r.event].variables.items()}
        ctx = _Z3Ctx("img:")
        for fname, expr in r.computed:
            if fname not in out_vars:
                raise _NoZ3(fname)  # a computed finite field: not followed
            solver.add(out_vars[fname] == to_z3_with(expr, resolve, ctx))
        solver.add(*ctx.facts)
        if ctx.apps:
            self.imprecise.append(f"request `{r}` computes its payload with "
                                  + ", ".join(sorted({f"`{a.op}`" for a in ctx.apps.values()}))
                                  + ": the classes it can produce are over-approximated by range and monotonicity facts")
        keep: set[int] = set()
        for c in base:
            f, _, _ = self.class_formula(c, "out")
            verdict = solver.check(f)
            if verdict != z3.unsat:
                keep.add(c)
                if verdict == z3.unknown:
                    self.unknown = True
        return frozenset(keep)

    def require_possible(self, cond: IExpr, expect: bool, carried: dict[str, int]) -> bool:
        """Whether a Require step can hold given the carried classes (False only when z3 proves it cannot)."""
        try:
            solver, resolve = self._with_sources(carried)
            ctx = _Z3Ctx("req:")
            term = to_z3_with(cond, resolve, ctx)
        except _NoZ3:
            return True
        solver.add(*ctx.facts)
        solver.add(term if expect else z3.Not(term))
        return solver.check() != z3.unsat


def _reads_real_local(x: IExpr) -> bool:
    """Whether ``x`` reads a real local or a whole event kept at an earlier sync (values the checker
    does not track)."""
    return any(isinstance(y, Local) or (isinstance(y, EventRef) and y.var != EVENT) for y in walk(x))


def _unchecked_error(a: Automaton, br: Branch) -> bool:
    """A branch to an expression error that only a real-valued local's value can take (`exp(0 - k * t)`
    with `t` counting up): the checker, which does not track such locals, would take it on every path
    and report every such expression.  It leaves them to `bpc run`, and says so (an imprecision)."""
    return a.states[br.target].error_kind == ErrorKind.EXPRESSION and any(
        isinstance(x, Require) and x.expect and _reads_real_local(x.cond) for x in br.steps)


_NEG = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}


def _expr_text(e: IExpr) -> str:
    """Source-like text of a predicate, with the event's fields named bare (`lidar[3] <= 11/50`)."""
    if isinstance(e, EvField):
        return e.field + (f"[{e.index}]" if e.index is not None else "")
    if isinstance(e, Lit):
        return show(e.value)
    if isinstance(e, Op):
        a = [_expr_text(x) for x in e.args]
        if e.op in COMPARE:  # each side is a whole: no parentheses round it
            return f" {e.op} ".join(_strip(x) for x in a)
        if e.op in ("+", "-", "*", "/", "%", "**", "and", "or"):
            return "(" + f" {e.op} ".join(a) + ")"
        if e.op == "neg":
            return "-" + a[0]
        if e.op == "not":
            return "not " + a[0]
        if e.op == "if" and len(a) == 3:
            return f"(if {_strip(a[0])} then {_strip(a[1])} else {_strip(a[2])})"  # as written
        return f"{e.op}(" + ", ".join(_strip(x) for x in a) + ")"
    return str(e)


_SPAN = Span("<abstraction>", 0, 0, 0, 0)


def _no_local(n: str) -> Value:
    raise KeyError(n)


def _holds_all(atoms: list[IExpr], signs: tuple[bool, ...], name: str, payload: dict[str, object]) -> bool:
    """Whether every predicate has its sign at a concrete payload, on the shared evaluator."""
    event = (name, payload)
    for atom, sgn in zip(atoms, signs, strict=True):
        try:
            if isinstance(atom, Op) and len(atom.args) == 2 and isinstance(atom.args[1], Lit) \
                    and isinstance(atom.args[0], EvField) and atom.args[0].index is None:
                # `field op constant`: the same apply_binop evaluate would reach, without its recursion
                v = apply_binop(atom.op, payload[atom.args[0].field], atom.args[1].value, _SPAN)
            else:
                v = evaluate(atom, event, _no_local)
        except Exception:
            return False
        if bool(v) != sgn:
            return False
    return True


def _nicen_payload(atoms: list[IExpr], signs: tuple[bool, ...], name: str, info: EventInfo,
                   fin: dict[str, Value], payload: dict[str, object]) -> None:
    """Simpler numbers for a checked witness (0.718282 -> 0.75), each kept only if every predicate
    still has its sign on the shared evaluator.  Mutates ``payload``."""
    from .cubes import _candidates

    slots: list[tuple[str, int | None, bool]] = []
    for f in info.fields:
        if isinstance(f.type, RealT) or (isinstance(f.type, IntT) and _symbolic(f.type)):
            slots.append((f.name, None, isinstance(f.type, IntT)))
        elif isinstance(f.type, VecT):
            slots.extend((f.name, k, False) for k in range(f.type.size))
    for _ in range(2):
        for fname, k, integral in slots:
            cur = payload[fname] if k is None else payload[fname][k]  # type: ignore[index]
            if isinstance(cur, bool) or not isinstance(cur, int | Fraction):
                continue
            for c in _candidates(cur, integral):
                trial = dict(payload)
                if k is None:
                    trial[fname] = c
                else:
                    vec = list(payload[fname])  # type: ignore[call-overload]
                    vec[k] = c
                    trial[fname] = vec
                if _holds_all(atoms, signs, name, {**fin, **trial}):
                    payload.update(trial)
                    break


def _grid_search(ea: EventAbstraction, signs: tuple[bool, ...], name: str, fin: dict[str, Value],
                 payload: dict[str, object], limit: int = 512) -> dict[str, object] | None:
    """A payload inside the class among simple points of the fields the predicates read (ends,
    0, 1, halves, quarters, tenths of each range), at most ``limit`` tried.  Why: for an
    uninterpreted application (``x ** y``) z3's models say nothing about the real value."""
    used: list[str] = []
    for x in (x for a in ea.atoms for x in walk(a)):
        if isinstance(x, EvField):
            key = x.field + (f"[{x.index}]" if x.index is not None else "")
            if key in ea.variables and key not in used:
                used.append(key)
    if not used:
        return None
    box = _box(ea.info)
    options: list[list[Fraction | int]] = []
    for key in used:
        lo, hi = box.get(key, (None, None))
        integral = z3.is_int(ea.variables[key])
        cand: list[Fraction] = [Fraction(0), Fraction(1), Fraction(-1)]
        if lo is not None and hi is not None:
            cand += [lo + (hi - lo) * Fraction(k, 20) for k in range(21)]
        cand += [c for c in (lo, hi) if c is not None]
        vals = [c for c in dict.fromkeys(cand) if (lo is None or c >= lo) and (hi is None or c <= hi)
                and (not integral or c.denominator == 1)]
        options.append([int(v) if integral else v for v in vals])
    per = max(2, int(limit ** (1 / len(used))))
    options = [o[:: max(1, len(o) // per)] if len(o) > per else o for o in options]
    for n, combo in enumerate(itertools.product(*options)):
        if n >= limit:
            break
        trial = {k: (list(v) if isinstance(v, list) else v) for k, v in payload.items()}
        for key, v in zip(used, combo, strict=True):
            if "[" in key:
                fname, idx = key[:-1].split("[")
                trial[fname][int(idx)] = v  # type: ignore[index]
            else:
                trial[key] = v
        if _holds_all(ea.atoms, signs, name, {**fin, **trial}):
            return trial
    return None


def _abstract_ops(atoms: list[IExpr]) -> set[str]:
    out: set[str] = set()
    for e in (x for a in atoms for x in walk(a)):
        if isinstance(e, Op):
            if e.op in ("exp", "log"):
                out.add(f"`{e.op}`")
            elif e.op == "**" and not (isinstance(e.args[1], Lit) and isinstance(e.args[1].value, int)
                                       and abs(e.args[1].value) <= _MAX_POWER):
                out.add("`**`")
            elif e.op == "%" and not isinstance(e.args[1], Lit):
                out.add("`%`")
    return out


def _linear(p: z3.ExprRef) -> bool:
    from .cubes import _linear_literal
    return _linear_literal(p) is not None


def _group_detail(atoms: list[IExpr], groups: list[list[int]], bounds: list[int], gi: int, n_combos: int) -> str:
    """Which guards make the classes: the predicates (by group of shared fields) and the bound on
    their product."""
    prod = n_combos
    for b in bounds:
        prod *= b
    if len(groups) > 1:
        firsts = [atoms[g[0]] for g in groups]
        shown = ", ".join(f"`{_expr_text(a)}`" for a in firsts[:3]) + (", ..." if len(firsts) > 3 else "")
        text = f"{len(groups)} independent groups of predicates ({shown}) multiply to up to {_big(prod)} classes"
    else:
        g = groups[gi]
        shown = ", ".join(f"`{_expr_text(atoms[i])}`" for i in g[:3]) + (", ..." if len(g) > 3 else "")
        text = f"{len(g)} predicates over shared fields ({shown}), up to {_big(prod)} classes"
    if n_combos > 1:
        text += f", counting {n_combos:,} combinations of its finite fields"
    return text


def _big(n: int) -> str:
    return f"{n:,}" if n < 10 ** 15 else f"about 2^{n.bit_length() - 1}"


def _strip(text: str) -> str:
    """``(x ** 2)`` -> ``x ** 2`` when the outer parentheses enclose the whole text."""
    if not (text.startswith("(") and text.endswith(")")) or text.startswith("(if "):
        return text
    depth = 0
    for i, ch in enumerate(text):
        depth += ch == "("
        depth -= ch == ")"
        if depth == 0 and i < len(text) - 1:
            return text
    return text[1:-1]


@dataclass(frozen=True)
class _AtomText:
    pos: str                 # the predicate as written
    neg: str                 # its negation
    eq_lhs: str | None       # for `term == constant`: the term's text
    eq_val: str = ""         # and the constant's


def _atom_texts(atoms: list[IExpr]) -> list[_AtomText]:
    out = []
    for atom in atoms:
        pos = _strip(_expr_text(atom))
        neg = _expr_text(Op(_NEG[atom.op], atom.args)) if isinstance(atom, Op) and atom.op in _NEG \
            else f"not {_expr_text(atom)}"
        if isinstance(atom, Op) and atom.op == "==" and len(atom.args) == 2 and isinstance(atom.args[1], Lit):
            out.append(_AtomText(pos, neg, _strip(_expr_text(atom.args[0])), _expr_text(atom.args[1])))
        else:
            out.append(_AtomText(pos, neg, None))
    return out


def _cube_text(atoms: list[IExpr], signs: tuple[bool, ...], texts: list[_AtomText] | None = None) -> str:
    """A class as source-like text: one signed predicate each, the same text never twice.  Where a
    term equals a constant (`i == 500`), its `!=` literals are implied and left out; more than three
    `!=` on one term read `i not in {0, 1, 2, ...} (299 values)` (why: a template over a wide int
    requests one value per instance)."""
    ts = texts if texts is not None else _atom_texts(atoms)
    pos_eq = {t.eq_lhs for t, s in zip(ts, signs, strict=True) if s and t.eq_lhs is not None}
    neg_eq: dict[str, list[str]] = {}
    for t, s in zip(ts, signs, strict=True):
        if not s and t.eq_lhs is not None:
            neg_eq.setdefault(t.eq_lhs, []).append(t.eq_val)
    parts: list[str] = []
    seen: set[str] = set()
    for t, s in zip(ts, signs, strict=True):
        if not s and t.eq_lhs is not None:
            if t.eq_lhs in pos_eq:
                continue
            vals = neg_eq[t.eq_lhs]
            if len(vals) > 3:
                text = f"{t.eq_lhs} not in {{{', '.join(vals[:3])}, ...}} ({len(vals)} values)"
                if text not in seen:
                    seen.add(text)
                    parts.append(text)
                continue
        text = t.pos if s else t.neg
        if text not in seen:
            seen.add(text)
            parts.append(text)
    return ", ".join(parts)


def _simplest(lo: Fraction | int | None, hi: Fraction | int | None, integral: bool) -> Fraction | int:
    """The value a field no predicate constrains gets: the simplest in its range (0 when inside)."""
    from .cubes import _Interval, _simplest_in
    iv = _Interval(None if lo is None else Fraction(lo), False, None if hi is None else Fraction(hi), False)
    v = _simplest_in(iv, integral)
    if v is None:
        return Fraction(0) if not integral else 0
    return int(v) if integral else Fraction(v)


def _witness_payload(info: EventInfo, w: Mapping[str, object]) -> dict[str, object]:
    out: dict[str, object] = {}
    for f in info.fields:
        t = f.type
        if isinstance(t, RealT):
            out[f.name] = w.get(f"{info.name}.{f.name}", _simplest(t.lo, t.hi, False))
        elif isinstance(t, VecT):
            out[f.name] = [w.get(f"{info.name}.{f.name}[{k}]", _simplest(t.lo, t.hi, False)) for k in range(t.size)]
        elif isinstance(t, IntT) and _symbolic(t):
            v = w.get(f"{info.name}.{f.name}", _simplest(t.lo, t.hi, True))
            out[f.name] = int(v) if isinstance(v, int | Fraction) and Fraction(v).denominator == 1 else v
    return out


# ---------------------------------------------------------------- tables

def _mask(ids: Iterable[int], n: int) -> np.ndarray:
    return bitset(sorted(set(ids)), n)


#: per value of a classifier's enum (in the order the combination lists them): the value, its score
#: variable and the literals (a predicate over that variable and its sign) of its score class
#: (z3 terms, typed Any so that this module's import does not load z3)
ComboLiterals = tuple[tuple[Value, Any, tuple[tuple[Any, bool], ...]], ...]


class DnnOracle(Protocol):
    """What `bpc check --dnn` asks while the tables are built (verify/dnnaware.py answers): whether the
    network of dnn ``dnn`` can, on some input of abstract class ``input_id``, give scores in the joint
    score choice ``combo`` (its abstract output events ``ids``, its literals ``literals``).  A DNN the
    oracle does not ``covers`` stays a black box."""

    def covers(self, dnn: str) -> bool: ...

    def producible(self, alpha: Any, dnn: str, input_id: int, combo: int, ids: tuple[int, ...],
                   literals: ComboLiterals) -> bool: ...


def _dnn_combos(alpha: _Alphabet, a: Automaton, program: Program
                ) -> tuple[list[tuple[int, ...]], list[ComboLiterals]] | None:
    """For a classifier DNN: the jointly feasible (one class per enum value) score choices, each as
    its abstract output events and its literals (what a DNN-aware check asks the network)."""
    d = next((x for x in program.dnns if x.name == a.source), None)
    if d is None or d.classifier is None or len(d.outputs) != 1:
        return None
    out_ev = d.outputs[0]
    ea = alpha.per_event[out_ev]
    enum_field, score = d.classifier.label, d.classifier.score
    members = [a_.id for a_ in (alpha.events[i] for i in ea.ids)]
    by_value: dict[Value, list[int]] = {}
    for i in members:
        ae = alpha.events[i]
        by_value.setdefault(dict(ae.finite)[enum_field], []).append(i)
    if ea.cubes is None or any(len(ea.info.fields) > 2 for _ in [0]):
        return None
    values = list(by_value)
    groups = []
    scores = []
    pred_lists = []
    for v in values:
        var = z3.Real(f"{out_ev}.{score}#{show(v)}")
        scores.append(var)
        vmap = {score: var}
        ctx = _Z3Ctx(f"{out_ev}#{show(v)}.", lambda a: _interval(a, {score: (Fraction(0), Fraction(1))}))
        try:
            preds = [to_z3(_fold_len(atom, ea.info), vmap, ctx=ctx) for atom in ea.atoms]
        except _NoZ3:
            return None  # a predicate on another field: no joint split, every combination stays possible
        dom = [var >= 0, var <= 1, *ctx.facts]
        pred_lists.append(preds)
        groups.append((dom, enumerate_cubes(dom, preds, timeout_ms=alpha.timeout_ms, variables=[var])))
    combos = feasible_combinations(groups, simplex(scores), timeout_ms=alpha.timeout_ms)
    out = []
    lits: list[ComboLiterals] = []
    for combo in combos:
        ids = []
        mine = []
        for v, var, (_, cs), ci, preds in zip(values, scores, groups, combo, pred_lists, strict=True):
            signs = cs.cubes[ci].signs
            hit = [i for i in by_value[v] if ea.cubes.cubes[alpha.events[i].cube].signs == signs]
            ids.extend(hit)
            mine.append((v, var, tuple(zip(preds, signs, strict=True))))
        out.append(tuple(ids))
        lits.append(tuple(mine))
    return out, lits


def _variable_groups(preds: list[z3.BoolRef], facts: list[z3.BoolRef]
                     ) -> tuple[list[list[int]], list[set[str]], list[set[str]]]:
    """Predicates grouped by shared variables (facts join the groups of the variables they relate):
    the groups as predicate indices, ordered by their first one; and each predicate's and fact's
    variables."""
    from .cubes import _collect_consts
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(names: Iterable[str]) -> None:
        ns = list(names)
        for n in ns[1:]:
            ra, rb = find(ns[0]), find(n)
            if ra != rb:
                parent[rb] = ra

    pred_vars = [set(_collect_consts([p_])) for p_ in preds]
    fact_vars = [set(_collect_consts([f])) for f in facts]
    for vs in pred_vars + fact_vars:
        union(sorted(vs))
    groups: dict[str, list[int]] = {}
    for i, vs in enumerate(pred_vars):
        root = find(sorted(vs)[0]) if vs else f"#const{i}"
        groups.setdefault(root, []).append(i)
    return sorted(groups.values(), key=lambda g: g[0]), pred_vars, fact_vars


def _product_cubes(parts: list[tuple[list[int], CubeSet]], n_preds: int) -> list[Cube]:
    """The cubes of an event as the product of its groups' cubes (none when a group has none; the one
    true cube without groups), sorted by signs."""
    cubes: list[Cube] = []
    if all(cs.cubes for _, cs in parts) and parts:
        for choice in itertools.product(*(cs.cubes for _, cs in parts)):
            signs = [False] * n_preds
            wit: dict[str, object] = {}
            status = "sat"
            exact = True
            for (g, _), c in zip(parts, choice, strict=True):
                for i, sgn in zip(g, c.signs, strict=True):
                    signs[i] = sgn
                wit.update(c.witness)
                status = "unknown" if c.status == "unknown" else status
                exact = exact and c.exact
            cubes.append(Cube(tuple(signs), status, wit, exact, " ∧ ".join(c.description for c in choice)))  # type: ignore[arg-type]
    elif not parts:
        cubes.append(Cube((), "sat", {}, True, "⊤"))
    cubes.sort(key=lambda c: c.signs)
    return cubes


def _carried(a: Automaton, alpha: _Alphabet, t: int, kappa: dict[str, int], bind: str | None, ev: int
             ) -> list[tuple[tuple[str, int], ...]]:
    """The classes of the events state ``t`` carries, entered on abstract event ``ev`` bound to ``bind``:
    the new binding's class, the known classes ``kappa``, else every class of the event (one tuple per
    combination)."""
    options: list[list[tuple[str, int]]] = []
    for b, name in a.states[t].carries:
        if bind == b:
            options.append([(b, ev)])
        elif b in kappa:
            options.append([(b, kappa[b])])
        else:  # not known here: any class of its event
            options.append([(b, i) for i in alpha.per_event[name].ids])
    return [tuple(c) for c in itertools.product(*options)]


def _thread_table(a: Automaton, alpha: _Alphabet, program: Program, inputs: set[int], n: int, W: int,
                  oracle: DnnOracle | None = None) -> tuple[ThreadTable, list[AState]]:
    """One automaton's tables.  A state that reads an event bound at an earlier sync (``carries``)
    is split into one table state per abstract class of that event (docs/reference.md §10), so requests
    computed from it and tests on it are decided per class.  A classifier DNN's decide state is
    split into one table state per feasible joint choice of scores; with an ``oracle`` that covers the
    DNN, an input class leads only to the choices the network can produce there."""
    split = _dnn_combos(alpha, a, program) if a.kind == AutomatonKind.DNN else None
    combos, literals = split if split is not None else (None, [])
    asked = oracle is not None and combos is not None and oracle.covers(a.source)
    index: dict[tuple[int, tuple[tuple[str, int], ...]], int] = {}
    keys: list[tuple[int, tuple[tuple[str, int], ...]]] = []

    def state_id(s: int, kappa: tuple[tuple[str, int], ...]) -> int:
        k = (s, kappa)
        if k not in index:
            index[k] = len(keys)
            keys.append(k)
        return index[k]

    if combos is not None:
        for s in range(1 + len(combos)):
            state_id(s, ())
    else:
        state_id(0, ())
    rows: list[tuple[np.ndarray, np.ndarray, dict[int, list[int]], AState]] = []
    k = 0
    while k < len(keys):
        if alpha.budget is not None:
            alpha.budget.check(f"building the tables of `{a.name}`")
        s, kappa_t = keys[k]
        kappa = dict(kappa_t)
        st = a.states[1 if combos is not None and s >= 1 else s]
        if combos is not None and s >= 1:
            req = _mask(combos[s - 1], n)
        else:
            req = _mask((i for r in st.requests for i in alpha.request_ids(r, kappa)), n)
        bl: set[int] = set()
        for m in st.blocks:
            bl |= alpha.ids(m, over=False)
        blk = _mask(bl - inputs if a.kind != AutomatonKind.ENVIRONMENT else bl, n)
        row: dict[int, list[int]] = {}
        decided: set[int] = set()
        open_skip: set[int] = set()   # events an earlier may-skip clause may pass on to the later clauses
        for e in st.edges:
            if e.match.guard is not None and _reads_real_local(e.match.guard) and all(
                    a.states[br.target].error_kind == ErrorKind.EXPRESSION for br in e.branches):
                alpha.imprecise.append(f"{a.states[e.branches[0].target].error}: it reads a real-valued local, "
                                       "which the checker does not track (bpc run stops there)")
                continue
            ids = set(alpha.ids(e.match)) - decided
            if not e.may_skip:  # a guard on a real local may not hold: later clauses still get the event
                decided |= ids
            for i in sorted(ids):
                targets: list[int] = list(row.get(i, ()))
                if combos is not None:
                    choices: list[int] = list(range(len(combos)))
                    if s == 0 and asked:
                        assert oracle is not None
                        choices = [c for c in choices
                                   if oracle.producible(alpha, a.source, i, c, combos[c], literals[c])]
                    targets = [state_id(t + 1, ()) for t in choices] if s == 0 else [state_id(0, ())]
                else:
                    for br in e.branches:
                        if _unchecked_error(a, br):
                            alpha.imprecise.append(f"{a.states[br.target].error}: it reads a real-valued local, "
                                                   "which the checker does not track (bpc run stops there)")
                            continue
                        if not all(alpha.require_possible(x.cond, x.expect, kappa) for x in br.steps
                                   if isinstance(x, Require)):
                            continue
                        for kap2 in _carried(a, alpha, br.target, kappa, e.bind, i):
                            targets.append(state_id(br.target, kap2))
                    if e.may_skip:
                        open_skip.add(i)
                    else:
                        open_skip.discard(i)
                row[i] = list(dict.fromkeys(targets))
        for i in open_skip:     # no later clause takes it: the thread stays where it is
            row[i] = list(dict.fromkeys([*row[i], k]))
        rows.append((req, blk, row, st))
        k += 1
    return _pack_table(a, alpha, keys, rows, n, W)


def _pack_table(a: Automaton, alpha: _Alphabet, keys: list[tuple[int, tuple[tuple[str, int], ...]]], rows: list[tuple[np.ndarray, np.ndarray, dict[int, list[int]], AState]], n: int,
                W: int) -> tuple[ThreadTable, list[AState]]:
    """The table states found by ``_thread_table`` (its (state, classes) ``keys`` and, per key, the
    request and block masks, the targets per event and the IR state) packed into a ThreadTable's
    arrays: one successor per (state, event), or an alternative list where several are possible."""
    S = len(keys)
    req_a = np.zeros((S, W), dtype=np.uint64)
    blk_a = np.zeros((S, W), dtype=np.uint64)
    nxt = np.tile(np.arange(S, dtype=np.int32)[:, None], (1, n))
    alts: list[tuple[int, ...]] = []
    alt_index: dict[tuple[int, ...], int] = {}
    hot = np.zeros(S, dtype=bool)
    prio = np.zeros(S, dtype=np.int32)
    err = np.full(S, -1, dtype=np.int32)
    errors: list[str] = []
    error_kinds: list[str] = []
    states: list[AState] = []
    names: list[str] = []
    for sid, (req, blk, row, st) in enumerate(rows):
        req_a[sid], blk_a[sid] = req, blk
        hot[sid], prio[sid] = st.hot, st.priority
        if st.error is not None:
            errors.append(st.error)
            error_kinds.append(st.error_kind)
            err[sid] = len(errors) - 1
        for i, targets in row.items():
            if not targets:
                continue  # every branch is impossible for this class: the thread cannot take the event
            if len(targets) == 1:
                nxt[sid, i] = targets[0]
            else:
                t = tuple(targets)
                if t not in alt_index:
                    alt_index[t] = len(alts)
                    alts.append(t)
                nxt[sid, i] = -(alt_index[t] + 1)
        kappa_t = keys[sid][1]
        label = st.name + ("" if not kappa_t else " {" + ", ".join(f"{b}: {alpha.events[c].label}"
                                                                      for b, c in kappa_t) + "}")
        names.append(label)
        states.append(st)
    table = ThreadTable(a.name, a.kind, tuple(names), req_a, blk_a, nxt, tuple(alts), prio, hot, err, tuple(errors),
                        spans=tuple(st.span for st in states), error_kinds=tuple(error_kinds))
    return table, states


def abstract(program: Program, *, timeout_ms: int = 2000, budget: Budget | None = None,
             oracle: DnnOracle | None = None) -> Abstraction:
    """Build the abstract alphabet and the explorer's tables for a lowered program.

    With a ``budget``, cube enumeration checks it between queries (time and memory), cuts each z3
    query to the time left, and raises :class:`Exhausted` ("max_classes") when an event type would
    split into more than ``budget.max_classes`` (default :data:`DEFAULT_MAX_CLASSES`) abstract events;
    a ``MemoryError`` (Python's or z3's) becomes the memory bound.
    """
    if budget is not None and budget.max_memory:  # z3 fails with "out of memory" instead of the process dying
        mb = max(256, budget.max_memory >> 20)
        # z3 is imported by the first event with payloads to abstract: a program without any never pays for it
        when_loaded(z3, "memory_max_size", lambda module: module.set_param("memory_max_size", mb))
    try:
        return _abstract(program, timeout_ms, budget, oracle)
    except MemoryError:
        raise memory_error("building the abstract events", budget) from None
    except z3.Z3Exception as e:
        if "memory" in str(e).lower():
            raise memory_error("building the abstract events", budget) from None
        raise


def _abstract(program: Program, timeout_ms: int, budget: Budget | None, oracle: DnnOracle | None = None
              ) -> Abstraction:
    alpha = _Alphabet(program, timeout_ms, budget)
    alpha.build()
    n = len(alpha.events)
    W = words(n)
    inputs = {i for name in program.inputs for i in alpha.per_event[name].ids}
    threads: list[ThreadTable] = []
    state_of: list[list[AState]] = []
    for a in program.automata:
        table, states = _thread_table(a, alpha, program, inputs, n, W, oracle)
        threads.append(table)
        state_of.append(states)
    if not threads:  # nothing but declarations: one terminal state
        threads.append(ThreadTable("(no scenarios)", "scenario", ("idle",), np.zeros((1, W), dtype=np.uint64),
                                   np.zeros((1, W), dtype=np.uint64), np.zeros((1, n), dtype=np.int32)))
        state_of.append([AState("idle")])
    mods: list[ModifierTable] = []
    for a in program.modifiers:
        S = len(a.states)
        nxt = np.tile(np.arange(S, dtype=np.int32)[:, None], (1, n))
        kind = np.zeros((S, n), dtype=np.int8)
        mask = np.zeros((S, n, W), dtype=np.uint64)
        fb = np.zeros((S, n, W), dtype=np.uint64)
        sure = np.zeros((S, n, W), dtype=np.uint64)
        alts: list[tuple[int, ...]] = []
        alt_index: dict[tuple[int, ...], int] = {}
        for s, st in enumerate(a.states):
            # `on` clauses, first match wins; a guard the class does not decide (it reads an untracked
            # local) may or may not hold, so the clause's target and what follows are both possible
            moves: dict[int, list[int]] = {}
            settled: set[int] = set()
            for e in st.edges:
                for i in alpha.ids(e.match) - settled:
                    moves.setdefault(i, []).append(e.targets[0])
                settled |= alpha.ids(e.match, over=False)
            for i, targets in moves.items():
                options = tuple(sorted(set(targets + ([] if i in settled else [s]))))
                if len(options) == 1:
                    nxt[s, i] = options[0]
                else:
                    if options not in alt_index:
                        alt_index[options] = len(alts)
                        alts.append(options)
                    nxt[s, i] = -alt_index[options] - 1
            # `modify` rules, first match wins, the same way
            rules: dict[int, list[Replacement]] = {}
            done: set[int] = set()
            for mr in st.modifies:
                over: set[int] = set()
                under: set[int] = set()
                for m in mr.matches:
                    over |= alpha.ids(m)
                    under |= alpha.ids(m, over=False)
                for i in over - done:
                    rules.setdefault(i, []).append(mr.replacement)
                done |= under
            for i, rs in rules.items():
                r = rs[0]
                if len(rs) > 1 or i not in done:
                    # undecided: every rule that may apply, or none (the event unchanged)
                    finals: set[int] = set() if i in done else {i}
                    for r in rs:
                        finals |= _replacement_events(alpha, r, i, a.name)
                    kind[s, i] = 1
                    mask[s, i] = _mask(finals, n)
                    continue
                if r.kind == ReplacementKind.SELF:
                    continue
                if r.kind == ReplacementKind.EVENT:
                    assert r.request is not None
                    kind[s, i] = 1
                    mask[s, i] = _mask(alpha.request_ids(r.request, {SOURCE: i, EVENT: i}), n)
                else:
                    cand, surely = alpha.pick_candidates(r.pick, i, a.name)
                    kind[s, i] = 2
                    mask[s, i] = _mask(cand, n)
                    sure[s, i] = _mask(surely, n)
                    if r.orelse is not None and r.orelse.kind == ReplacementKind.EVENT and r.orelse.request is not None:
                        fb[s, i] = _mask(alpha.request_ids(r.orelse.request), n)
        mods.append(ModifierTable(a.name, tuple(st.name for st in a.states), nxt, kind, mask, fb, tuple(alts),
                                  tuple(st.span for st in a.states), sure))
    low = _mask(inputs, n) if inputs else None
    # the environment's input requests are the only "low" ones; a scenario's `replay` request is not
    env_only = _env_only_low(program, alpha, inputs)
    tables = ProductTables(tuple(e.label for e in alpha.events), tuple(threads), tuple(mods),
                           low if env_only else low, program.strategy == Strategy.PRIORITY,
                           meta=_choice_meta(program, alpha))
    return Abstraction(program, alpha.events, alpha.per_event, tables, program.automata, program.modifiers,
                       state_of, sorted(set(alpha.imprecise)) + alpha.witness_problems, alpha.unknown,
                       list(alpha.witness_problems))


def _replacement_events(alpha: _Alphabet, r: Replacement, i: int, who: str) -> set[int]:
    """Every event a replacement may give the modified event of class ``i``, whatever is enabled (an
    over-approximation for a rule whose guard the class does not decide: a trace through a candidate
    that was not enabled does not replay, and is marked possibly spurious)."""
    if r.kind == ReplacementKind.SELF:
        return {i}
    if r.kind == ReplacementKind.EVENT:
        assert r.request is not None
        return set(alpha.request_ids(r.request, {SOURCE: i, EVENT: i}))
    cand, _ = alpha.pick_candidates(r.pick, i, who)
    out = set(cand)
    if r.orelse is not None and r.orelse.kind == ReplacementKind.EVENT and r.orelse.request is not None:
        out |= alpha.request_ids(r.orelse.request)
    else:
        out.add(i)
    return out


def _choice_meta(program: Program, alpha: _Alphabet) -> dict[str, object]:
    """What the livelock check needs to tell random choices from adversarial ones (verify/liveness.py):
    ``choice_groups``, per abstract event, one id per (event, finite payload): classes that differ only
    in real fields stand for one concrete event whose values are unknown; ``argmax_threads``, the
    indices of the DNN threads with `select argmax` (their scores, hence their choice, are unknown)."""
    keys: dict[tuple[str, tuple[tuple[str, Value], ...]], int] = {}
    groups = tuple(keys.setdefault((e.event, e.finite), len(keys)) for e in alpha.events)
    select = {d.name: d.select for d in program.dnns}
    argmax = tuple(i for i, a in enumerate(program.automata)
                   if a.kind == AutomatonKind.DNN and select.get(a.source, Select.ARGMAX) != Select.SAMPLE)
    return {"choice_groups": groups, "argmax_threads": argmax}


def _env_only_low(program: Program, alpha: _Alphabet, inputs: set[int]) -> bool:
    return True


__all__ = ["abstract", "Abstraction", "AbstractEvent", "BoolT", "IntT", "EnumVal"]
