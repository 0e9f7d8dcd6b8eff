"""Concrete replay of a counterexample through the program's exact semantics (issue 13).

The explorer works on an abstraction: event payloads are classes (cubes of predicates), real locals are
not tracked, predicates outside z3's fragment are opaque.  A trace it reports may therefore be one the
program cannot perform.  Before a violation is reported as definite, this module walks the trace with
concrete payloads (the witness of each abstract event, or the value a request computes) through the IR
automata -- requests, blocks, edges in order with their guards, branches with ``Require``/``SetLocal``
on real locals, kept events (``bind``), modifiers and their ``modify`` rules, the environment and the
DNNs -- evaluating every expression with :func:`compiler.ir.evaluate` / :func:`compiler.ir.matches`,
the evaluator the runtime shares.  At every step the event must be requested and not blocked (and
selectable under the input-last rule and the priority strategy); at the end the violation must hold
concretely.  Where the replay cannot tell (a DNN's black-box output, a guard z3 cannot decide for an
"any value" request), it says so instead of guessing.

The replay is independent of the tables: it never reads the explorer's transition arrays, only the
IR and the abstract events' witnesses, so it is a second opinion, not a repetition.
"""

from __future__ import annotations

import itertools
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from ..compiler.errors import BpcError, IncompleteError
from ..compiler.ir import (
    EVENT,
    SOURCE,
    AState,
    Automaton,
    AutomatonKind,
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
    SetLocal,
    Strategy,
    evaluate,
    matches,
    walk,
)
from ..compiler.lazy import lazy_module
from ..compiler.program import EventInfo
from ..compiler.types import BoolT, EnumT, EnumVal, IntT, RealT, Value, VecT, domain, is_finite, show
from .abstraction import _NoZ3, to_z3_with

if TYPE_CHECKING:
    import z3
else:
    z3 = lazy_module("z3")          # imported by the first replay that solves for a payload

__all__ = ["Replay", "replay_violation", "ConcreteEvent"]

Payload = dict[str, Any]


@dataclass(frozen=True)
class ConcreteEvent:
    name: str
    payload: tuple[tuple[str, Any], ...]

    @property
    def p(self) -> dict[str, Any]:
        return dict(self.payload)

    def pair(self) -> tuple[str, dict[str, Any]]:
        return self.name, dict(self.payload)

    def key(self) -> str:
        return show_event(self.name, self.p)


def _freeze(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def make_event(name: str, payload: Mapping[str, Any]) -> ConcreteEvent:
    return ConcreteEvent(name, tuple((k, _freeze(v)) for k, v in payload.items()))


def show_event(name: str, p: Mapping[str, Any]) -> str:
    if not p:
        return name
    return name + "(" + ", ".join(f"{k}={_show(v)}" for k, v in p.items()) + ")"


def _show(v: Any) -> str:
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    if isinstance(v, Fraction) and v.denominator != 1:
        return f"{float(v):.6g}"
    return show(v) if isinstance(v, bool | int | Fraction | EnumVal | str) else str(v)


class Undecided(IncompleteError):
    """The replay cannot tell (an expression it cannot evaluate, a z3 `unknown`, a black box)."""


class _Diverged(BpcError):
    def __init__(self, step: int, reason: str) -> None:
        super().__init__(reason)
        self.step = step
        self.reason = reason


@dataclass
class Replay:
    """The verdict of one replay.  ``reproduced`` False with ``undecided`` True: it could not tell."""

    reproduced: bool
    step: int | None = None
    reason: str = ""
    undecided: bool = False
    assumptions: list[str] = field(default_factory=list)
    payloads: list[dict[str, Any]] = field(default_factory=list)   # the concrete payload of each step

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"reproduced": self.reproduced}
        if not self.reproduced:
            out["step"] = self.step
            out["reason"] = self.reason
            if self.undecided:
                out["undecided"] = True
        if self.assumptions:
            out["assumptions"] = list(self.assumptions)
        return out


# ---------------------------------------------------------------- concrete evaluation

@dataclass
class _Env:
    """What names mean for one automaton at one moment."""

    locals: Mapping[str, Value]
    caps: Mapping[str, ConcreteEvent]
    src: ConcreteEvent | None = None
    modify: bool = False


def _event_of(var: str, env: _Env, current: ConcreteEvent | None) -> ConcreteEvent:
    if var == EVENT:
        if current is None:
            raise Undecided("an event field is read where there is no event")
        return current
    if var == SOURCE and env.src is not None:
        return env.src
    if var in env.caps:
        return env.caps[var]
    if env.modify and env.src is not None:
        return env.src
    raise Undecided(f"the event bound as `{var}` is read before it was bound")


def _field_lit(ev: ConcreteEvent, fname: str, index: int | None) -> Lit:
    p = ev.p
    if fname not in p:
        raise Undecided(f"`{ev.name}` has no field `{fname}`")
    v = p[fname]
    if index is not None:
        v = v[index]
        v = v if isinstance(v, Fraction) else Fraction(v)
    return Lit(v)


def _subst(e: IExpr, env: _Env, current: ConcreteEvent | None) -> IExpr:
    """The expression with every name but the current event's fields replaced by its value."""
    if isinstance(e, Lit):
        return e
    if isinstance(e, EvField):
        if e.var == EVENT:
            return e
        return _field_lit(_event_of(e.var, env, current), e.field, e.index)
    if isinstance(e, Local):
        if e.name in env.locals:
            return Lit(env.locals[e.name])
        return Lit(_event_of(e.name, env, current).key())
    if isinstance(e, EventRef):
        return Lit(_event_of(e.var, env, current).key())
    if isinstance(e, IsMatch):
        return IsMatch(_subst_match(e.match, env, current))
    if isinstance(e, IsEvent):
        if e.var == EVENT:
            return IsMatch(_subst_match(e.match, env, current))
        try:
            ev = _event_of(e.var, env, current)
        except Undecided:
            return Lit(False)
        return Lit(bool(_matches(e.match, ev, env)))
    return Op(e.op, tuple(_subst(a, env, current) for a in e.args), e.span)


def _subst_match(m: Match, env: _Env, current: ConcreteEvent | None) -> Match:
    return Match(m.event, m.fixed, tuple(_subst_match(x, env, current) for x in m.excepts),
                 _subst(m.guard, env, current) if m.guard is not None else None)


def _no_local(name: str) -> Value:
    raise Undecided(f"local `{name}` has no value")


def value(e: IExpr, env: _Env, current: ConcreteEvent | None) -> Value:
    """The concrete value of an expression (compiler.ir.evaluate after binding every name)."""
    try:
        return evaluate(_subst(e, env, current), current.pair() if current is not None else None, _no_local)
    except Undecided:
        raise
    except Exception as exc:  # noqa: BLE001 - a FoldError, a type error: the replay cannot evaluate it
        raise Undecided(f"`{e}` cannot be evaluated: {exc}") from None


def _matches(m: Match, ev: ConcreteEvent, env: _Env) -> bool:
    try:
        return matches(_subst_match(m, env, ev), ev.pair(), _no_local)
    except Undecided:
        raise
    except Exception as exc:  # noqa: BLE001
        raise Undecided(f"`{m}` cannot be evaluated on {ev.key()}: {exc}") from None


# ---------------------------------------------------------------- z3 over one event's free fields

def _z3(e: IExpr, fields: Mapping[str, z3.ExprRef]) -> z3.ExprRef:
    """z3 term of an expression whose only names are the current event's fields (after _subst): the
    abstraction's translation (one z3 semantics for both), without its abstracted functions."""

    def resolve(f: EvField) -> z3.ExprRef:
        key = f.field + (f"[{f.index}]" if f.index is not None else "")
        if key in fields:
            return fields[key]
        raise _NoZ3(key)

    return to_z3_with(e, resolve)


def _frac_val(v: z3.ExprRef) -> Fraction:
    if z3.is_int_value(v):
        return Fraction(v.as_long())
    if z3.is_rational_value(v):
        return Fraction(v.numerator_as_long(), v.denominator_as_long())
    if z3.is_algebraic_value(v):
        return Fraction(v.approx(20).as_fraction())
    raise Undecided(f"z3 value {v} is not a number")


# ---------------------------------------------------------------- the replay

@dataclass
class _Cand:
    event: ConcreteEvent
    by: list[int]
    prio: int
    free: tuple[str, ...]           # fields no request fixed: "any value" (the witness chose one)
    black_box: str | None = None    # a DNN or the environment chose the free fields


#: what the model scored on a DNN's input: its label field, its score field, label value -> score
DnnScores = tuple[str, str, Mapping[Any, Any]]


class _World:
    """The concrete state of every automaton: IR state, real locals, kept events; plus the last inputs."""

    def __init__(self, program: Program) -> None:
        self.program = program
        self.autos: tuple[Automaton, ...] = tuple(program.automata) + tuple(program.modifiers)
        self.n_threads = len(program.automata)
        self.cur = [0] * len(self.autos)
        self.loc: list[dict[str, Value]] = []
        self.caps: list[dict[str, ConcreteEvent]] = [{} for _ in self.autos]
        self.last_input: dict[str, ConcreteEvent] = {}
        self.inputs = set(program.inputs)
        self.last_errors: list[tuple[int, str]] = []
        # `bpc check --dnn`: per dnn, (label field, score field, label -> score) the model gave on the
        # current step's input, so each output the DNN requests carries its own real score
        self.dnn_scores: dict[str, DnnScores] = {}
        for a in self.autos:
            loc: dict[str, Value] = {}
            for name, ex in a.initial_locals:
                loc[name] = value(ex, _Env(loc, {}), None)
            self.loc.append(loc)

    def snapshot(self) -> tuple[Any, ...]:
        return (tuple(self.cur), tuple(tuple(sorted(loc.items())) for loc in self.loc),
                tuple(tuple(sorted((k, v.key()) for k, v in c.items())) for c in self.caps))

    def state(self, i: int) -> AState:
        return self.autos[i].states[self.cur[i]]

    def env(self, i: int, src: ConcreteEvent | None = None, modify: bool = False) -> _Env:
        return _Env(self.loc[i], self.caps[i], src, modify)

    # --- requests and blocks
    def requested(self, name: str | None, fill: Mapping[str, Any] | None) -> list[_Cand]:
        """Concrete requested events (of one name, or all); free fields from ``fill`` (else the domain's
        first value -- only used for 'is anything requested' questions)."""
        out: dict[str, _Cand] = {}
        for i in range(self.n_threads):
            a = self.autos[i]
            st = self.state(i)
            for r in st.requests:
                if name is not None and r.event != name:
                    continue
                c = self._request_event(i, a, st, r, fill)
                if c is None:
                    continue
                k = c.event.key()
                if k in out:
                    out[k].by.append(i)
                    out[k].prio = max(out[k].prio, c.prio)
                else:
                    out[k] = c
        return list(out.values())

    def _request_event(self, i: int, a: Automaton, st: AState, r: Request, fill: Mapping[str, Any] | None
                       ) -> _Cand | None:
        info = self.program.events[r.event]
        if r.replay:
            last = self.last_input.get(r.event)
            return None if last is None else _Cand(last, [i], st.priority, ())
        fixed = dict(r.fixed)
        env = self.env(i)
        for k, ex in r.computed:
            fixed[k] = value(ex, env, None)
        payload: Payload = {}
        free: list[str] = []
        for f in info.fields:
            if f.name in fixed:
                payload[f.name] = fixed[f.name]
            else:
                free.append(f.name)
                payload[f.name] = (fill or {}).get(f.name, _first_value(f.type))
        known = self.dnn_scores.get(a.source) if a.kind == AutomatonKind.DNN else None
        if known is not None and known[1] in free and payload.get(known[0]) in known[2]:
            payload[known[1]] = known[2][payload[known[0]]]     # the score the model gave this label
        bb = None
        if free and a.kind == AutomatonKind.DNN:
            bb = f"the DNN `{a.source}` may output {{}}"
        return _Cand(make_event(r.event, payload), [i], st.priority, tuple(free), bb)

    def blockers(self, ev: ConcreteEvent) -> list[int]:
        """Threads whose current state blocks a concrete event (scenarios never block inputs)."""
        out = []
        is_input = ev.name in self.inputs
        for i in range(self.n_threads):
            a = self.autos[i]
            if is_input and a.kind != AutomatonKind.ENVIRONMENT:
                continue
            env = self.env(i)
            if any(_matches(b, ev, env) for b in self.state(i).blocks):
                out.append(i)
        return out

    # --- modifiers
    def modify(self, ev: ConcreteEvent, fill_final: Mapping[str, Any], enabled: Sequence[ConcreteEvent],
               prefer: Any) -> tuple[ConcreteEvent, list[str]]:
        changed: list[str] = []
        for j in range(self.n_threads, len(self.autos)):
            a = self.autos[j]
            st = self.state(j)
            env = self.env(j, src=ev, modify=True)
            for mr in st.modifies:
                if any(_matches(m, ev, _Env(env.locals, env.caps, None, True)) for m in mr.matches):
                    new = self._replace(mr.replacement, ev, j, fill_final, enabled, prefer)
                    if new.key() != ev.key():
                        changed.append(a.source)
                    ev = new
                    break
        return ev, changed

    def _replace(self, r: Replacement, src: ConcreteEvent, j: int, fill: Mapping[str, Any],
                 enabled: Sequence[ConcreteEvent], prefer: Any) -> ConcreteEvent:
        env = self.env(j, src=src, modify=True)
        if r.kind == ReplacementKind.SELF:
            return src
        if r.kind == ReplacementKind.EVENT:
            assert r.request is not None
            info = self.program.events[r.request.event]
            fixed = dict(r.request.fixed)
            for k, ex in r.request.computed:
                fixed[k] = value(ex, env, None)
            payload = {f.name: fixed[f.name] if f.name in fixed else fill.get(f.name, _first_value(f.type))
                       for f in info.fields}
            return make_event(r.request.event, payload)
        picks = [e for e in enabled if any(_matches(m, e, env) for m in r.pick)]
        if not picks:
            return self._replace(r.orelse, src, j, fill, enabled, prefer) if r.orelse is not None else src
        picks.sort(key=lambda e: 0 if prefer(e) else 1)
        return picks[0]

    # --- transitions
    def transition(self, ev: ConcreteEvent) -> list[tuple[int, str]]:
        """Take the event in every automaton; the (automaton, error kind) of each error state entered."""
        errors: list[tuple[int, str]] = []
        if ev.name in self.inputs:
            self.last_input[ev.name] = ev
        for i, a in enumerate(self.autos):
            st = self.state(i)
            env = self.env(i)
            for edge in st.edges:
                if edge.match.event not in (None, ev.name) or not _matches(edge.match, ev, env):
                    continue
                target = -1
                for br in edge.branches:
                    tmp = dict(self.loc[i])
                    ok = True
                    for step in br.steps:
                        v = value(step.cond if isinstance(step, Require) else step.value, _Env(tmp, self.caps[i]),
                                  ev)
                        if isinstance(step, Require):
                            if bool(v) != step.expect:
                                ok = False
                                break
                        else:
                            assert isinstance(step, SetLocal)
                            tmp[step.name] = v
                    if ok:
                        self.loc[i] = tmp
                        target = br.target
                        break
                if target < 0:
                    break
                if edge.bind is not None:
                    self.caps[i][edge.bind] = ev
                self.cur[i] = target
                if a.states[target].error is not None:
                    errors.append((i, a.states[target].error_kind))
                break
        return errors

    def hot(self, i: int) -> bool:
        return self.state(i).hot


def _first_value(t: Any) -> Any:
    if isinstance(t, RealT):
        return t.lo if t.lo is not None else Fraction(0)
    if isinstance(t, VecT):
        return tuple(t.lo if t.lo is not None else Fraction(0) for _ in range(t.size))
    if isinstance(t, IntT):
        return t.lo if t.lo is not None else 0
    if isinstance(t, BoolT):
        return False
    if isinstance(t, EnumT):
        return EnumVal(t.name, t.members[0])
    return ""


def _finite_options(t: Any) -> list[Any] | None:
    if isinstance(t, BoolT):
        return [False, True]
    if isinstance(t, EnumT):
        return [EnumVal(t.name, m) for m in t.members]
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None and t.hi - t.lo <= 64:
        return list(range(t.lo, t.hi + 1))
    return None


class _Replayer:
    def __init__(self, ab: Any, timeout_ms: int = 2000, attempt: int = 0,
                 fills: Mapping[int, Mapping[str, Any]] | None = None,
                 scores: Mapping[int, Mapping[str, DnnScores]] | None = None) -> None:
        self.ab = ab
        self.fills = dict(fills or {})
        self.scores = dict(scores or {})
        self.program: Program = ab.program
        self.timeout_ms = timeout_ms
        self.assumptions: list[str] = []
        self.payloads: list[dict[str, Any]] = []
        self.attempt = attempt
        self.rng = random.Random(attempt)

    def fill_for(self, w: _World, name: str, sel: int) -> dict[str, Any]:
        """Values for the fields a request leaves free ("any value").  The first attempt takes the
        abstract event's witness; later ones try other points of the same class (the domain's ends,
        then seeded random points), since a later step may need a particular value of the class."""
        wit = self.witness(sel)
        if self.attempt == 0:
            return wit
        info: EventInfo = self.program.events[name]
        for trial in range(24):
            fill = dict(wit)
            for f in info.fields:
                t = f.type
                if isinstance(t, RealT) and t.lo is not None and t.hi is not None:
                    fill[f.name] = self._point(t.lo, t.hi, trial)
                elif isinstance(t, VecT) and t.lo is not None and t.hi is not None:
                    fill[f.name] = tuple(self._point(t.lo, t.hi, trial) for _ in range(t.size))
            cands = w.requested(name, fill)
            if any(c.free and self.in_class(c.event, sel) is True for c in cands):
                return fill
        return wit

    def _point(self, lo: Fraction, hi: Fraction, trial: int) -> Fraction:
        if trial == 0:
            return hi if self.attempt % 2 else lo
        if trial == 1:
            return lo if self.attempt % 2 else hi
        return lo + (hi - lo) * Fraction(self.rng.randrange(0, 1001), 1000)

    # --- abstract classes
    def in_class(self, ev: ConcreteEvent, aid: int) -> bool | None:
        """Whether a concrete event lies in abstract event ``aid``'s class (None: cannot tell)."""
        a = self.ab.events[aid]
        if ev.name != a.event:
            return False
        p = ev.p
        for k, v in a.finite:
            if k in p and not _same(p[k], v):
                return False
        ea = self.ab.per_event.get(a.event)
        cubes = getattr(ea, "cubes", None)
        if cubes is None or a.cube < 0:
            return True
        try:
            signs = cubes.cubes[a.cube].signs
            for atom, sign in zip(ea.atoms, signs, strict=True):
                if bool(value(atom, _Env({}, {}), ev)) != bool(sign):
                    return False
        except Undecided:
            return None
        except Exception:  # noqa: BLE001 - an abstraction layout this replay does not know: cannot tell
            return None
        return True

    def witness(self, aid: int) -> dict[str, Any]:
        if aid < 0 or aid >= len(self.ab.events):
            return {}
        return {k: _freeze(v) for k, v in self.ab.events[aid].witness.items()}

    # --- enabledness
    def some_unblocked(self, w: _World, c: _Cand) -> tuple[bool | None, ConcreteEvent | None]:
        """Whether some value of the candidate's free fields gives an event nobody blocks."""
        if not w.blockers(c.event):
            return True, c.event
        if not c.free:
            return False, None
        info: EventInfo = self.program.events[c.event.name]
        base = c.event.p
        # first the abstract classes' witnesses: concrete, cheap, and usually enough
        for aid in self.ab.per_event[c.event.name].ids:
            wit = self.witness(aid)
            p = {k: (wit.get(k, base[k]) if k in c.free else base[k]) for k in base}
            ev = make_event(c.event.name, p)
            if not w.blockers(ev):
                return True, ev
        return self._z3_unblocked(w, c, info)

    def _z3_unblocked(self, w: _World, c: _Cand, info: EventInfo) -> tuple[bool | None, ConcreteEvent | None]:
        base = c.event.p
        free = [f for f in info.fields if f.name in c.free]
        wide = [f for f in free if isinstance(f.type, IntT) and _finite_options(f.type) is None]
        finite_free = [f for f in free if is_finite(f.type) and f not in wide]
        opts = []
        for f in finite_free:
            o = _finite_options(f.type)
            if o is None:
                try:
                    o = list(domain(f.type))
                except Exception:  # noqa: BLE001
                    raise Undecided(f"the domain of `{info.name}.{f.name}` is too wide to search") from None
                if len(o) > 4096:
                    raise Undecided(f"the domain of `{info.name}.{f.name}` is too wide to search")
            opts.append(o)
        combos = list(itertools.product(*opts))
        if len(combos) > 4096:
            raise Undecided(f"too many value combinations of `{info.name}` to search")
        undecided = False
        for combo in combos:
            p = dict(base)
            p.update({f.name: v for f, v in zip(finite_free, combo, strict=True)})
            vars_: dict[str, z3.ExprRef] = {}
            dom: list[z3.BoolRef] = []
            for f in wide:
                t = f.type
                xi = z3.Int(f"{info.name}.{f.name}")
                vars_[f.name] = xi
                if t.lo is not None:
                    dom.append(xi >= t.lo)
                if t.hi is not None:
                    dom.append(xi <= t.hi)
            for f in free:
                t = f.type
                if isinstance(t, RealT | VecT):
                    keys = [f.name] if isinstance(t, RealT) else [f"{f.name}[{k}]" for k in range(t.size)]
                    for key in keys:
                        x = z3.Real(f"{info.name}.{key}")
                        vars_[key] = x
                        if t.lo is not None:
                            dom.append(x >= z3.RealVal(f"{t.lo.numerator}/{t.lo.denominator}"))
                        if t.hi is not None:
                            dom.append(x <= z3.RealVal(f"{t.hi.numerator}/{t.hi.denominator}"))
            placeholder = make_event(info.name, p)
            s = z3.Solver()
            s.set("timeout", self.timeout_ms)
            s.add(*dom)
            try:
                for i in range(w.n_threads):
                    a = w.autos[i]
                    if info.name in w.inputs and a.kind != AutomatonKind.ENVIRONMENT:
                        continue
                    env = w.env(i)
                    for b in w.state(i).blocks:
                        s.add(z3.Not(self._match_z3(b, placeholder, env, vars_)))
            except (_NoZ3, Undecided):
                undecided = True
                continue
            verdict = s.check()
            if verdict == z3.sat:
                model = s.model()
                for f in free:
                    t = f.type
                    if f in wide:
                        p[f.name] = int(_frac_val(model.eval(vars_[f.name], model_completion=True)))
                    elif isinstance(t, RealT):
                        p[f.name] = _frac_val(model.eval(vars_[f.name], model_completion=True))
                    elif isinstance(t, VecT):
                        p[f.name] = tuple(_frac_val(model.eval(vars_[f"{f.name}[{k}]"], model_completion=True))
                                          for k in range(t.size))
                ev = make_event(info.name, p)
                try:
                    if not w.blockers(ev):
                        return True, ev
                except Undecided:
                    pass
                undecided = True  # z3 and the concrete evaluator disagree (e.g. rounding): do not guess
            elif verdict == z3.unknown:
                undecided = True
        if undecided:
            raise Undecided(f"whether some value of `{info.name}` is unblocked (a guard outside z3's fragment)")
        return False, None

    def _match_z3(self, m: Match, placeholder: ConcreteEvent, env: _Env, vars_: Mapping[str, z3.ExprRef]
                  ) -> z3.ExprRef:
        """z3 formula of "the event (free fields = vars_) is in Match m" under env."""
        if m.event is not None and m.event != placeholder.name:
            return z3.BoolVal(False)
        parts: list[z3.ExprRef] = []
        p = placeholder.p
        for k, v in m.fixed:
            if k in vars_:
                x = vars_[k]
                parts.append((z3.ToReal(x) if z3.is_int(x) else x) == _z3(Lit(v), {}))
            elif k in p and not _same(p[k], v):
                return z3.BoolVal(False)
        if m.event is None:
            for x in m.excepts:
                parts.append(z3.Not(self._match_z3(x, placeholder, env, vars_)))
        if m.guard is not None:
            g = _subst(m.guard, env, placeholder)
            g = _bind_fields(g, p, vars_)
            parts.append(_z3(g, vars_))
        return z3.And(*parts) if parts else z3.BoolVal(True)

    # --- one step
    def step(self, w: _World, k: int, sel: int, fin: int) -> ConcreteEvent:
        """Take step ``k`` (1-based) selecting abstract event ``sel``, triggering ``fin``."""
        ab = self.ab
        name = ab.events[sel].event
        w.dnn_scores = dict(self.scores.get(k, {}))
        fill = {a: _freeze(b) for a, b in self.fills[k].items()} if k in self.fills else self.fill_for(w, name, sel)
        cands = w.requested(name, fill)
        if not cands:
            raise _Diverged(k, f"{ab.events[sel].label} is not requested by any scenario in this state")
        ranked = sorted(cands, key=lambda c: {True: 0, None: 1, False: 2}[self.in_class(c.event, sel)])
        chosen = None
        why = ""
        for c in ranked:
            blk = w.blockers(c.event)
            if blk:
                why = f"{c.event.key()} is blocked by {', '.join(w.autos[i].name for i in blk)}"
                continue
            chosen = c
            break
        if chosen is None:
            raise _Diverged(k, why)
        self._selectable(w, k, chosen)
        if chosen.black_box and chosen.free:
            self.assumptions.append(f"step {k}: " + chosen.black_box.format(chosen.event.key()))
        enabled = self._enabled_events(w, fin)
        final, changed = w.modify(chosen.event, self.witness(fin), enabled, lambda e: self.in_class(e, fin))
        if final.name != ab.events[fin].event:
            raise _Diverged(k, f"the modifiers turn {chosen.event.key()} into {final.key()}, not into "
                            f"{ab.events[fin].label}")
        if changed:
            blk = w.blockers(final)
            if blk:
                raise _Diverged(k, f"a modifier's result {final.key()} is blocked by "
                                f"{', '.join(w.autos[i].name for i in blk)}")
        self.payloads.append(final.p)
        w.last_errors = w.transition(final)
        return final

    def _enabled_events(self, w: _World, fin: int) -> list[ConcreteEvent]:
        """Enabled concrete events a `pick` may choose from; "any value" requests of the final event's
        name take that abstract event's witness, so the pick can land in its class."""
        out: dict[str, ConcreteEvent] = {}
        name = self.ab.events[fin].event if 0 <= fin < len(self.ab.events) else None
        for c in (w.requested(name, self.witness(fin)) if name is not None else []) + w.requested(None, None):
            if c.event.key() not in out and not w.blockers(c.event):
                out[c.event.key()] = c.event
        return list(out.values())

    def _selectable(self, w: _World, k: int, chosen: _Cand) -> None:
        """Inputs come last (only when no internal event is enabled); `strategy priority` picks the highest."""
        is_input = chosen.event.name in w.inputs
        prio = self.program.strategy == Strategy.PRIORITY
        if not is_input and not prio:
            return
        for c in w.requested(None, None):
            if c.event.name in w.inputs:
                if not prio or is_input is False or c.prio <= chosen.prio:
                    continue
            elif not is_input and (not prio or c.prio <= chosen.prio):
                continue
            try:
                ok, ev = self.some_unblocked(w, c)
            except Undecided as exc:
                raise Undecided(f"step {k}: whether {c.event.name} could be selected instead: {exc}") from None
            if ok:
                assert ev is not None
                what = "an internal event" if is_input and c.event.name not in w.inputs else "a higher-priority event"
                raise _Diverged(k, f"{chosen.event.key()} cannot be selected: {what}, {ev.key()}, is enabled")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, EnumVal | bool) or isinstance(b, EnumVal | bool):
        return bool(a == b)
    try:
        return Fraction(a) == Fraction(b)
    except (TypeError, ValueError):
        return bool(a == b)


def _bind_fields(e: IExpr, p: Mapping[str, Any], vars_: Mapping[str, z3.ExprRef]) -> IExpr:
    """Replace the current event's fields that are not free (not in vars_) by their values."""
    if isinstance(e, EvField):
        key = e.field + (f"[{e.index}]" if e.index is not None else "")
        if key in vars_:
            return e
        if e.field in p:
            v = p[e.field]
            if e.index is not None:
                v = Fraction(v[e.index])
            return Lit(v)
        return e
    if isinstance(e, Op):
        return Op(e.op, tuple(_bind_fields(a, p, vars_) for a in e.args), e.span)
    if isinstance(e, IsMatch | IsEvent):
        raise _NoZ3("is")
    return e


# ---------------------------------------------------------------- the final checks

ATTEMPTS = 6   # the witnesses first, then other points of the same classes
CYCLE_REPEATS = 25  # how often a cycle whose locals change is replayed before the replay gives up


def replay_violation(ab: Any, v: Any, steps: Sequence[Any], attempts: int = ATTEMPTS,
                     fills: Mapping[int, Mapping[str, Any]] | None = None,
                     scores: Mapping[int, Mapping[str, DnnScores]] | None = None) -> Replay:
    """Replay one explorer violation (``steps``: its trace) concretely; see the module docstring.

    Where a request leaves a payload free, the first attempt uses the abstract events' witnesses and
    later attempts other values of the same classes; the first attempt that reproduces wins (every
    attempt is a real run of the program, so this stays sound), else the first attempt's divergence
    is reported.  ``fills`` (step, 1-based -> payload values) fix the free values of those steps in
    every attempt: `bpc check --dnn` gives a DNN's input step the input the network was run on;
    ``scores`` (step -> dnn -> what the torch model scored there) give each output the DNN requests
    at that step its own score, for the selection and for a modifier's `pick` alike."""
    first: Replay | None = None
    for attempt in range(max(1, attempts)):
        rp = _replay_once(ab, v, steps, attempt, fills, scores)
        if rp.reproduced:
            return rp
        if first is None:
            first = rp
        if not _has_free_choice(ab, steps):
            break
    assert first is not None
    return first


def _has_free_choice(ab: Any, steps: Sequence[Any]) -> bool:
    """Whether some step's event has real fields (so another point of its class could change the run)."""
    for st in steps:
        info = ab.program.events.get(ab.events[int(st.selected)].event)
        if info is not None and any(isinstance(f.type, RealT | VecT) for f in info.fields):
            return True
    return False


def _replay_once(ab: Any, v: Any, steps: Sequence[Any], attempt: int,
                 fills: Mapping[int, Mapping[str, Any]] | None = None,
                 scores: Mapping[int, Mapping[str, DnnScores]] | None = None) -> Replay:
    r = _Replayer(ab, attempt=attempt, fills=fills, scores=scores)
    k = 0
    try:
        w = _World(ab.program)
        for k, st in enumerate(steps, 1):
            r.step(w, k, int(st.selected), int(st.event))
        _final(r, w, v, len(steps))
    except _Diverged as d:
        return Replay(False, d.step, d.reason, False, r.assumptions, r.payloads)
    except Undecided as u:
        return Replay(False, k, f"cannot decide: {u}", True, r.assumptions, r.payloads)
    except RecursionError:
        return Replay(False, k, "cannot decide: an expression is nested too deeply to evaluate", True,
                      r.assumptions, r.payloads)
    return Replay(True, None, "", False, r.assumptions, r.payloads)


def _locals_in(e: IExpr | None, out: set[str]) -> None:
    for x in walk(e):
        if isinstance(x, Local):
            out.add(x.name)
        elif isinstance(x, IsMatch | IsEvent):
            _locals_in_match(x.match, out)


def _locals_in_match(m: Match, out: set[str]) -> None:
    _locals_in(m.guard, out)
    for x in m.excepts:
        _locals_in_match(x, out)


def _control_locals(autos: Sequence[Automaton]) -> set[tuple[int, str]]:
    """(automaton, local) pairs whose value can change what happens: read by a guard, a test, a block,
    a computed request or `modify`, or assigned from such a local's inputs (closed transitively)."""
    out: set[tuple[int, str]] = set()
    for i, a in enumerate(autos):
        read: set[str] = set()
        flows: list[tuple[str, set[str]]] = []
        for st in a.states:
            for m in st.blocks:
                _locals_in_match(m, read)
            for r in st.requests:
                for _, ex in r.computed:
                    _locals_in(ex, read)
            for mr in st.modifies:
                for m in mr.matches:
                    _locals_in_match(m, read)
                rep: Replacement | None = mr.replacement
                while rep is not None:
                    if rep.request is not None:
                        for _, ex in rep.request.computed:
                            _locals_in(ex, read)
                    for m in rep.pick:
                        _locals_in_match(m, read)
                    rep = rep.orelse
            for e in st.edges:
                _locals_in_match(e.match, read)
                for br in e.branches:
                    for step in br.steps:
                        if isinstance(step, Require):
                            _locals_in(step.cond, read)
                        elif isinstance(step, SetLocal):
                            src: set[str] = set()
                            _locals_in(step.value, src)
                            flows.append((step.name, src))
        grew = True
        while grew:
            grew = False
            for target, src in flows:
                if target in read and not src <= read:
                    read |= src
                    grew = True
        out |= {(i, x) for x in read}
    return out


def _final(r: _Replayer, w: _World, v: Any, n: int) -> None:
    """The last check of a replay: the state reached (or the cycle from it) shows the violation."""
    kind = v.kind
    threads = [i for i in getattr(v, "threads", ()) if i < len(w.autos)]
    if kind in tuple(ErrorKind):
        _final_error(w, kind, threads, n)
    elif kind in ("deadlock", "hot-termination", "stall"):
        _final_end(r, w, kind, n)
    elif kind in ("hot-cycle", "hot-system", "livelock"):
        _final_cycle(r, w, v, threads, n)
    elif kind == "blocked-modification":
        _final_blocked_modification(r, w, v, n)
    else:
        raise Undecided(f"replay does not know the violation kind `{kind}`")


def _final_error(w: _World, kind: str, threads: list[int], n: int) -> None:
    """An error state of the violation's kind is reached."""
    names = [a.name for a in w.autos]
    errs = [i for i in range(len(w.autos)) if w.state(i).error is not None
            and (kind == ErrorKind.ASSERTION or w.state(i).error_kind == kind)]
    if not errs:
        who = ", ".join(f"{names[i]} is in `{w.state(i).name}`" for i in threads) or "no automaton errs"
        raise _Diverged(n, f"no error state is reached ({who})")


def _final_end(r: _Replayer, w: _World, kind: str, n: int) -> None:
    """A deadlock, hot termination or stall: what is (not) requested in the state reached."""
    end = n  # the final check is about the state the last step reached
    cands = w.requested(None, None)
    if kind == "deadlock":
        if not cands:
            raise _Diverged(end, "in the state reached, nothing is requested: the program ends instead")
        for c in cands:
            ok, ev = r.some_unblocked(w, c)
            if ok:
                assert ev is not None
                raise _Diverged(end, f"in the state reached, {ev.key()} is requested and not blocked")
        return
    if cands:
        raise _Diverged(end, f"in the state reached, {cands[0].event.key()} is still requested")
    if kind == "hot-termination":
        hot = [i for i in range(w.n_threads) if w.hot(i)]
        if not hot:
            raise _Diverged(end, "in the state reached, no scenario is hot")
        return
    envs = [i for i in range(w.n_threads) if w.autos[i].kind == AutomatonKind.ENVIRONMENT]
    if not envs or all(w.cur[i] == 0 for i in envs):
        raise _Diverged(end, "in the state reached, the environment is not waiting for an output")
    return


def _final_cycle(r: _Replayer, w: _World, v: Any, threads: list[int], n: int) -> None:
    """A hot cycle, hot system or livelock: the cycle replays from the state reached, until the same
    concrete state comes again (or only locals nothing reads change)."""
    kind = v.kind
    names = [a.name for a in w.autos]
    cycle = list(getattr(v, "cycle", ()) or ())
    if not cycle:
        raise Undecided(f"the {kind} has no cycle to replay")
    hot_thread = threads[0] if threads else None
    start = w.snapshot()
    prev = start
    seen = {start}
    for rep in range(CYCLE_REPEATS):
        base = n + rep * len(cycle)
        again = f" (repetition {rep + 1} of the cycle)" if rep else ""
        for j, st in enumerate(cycle, 1):
            if kind == "hot-cycle" and hot_thread is not None and not w.hot(hot_thread):
                raise _Diverged(base + j, f"{names[hot_thread]} is not hot here{again}")
            if kind == "hot-system" and not any(w.hot(i) for i in range(w.n_threads)):
                raise _Diverged(base + j, f"no scenario is hot here{again}")
            # an environment step: the environment itself requests the input it delivers (a
            # `request ... replay` by a scenario puts an input back in play without one)
            env_asks = {rq.event for i in range(w.n_threads) if w.autos[i].kind == AutomatonKind.ENVIRONMENT
                        for rq in w.autos[i].states[w.cur[i]].requests}
            try:
                fin = r.step(w, base + j, int(st.selected), int(st.event))
            except _Diverged as d:
                raise _Diverged(d.step, d.reason + again) from None
            if kind == "livelock" and fin.name in w.inputs and fin.name in env_asks:
                raise _Diverged(base + j, f"{fin.key()} is an environment step inside the cycle")
        snap = w.snapshot()
        if snap[0] != start[0]:
            raise _Diverged(base + len(cycle), f"the cycle does not return to the state it started in{again}")
        if snap in seen:
            return  # periodic: the same concrete state again, so it repeats forever
        changed = {(i, x) for i, (a, b) in enumerate(zip(prev[1], snap[1], strict=True))
                   for x in {y for y, _ in a} | {y for y, _ in b} if dict(a).get(x) != dict(b).get(x)}
        if snap[2] == prev[2] and not changed & _control_locals(w.autos):
            return  # only locals nothing reads changed: the same steps are possible again, forever
        seen.add(snap)
        prev = snap   # kept events may differ after the first round (a capture made in the cycle)
    who = ", ".join(sorted(f"{names[i]}.{x}" for i, x in changed))
    raise Undecided(f"the cycle changes real locals that guards or tests read ({who}); replayed "
                    f"{CYCLE_REPEATS} times, it still goes on, but whether it repeats forever depends on their "
                    "values")


def _final_blocked_modification(r: _Replayer, w: _World, v: Any, n: int) -> None:
    """Some modifier turns the selected event into a blocked one in the state reached."""
    end = n
    ev0, fe = getattr(v, "event", None), getattr(v, "final_event", None)
    if ev0 is None or fe is None or ev0 < 0:
        raise Undecided("the violation does not say which event was modified")
    ab = r.ab
    cands = w.requested(ab.events[ev0].event, r.witness(ev0))
    ranked = sorted(cands, key=lambda c: {True: 0, None: 1, False: 2}[r.in_class(c.event, ev0)])
    for c in ranked:
        if w.blockers(c.event):
            continue
        enabled = r._enabled_events(w, fe)
        final, by = w.modify(c.event, r.witness(fe), enabled, lambda e: r.in_class(e, fe))
        if by and w.blockers(final):
            return
    raise _Diverged(end, f"no modifier turns {ab.events[ev0].label} into a blocked event here")
