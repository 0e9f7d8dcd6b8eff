"""The checked program: what the checker hands to the lowering (events, DNNs, constants, scopes).

These records are the checker's output and the IR's vocabulary for event types
(:class:`EventInfo` is shared by the IR and both back ends); the checker itself is
:mod:`bpc.compiler.check`, the value semantics :mod:`bpc.compiler.semantics`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

from . import ast as A
from .diagnostics import Diagnostic, Span
from .types import EnumT, Type, Value, is_finite


class Direction(StrEnum):
    """Who produces an event: the program itself, the environment (inputs) or the controller (outputs)."""

    INTERNAL = "internal"
    INPUT = "input"
    OUTPUT = "output"


class Select(StrEnum):
    """How a DNN's output is chosen among the enabled ones."""

    SAMPLE = "sample"                # draw by the scores (inverse CDF over the enabled ones)
    ARGMAX = "argmax"                # the highest enabled score; no draw


class CheckMode(StrEnum):
    """How `bpc check` treats a DNN by default (its binding's `check` option; the command line's
    `--dnn` and `--no-dnn` override it)."""

    NETWORK = "network"              # DNN-aware: the model file decides the outputs (verify/dnnaware.py)
    BLACKBOX = "blackbox"            # any output in its domain, even under --dnn


class Strategy(StrEnum):
    """How one sync chooses among the enabled events that no DNN decides."""

    UNIFORM = "uniform"
    PRIORITY = "priority"            # only the highest `priority` tier, then uniform


class Classifier(NamedTuple):
    """A DNN output that is a classifier: one enum field (the class) and the real field that carries
    its score (:data:`SCORE_FIELD`); the model gives one score per enum member."""

    label: str
    score: str


#: the real field of a classifier output event that carries the chosen class's score
SCORE_FIELD = "score"



@dataclass(frozen=True)
class FieldInfo:
    name: str
    type: Type
    span: Span


@dataclass(frozen=True)
class EventInfo:
    name: str
    direction: Direction
    fields: tuple[FieldInfo, ...]
    span: Span

    def field(self, name: str) -> FieldInfo | None:
        return next((f for f in self.fields if f.name == name), None)

    @property
    def finite(self) -> bool:
        """A family: every field is finite, so each value combination is one concrete event."""
        return all(is_finite(f.type) for f in self.fields)


@dataclass(frozen=True)
class DnnInfo:
    decl: A.DnnDecl
    input: str
    outputs: tuple[str, ...]
    model: str | None
    select: Select
    options: Mapping[str, tuple[Value, ...]]
    classifier: Classifier | None        # when the output is a classifier
    check: CheckMode | None = None       # the binding's `check` option (None: not given)
    check_span: Span | None = None       # where `check` stands


@dataclass(frozen=True)
class Checked:
    module: A.Module
    consts: Mapping[str, Value]
    enums: Mapping[str, EnumT]
    events: Mapping[str, EventInfo]
    sets: Mapping[str, tuple[A.Pattern, ...]]
    scenarios: tuple[A.ScenarioDecl, ...]
    rules: tuple[A.RuleDecl, ...]
    dnns: tuple[DnnInfo, ...]
    strategy: Strategy
    environment: str | None
    warnings: tuple[Diagnostic, ...] = ()
    overrides: Mapping[str, Value] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)     # file name -> text of every file read

    @property
    def dnn_outputs(self) -> frozenset[str]:
        return frozenset(o for d in self.dnns for o in d.outputs)

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == Direction.INPUT)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == Direction.OUTPUT)




class BindingKind(StrEnum):
    """What a name in a scenario's scope stands for."""

    CONST = "const"
    PARAM = "param"          # a template parameter (fixed per instance)
    LOCAL = "local"          # a `var`
    EVENT = "event"          # an event bound with `as` (or `x = wait E`)


@dataclass
class Binding:
    """A name in a scope: what it is, its type, where it is declared, and its value where known."""

    kind: BindingKind
    type: Type
    span: Span
    value: Value | None = None


class Scope:
    def __init__(self, parent: Scope | None = None):
        self.names: dict[str, Binding] = {}
        self.parent = parent

    def get(self, name: str) -> Binding | None:
        s: Scope | None = self
        while s is not None:
            if name in s.names:
                return s.names[name]
            s = s.parent
        return None

    def all_names(self) -> set[str]:
        out: set[str] = set()
        s: Scope | None = self
        while s is not None:
            out |= set(s.names)
            s = s.parent
        return out

    def child(self) -> Scope:
        return Scope(self)

