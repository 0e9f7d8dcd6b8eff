"""Run-time values: event specs built from the IR's event types, and the concrete :class:`Event`.

The checker works with exact rationals; the runtime uses IEEE doubles for reals (speed, and torch
gives floats anyway).  Constants from the IR are converted once.  Run-time arithmetic is IEEE-754,
but a partial operation that fails (a division by zero, `log` of a number that is not positive...)
or a computed payload that is not a finite number ends the episode with ``expression-error``,
identically in the scalar and the batched engine (see :mod:`.exprs`, docs/language.md).

Payload conventions: ``bool`` -> bool, ``int`` -> int, enum -> :class:`EnumVal`, ``real`` -> float,
``real[K]`` -> tuple of K floats (tuples keep events hashable, so requested events de-duplicate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from fractions import Fraction
from functools import lru_cache
from typing import Any

from bpc.compiler.program import Direction, EventInfo
from bpc.compiler.types import BoolT, EnumT, EnumVal, IntT, RealT, VecT, domain, is_finite, is_wide


class FieldKind(StrEnum):
    """A payload field's run-time representation."""

    BOOL = "bool"
    INT = "int"
    ENUM = "enum"            # an :class:`EnumVal` (the batched engine: its member index)
    REAL = "real"            # a float
    VEC = "vec"              # a tuple of ``size`` floats (`real[K]`)


@dataclass(frozen=True)
class FieldSpec:
    """One payload field; ``size`` is the number of model inputs it flattens to."""

    name: str
    kind: FieldKind
    size: int
    lo: float | None
    hi: float | None
    enum: str | None = None
    members: tuple[EnumVal, ...] = ()
    finite_domain: tuple[Any, ...] | None = None

    def default(self) -> Any:
        """The value of an unset real field in a request that is not a DNN's: its lower bound, else 0."""
        lo = 0.0 if self.lo is None else self.lo
        if self.kind == FieldKind.VEC:
            return (lo,) * self.size
        if self.kind == FieldKind.INT:
            return int(lo) if math.isfinite(lo) else 0
        return lo

    def member_index(self, v: Any) -> int:
        """The position of enum member ``v`` (an :class:`EnumVal` or its name): a dict built once, as
        ``members.index`` is linear per call and made a 10,000-member enum quadratic."""
        idx = self.__dict__.get("_member_index")
        if idx is None:
            idx = {m: i for i, m in enumerate(self.members)}
            idx.update({m.member: i for i, m in enumerate(self.members)})
            object.__setattr__(self, "_member_index", idx)
        return int(idx[v])

    def convert(self, v: Any) -> Any:
        """Bring a value (Fraction, numpy scalar, list) to the run-time representation of this field."""
        k = self.kind
        if k == "real":
            return float(v)
        if k == "vec":
            return tuple(float(x) for x in v)
        if k == "int":
            if isinstance(v, float) and v.is_integer():
                return int(v)
            return int(v) if isinstance(v, int | Fraction) or hasattr(v, "__index__") else v
        if k == "bool":
            return bool(v)
        return v


@dataclass(frozen=True)
class EventSpec:
    """An event type: its code (declaration order), direction and fields."""

    code: int
    name: str
    direction: Direction
    fields: tuple[FieldSpec, ...]

    @property
    def finite(self) -> bool:
        return all(f.finite_domain is not None for f in self.fields)

    @property
    def width(self) -> int:
        return sum(f.size for f in self.fields)

    def field(self, name: str) -> FieldSpec | None:
        for f in self.fields:
            if f.name == name:
                return f
        return None


def _int_bound(v: int) -> float:
    """An int bound as the float the runtime compares with (bounds past float range become ±inf)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def field_spec(name: str, t: Any) -> FieldSpec:
    if isinstance(t, BoolT):
        return FieldSpec(name, FieldKind.BOOL, 1, 0.0, 1.0, finite_domain=domain(t))
    if isinstance(t, IntT):
        lo = None if t.lo is None else _int_bound(t.lo)
        hi = None if t.hi is None else _int_bound(t.hi)
        # a wide int field (more than WIDE_INT values, abstracted by the checker) is never listed value by value
        small = is_finite(t) and not is_wide(t)
        return FieldSpec(name, FieldKind.INT, 1, lo, hi, finite_domain=domain(t) if small else None)
    if isinstance(t, EnumT):
        members = _members(t)
        return FieldSpec(name, FieldKind.ENUM, 1, None, None, t.name, members, members)
    if isinstance(t, RealT):
        return FieldSpec(name, FieldKind.REAL, 1, _f(t.lo), _f(t.hi))
    if isinstance(t, VecT):
        return FieldSpec(name, FieldKind.VEC, t.size, _f(t.lo), _f(t.hi))
    raise TypeError(f"field `{name}` has a type the runtime cannot carry: {t}")


@lru_cache(maxsize=64)
def _members(t: EnumT) -> tuple[EnumVal, ...]:
    """An enum's values, built once per type (event_specs runs per environment made, i.e. per episode)."""
    return tuple(EnumVal(t.name, m) for m in t.members)


def _f(x: Fraction | None) -> float | None:
    return None if x is None else float(x)


def event_specs(events: Mapping[str, EventInfo]) -> dict[str, EventSpec]:
    return {name: EventSpec(i, name, info.direction, tuple(field_spec(f.name, f.type) for f in info.fields))
            for i, (name, info) in enumerate(events.items())}


def lit(v: Any) -> Any:
    """An IR literal as a run-time value (Fraction -> float)."""
    if isinstance(v, Fraction):
        return float(v)
    return v


class Event:
    """A concrete event: name, payload, a hashable key and its slot (its place in the candidate order)."""

    __slots__ = ("name", "p", "key", "slot")

    def __init__(self, name: str, p: dict[str, Any], key: tuple[Any, ...], slot: int) -> None:
        self.name = name
        self.p = p
        self.key = key
        self.slot = slot

    def __repr__(self) -> str:
        return show_event(self.name, self.p)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Event) and other.key == self.key

    def __hash__(self) -> int:
        return hash(self.key)


def make_event(spec: EventSpec, p: dict[str, Any], slot: int) -> Event:
    return Event(spec.name, p, (spec.name, *(p[f.name] for f in spec.fields)), slot)


def show_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, tuple):
        return "[" + ", ".join(show_value(x) for x in v) + "]"
    return str(v)


def show_event(name: str, p: Mapping[str, Any]) -> str:
    if not p:
        return name
    return name + "(" + ", ".join(f"{k}={show_value(v)}" for k, v in p.items()) + ")"


def json_value(v: Any) -> Any:
    """A payload value for JSON: enums by member name, vectors as lists, non-finite floats as strings."""
    if isinstance(v, EnumVal):
        return v.member
    if isinstance(v, tuple | list):
        return [json_value(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return v


def json_payload(p: Mapping[str, Any]) -> dict[str, Any]:
    return {k: json_value(v) for k, v in p.items()}


INPUT_DOMAIN = "input-domain"
"""The violation key for inputs outside their declared domains: `bpc check`'s proof does not cover them."""


def outside_domain(spec: EventSpec, p: Mapping[str, Any]) -> int:
    """How many real values of an input payload lie outside the declared bounds."""
    bad = 0
    for f in spec.fields:
        if f.kind not in (FieldKind.REAL, FieldKind.VEC) or (f.lo is None and f.hi is None):
            continue
        v = p.get(f.name)
        if v is None:
            continue
        vals: tuple[float, ...] = tuple(float(x) for x in v) if f.kind == FieldKind.VEC else (float(v),)
        lo, hi = f.lo, f.hi
        for x in vals:
            if (lo is not None and x < lo) or (hi is not None and x > hi):
                bad += 1
    return bad


def flatten(spec: EventSpec, p: Mapping[str, Any], out: list[float], fields: tuple[str, ...] = ()) -> None:
    """Append an event's fields (those named by ``fields``, in that order; default all, in declaration
    order) as the DNN input; enums by member index."""
    chosen = [spec.field(n) for n in fields] if fields else list(spec.fields)
    for f in chosen:
        assert f is not None
        v = p[f.name]
        if f.kind == FieldKind.VEC:
            out.extend(float(x) for x in v)
        elif f.kind == FieldKind.ENUM:
            out.append(float(f.member_index(v)))
        else:
            out.append(float(v))


def layout(spec: EventSpec) -> str:
    """`lidar: 7, heading: 1, distance: 1` — for shape errors."""
    return ", ".join(f"{f.name}: {f.size}" for f in spec.fields)

