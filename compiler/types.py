"""Types and values of the checked program.

Numbers are exact: ints are Python ints, reals are ``Fraction``.  Enum values are
:class:`EnumVal`, so ``Side.Left`` and ``Action.Left`` never compare equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Union

from .errors import InputError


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


def _int_text(n: int | None) -> str:
    """A bound as source would write it: `10**12` for a large power of ten, a digit count past 30."""
    if n is None:
        return "?"
    text = str(abs(n))
    sign = "-" if n < 0 else ""
    if len(text) > 12 and text == "1" + "0" * (len(text) - 1):
        return f"{sign}10**{len(text) - 1}"
    if len(text) > 30:
        return f"{sign}{text[:6]}...({len(text)} digits)"
    return sign + text


@dataclass(frozen=True, slots=True)
class IntT:
    lo: int | None = None
    hi: int | None = None

    def __str__(self) -> str:
        return f"int {_int_text(self.lo)}..{_int_text(self.hi)}" if self.lo is not None else "int"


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


# A finite domain is materialized (a tuple of every value) only up to this many values; beyond it a
# caller must work symbolically.  10^6 values is about 40 MB as a tuple of ints: still safe, and far
# above anything one would enumerate on purpose.
DOMAIN_LIMIT = 1_000_000

# An int *event field* with more values than this is abstracted by the predicates the program states
# over it (z3 on integers, like real fields), not enumerated.  Measured (abstraction alone, one request
# and one wait): 0..255 enumerated is 8 ms and 256 abstract events, 0..4095 is 0.12 s and 4096, each a
# column of every table the search scans; abstracted, any width is 3 classes in about 20-60 ms.  Every
# domain up to 256 values keeps today's counts exactly.
WIDE_INT = 256


class DomainTooLarge(InputError, ValueError):
    """A finite domain too large to materialize (why: `int 0..10**12` must not be a MemoryError)."""

    def __init__(self, t: Type, size: int) -> None:
        digits = len(str(size))
        text = f"{size:,}" if digits <= 15 else f"about 10^{digits - 1}"
        super().__init__(f"type {t} has {text} values, more than the {DOMAIN_LIMIT:,} that can be enumerated")
        self.type = t
        self.size = size


def domain_size(t: Type) -> int:
    """How many values a finite type has, without building them (0 for an empty int range)."""
    if isinstance(t, BoolT):
        return 2
    if isinstance(t, EnumT):
        return len(t.members)
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
        return max(0, t.hi - t.lo + 1)
    raise ValueError(f"type {t} is not finite")


def is_wide(t: Type) -> bool:
    """Whether an int type is finite but wider than :data:`WIDE_INT` (abstracted, not enumerated)."""
    return isinstance(t, IntT) and t.lo is not None and t.hi is not None and t.hi - t.lo + 1 > WIDE_INT


def domain(t: Type, limit: int = DOMAIN_LIMIT) -> tuple[Value, ...]:
    """Every value of a finite type, in declaration order.

    Raises :class:`DomainTooLarge` (a ``ValueError``) beyond ``limit`` values instead of trying to
    allocate them; callers that may meet wide ints check :func:`domain_size` or :func:`is_wide` first.
    """
    if isinstance(t, BoolT):
        return (False, True)
    if isinstance(t, EnumT):
        return tuple(EnumVal(t.name, m) for m in t.members)
    if isinstance(t, IntT) and t.lo is not None and t.hi is not None:
        size = domain_size(t)
        if size > limit:
            raise DomainTooLarge(t, size)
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


def _decimal(f: Fraction) -> str | None:
    """`11/50` as `0.22` when the expansion is finite and short; None otherwise."""
    d = f.denominator
    k2 = k5 = 0
    while d % 2 == 0:
        d //= 2
        k2 += 1
    while d % 5 == 0:
        d //= 5
        k5 += 1
    if d != 1 or max(k2, k5) > 12:
        return None
    digits = max(k2, k5)
    text = f"{abs(f.numerator) * (10 ** digits) // f.denominator:0{digits + 1}d}"
    sign = "-" if f < 0 else ""
    return f"{sign}{text[:-digits]}.{text[-digits:]}"


def _integer(n: int) -> str:
    """A huge round integer as `1e300` rather than 301 digits (still valid `.bp` number syntax)."""
    text = str(abs(n))
    zeros = len(text) - len(text.rstrip("0"))
    if len(text) <= 16 or zeros < 6:
        return str(n)
    mantissa = text[: len(text) - zeros]
    return ("-" if n < 0 else "") + f"{mantissa}e{zeros}"


def show(v: Value) -> str:
    """Source-like text of a value: `0.22`, `1/3`, `Left`, `true`."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return _integer(v)
    if isinstance(v, Fraction):
        if v.denominator == 1:
            return _integer(v.numerator)
        return _decimal(v) or str(v)
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)
