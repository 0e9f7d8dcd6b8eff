"""The `.bp` abstract syntax tree: frozen dataclasses, each node with its source span.

The tree says what was written, nothing more; names are resolved and types checked in
:mod:`bpc.compiler.check`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Union

from .diagnostics import Span

# ---------------------------------------------------------------- expressions

@dataclass(frozen=True, slots=True)
class Num:
    value: Fraction
    text: str
    span: Span


@dataclass(frozen=True, slots=True)
class Bool:
    value: bool
    span: Span


@dataclass(frozen=True, slots=True)
class Str:
    value: str
    span: Span


@dataclass(frozen=True, slots=True)
class Name:
    id: str
    span: Span


@dataclass(frozen=True, slots=True)
class Attr:
    obj: Expr
    name: str
    span: Span


@dataclass(frozen=True, slots=True)
class Index:
    obj: Expr
    index: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class Call:
    func: str
    args: tuple[Expr, ...]
    span: Span


@dataclass(frozen=True, slots=True)
class Unary:
    op: str            # "-" | "not"
    operand: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class BinOp:
    op: str            # + - * / % ** and or < <= > >= == !=
    left: Expr
    right: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class Cond:
    test: Expr
    then: Expr
    orelse: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class Is:
    value: Expr
    pattern: Pattern
    span: Span


Expr = Union[Num, Bool, Str, Name, Attr, Index, Call, Unary, BinOp, Cond, Is]


def children(e: Expr) -> tuple[Expr, ...]:
    """The sub-expressions of ``e`` (an `is` test's pattern is not an expression: none there)."""
    if isinstance(e, BinOp):
        return (e.left, e.right)
    if isinstance(e, Unary):
        return (e.operand,)
    if isinstance(e, Cond):
        return (e.test, e.then, e.orelse)
    if isinstance(e, Call):
        return tuple(e.args)
    if isinstance(e, Attr):
        return (e.obj,)
    if isinstance(e, Index):
        return (e.obj, e.index)
    return ()


def walk(e: Expr) -> Iterator[Expr]:
    """Every node of ``e``, parents before children, left to right."""
    stack = [e]
    while stack:
        x = stack.pop()
        yield x
        stack.extend(reversed(children(x)))


# ---------------------------------------------------------------- patterns

@dataclass(frozen=True, slots=True)
class PatArg:
    field: str | None          # keyword argument name, None for positional
    value: Expr | None         # None for the wildcard `_`
    span: Span


@dataclass(frozen=True, slots=True)
class EventPattern:
    name: str
    args: tuple[PatArg, ...]
    has_args: bool             # `E()` / `E(...)` as opposed to a bare `E`
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class AnyPattern:
    excepts: tuple[EventPattern, ...]
    span: Span


Pattern = Union[EventPattern, AnyPattern]


# ---------------------------------------------------------------- types

@dataclass(frozen=True, slots=True)
class BoolType:
    span: Span


@dataclass(frozen=True, slots=True)
class IntType:
    lo: Expr
    hi: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class RealType:
    size: Expr | None
    lo: Expr | None
    hi: Expr | None
    span: Span


@dataclass(frozen=True, slots=True)
class NamedType:
    name: str
    span: Span


TypeExpr = Union[BoolType, IntType, RealType, NamedType]


# ---------------------------------------------------------------- sync points and statements

@dataclass(frozen=True, slots=True)
class WaitClause:
    patterns: tuple[Pattern, ...]
    guard: Expr | None
    span: Span


@dataclass(frozen=True, slots=True)
class SyncPoint:
    """One synchronisation point: the clauses of one statement, in any order."""

    requests: tuple[EventPattern, ...]
    replay: bool
    waits: tuple[WaitClause, ...]
    blocks: tuple[Pattern, ...]
    binder: str | None
    priority: Expr | None
    hot: bool
    span: Span
    request_span: Span | None = None
    block_span: Span | None = None
    #: `request P as x if g` / `block P as x if g`: the guard of each request / block pattern (parallel to
    #: ``requests`` / ``blocks``; empty when none is guarded).  The guard names the candidate event by the
    #: sync point's `as` name.
    request_guards: tuple[Expr | None, ...] = ()
    block_guards: tuple[Expr | None, ...] = ()

    def request_guard(self, i: int) -> Expr | None:
        return self.request_guards[i] if i < len(self.request_guards) else None

    def block_guard(self, i: int) -> Expr | None:
        return self.block_guards[i] if i < len(self.block_guards) else None


@dataclass(frozen=True, slots=True)
class Sync:
    point: SyncPoint
    span: Span


@dataclass(frozen=True, slots=True)
class Assign:
    name: str
    value: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class VarDecl:
    name: str
    type: TypeExpr
    init: Expr
    span: Span


@dataclass(frozen=True, slots=True)
class Loop:
    body: tuple[Stmt, ...]
    span: Span


@dataclass(frozen=True, slots=True)
class Repeat:
    count: Expr
    body: tuple[Stmt, ...]
    span: Span


@dataclass(frozen=True, slots=True)
class If:
    test: Expr
    then: tuple[Stmt, ...]
    orelse: tuple[Stmt, ...]
    span: Span


@dataclass(frozen=True, slots=True)
class Break:
    span: Span


@dataclass(frozen=True, slots=True)
class Assert:
    test: Expr
    message: str | None
    span: Span


Stmt = Union[Sync, Assign, VarDecl, Loop, Repeat, If, Break, Assert]


# ---------------------------------------------------------------- state form, modifiers

@dataclass(frozen=True, slots=True)
class On:
    patterns: tuple[Pattern, ...]
    binder: str | None
    guard: Expr | None
    updates: tuple[Assign, ...]
    target: str
    target_span: Span
    span: Span


@dataclass(frozen=True, slots=True)
class Replace:
    event: EventPattern
    span: Span


@dataclass(frozen=True, slots=True)
class Pick:
    patterns: tuple[Pattern, ...]
    binder: str | None
    guard: Expr | None
    orelse: Replacement | None
    span: Span


Replacement = Union[Replace, Pick]


@dataclass(frozen=True, slots=True)
class Modify:
    patterns: tuple[Pattern, ...]
    binder: str | None
    guard: Expr | None
    replacement: Replacement
    span: Span


@dataclass(frozen=True, slots=True)
class State:
    name: str
    points: tuple[SyncPoint, ...]      # request/block/hot/priority clauses of the state
    ons: tuple[On, ...]
    modifies: tuple[Modify, ...]
    asserts: tuple[Assert, ...]
    span: Span
    name_span: Span


# ---------------------------------------------------------------- declarations

@dataclass(frozen=True, slots=True)
class Environment:
    name: str
    span: Span


@dataclass(frozen=True, slots=True)
class Const:
    name: str
    value: Expr
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class Strategy:
    name: str
    span: Span


@dataclass(frozen=True, slots=True)
class EnumDecl:
    name: str
    members: tuple[str, ...]
    member_spans: tuple[Span, ...]
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class FieldDecl:
    name: str
    type: TypeExpr
    span: Span


@dataclass(frozen=True, slots=True)
class EventDecl:
    name: str
    direction: str                     # "internal" | "input" | "output"
    fields: tuple[FieldDecl, ...]
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class SetDecl:
    name: str
    patterns: tuple[Pattern, ...]
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    type: TypeExpr
    span: Span


@dataclass(frozen=True, slots=True)
class ScenarioDecl:
    """A scenario, property or modifier (``kind``), in sequential or state form."""

    kind: str                          # "scenario" | "property" | "modifier"
    name: str
    params: tuple[Param, ...]
    body: tuple[Stmt, ...]             # sequential form (empty in state form)
    states: tuple[State, ...]          # state form (empty in sequential form)
    span: Span
    name_span: Span

    @property
    def state_form(self) -> bool:
        return bool(self.states)


@dataclass(frozen=True, slots=True)
class When:
    patterns: tuple[Pattern, ...]
    binder: str | None
    guard: Expr | None
    span: Span


@dataclass(frozen=True, slots=True)
class RuleDecl:
    name: str
    params: tuple[Param, ...]
    when: When | None
    blocks: tuple[Pattern, ...]
    modifies: tuple[Modify, ...]
    span: Span
    name_span: Span


@dataclass(frozen=True, slots=True)
class DnnOption:
    name: str
    values: tuple[Expr, ...]
    span: Span


@dataclass(frozen=True, slots=True)
class DnnDecl:
    name: str
    input: str
    outputs: tuple[str, ...]
    options: tuple[DnnOption, ...]
    span: Span
    name_span: Span
    input_span: Span
    output_spans: tuple[Span, ...]


@dataclass(frozen=True, slots=True)
class Import:
    """`import "lib/rules.bp"`: the path as written (relative to the importing file)."""

    path: str
    span: Span
    path_span: Span


Decl = Union[Import, Environment, Const, Strategy, EnumDecl, EventDecl, SetDecl, ScenarioDecl, RuleDecl, DnnDecl]


@dataclass(frozen=True, slots=True)
class Module:
    file: str
    decls: tuple[Decl, ...]
    files: tuple[str, ...] = ()        # every file whose declarations joined (imports resolved), main first
