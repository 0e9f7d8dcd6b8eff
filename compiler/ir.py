"""The IR both engines share: automata with states (R, B, hot, priority, modify) and ordered edges.

Expressions are compiled once from the AST into the small tree below: parameters and constants
are already folded into literals, names are resolved to the triggering event's fields, whole
events (:class:`EventRef`, :class:`IsEvent`) or scenario locals.  What each operator means is one
row of :data:`bpc.compiler.semantics.OPERATORS`: the checker turns expressions into z3 terms, the
engines compile them into closures (runtime/exprs.py), the replay evaluates them exactly with
:func:`evaluate`; nothing ever evaluates user text.  :func:`walk` and :func:`map_children` are the
one visitor over the expression union.

Every convention between the lowering and the back ends is named here: the event names
:data:`EVENT` and :data:`SOURCE`, the kinds (:class:`AutomatonKind`, :class:`ErrorKind`,
:class:`ReplacementKind`) and the states of the environment's and a DNN's automaton.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction
from typing import Any, Union

from .diagnostics import Span
from .program import CheckMode, Classifier, Direction, EventInfo, Select, Strategy
from .semantics import OPERATORS, Role, apply
from .types import EnumVal, Value, show

# ---------------------------------------------------------------- names the IR gives to events

#: the event being matched (or requested, for a request's guard): what a clause's `as` name
#: becomes in the IR, so ``EvField("x")`` reads field ``x`` of the event under test
EVENT = "e"
#: inside a `modify`'s replacement, the modified (source) event, whatever its binder was called
SOURCE = "src"


class AutomatonKind(StrEnum):
    """What an automaton came from; the back ends treat the environment and DNNs specially."""

    SCENARIO = "scenario"
    PROPERTY = "property"
    MODIFIER = "modifier"
    RULE = "rule"
    DNN = "dnn"
    ENVIRONMENT = "environment"


class ErrorKind(StrEnum):
    """The violation an error state (``AState.error``) reports."""

    ASSERTION = "assertion"          # an `assert` failed
    RANGE = "range"                  # a value assigned to a finite local is outside its domain
    EXPRESSION = "expression-error"  # a partial operation failed (division by zero, `log` of 0...)


class ReplacementKind(StrEnum):
    """What a `modify` turns the selected event into."""

    EVENT = "event"                  # a new event (``Replacement.request``)
    SELF = "self"                    # the event itself (a no-op replacement)
    PICK = "pick"                    # one of the enabled events matching ``Replacement.pick``


#: the environment automaton (:func:`bpc.compiler.lower.environment`): state ``SENSE_STATE``
#: requests every input; state ``ACT_STATE`` (only when there are outputs) waits for an output
SENSE_STATE, ACT_STATE = 0, 1
#: a DNN's automaton (:func:`bpc.compiler.lower.lower_dnn`): state ``DNN_WAIT_STATE`` waits for the
#: input event, state ``DNN_DECIDE_STATE`` requests the outputs (``AState.dnn_choice``)
DNN_WAIT_STATE, DNN_DECIDE_STATE = 0, 1


# ---------------------------------------------------------------- expressions


@dataclass(frozen=True, slots=True)
class Lit:
    """A constant: parameters, consts and enum literals are folded to these when compiling."""

    value: Value

    def __str__(self) -> str:
        return show(self.value)


@dataclass(frozen=True, slots=True)
class EvField:
    """A field of the event being matched (the `as` name of the clause), optionally indexed."""

    field: str
    index: int | None = None
    #: which event: :data:`EVENT` (the one being matched), :data:`SOURCE`, or an ``Edge.bind`` name
    var: str = EVENT

    def __str__(self) -> str:
        return f"{self.var}.{self.field}" + (f"[{self.index}]" if self.index is not None else "")


@dataclass(frozen=True, slots=True)
class Local:
    """A scenario local (real-valued at run time; finite ones are substituted when lowering)."""

    name: str

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True, slots=True)
class EventRef:
    """A whole event as a value (its name and payload, compared with ``==``): the event named ``var``
    (:data:`EVENT`, the one being matched, or an ``Edge.bind`` name)."""

    var: str

    def __str__(self) -> str:
        return "@" + self.var


@dataclass(frozen=True, slots=True)
class Op:
    """An operator applied to arguments; ``op`` is a key of :data:`bpc.compiler.semantics.OPERATORS`
    (binary and unary operators, ``not``, ``neg``, ``if`` and the builtin functions)."""

    op: str
    args: tuple[IExpr, ...]
    #: where the operator stands in the source (expression errors name it); never part of equality
    span: Span | None = field(default=None, compare=False, repr=False)

    def __str__(self) -> str:
        if self.op == "if":
            return f"(if {self.args[0]} then {self.args[1]} else {self.args[2]})"
        if self.op in ("not", "neg"):
            return f"{'not ' if self.op == 'not' else '-'}{self.args[0]}"
        if len(self.args) == 2 and not self.op.isalpha() or self.op in ("and", "or"):
            return f"({self.args[0]} {self.op} {self.args[1]})"
        return f"{self.op}(" + ", ".join(map(str, self.args)) + ")"


@dataclass(frozen=True, slots=True)
class IsMatch:
    """Whether the event being matched (:data:`EVENT`) is in ``match``; false where there is none."""

    match: Match

    def __str__(self) -> str:
        return f"is {self.match}"


@dataclass(frozen=True, slots=True)
class IsEvent:
    """`x is P` for the event named ``var`` (the matched event :data:`EVENT`, :data:`SOURCE` or an
    ``Edge.bind`` name); ``match``'s guard reads that event as :data:`EVENT`.  The lowering
    replaces it by a literal or an :class:`IsMatch` where the event is known."""

    var: str
    match: Match

    def __str__(self) -> str:
        return f"{self.var} is {self.match}"


IExpr = Union[Lit, EvField, Local, EventRef, Op, IsMatch, IsEvent]


# ---------------------------------------------------------------- the expression visitor

def children(e: IExpr) -> tuple[IExpr, ...]:
    """The sub-expressions of ``e`` (an operator's arguments; leaves and `is` tests have none: a
    match's guard belongs to the match, not to the expression that tests it)."""
    return e.args if isinstance(e, Op) else ()


def walk(e: IExpr | None) -> Iterator[IExpr]:
    """Every node of ``e``, parents before children, in argument order (nothing for None)."""
    stack = [e] if e is not None else []
    while stack:
        x = stack.pop()
        yield x
        if isinstance(x, Op):
            stack.extend(reversed(x.args))


def map_children(e: IExpr, f: Callable[[IExpr], IExpr]) -> IExpr:
    """``e`` with ``f`` applied to each argument (the same object where nothing changed)."""
    if not isinstance(e, Op):
        return e
    args = tuple(f(a) for a in e.args)
    return e if all(x is y for x, y in zip(args, e.args, strict=True)) else Op(e.op, args, e.span)


# ---------------------------------------------------------------- patterns, requests


@dataclass(frozen=True, slots=True)
class Match:
    """Events matched by a pattern: one event name (None = any) with some fields fixed, and a guard.

    ``guard`` refers to the matched event through :class:`EvField` and may use locals.
    """

    event: str | None
    fixed: tuple[tuple[str, Value], ...] = ()
    excepts: tuple[Match, ...] = ()
    guard: IExpr | None = None

    def __str__(self) -> str:
        if self.event is None:
            base = "any" + (" except " + ", ".join(map(str, self.excepts)) if self.excepts else "")
        else:
            base = self.event + ("(" + ", ".join(f"{k}={show(v)}" for k, v in self.fixed) + ")" if self.fixed else "")
        return base + (f" if {self.guard}" if self.guard is not None else "")


@dataclass(frozen=True, slots=True)
class Request:
    """A requested event: fixed fields, computed payload fields, or (unset) any value of its domain."""

    event: str
    fixed: tuple[tuple[str, Value], ...] = ()
    computed: tuple[tuple[str, IExpr], ...] = ()
    replay: bool = False
    #: `request E as e if g`: only the payloads satisfying ``g`` are requested (``g`` names the candidate
    #: event through ``EvField(var=EVENT)``; finite locals are already substituted).  None: every payload.
    guard: IExpr | None = None

    def __str__(self) -> str:
        parts = [f"{k}={show(v)}" for k, v in self.fixed] + [f"{k}={e}" for k, e in self.computed]
        return (self.event + (f"({', '.join(parts)})" if parts else "") + (" replay" if self.replay else "")
                + (f" if {self.guard}" if self.guard is not None else ""))


@dataclass(frozen=True, slots=True)
class Replacement:
    """What a `modify` turns an event into: a new event, the event itself, or a pick among enabled ones."""

    kind: ReplacementKind
    request: Request | None = None          # for EVENT
    pick: tuple[Match, ...] = ()            # for PICK
    orelse: Replacement | None = None       # for PICK

    def __str__(self) -> str:
        if self.kind == ReplacementKind.SELF:
            return "itself"
        if self.kind == ReplacementKind.EVENT:
            return str(self.request)
        return "pick " + ", ".join(map(str, self.pick)) + (f" else {self.orelse}" if self.orelse else "")


@dataclass(frozen=True, slots=True)
class ModifyRule:
    matches: tuple[Match, ...]
    replacement: Replacement
    span: Span


@dataclass(frozen=True, slots=True)
class SetLocal:
    """Assign a real-valued local (finite locals are part of the state and never assigned at run time)."""

    name: str
    value: IExpr

    def __str__(self) -> str:
        return f"{self.name} = {self.value}"


@dataclass(frozen=True, slots=True)
class Require:
    """A test on real-valued locals the lowering could not decide: the branch is taken only if it holds."""

    cond: IExpr
    expect: bool

    def __str__(self) -> str:
        return f"require {'' if self.expect else 'not '}{self.cond}"


Step = Union[SetLocal, Require]


@dataclass(frozen=True, slots=True)
class Branch:
    """One way an edge can go: run ``steps`` in order (all Requires must hold), then go to ``target``."""

    target: int
    steps: tuple[Step, ...] = ()


@dataclass(frozen=True, slots=True)
class Edge:
    """Leave the state when an event of ``match`` is triggered (the first matching edge wins).

    The branches partition what can happen: at run time exactly one has all its Requires true; the
    checker, which does not track real locals, takes every branch.  ``may_skip`` says the guard reads
    a real local, so the checker also considers the edge not firing.
    """

    match: Match
    branches: tuple[Branch, ...]
    span: Span | None = None
    may_skip: bool = False
    bind: str | None = None      # keep the triggering event under this name (read later via EvField(var=bind))

    @property
    def targets(self) -> tuple[int, ...]:
        return tuple(dict.fromkeys(b.target for b in self.branches))


@dataclass(frozen=True, slots=True)
class AState:
    name: str
    requests: tuple[Request, ...] = ()
    blocks: tuple[Match, ...] = ()
    edges: tuple[Edge, ...] = ()
    hot: bool = False
    priority: int = 0
    error: str | None = None                 # the message of the violation this state reports
    modifies: tuple[ModifyRule, ...] = ()
    dnn_choice: bool = False                 # the DNN chooses its outputs here (black box)
    span: Span | None = None
    request_span: Span | None = None
    block_span: Span | None = None
    carries: tuple[tuple[str, str], ...] = ()  # (binder, event): data events read here, bound at an earlier sync
    error_kind: ErrorKind = ErrorKind.ASSERTION   # the violation kind of ``error``


@dataclass(frozen=True)
class Automaton:
    name: str                                # instance name, e.g. "Phil[0]"
    kind: AutomatonKind
    states: tuple[AState, ...]
    source: str                              # the declaration it came from (rule name for reports)
    span: Span | None = None
    locals: tuple[str, ...] = ()             # real-valued locals the runtime tracks
    initial_locals: tuple[tuple[str, IExpr], ...] = ()    # real locals set before the first sync


@dataclass(frozen=True)
class DnnBinding:
    name: str
    input: str
    outputs: tuple[str, ...]
    model: str | None
    select: Select
    classifier: Classifier | None
    options: Mapping[str, tuple[Value, ...]] = field(default_factory=dict)
    span: Span | None = None
    check: CheckMode | None = None           # the binding's `check network|blackbox` (None: not given)
    check_span: Span | None = None


@dataclass(frozen=True)
class Program:
    file: str
    events: Mapping[str, EventInfo]
    consts: Mapping[str, Value]
    automata: tuple[Automaton, ...]          # scenarios, rules' scenarios, dnns, properties, environment
    modifiers: tuple[Automaton, ...]         # in declaration order
    dnns: tuple[DnnBinding, ...]
    strategy: Strategy
    environment: str | None
    warnings: tuple[Any, ...] = ()

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == Direction.INPUT)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == Direction.OUTPUT)


# ---------------------------------------------------------------- evaluation (runtime, lowering)

Payload = Mapping[str, Any]


def evaluate(e: IExpr, event: tuple[str, Payload] | None, local: Callable[[str], Value]) -> Value:
    """Exact value of an expression for a concrete event (name, payload) and locals, by the operator
    table's ``exact`` semantics (an event read by name must have been substituted first)."""
    if isinstance(e, Lit):
        return e.value
    if isinstance(e, EvField):
        if event is None:
            raise KeyError(e.field)
        v = event[1][e.field]
        if e.index is not None:
            return Fraction(v[e.index]) if not isinstance(v[e.index], Fraction) else v[e.index]
        return v
    if isinstance(e, Local):
        return local(e.name)
    if isinstance(e, IsMatch):
        return event is not None and matches(e.match, event, local)
    if isinstance(e, EventRef | IsEvent):
        raise KeyError(str(e))
    o = OPERATORS[e.op]
    if o.role == Role.CHOICE:
        return evaluate(e.args[1] if evaluate(e.args[0], event, local) else e.args[2], event, local)
    if o.role == Role.LOGIC and e.op != "not":
        first = bool(evaluate(e.args[0], event, local))
        if first is (e.op == "or"):
            return first
        return bool(evaluate(e.args[1], event, local))
    if e.op == "len":
        assert isinstance(e.args[0], EvField) and event is not None
        return len(event[1][e.args[0].field])
    return apply(e.op, [evaluate(a, event, local) for a in e.args], _NOWHERE)


_NOWHERE = Span("<ir>", 0, 0, 0, 0)


def matches(m: Match, event: tuple[str, Payload], local: Callable[[str], Value]) -> bool:
    """Whether a concrete event is in a Match."""
    name, payload = event
    if m.event is not None and m.event != name:
        return False
    if m.event is None and any(matches(x, event, local) for x in m.excepts):
        return False
    for k, v in m.fixed:
        pv = payload.get(k)
        if isinstance(v, EnumVal) or isinstance(pv, EnumVal) or isinstance(v, bool):
            if pv != v:
                return False
        elif pv is None or Fraction(pv) != Fraction(v):
            return False
    return m.guard is None or bool(evaluate(m.guard, event, local))
