"""Types and values of the checked program.

Numbers are exact: ints are Python ints, reals are ``Fraction``.  Enum values are
:class:`EnumVal`, so ``Side.Left`` and ``Action.Left`` never compare equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Union


@dataclass(frozen=True, slots=True)
class EnumVal:
    enum: str
    member: str

    def __str__(self) -> str:
        return self.member


Value = Union[bool, int, Fraction, EnumVal, str]


@dataclass(frozen=True, slots=True)
class BoolT:
    def __str__(self) -> str:
        return "bool"


@dataclass(frozen=True, slots=True)
class IntT:
    lo: int | None = None
    hi: int | None = None

    def __str__(self) -> str:
        return f"int {self.lo}..{self.hi}" if self.lo is not None else "int"


@dataclass(frozen=True, slots=True)
class EnumT:
    name: str
    members: tuple[str, ...]

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True, slots=True)
class RealT:
    lo: Fraction | None = None
    hi: Fraction | None = None

    def __str__(self) -> str:
        return f"real {self.lo}..{self.hi}" if self.lo is not None else "real"


@dataclass(frozen=True, slots=True)
class VecT:
    size: int
    lo: Fraction | None = None
    hi: Fraction | None = None

    def __str__(self) -> str:
        return f"real[{self.size}]" + (f" {self.lo}..{self.hi}" if self.lo is not None else "")

    @property
    def element(self) -> RealT:
        return RealT(self.lo, self.hi)


@dataclass(frozen=True, slots=True)
class StrT:
    def __str__(self) -> str:
        return "string"


@dataclass(frozen=True, slots=True)
class EventT:
    """The type of a name bound with `as`: one of ``names`` (empty means any event)."""

    names: tuple[str, ...]

    def __str__(self) -> str:
        return " | ".join(self.names) if self.names else "event"


Type = Union[BoolT, IntT, EnumT, RealT, VecT, StrT, EventT]


def is_finite(t: Type) -> bool:
    return isinstance(t, BoolT | EnumT) or (isinstance(t, IntT) and t.lo is not None)


def is_numeric(t: Type) -> bool:
    return isinstance(t, IntT | RealT)


def domain(t: Type) -> tuple[Value, ...]:
    """Every value of a finite type, in declaration order."""
    if isinstance(t, BoolT):
        return (False, True)
    if isinstance(t, EnumT):
        return tuple(EnumVal(t.name, m) for m in t.members)
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
        return tuple(range(t.lo, t.hi + 1))
    raise ValueError(f"type {t} is not finite")


def contains(t: Type, v: Value) -> bool:
    """Whether a value lies in a type's declared domain."""
    if isinstance(t, BoolT):
        return isinstance(v, bool)
    if isinstance(t, EnumT):
        return isinstance(v, EnumVal) and v.enum == t.name
    if isinstance(t, IntT):
        if isinstance(v, bool) or not isinstance(v, int | Fraction) or Fraction(v).denominator != 1:
            return False
        return (t.lo is None or v >= t.lo) and (t.hi is None or v <= t.hi)
    if isinstance(t, RealT):
        if isinstance(v, bool) or not isinstance(v, int | Fraction):
            return False
        return (t.lo is None or v >= t.lo) and (t.hi is None or v <= t.hi)
    return True


def show(v: Value) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, Fraction):
        return str(v.numerator) if v.denominator == 1 else str(v)
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)
