"""Predicate abstraction: the IR's events -> a finite alphabet of abstract events -> numeric tables.

A family event (all fields finite) gives one abstract event per value combination.  A data-carrying
event gives one per combination of its finite fields times each feasible cube of the predicates the
program states over its real fields (z3, see cubes.py).  Every pattern, guard, request and `modify`
then becomes an exact set of abstract event ids, because the cubes partition the payload space.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import z3

from ..compiler.check import EventInfo
from ..compiler.ir import (
    AState,
    Automaton,
    EvField,
    IExpr,
    IsMatch,
    Lit,
    Local,
    Match,
    Op,
    Program,
    Replacement,
    Request,
    Require,
)
from ..compiler.types import BoolT, EnumVal, IntT, RealT, Value, VecT, domain, is_finite, show
from .cubes import CubeSet, enumerate_cubes, feasible_combinations, simplex
from .tables import ModifierTable, ProductTables, ThreadTable, bitset, words

COMPARE = ("<", "<=", ">", ">=", "==", "!=")


@dataclass(frozen=True)
class AbstractEvent:
    id: int
    event: str
    finite: tuple[tuple[str, Value], ...]      # values of the finite fields
    cube: int                                  # cube index (-1 for families)
    label: str
    witness: dict[str, object]                 # a concrete payload in this class
    unknown: bool = False                      # feasibility rests on a z3 `unknown`


@dataclass
class EventAbstraction:
    info: EventInfo
    variables: dict[str, z3.ArithRef]          # "lidar[3]" -> z3 const
    atoms: list[IExpr]                         # predicates over real fields, in cube order
    cubes: CubeSet | None
    ids: list[int] = field(default_factory=list)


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

    def counts(self) -> dict[str, int]:
        return {n: len(a.ids) for n, a in self.per_event.items()}


# ---------------------------------------------------------------- z3 translation

class _NoZ3(Exception):
    pass


def _real_leaves(e: IExpr, info: EventInfo) -> bool:
    """Whether an expression reads a real-valued field of the matched event."""
    if isinstance(e, EvField):
        f = info.field(e.field)
        return f is not None and isinstance(f.type, RealT | VecT)
    if isinstance(e, Op):
        return any(_real_leaves(a, info) for a in e.args)
    return False


def _has_local(e: IExpr) -> bool:
    if isinstance(e, Local):
        return True
    if isinstance(e, Op):
        return any(_has_local(a) for a in e.args)
    return False


def to_z3(e: IExpr, vars_: dict[str, z3.ArithRef], fixed: dict[str, Value] | None = None) -> z3.ExprRef:
    """z3 term of an expression over one event's fields (``vars_`` keyed `field` / `field[k]`)."""
    def resolve(f: EvField) -> z3.ExprRef:
        key = f.field + (f"[{f.index}]" if f.index is not None else "")
        if key in vars_:
            return vars_[key]
        if fixed is not None and f.field in fixed:
            return _lit_z3(fixed[f.field])
        raise _NoZ3(key)
    return to_z3_with(e, resolve)


def _lit_z3(v: Value) -> z3.ExprRef:
    if isinstance(v, bool):
        return z3.BoolVal(v)
    if isinstance(v, int | Fraction):
        f = Fraction(v)
        return z3.RealVal(f"{f.numerator}/{f.denominator}")
    raise _NoZ3(str(v))


def to_z3_with(e: IExpr, resolve: Callable[[EvField], z3.ExprRef]) -> z3.ExprRef:
    """z3 term of an expression; ``resolve`` gives the term of each event field it reads."""
    if isinstance(e, Lit):
        return _lit_z3(e.value)
    if isinstance(e, EvField):
        return resolve(e)
    if isinstance(e, Op):
        a = [to_z3_with(x, resolve) for x in e.args]
        op = e.op
        if op in ("+", "-", "*", "/"):
            return {"+": lambda: a[0] + a[1], "-": lambda: a[0] - a[1], "*": lambda: a[0] * a[1],
                    "/": lambda: a[0] / a[1]}[op]()
        if op == "neg":
            return -a[0]
        if op in COMPARE:
            return {"<": lambda: a[0] < a[1], "<=": lambda: a[0] <= a[1], ">": lambda: a[0] > a[1],
                    ">=": lambda: a[0] >= a[1], "==": lambda: a[0] == a[1], "!=": lambda: a[0] != a[1]}[op]()
        if op == "and":
            return z3.And(*a)
        if op == "or":
            return z3.Or(*a)
        if op == "not":
            return z3.Not(a[0])
        if op == "if":
            return z3.If(a[0], a[1], a[2])
        if op in ("min", "max"):
            out = a[0]
            for x in a[1:]:
                out = z3.If(x < out, x, out) if op == "min" else z3.If(x > out, x, out)
            return out
        if op == "abs":
            return z3.If(a[0] >= 0, a[0], -a[0])
        if op == "clip":
            return z3.If(a[0] < a[1], a[1], z3.If(a[0] > a[2], a[2], a[0]))
    raise _NoZ3(str(e))


def _atoms(e: IExpr | None, info: EventInfo, out: list[IExpr]) -> None:
    """Collect the maximal non-boolean subexpressions over real fields (the predicates)."""
    if e is None:
        return
    if isinstance(e, Op) and e.op in ("and", "or", "not", "if") and not (e.op == "if" and not _is_bool(e)):
        for a in e.args:
            _atoms(a, info, out)
        return
    if isinstance(e, Op) and e.op in COMPARE and _real_leaves(e, info) and not _has_local(e) and e not in out:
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
    if isinstance(e, IsMatch):
        yield from _expand(e.match)
    elif isinstance(e, Op):
        for a in e.args:
            yield from _guard_matches(a)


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
    out = []
    for f in info.fields:
        if isinstance(f.type, RealT):
            out.append((f.name, z3.Real(f"{info.name}.{f.name}")))
        elif isinstance(f.type, VecT):
            out.extend((f"{f.name}[{k}]", z3.Real(f"{info.name}.{f.name}[{k}]")) for k in range(f.type.size))
    return out


def _domain(info: EventInfo, vars_: dict[str, z3.ArithRef]) -> list[z3.BoolRef]:
    out: list[z3.BoolRef] = []
    for f in info.fields:
        t = f.type
        if isinstance(t, RealT | VecT):
            keys = [f.name] if isinstance(t, RealT) else [f"{f.name}[{k}]" for k in range(t.size)]
            for k in keys:
                if t.lo is not None:
                    out.append(vars_[k] >= z3.RealVal(f"{t.lo.numerator}/{t.lo.denominator}"))
                if t.hi is not None:
                    out.append(vars_[k] <= z3.RealVal(f"{t.hi.numerator}/{t.hi.denominator}"))
    return out


# ---------------------------------------------------------------- 3-valued evaluation over a class

def _eval3(e: IExpr, ev: EventAbstraction, finite: dict[str, Value], signs: tuple[bool, ...] | None,
           ctx: _Alphabet) -> object:
    """True / False / None (cannot tell) for a guard on one abstract event."""
    if isinstance(e, Lit):
        return e.value
    if isinstance(e, EvField):
        return finite.get(e.field) if e.index is None and e.var == "e" else None
    if isinstance(e, Local):
        return None
    if isinstance(e, IsMatch):
        return ctx.contains(e.match, ev.info.name, finite, signs)
    if e in ev.atoms and signs is not None:
        return signs[ev.atoms.index(e)]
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
    def __init__(self, program: Program, timeout_ms: int):
        self.program = program
        self.events: list[AbstractEvent] = []
        self.per_event: dict[str, EventAbstraction] = {}
        self.imprecise: list[str] = []
        self.unknown = False
        self.timeout_ms = timeout_ms
        self._cache: dict[tuple[Match, str], frozenset[int]] = {}
        self._images: dict[tuple[Request, tuple[tuple[str, int], ...]], frozenset[int]] = {}

    def build(self) -> None:
        p = self.program
        matches = [x for m in _all_matches(p) for x in _expand(m)]
        for name, info in p.events.items():
            ea = EventAbstraction(info, dict(_real_fields(info)), [], None)
            if ea.variables:
                for m in matches:
                    if m.event in (name, None):
                        _atoms(m.guard, info, ea.atoms)
                        for k, v in m.fixed:
                            f = info.field(k)
                            if f is not None and isinstance(f.type, RealT):
                                atom = Op("==", (EvField(k), Lit(v)))
                                if atom not in ea.atoms:
                                    ea.atoms.append(atom)
                for r in _all_requests(p):
                    if r.event == name:
                        for k, v in r.fixed:
                            f = info.field(k)
                            if f is not None and isinstance(f.type, RealT):
                                atom = Op("==", (EvField(k), Lit(v)))
                                if atom not in ea.atoms:
                                    ea.atoms.append(atom)
                preds = []
                for a in ea.atoms:
                    try:
                        preds.append(to_z3(a, ea.variables))
                    except _NoZ3:
                        preds.append(z3.Bool(f"opaque{len(preds)}"))
                        self.imprecise.append(f"predicate `{a}` on `{name}` is not in z3's fragment")
                ea.cubes = enumerate_cubes(_domain(info, ea.variables), preds, timeout_ms=self.timeout_ms,
                                           variables=list(ea.variables.values()))
                self.unknown = self.unknown or ea.cubes.any_unknown
            finite_fields = [f for f in info.fields if is_finite(f.type)]
            combos = list(itertools.product(*(domain(f.type) for f in finite_fields)))
            for combo in combos:
                fin = tuple((f.name, v) for f, v in zip(finite_fields, combo, strict=True))
                if ea.cubes is None:
                    label = name + ("(" + ", ".join(show(v) for v in combo) + ")" if combo else "")
                    self._add(ea, AbstractEvent(len(self.events), name, fin, -1, label, dict(fin)))
                else:
                    for ci, cube in enumerate(ea.cubes.cubes):
                        desc = _cube_text(ea.atoms, cube.signs)
                        head = ", ".join(show(v) for v in combo)
                        inner = f"{head}{'; ' if head and desc else ''}{desc}"
                        label = f"{name}({inner})" if inner else name
                        wit: dict[str, object] = dict(fin)
                        wit.update(_witness_payload(info, cube.witness))
                        self._add(ea, AbstractEvent(len(self.events), name, fin, ci, label, wit,
                                                    cube.status == "unknown"))
            self.per_event[name] = ea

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
                if signs is not None and atom in ea.atoms and not signs[ea.atoms.index(atom)]:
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

    def request_ids(self, r: Request, sources: dict[str, int] | None = None) -> frozenset[int]:
        """Classes a request can produce; a computed payload maps the classes of its sources (the
        carried or modified events) to every target class z3 cannot rule out."""
        base = self.ids(Match(r.event, r.fixed))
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
        fresh = {k: z3.Real(f"{prefix}:{k}") for k in ea.variables}
        pairs = [(v, fresh[k]) for k, v in ea.variables.items()]
        parts = [z3.substitute(d, *pairs) if pairs else d for d in _domain(ea.info, ea.variables)]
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
        out_vars = {k: z3.Real(f"out:{k}") for k in self.per_event[r.event].variables}
        for fname, expr in r.computed:
            if fname not in out_vars:
                raise _NoZ3(fname)  # a computed finite field: not followed
            solver.add(out_vars[fname] == to_z3_with(expr, resolve))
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
            term = to_z3_with(cond, resolve)
        except _NoZ3:
            return True
        solver.add(term if expect else z3.Not(term))
        return solver.check() != z3.unsat


_NEG = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}


def _expr_text(e: IExpr) -> str:
    """Source-like text of a predicate, with the event's fields named bare (`lidar[3] <= 11/50`)."""
    if isinstance(e, EvField):
        return e.field + (f"[{e.index}]" if e.index is not None else "")
    if isinstance(e, Lit):
        return show(e.value)
    if isinstance(e, Op):
        a = [_expr_text(x) for x in e.args]
        if e.op in COMPARE or e.op in ("+", "-", "*", "/", "and", "or"):
            return f" {e.op} ".join(a) if e.op in COMPARE else "(" + f" {e.op} ".join(a) + ")"
        if e.op == "neg":
            return "-" + a[0]
        if e.op == "not":
            return "not " + a[0]
        return f"{e.op}(" + ", ".join(a) + ")"
    return str(e)


def _cube_text(atoms: list[IExpr], signs: tuple[bool, ...]) -> str:
    parts = []
    for atom, sign in zip(atoms, signs, strict=True):
        if sign or not (isinstance(atom, Op) and atom.op in _NEG):
            parts.append(_expr_text(atom) if sign else f"not {_expr_text(atom)}")
        else:
            parts.append(_expr_text(Op(_NEG[atom.op], atom.args)))
    return ", ".join(parts)


def _witness_payload(info: EventInfo, w: dict[str, Value]) -> dict[str, object]:
    out: dict[str, object] = {}
    for f in info.fields:
        t = f.type
        if isinstance(t, RealT):
            out[f.name] = w.get(f"{info.name}.{f.name}", t.lo if t.lo is not None else Fraction(0))
        elif isinstance(t, VecT):
            out[f.name] = [w.get(f"{info.name}.{f.name}[{k}]", t.lo if t.lo is not None else Fraction(0))
                           for k in range(t.size)]
    return out


# ---------------------------------------------------------------- tables

def _mask(ids: Iterable[int], n: int) -> np.ndarray:
    return bitset(sorted(set(ids)), n)


def _dnn_combos(alpha: _Alphabet, a: Automaton, program: Program) -> list[tuple[int, ...]] | None:
    """For a classifier DNN: the jointly feasible (one class per enum value) score choices."""
    d = next((x for x in program.dnns if x.name == a.source), None)
    if d is None or d.classifier is None or len(d.outputs) != 1:
        return None
    out_ev = d.outputs[0]
    ea = alpha.per_event[out_ev]
    enum_field, score = d.classifier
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
    for v in values:
        var = z3.Real(f"{out_ev}.{score}#{show(v)}")
        scores.append(var)
        vmap = {score: var}
        preds = [to_z3(atom, vmap) for atom in ea.atoms]
        dom = [var >= 0, var <= 1]
        groups.append((dom, enumerate_cubes(dom, preds, timeout_ms=alpha.timeout_ms, variables=[var])))
    combos = feasible_combinations(groups, simplex(scores), timeout_ms=alpha.timeout_ms)
    out = []
    for combo in combos:
        ids = []
        for v, (_, cs), ci in zip(values, groups, combo, strict=True):
            signs = cs.cubes[ci].signs
            hit = [i for i in by_value[v] if ea.cubes.cubes[alpha.events[i].cube].signs == signs]
            ids.extend(hit)
        out.append(tuple(ids))
    return out


def _thread_table(a: Automaton, alpha: _Alphabet, program: Program, inputs: set[int], n: int, W: int
                  ) -> tuple[ThreadTable, list[AState]]:
    """One automaton's tables.  A state that reads an event bound at an earlier sync (``carries``)
    is split into one table state per abstract class of that event (LANGUAGE.md §10), so requests
    computed from it and tests on it are decided per class.  A classifier DNN's decide state is
    split into one table state per feasible joint choice of scores."""
    combos = _dnn_combos(alpha, a, program) if a.kind == "dnn" else None
    index: dict[tuple[int, tuple[tuple[str, int], ...]], int] = {}
    keys: list[tuple[int, tuple[tuple[str, int], ...]]] = []

    def state_id(s: int, kappa: tuple[tuple[str, int], ...]) -> int:
        k = (s, kappa)
        if k not in index:
            index[k] = len(keys)
            keys.append(k)
        return index[k]

    def carried(t: int, kappa: dict[str, int], bind: str | None, ev: int) -> list[tuple[tuple[str, int], ...]]:
        options: list[list[tuple[str, int]]] = []
        for b, name in a.states[t].carries:
            if bind == b:
                options.append([(b, ev)])
            elif b in kappa:
                options.append([(b, kappa[b])])
            else:  # not known here: any class of its event
                options.append([(b, i) for i in alpha.per_event[name].ids])
        return [tuple(c) for c in itertools.product(*options)]

    if combos is not None:
        for s in range(1 + len(combos)):
            state_id(s, ())
    else:
        state_id(0, ())
    rows: list[tuple[np.ndarray, np.ndarray, dict[int, list[int]], AState]] = []
    k = 0
    while k < len(keys):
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
        blk = _mask(bl - inputs if a.kind != "environment" else bl, n)
        row: dict[int, list[int]] = {}
        decided: set[int] = set()
        for e in st.edges:
            ids = set(alpha.ids(e.match)) - decided
            if not e.may_skip:  # a guard on a real local may not hold: later clauses still get the event
                decided |= ids
            for i in sorted(ids):
                targets: list[int] = []
                if combos is not None:
                    targets = [state_id(t, ()) for t in range(1, 1 + len(combos))] if s == 0 else [state_id(0, ())]
                else:
                    for br in e.branches:
                        if not all(alpha.require_possible(x.cond, x.expect, kappa) for x in br.steps
                                   if isinstance(x, Require)):
                            continue
                        for kap2 in carried(br.target, kappa, e.bind, i):
                            targets.append(state_id(br.target, kap2))
                    if e.may_skip:
                        targets.append(k)
                row[i] = list(dict.fromkeys(targets))
        rows.append((req, blk, row, st))
        k += 1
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


def abstract(program: Program, *, timeout_ms: int = 2000) -> Abstraction:
    """Build the abstract alphabet and the explorer's tables for a lowered program."""
    alpha = _Alphabet(program, timeout_ms)
    alpha.build()
    n = len(alpha.events)
    W = words(n)
    inputs = {i for name in program.inputs for i in alpha.per_event[name].ids}
    threads: list[ThreadTable] = []
    state_of: list[list[AState]] = []
    for a in program.automata:
        table, states = _thread_table(a, alpha, program, inputs, n, W)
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
        for s, st in enumerate(a.states):
            taken: set[int] = set()
            for e in st.edges:
                eids = alpha.ids(e.match) - taken
                taken |= eids
                for i in eids:
                    nxt[s, i] = e.targets[0]
            done: set[int] = set()
            for mr in st.modifies:
                ids: set[int] = set()
                for m in mr.matches:
                    ids |= alpha.ids(m)
                ids -= done
                done |= ids
                r = mr.replacement
                for i in ids:
                    if r.kind == "self":
                        continue
                    if r.kind == "event":
                        assert r.request is not None
                        kind[s, i] = 1
                        mask[s, i] = _mask(alpha.request_ids(r.request, {"src": i, "e": i}), n)
                    else:
                        kind[s, i] = 2
                        cand: set[int] = set()
                        for m in r.pick:
                            cand |= alpha.ids(m)
                        mask[s, i] = _mask(cand, n)
                        if r.orelse is not None and r.orelse.kind == "event" and r.orelse.request is not None:
                            fb[s, i] = _mask(alpha.request_ids(r.orelse.request), n)
        mods.append(ModifierTable(a.name, tuple(st.name for st in a.states), nxt, kind, mask, fb, (),
                                  tuple(st.span for st in a.states)))
    low = _mask(inputs, n) if inputs else None
    # the environment's input requests are the only "low" ones; a scenario's `replay` request is not
    env_only = _env_only_low(program, alpha, inputs)
    tables = ProductTables(tuple(e.label for e in alpha.events), tuple(threads), tuple(mods),
                           low if env_only else low, program.strategy == "priority")
    return Abstraction(program, alpha.events, alpha.per_event, tables, program.automata, program.modifiers,
                       state_of, sorted(set(alpha.imprecise)), alpha.unknown)


def _env_only_low(program: Program, alpha: _Alphabet, inputs: set[int]) -> bool:
    return True


__all__ = ["abstract", "Abstraction", "AbstractEvent", "BoolT", "IntT", "EnumVal"]
