"""The IR both engines share: automata with states (R, B, hot, priority, modify) and ordered edges.

Expressions are compiled once from the AST into the small tree below: parameters and constants
are already folded into literals, names are resolved to the triggering event's fields or to
scenario locals.  The checker turns them into z3 terms, the runtime evaluates them with
:func:`evaluate`; nothing ever evaluates user text.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Union

from .diagnostics import Span
from .program import EventInfo
from .semantics import apply_binop, apply_call, num
from .types import EnumVal, Value, show

# ---------------------------------------------------------------- expressions


@dataclass(frozen=True, slots=True)
class Lit:
    value: Value

    def __str__(self) -> str:
        return show(self.value)


@dataclass(frozen=True, slots=True)
class EvField:
    """A field of the event being matched (the `as` name of the clause), optionally indexed."""

    field: str
    index: int | None = None
    var: str = "e"

    def __str__(self) -> str:
        return f"{self.var}.{self.field}" + (f"[{self.index}]" if self.index is not None else "")


@dataclass(frozen=True, slots=True)
class Local:
    name: str

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True, slots=True)
class Op:
    op: str                      # binary/unary operators, `if`, and builtin function names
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
    match: Match

    def __str__(self) -> str:
        return f"is {self.match}"


IExpr = Union[Lit, EvField, Local, Op, IsMatch]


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
    #: event through ``EvField(var="e")``; finite locals are already substituted).  None: every payload.
    guard: IExpr | None = None

    def __str__(self) -> str:
        parts = [f"{k}={show(v)}" for k, v in self.fixed] + [f"{k}={e}" for k, e in self.computed]
        return (self.event + (f"({', '.join(parts)})" if parts else "") + (" replay" if self.replay else "")
                + (f" if {self.guard}" if self.guard is not None else ""))


@dataclass(frozen=True, slots=True)
class Replacement:
    """What a `modify` turns an event into: a new event, the event itself, or a pick among enabled ones."""

    kind: str                               # "event" | "self" | "pick"
    request: Request | None = None          # for "event"
    pick: tuple[Match, ...] = ()            # for "pick"
    orelse: Replacement | None = None       # for "pick"

    def __str__(self) -> str:
        if self.kind == "self":
            return "itself"
        if self.kind == "event":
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
    error: str | None = None                 # an assertion failed here (or another error_kind)
    modifies: tuple[ModifyRule, ...] = ()
    dnn_choice: bool = False                 # the DNN chooses its outputs here (black box)
    span: Span | None = None
    request_span: Span | None = None
    block_span: Span | None = None
    carries: tuple[tuple[str, str], ...] = ()  # (binder, event): data events read here, bound at an earlier sync
    error_kind: str = "assertion"            # the violation kind of ``error``: "assertion" | "range" | "expression-error"


@dataclass(frozen=True)
class Automaton:
    name: str                                # instance name, e.g. "Phil[0]"
    kind: str                                # scenario | property | modifier | rule | dnn | environment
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
    select: str
    classifier: tuple[str, str] | None
    options: Mapping[str, tuple[Value, ...]] = field(default_factory=dict)
    span: Span | None = None


@dataclass(frozen=True)
class Program:
    file: str
    events: Mapping[str, EventInfo]
    consts: Mapping[str, Value]
    automata: tuple[Automaton, ...]          # scenarios, rules' scenarios, dnns, properties, environment
    modifiers: tuple[Automaton, ...]         # in declaration order
    dnns: tuple[DnnBinding, ...]
    strategy: str
    environment: str | None
    warnings: tuple[Any, ...] = ()

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == "input")

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == "output")


# ---------------------------------------------------------------- evaluation (runtime, lowering)

Payload = Mapping[str, Any]


def evaluate(e: IExpr, event: tuple[str, Payload] | None, local: Callable[[str], Value]) -> Value:
    """Value of an expression for a concrete event (name, payload) and locals."""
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
    if e.op == "not":
        return not evaluate(e.args[0], event, local)
    if e.op == "neg":
        return -num(evaluate(e.args[0], event, local))
    if e.op == "if":
        return evaluate(e.args[1] if evaluate(e.args[0], event, local) else e.args[2], event, local)
    if e.op == "and":
        return bool(evaluate(e.args[0], event, local)) and bool(evaluate(e.args[1], event, local))
    if e.op == "or":
        return bool(evaluate(e.args[0], event, local)) or bool(evaluate(e.args[1], event, local))
    if e.op == "len":
        assert isinstance(e.args[0], EvField) and event is not None
        return len(event[1][e.args[0].field])
    args = [evaluate(a, event, local) for a in e.args]
    if e.op in ("min", "max", "abs", "clip", "exp", "log"):
        return apply_call(e.op, args, Span("<ir>", 0, 0, 0, 0))
    return apply_binop(e.op, args[0], args[1], Span("<ir>", 0, 0, 0, 0))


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
