"""The checked program: what the checker hands to the lowering (events, DNNs, constants, scopes).

These records are the checker's output and the IR's vocabulary for event types
(:class:`EventInfo` is shared by the IR and both back ends); the checker itself is
:mod:`bpc.compiler.check`, the value semantics :mod:`bpc.compiler.semantics`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from . import ast as A
from .diagnostics import Diagnostic, Span
from .types import EnumT, Type, Value, is_finite


@dataclass(frozen=True)
class FieldInfo:
    name: str
    type: Type
    span: Span


@dataclass(frozen=True)
class EventInfo:
    name: str
    direction: str                  # internal | input | output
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
    select: str
    options: Mapping[str, tuple[Value, ...]]
    classifier: tuple[str, str] | None   # (enum field, score field) when the output is a classifier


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
    strategy: str
    environment: str | None
    warnings: tuple[Diagnostic, ...] = ()
    overrides: Mapping[str, Value] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)     # file name -> text of every file read

    @property
    def dnn_outputs(self) -> frozenset[str]:
        return frozenset(o for d in self.dnns for o in d.outputs)

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == "input")

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(n for n, e in self.events.items() if e.direction == "output")




@dataclass
class Binding:
    kind: str        # const | param | local | event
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

