"""The exact value semantics of bpc's operators: one operator table the evaluators share.

Constants are folded by :func:`fold`, a small interpreter over the AST (the checker never
evaluates user text); the lowering folds IR operators with the same :func:`apply_binop` /
:func:`apply_call`.  Numbers are exact: ints and :class:`~fractions.Fraction` reals, normalized so
`3` and `6/2` are the same value; a partial operation that fails raises :class:`FoldError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from fractions import Fraction

from . import ast as A
from .diagnostics import Span
from .errors import BpcError
from .types import EnumT, EnumVal, Value
from .types import show as _show_value

#: builtin functions -> (least, most) number of arguments (None: any number)
BUILTINS = {"min": (1, None), "max": (1, None), "abs": (1, 1), "exp": (1, 1), "log": (1, 1),
            "clip": (3, 3), "len": (1, 1)}


class FoldError(BpcError):
    """An expression is not constant, or its value is undefined (division by zero...).

    ``kind`` says which: ``"not-constant"`` (a name that is not a known constant, or an operation
    that cannot be folded), ``"arith"`` (the operation is undefined or too large) or ``"type"`` (a
    misuse the type checker explains better, such as a wrong number of arguments).
    """

    def __init__(self, message: str, span: Span, kind: str = "not-constant", name: str | None = None):
        super().__init__(message)
        self.span = span
        self.kind = kind
        self.name = name


#: the largest magnitude a folded number may reach (a guard against `10 ** 10 ** 10`)
MAX_BITS = 4096


def _bounded(v: Fraction, span: Span) -> Fraction:
    if v.numerator.bit_length() > MAX_BITS or v.denominator.bit_length() > MAX_BITS:
        raise FoldError("the number is too large", span, "arith")
    return v


def num(v: Value) -> Fraction:
    if isinstance(v, bool) or not isinstance(v, int | Fraction):
        raise TypeError(f"not a number: {v!r}")
    return Fraction(v)


def normalize(v: Fraction) -> int | Fraction:
    """Integral fractions become ints so `3` and `6/2` are the same value."""
    return int(v) if v.denominator == 1 else v


def apply_binop(op: str, a: Value, b: Value, span: Span) -> Value:
    """Exact semantics of a binary operator on concrete values (shared by checker, lowering, runtime)."""
    if op == "and":
        return bool(a) and bool(b)
    if op == "or":
        return bool(a) or bool(b)
    if op == "==":
        return _eq(a, b)
    if op == "!=":
        return not _eq(a, b)
    x, y = num(a), num(b)
    if op == "+":
        return normalize(_bounded(x + y, span))
    if op == "-":
        return normalize(_bounded(x - y, span))
    if op == "*":
        return normalize(_bounded(x * y, span))
    if op == "/":
        if y == 0:
            raise FoldError("division by zero", span, "arith")
        return normalize(_bounded(x / y, span))
    if op == "%":
        if y == 0:
            raise FoldError("modulo by zero", span, "arith")
        return normalize(x - y * math.floor(x / y))
    if op == "**":
        if y.denominator == 1:
            if x == 0 and y < 0:
                raise FoldError("zero to a negative power", span, "arith")
            if x not in (0, 1, -1) and abs(y) * max(x.numerator.bit_length(), x.denominator.bit_length()) > MAX_BITS:
                raise FoldError("the number is too large", span, "arith")
            return normalize(x ** int(y))
        try:
            r = float(x) ** float(y)
            if isinstance(r, complex):
                raise FoldError(f"{show(x)} ** {show(y)} is not a real number", span, "arith")
            return normalize(_bounded(Fraction(r), span))
        except (OverflowError, ValueError):
            raise FoldError("the number is too large", span, "arith") from None
    if op == "<":
        return x < y
    if op == "<=":
        return x <= y
    if op == ">":
        return x > y
    if op == ">=":
        return x >= y
    raise FoldError(f"unknown operator {op}", span)


def _eq(a: Value, b: Value) -> bool:
    if isinstance(a, EnumVal) or isinstance(b, EnumVal) or isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b) if isinstance(a, bool) and isinstance(b, bool) else False
    return Fraction(a) == Fraction(b)


def apply_call(func: str, args: list[Value], span: Span) -> Value:
    least, most = BUILTINS.get(func, (0, None))
    if len(args) < least or (most is not None and len(args) > most):
        raise FoldError(f"`{func}` takes {least if least == most else f'at least {least}'} argument(s)", span, "type")
    if func == "min":
        return min(args, key=num)
    if func == "max":
        return max(args, key=num)
    if func == "abs":
        return normalize(abs(num(args[0])))
    if func == "clip":
        x, lo, hi = (num(a) for a in args)
        return normalize(min(max(x, lo), hi))
    if func == "exp":
        try:
            return _bounded(Fraction(math.exp(float(num(args[0])))), span)
        except OverflowError:
            raise FoldError("`exp` of this number is too large", span, "arith") from None
    if func == "log":
        if num(args[0]) <= 0:
            raise FoldError("`log` of a number that is not positive", span, "arith")
        return Fraction(math.log(float(num(args[0]))))
    raise FoldError(f"`{func}` cannot be folded", span, "type" if func not in BUILTINS else "not-constant")


def fold(e: A.Expr, env: Mapping[str, Value], enums: Mapping[str, EnumT]) -> Value:
    """Value of a constant expression; names resolve in ``env`` then as enum literals."""
    if isinstance(e, A.Num):
        return normalize(e.value)
    if isinstance(e, A.Bool):
        return e.value
    if isinstance(e, A.Str):
        return e.value
    if isinstance(e, A.Name):
        if e.id in env:
            return env[e.id]
        owners = [t for t in enums.values() if e.id in t.members]
        if len(owners) == 1:
            return EnumVal(owners[0].name, e.id)
        raise FoldError(f"`{e.id}` is not a constant", e.span, "type" if owners else "not-constant", e.id)
    if isinstance(e, A.Attr) and isinstance(e.obj, A.Name) and e.obj.id in enums:
        if e.name in enums[e.obj.id].members:
            return EnumVal(e.obj.id, e.name)
        raise FoldError(f"`{e.obj.id}` has no member `{e.name}`", e.span)
    if isinstance(e, A.Unary):
        v = fold(e.operand, env, enums)
        return (not v) if e.op == "not" else normalize(-num(v))
    if isinstance(e, A.BinOp):
        a = fold(e.left, env, enums)
        if e.op == "and" and not a:
            return False
        if e.op == "or" and a:
            return True
        return apply_binop(e.op, a, fold(e.right, env, enums), e.span)
    if isinstance(e, A.Cond):
        return fold(e.then if fold(e.test, env, enums) else e.orelse, env, enums)
    if isinstance(e, A.Call) and e.func in ("min", "max", "abs", "clip", "exp", "log"):
        return apply_call(e.func, [fold(a, env, enums) for a in e.args], e.span)
    if isinstance(e, A.Call) and e.func not in BUILTINS:
        raise FoldError(f"unknown function `{e.func}`", e.span, "type")
    raise FoldError("this expression is not constant", e.span)


def parse_sets(items: Sequence[str]) -> dict[str, Value]:
    """`--set NAME=VALUE` options (every command that takes them) -> const overrides.

    A ValueError says which option is wrong; each command turns it into its own usage error."""
    out: dict[str, Value] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects NAME=VALUE, got `{item}`")
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = parse_override(value)
        except ValueError as exc:
            raise ValueError(f"--set {name.strip()}: {exc}") from None
    return out


def parse_override(text: str) -> Value:
    """A `--set NAME=VALUE` value: a number, `true` or `false`."""
    t = text.strip()
    if t in ("true", "false"):
        return t == "true"
    try:
        return normalize(Fraction(t))
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"`{text}` is not a number, `true` or `false`") from None



def show(v: Value) -> str:
    """A value as a user writes it: `0.22` rather than `11/50` when the decimal is exact."""
    if isinstance(v, Fraction) and v.denominator != 1:
        d, twos, fives = v.denominator, 0, 0
        while d % 2 == 0:
            d, twos = d // 2, twos + 1
        while d % 5 == 0:
            d, fives = d // 5, fives + 1
        if d == 1 and max(twos, fives) <= 30:
            places = max(twos, fives)
            scaled = abs(v.numerator) * (10 ** places // v.denominator)
            digits = str(scaled).rjust(places + 1, "0")
            return ("-" if v < 0 else "") + digits[:-places] + "." + digits[-places:]
    return _show_value(v)


def as_value(v: object) -> Value:
    """A `--set` value from Python: floats become exact (0.3 is 3/10, via its shortest repr), strings parse."""
    if isinstance(v, bool | int | Fraction | EnumVal):
        return v
    if isinstance(v, float):
        return normalize(Fraction(repr(v)))
    if isinstance(v, str):
        return parse_override(v)
    raise TypeError(f"cannot use {v!r} as a constant")

