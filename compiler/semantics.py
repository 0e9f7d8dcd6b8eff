"""The exact value semantics of bpc's operators: one operator table the evaluators share.

Constants are folded by :func:`fold`, a small interpreter over the AST (the checker never
evaluates user text); the lowering folds IR operators with the same :func:`apply_binop` /
:func:`apply_call`.  Numbers are exact: ints and :class:`~fractions.Fraction` reals, normalized so
`3` and `6/2` are the same value; a partial operation that fails raises :class:`FoldError`.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from fractions import Fraction
from functools import reduce
from typing import TYPE_CHECKING, Any

from . import ast as A
from .diagnostics import Span
from .errors import BpcError
from .lazy import lazy_module
from .types import EnumT, EnumVal, Value
from .types import show as _show_value

if TYPE_CHECKING:
    import numpy as np
    import z3
else:
    np = lazy_module("numpy")          # the batched engine's semantics: loaded where something is vectorized
    z3 = lazy_module("z3")             # the abstraction's

#: an operator's exact semantics: (argument values, where it stands) -> value
Exact = Callable[[Sequence[Value], Span], Value]

#: the messages of the partial operations' failures, the same in the checker and both engines
DIVISION_BY_ZERO = "division by zero"
MODULO_BY_ZERO = "modulo by zero"
ZERO_TO_NEGATIVE = "zero to a negative power"
NEGATIVE_TO_FRACTION = "a negative number to a power that is not an integer"
LOG_NOT_POSITIVE = "`log` of a number that is not positive"
#: `exp` of a number above this overflows (a double ends near 709.78)
EXP_LIMIT = Fraction(70978, 100)
EXP_LIMIT_TEXT = "709.78"
EXP_OVERFLOWS = f"`exp` of a number above {EXP_LIMIT_TEXT} (the result overflows)"
_EXP_LIMIT_FLOAT = float(EXP_LIMIT)


def failure_message(what: str, op: str, span: Span | None) -> str:
    """The text of an expression error, the same in the checker and both engines."""
    return f"{what} (`{op}` at {span})" if span is not None else f"{what} (`{op}`)"

class FoldErrorKind(StrEnum):
    """Why a constant expression has no value (the checker words its diagnostic by it)."""

    NOT_CONSTANT = "not-constant"    # a name that is not a known constant, or an operation that cannot be folded
    ARITH = "arith"                  # the operation is undefined or too large
    TYPE = "type"                    # a misuse the type checker explains better (a wrong number of arguments)
    CYCLE = "cycle"                  # constants defined through each other


class FoldError(BpcError):
    """An expression is not constant, or its value is undefined (division by zero...); ``kind`` says which."""

    def __init__(self, message: str, span: Span, kind: FoldErrorKind = FoldErrorKind.NOT_CONSTANT,
                 name: str | None = None):
        super().__init__(message)
        self.span = span
        self.kind = kind
        self.name = name


#: the largest magnitude a folded number may reach (a guard against `10 ** 10 ** 10`)
MAX_BITS = 4096


def _bounded(v: Fraction, span: Span) -> Fraction:
    if v.numerator.bit_length() > MAX_BITS or v.denominator.bit_length() > MAX_BITS:
        raise FoldError("the number is too large", span, FoldErrorKind.ARITH)
    return v


def num(v: Value) -> Fraction:
    if isinstance(v, bool) or not isinstance(v, int | Fraction):
        raise TypeError(f"not a number: {v!r}")
    return Fraction(v)


def normalize(v: Fraction) -> int | Fraction:
    """Integral fractions become ints so `3` and `6/2` are the same value."""
    return int(v) if v.denominator == 1 else v


# ---------------------------------------------------------------- exact semantics, one function per operator

def _eq(a: Value, b: Value) -> bool:
    if isinstance(a, EnumVal) or isinstance(b, EnumVal) or isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b) if isinstance(a, bool) and isinstance(b, bool) else False
    return Fraction(a) == Fraction(b)


def _arith(fn: Callable[[Fraction, Fraction], Fraction]) -> Exact:
    def exact(args: Sequence[Value], span: Span) -> Value:
        return normalize(_bounded(fn(num(args[0]), num(args[1])), span))
    return exact


def _compare(fn: Callable[[Fraction, Fraction], bool]) -> Exact:
    def exact(args: Sequence[Value], span: Span) -> Value:
        return fn(num(args[0]), num(args[1]))
    return exact


def _div(args: Sequence[Value], span: Span) -> Value:
    x, y = num(args[0]), num(args[1])
    if y == 0:
        raise FoldError(DIVISION_BY_ZERO, span, FoldErrorKind.ARITH)
    return normalize(_bounded(x / y, span))


def _mod(args: Sequence[Value], span: Span) -> Value:
    x, y = num(args[0]), num(args[1])
    if y == 0:
        raise FoldError(MODULO_BY_ZERO, span, FoldErrorKind.ARITH)
    return normalize(x - y * math.floor(x / y))


def _pow(args: Sequence[Value], span: Span) -> Value:
    x, y = num(args[0]), num(args[1])
    if y.denominator == 1:
        if x == 0 and y < 0:
            raise FoldError(ZERO_TO_NEGATIVE, span, FoldErrorKind.ARITH)
        if x not in (0, 1, -1) and abs(y) * max(x.numerator.bit_length(), x.denominator.bit_length()) > MAX_BITS:
            raise FoldError("the number is too large", span, FoldErrorKind.ARITH)
        return normalize(x ** int(y))
    try:
        r = float(x) ** float(y)
        if isinstance(r, complex):
            raise FoldError(f"{show(x)} ** {show(y)} is not a real number", span, FoldErrorKind.ARITH)
        return normalize(_bounded(Fraction(r), span))
    except (OverflowError, ValueError):
        raise FoldError("the number is too large", span, FoldErrorKind.ARITH) from None


def _exp(args: Sequence[Value], span: Span) -> Value:
    try:
        return _bounded(Fraction(math.exp(float(num(args[0])))), span)
    except OverflowError:
        raise FoldError("`exp` of this number is too large", span, FoldErrorKind.ARITH) from None


def _log(args: Sequence[Value], span: Span) -> Value:
    if num(args[0]) <= 0:
        raise FoldError(LOG_NOT_POSITIVE, span, FoldErrorKind.ARITH)
    return Fraction(math.log(float(num(args[0]))))


def _clip(args: Sequence[Value], span: Span) -> Value:
    x, lo, hi = (num(a) for a in args)
    return normalize(min(max(x, lo), hi))


def _not_folded(args: Sequence[Value], span: Span) -> Value:
    raise FoldError("`len` cannot be folded", span, FoldErrorKind.NOT_CONSTANT)


# ---------------------------------------------------------------- IEEE semantics (the engines, on doubles)

def div(a: Any, b: Any) -> float:
    if b == 0:
        if a == 0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return float(a / b)


def mod(a: Any, b: Any) -> Any:
    if b == 0:
        return math.nan
    return a % b


def power(a: Any, b: Any) -> Any:
    try:
        r = a ** b
    except ZeroDivisionError:
        return math.inf
    except OverflowError:
        return math.inf
    if isinstance(r, complex):
        return math.nan
    return r


def exp(x: Any) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def log(x: Any) -> float:
    if x != x:
        return math.nan
    if x > 0:
        return math.log(x)
    return -math.inf if x == 0 else math.nan


def smin(*xs: Any) -> Any:
    """NaN-propagating min, folded left (numpy's ``minimum.reduce``)."""
    r = xs[0]
    if r != r:
        return r
    for x in xs[1:]:
        if x != x:
            return x
        if x < r:
            r = x
    return r


def smax(*xs: Any) -> Any:
    """NaN-propagating max, folded left (numpy's ``maximum.reduce``)."""
    r = xs[0]
    if r != r:
        return r
    for x in xs[1:]:
        if x != x:
            return x
        if x > r:
            r = x
    return r


def sclip(x: Any, lo: Any, hi: Any) -> Any:
    return smin(smax(x, lo), hi)


# -- where a partial operation fails, on the engines' doubles (None: it does not); the lowering states
#    the same conditions over IR terms (bpc.compiler.machine.failures)

def _fails_div(a: Any, b: Any) -> str | None:
    return DIVISION_BY_ZERO if b == 0 else None


def _fails_mod(a: Any, b: Any) -> str | None:
    return MODULO_BY_ZERO if b == 0 else None


def _fails_pow(a: Any, b: Any) -> str | None:
    if a == 0 and b < 0:
        return ZERO_TO_NEGATIVE
    if a < 0 and b % 1 != 0:
        return NEGATIVE_TO_FRACTION
    return None


def _fails_exp(x: Any) -> str | None:
    return EXP_OVERFLOWS if x > _EXP_LIMIT_FLOAT else None


def _fails_log(x: Any) -> str | None:
    return LOG_NOT_POSITIVE if x <= 0 else None


# ---------------------------------------------------------------- numpy semantics (the batched engine)

def vdiv(a: Any, b: Any) -> Any:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.true_divide(a, b)


def vmod(a: Any, b: Any) -> Any:
    with np.errstate(divide="ignore", invalid="ignore"):
        bz = np.equal(b, 0)
        r = np.mod(a, np.where(bz, 1, b))
        return np.where(bz, np.nan, r) if np.any(bz) else r


def vmin(*xs: Any) -> Any:
    return reduce(np.minimum, xs)


def vmax(*xs: Any) -> Any:
    return reduce(np.maximum, xs)


def vclip(x: Any, lo: Any, hi: Any) -> Any:
    return np.minimum(np.maximum(x, lo), hi)


def _vfloat(x: Any) -> Any:
    """frompyfunc gives object arrays; bring them back to float64."""
    if isinstance(x, np.ndarray):
        return x.astype(np.float64)
    return float(x)


def _by_scalar(fn: Callable[..., Any], nargs: int) -> Callable[[], Callable[..., Any]]:
    """numpy semantics computed through the scalar function itself (``exp``, ``log``, ``**``), so both
    engines give bit-identical values."""
    def make() -> Callable[..., Any]:
        ufunc = np.frompyfunc(fn, nargs, 1)
        return lambda *xs: _vfloat(ufunc(*xs))
    return make


def _np(name: str) -> Callable[[], Callable[..., Any]]:
    return lambda: getattr(np, name)


def _const(fn: Callable[..., Any]) -> Callable[[], Callable[..., Any]]:
    return lambda: fn


# ---------------------------------------------------------------- z3 semantics (the checker's abstraction)

def _z3_and(*xs: Any) -> Any:
    return z3.And(*xs)


def _z3_or(*xs: Any) -> Any:
    return z3.Or(*xs)


def _z3_not(x: Any) -> Any:
    return z3.Not(x)


def _z3_if(c: Any, t: Any, o: Any) -> Any:
    return z3.If(c, t, o)


def _z3_min(*xs: Any) -> Any:
    out = xs[0]
    for x in xs[1:]:
        out = z3.If(x < out, x, out)
    return out


def _z3_max(*xs: Any) -> Any:
    out = xs[0]
    for x in xs[1:]:
        out = z3.If(x > out, x, out)
    return out


def _z3_abs(x: Any) -> Any:
    return z3.If(x >= 0, x, -x)


def _z3_clip(x: Any, lo: Any, hi: Any) -> Any:
    return z3.If(x < lo, lo, z3.If(x > hi, hi, x))


# ---------------------------------------------------------------- the table

class Role(StrEnum):
    """How evaluators treat an operator's arguments."""

    ARITH = "arith"          # numbers -> a number
    COMPARE = "compare"      # two values -> a bool
    LOGIC = "logic"          # `and`, `or`, `not`: truthiness (`and`/`or` evaluate lazily)
    CHOICE = "choice"        # `if c then a else b`: only one branch is evaluated (scalar evaluators)
    CALL = "call"            # a builtin function


@dataclass(frozen=True)
class Operator:
    """One operator of the expression language and its meaning in every evaluator that has one.

    ``exact`` is the reference: exact rationals, raising :class:`FoldError` where the value is
    undefined (the checker's folding, the lowering, the replay).  ``ieee`` is the engines' value on
    doubles (positional arguments) and ``fails`` where that value is not used (the episode ends as
    ``expression-error``); ``vector`` makes the numpy function of the batched engine (a factory, so
    numpy loads only where something is vectorized); ``z3`` builds the solver's term where it maps
    directly (the abstraction handles division, powers, `%`, `exp` and `log` itself).
    """

    symbol: str
    role: Role
    arity: tuple[int, int | None]                  # least, most arguments (None: any number)
    exact: Exact
    ieee: Callable[..., Any] | None = None
    fails: Callable[..., str | None] | None = None
    vector: Callable[[], Callable[..., Any]] | None = None
    z3: Callable[..., Any] | None = None

    @property
    def partial(self) -> bool:
        """Whether the operation can fail on some arguments (division by zero...)."""
        return self.fails is not None


def _and(args: Sequence[Value], span: Span) -> Value:
    return bool(args[0]) and bool(args[1])


def _or(args: Sequence[Value], span: Span) -> Value:
    return bool(args[0]) or bool(args[1])


def _if(args: Sequence[Value], span: Span) -> Value:
    return args[1] if args[0] else args[2]


_UNARY, _BINARY, _TERNARY, _VARIADIC = (1, 1), (2, 2), (3, 3), (1, None)

#: every operator an IR :class:`~bpc.compiler.ir.Op` may carry, by its symbol
OPERATORS: dict[str, Operator] = {o.symbol: o for o in (
    Operator("+", Role.ARITH, _BINARY, _arith(operator.add), operator.add, None, _np("add"), operator.add),
    Operator("-", Role.ARITH, _BINARY, _arith(operator.sub), operator.sub, None, _np("subtract"), operator.sub),
    Operator("*", Role.ARITH, _BINARY, _arith(operator.mul), operator.mul, None, _np("multiply"), operator.mul),
    Operator("/", Role.ARITH, _BINARY, _div, div, _fails_div, _const(vdiv)),
    Operator("%", Role.ARITH, _BINARY, _mod, mod, _fails_mod, _const(vmod)),
    Operator("**", Role.ARITH, _BINARY, _pow, power, _fails_pow, _by_scalar(power, 2)),
    Operator("neg", Role.ARITH, _UNARY, lambda a, s: normalize(-num(a[0])), operator.neg, None, _np("negative"),
             operator.neg),
    Operator("<", Role.COMPARE, _BINARY, _compare(operator.lt), operator.lt, None, _np("less"), operator.lt),
    Operator("<=", Role.COMPARE, _BINARY, _compare(operator.le), operator.le, None, _np("less_equal"), operator.le),
    Operator(">", Role.COMPARE, _BINARY, _compare(operator.gt), operator.gt, None, _np("greater"), operator.gt),
    Operator(">=", Role.COMPARE, _BINARY, _compare(operator.ge), operator.ge, None, _np("greater_equal"),
             operator.ge),
    Operator("==", Role.COMPARE, _BINARY, lambda a, s: _eq(a[0], a[1]), operator.eq, None, _np("equal"),
             operator.eq),
    Operator("!=", Role.COMPARE, _BINARY, lambda a, s: not _eq(a[0], a[1]), operator.ne, None, _np("not_equal"),
             operator.ne),
    Operator("and", Role.LOGIC, _BINARY, _and, None, None, _np("logical_and"), _z3_and),
    Operator("or", Role.LOGIC, _BINARY, _or, None, None, _np("logical_or"), _z3_or),
    Operator("not", Role.LOGIC, _UNARY, lambda a, s: not a[0], operator.not_, None, _np("logical_not"), _z3_not),
    Operator("if", Role.CHOICE, _TERNARY, _if, None, None, _np("where"), _z3_if),
    Operator("min", Role.CALL, _VARIADIC, lambda a, s: min(a, key=num), smin, None, _const(vmin), _z3_min),
    Operator("max", Role.CALL, _VARIADIC, lambda a, s: max(a, key=num), smax, None, _const(vmax), _z3_max),
    Operator("abs", Role.CALL, _UNARY, lambda a, s: normalize(abs(num(a[0]))), abs, None, _np("abs"), _z3_abs),
    Operator("clip", Role.CALL, _TERNARY, _clip, sclip, None, _const(vclip), _z3_clip),
    Operator("exp", Role.CALL, _UNARY, _exp, exp, _fails_exp, _by_scalar(exp, 1)),
    Operator("log", Role.CALL, _UNARY, _log, log, _fails_log, _by_scalar(log, 1)),
    Operator("len", Role.CALL, _UNARY, _not_folded, len, None, _const(lambda v: np.shape(v)[-1])),
)}

#: builtin functions -> (least, most) number of arguments (None: any number)
BUILTINS = {o.symbol: o.arity for o in OPERATORS.values() if o.role == Role.CALL}


def apply_binop(op: str, a: Value, b: Value, span: Span) -> Value:
    """Exact semantics of a binary operator on concrete values (shared by checker, lowering, runtime)."""
    o = OPERATORS.get(op)
    if o is None or o.arity != _BINARY:
        num(a), num(b)
        raise FoldError(f"unknown operator {op}", span)
    return o.exact((a, b), span)


def apply_call(func: str, args: list[Value], span: Span) -> Value:
    """Exact value of a builtin function (``len`` cannot be folded: it needs the event)."""
    least, most = BUILTINS.get(func, (0, None))
    if len(args) < least or (most is not None and len(args) > most):
        raise FoldError(f"`{func}` takes {least if least == most else f'at least {least}'} argument(s)", span, FoldErrorKind.TYPE)
    if func not in BUILTINS:
        raise FoldError(f"`{func}` cannot be folded", span, FoldErrorKind.TYPE)
    return OPERATORS[func].exact(args, span)


def apply(op: str, args: Sequence[Value], span: Span) -> Value:
    """Exact value of any operator of the table on concrete arguments."""
    if op in BUILTINS:
        return apply_call(op, list(args), span)
    if len(args) == 2:
        return apply_binop(op, args[0], args[1], span)
    o = OPERATORS.get(op)
    if o is None:
        raise FoldError(f"unknown operator {op}", span)
    return o.exact(args, span)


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
        raise FoldError(f"`{e.id}` is not a constant", e.span,
                        FoldErrorKind.TYPE if owners else FoldErrorKind.NOT_CONSTANT, e.id)
    if isinstance(e, A.Attr) and isinstance(e.obj, A.Name) and e.obj.id in enums:
        if e.name in enums[e.obj.id].members:
            return EnumVal(e.obj.id, e.name)
        raise FoldError(f"`{e.obj.id}` has no member `{e.name}`", e.span)
    if isinstance(e, A.Unary):
        v = fold(e.operand, env, enums)
        return OPERATORS["not" if e.op == "not" else "neg"].exact((v,), e.span)
    if isinstance(e, A.BinOp):
        a = fold(e.left, env, enums)
        if e.op == "and" and not a:
            return False
        if e.op == "or" and a:
            return True
        return apply_binop(e.op, a, fold(e.right, env, enums), e.span)
    if isinstance(e, A.Cond):
        return fold(e.then if fold(e.test, env, enums) else e.orelse, env, enums)
    if isinstance(e, A.Call) and e.func in BUILTINS and e.func != "len":
        return apply_call(e.func, [fold(a, env, enums) for a in e.args], e.span)
    if isinstance(e, A.Call) and e.func not in BUILTINS:
        raise FoldError(f"unknown function `{e.func}`", e.span, FoldErrorKind.TYPE)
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

