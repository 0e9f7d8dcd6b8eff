"""Abstract events as the feasible cubes of guard predicates (the *predicate cover*), found with z3.

An event type whose payload carries real (or integer) fields is abstracted into finitely many abstract
events: the sign vectors σ ∈ {0,1}^k for which ``Dom(x⃗) ∧ ⋀ p_i^σi`` is satisfiable.  Because the cubes
partition the payload space, request/wait/block on guarded patterns become exact set operations on
cube ids.  This module is independent of the rest of bpc: it works on z3 terms only.

Enumeration: one incremental solver, indicator Booleans ``b_i == p_i`` asserted once,
depth-first prefix splitting with ``check(assumptions)``, model-guided (the branch the current model
already satisfies needs no query).  ``unknown`` counts as feasible and marks the cube ``"unknown"``: a
sound over-approximation whose consequences are "possibly spurious".  Single-variable threshold
predicates take a solver-free fast path that yields exactly the same cubes.

Everything stays exact: constants and witnesses are :class:`fractions.Fraction`, never floats.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import TYPE_CHECKING, Literal

from ..compiler.errors import BpcError, IncompleteError
from ..compiler.lazy import LazyTable, lazy_module

if TYPE_CHECKING:
    import z3

    from ..compiler.budget import Budget
else:
    z3 = lazy_module("z3")          # imported by the first program with payloads to abstract

Status = Literal["sat", "unknown"]
Value = Fraction | bool | int | str
Env = dict[str, Value]
Fn = Callable[[Env], Value]

__all__ = [
    "TooManyCubes",
    "Combinations",
    "Cube",
    "CubeSet",
    "cache_clear",
    "cache_info",
    "enumerate_combinations",
    "enumerate_cubes",
    "feasible_combinations",
    "literal_text",
    "simplest_between",
    "simplex",
]


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------


class TooManyCubes(IncompleteError):
    """More feasible cubes than ``max_cubes``: enumeration stopped (why: a bound, not a blow-up)."""

    def __init__(self, found: int, bound: int) -> None:
        super().__init__(f"more than {bound} cubes ({found} found before stopping)")
        self.found = found
        self.bound = bound


@dataclass(frozen=True)
class Cube:
    """One abstract event: a feasible sign vector over the predicates, with a concrete payload.

    ``witness`` maps variable names to an exact model of the cube (``Fraction`` for reals, ``int`` for
    integers, ``bool`` for Booleans, ``str`` for other sorts).  ``exact`` is False when the witness is
    only an approximation (an algebraic irrational rounded with ``approx(12)``) or missing (an
    ``"unknown"`` cube has no model, so its witness is empty).
    """

    signs: tuple[bool, ...]
    status: Status
    witness: dict[str, Value] = field(hash=False)
    exact: bool = True
    description: str = field(default="", compare=False)

    def __str__(self) -> str:
        """The cube as a readable conjunction, e.g. ``score < 1/5 ∧ x ≥ 0``."""
        return self.description


@dataclass(eq=False)
class CubeSet:
    """The feasible cubes of ``predicates`` under ``domain``, in ascending order of ``signs``.

    The cube index (position in ``cubes``) is the abstract event id used by the checker and runtime.
    ``method`` says how they were found: ``"threshold"`` (solver-free fast path) or ``"dfs"`` (z3).
    """

    domain: list[z3.BoolRef]
    predicates: list[z3.BoolRef]
    variables: list[z3.ExprRef]
    cubes: list[Cube]
    n_queries: int
    seconds: float
    method: str = "dfs"
    unknown_reason: str | None = None
    _index: dict[tuple[bool, ...], int] = field(default_factory=dict, init=False, repr=False)
    _preds: _Formulas | None = field(default=None, init=False, repr=False)
    _dom: _Formulas | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self._index = {c.signs: i for i, c in enumerate(self.cubes)}

    @property
    def any_unknown(self) -> bool:
        """Whether some cube rests on an ``unknown`` answer (results using it are possibly spurious)."""
        return any(c.status == "unknown" for c in self.cubes)

    def __len__(self) -> int:
        return len(self.cubes)

    def __iter__(self) -> Iterator[Cube]:
        return iter(self.cubes)

    def __getitem__(self, i: int) -> Cube:
        return self.cubes[i]

    def index(self, signs: Sequence[bool]) -> int:
        """The id of the cube with these signs; ``KeyError`` when that cube is infeasible."""
        return self._index[tuple(bool(s) for s in signs)]

    def formula(self, i: int) -> z3.BoolRef:
        """The cube's conjunction of signed predicates (domain not included), for re-checking traces."""
        lits = [p if s else z3.Not(p) for p, s in zip(self.predicates, self.cubes[i].signs, strict=True)]
        return z3.And(lits) if lits else z3.BoolVal(True)

    def signs_of(self, assignment: dict[str, Value | float]) -> tuple[bool, ...]:
        """Exact truth values of every predicate at a concrete payload (why: classify without a solver)."""
        if self._preds is None:
            self._preds = _Formulas(self.predicates)
        env = _env(assignment)
        out = []
        for i in range(len(self.predicates)):
            v = self._preds.value(i, env)
            if v is None:
                raise ValueError(
                    f"cannot decide predicate {literal_text(self.predicates[i])} at {assignment}"
                )
            out.append(v)
        return tuple(out)

    def classify(self, assignment: dict[str, Value | float], *, check_domain: bool = True) -> int:
        """The index of the cube a concrete payload falls into, evaluated exactly.

        Floats are converted exactly (their binary value).  Raises ``ValueError`` when the payload is
        outside the domain (with ``check_domain``) or its signs match no feasible cube.
        """
        env = _env(assignment)
        if check_domain and self.domain:
            if self._dom is None:
                self._dom = _Formulas(self.domain)
            for j in range(len(self.domain)):
                if self._dom.value(j, env) is not True:
                    raise ValueError(f"payload {assignment} violates domain constraint {self.domain[j]}")
        signs = self.signs_of(assignment)
        try:
            return self._index[signs]
        except KeyError:
            raise ValueError(f"payload {assignment} has signs {signs}, which no feasible cube has") from None

    def substitute(self, pairs: Sequence[tuple[z3.ExprRef, z3.ExprRef]]) -> CubeSet:
        """The same cubes over renamed variables (why: one Act cube set reused per enum value).

        Witness keys follow renamed constants; cube signs and ids are unchanged.
        """
        pairs = list(pairs)
        names = {_name(a): _name(b) for a, b in pairs if _is_var(a) and _is_var(b)}

        def sub(e: z3.ExprRef) -> z3.ExprRef:
            return z3.substitute(e, *pairs) if pairs else e

        preds = [_as_bool(sub(p)) for p in self.predicates]
        texts = _texts(preds)
        cubes = [
            Cube(c.signs, c.status, {names.get(k, k): v for k, v in c.witness.items()}, c.exact,
                 _describe(texts, c.signs))
            for c in self.cubes
        ]  # fmt: skip
        return CubeSet(
            domain=[_as_bool(sub(d)) for d in self.domain],
            predicates=preds,
            variables=[sub(v) for v in self.variables],
            cubes=cubes,
            n_queries=0,
            seconds=0.0,
            method=self.method,
            unknown_reason=self.unknown_reason,
        )

    def summary(self) -> str:
        """One line per cube: id, status and description (for ``--stats`` and debugging)."""
        lines = [
            f"{len(self.cubes)} cubes over {len(self.predicates)} predicates "
            f"({self.method}, {self.n_queries} queries, {self.seconds * 1000:.1f} ms)"
        ]
        for i, c in enumerate(self.cubes):
            mark = "" if c.status == "sat" else "  [unknown: possibly spurious]"
            lines.append(f"  #{i}: {c.description}{mark}")
        return "\n".join(lines)


@dataclass(eq=False)
class Combinations:
    """Jointly feasible tuples of cube ids, one per group, with their statuses and witnesses."""

    combos: list[tuple[int, ...]]
    status: list[Status]
    witnesses: list[dict[str, Value]]
    n_queries: int
    seconds: float

    @property
    def any_unknown(self) -> bool:
        """Whether some tuple rests on an ``unknown`` answer."""
        return any(s == "unknown" for s in self.status)


# --------------------------------------------------------------------------------------------------
# Exact evaluation of z3 terms at concrete points
# --------------------------------------------------------------------------------------------------


class _Undecided(BpcError):
    """The exact evaluator cannot decide this term (unsupported operator, division by zero, ...)."""


def _const(v: Value) -> Fn:
    return lambda env: v


def _num(v: Value) -> Fraction | int:
    if isinstance(v, bool) or isinstance(v, str):
        raise _Undecided(f"not a number: {v!r}")
    return v


def _div(a: Fraction | int, b: Fraction | int) -> Fraction:
    if b == 0:
        raise _Undecided("division by zero is unspecified in z3")
    return Fraction(a) / b


def _idiv(a: Fraction | int, b: Fraction | int) -> int:
    if b == 0:
        raise _Undecided("division by zero is unspecified in z3")
    ai, bi = int(a), int(b)
    r = ai % abs(bi)
    return (ai - r) // bi


def _mod(a: Fraction | int, b: Fraction | int) -> int:
    if b == 0:
        raise _Undecided("mod by zero is unspecified in z3")
    return int(a) % abs(int(b))


def _rem(a: Fraction | int, b: Fraction | int) -> int:
    m = _mod(a, b)
    return m if b >= 0 else -m


def _power(a: Fraction | int, b: Fraction | int, integral: bool) -> Fraction | int:
    fb = Fraction(b)
    if fb.denominator != 1 or (fb < 0 and a == 0):
        raise _Undecided("non-integral or undefined power")
    r = Fraction(a) ** int(fb)
    return int(r) if integral and r.denominator == 1 else r


def _abs(v: Fraction | int) -> Fraction | int:
    return -v if v < 0 else v


def _distinct(vals: list[Value]) -> bool:
    return all(vals[i] != vals[j] for i in range(len(vals)) for j in range(i + 1, len(vals)))


def _build(kind: int, fs: list[Fn], e: z3.ExprRef) -> Fn:
    """A Python closure computing one z3 operator exactly (Fraction/int/bool)."""
    n = len(fs)
    if kind == z3.Z3_OP_AND:
        return lambda env: all(f(env) for f in fs)
    if kind == z3.Z3_OP_OR:
        return lambda env: any(f(env) for f in fs)
    if kind == z3.Z3_OP_NOT:
        return lambda env: not fs[0](env)
    if kind == z3.Z3_OP_IMPLIES:
        return lambda env: (not fs[0](env)) or bool(fs[1](env))
    if kind in (z3.Z3_OP_XOR, getattr(z3, "Z3_OP_XOR", -1)):
        return lambda env: bool(fs[0](env)) != bool(fs[1](env))
    if kind == z3.Z3_OP_ITE:
        return lambda env: fs[1](env) if fs[0](env) else fs[2](env)
    if kind in (z3.Z3_OP_EQ, getattr(z3, "Z3_OP_IFF", -1)):
        return lambda env: fs[0](env) == fs[1](env)
    if kind == z3.Z3_OP_DISTINCT:
        return lambda env: _distinct([f(env) for f in fs])
    if kind == z3.Z3_OP_LT:
        return lambda env: _num(fs[0](env)) < _num(fs[1](env))
    if kind == z3.Z3_OP_LE:
        return lambda env: _num(fs[0](env)) <= _num(fs[1](env))
    if kind == z3.Z3_OP_GT:
        return lambda env: _num(fs[0](env)) > _num(fs[1](env))
    if kind == z3.Z3_OP_GE:
        return lambda env: _num(fs[0](env)) >= _num(fs[1](env))
    if kind == z3.Z3_OP_ADD:
        return lambda env: sum((_num(f(env)) for f in fs), start=0)
    if kind == z3.Z3_OP_SUB:

        def sub(env: Env) -> Value:
            acc = _num(fs[0](env))
            for f in fs[1:]:
                acc = acc - _num(f(env))
            return acc

        return sub
    if kind == z3.Z3_OP_MUL:

        def mul(env: Env) -> Value:
            acc: Fraction | int = 1
            for f in fs:
                acc = acc * _num(f(env))
            return acc

        return mul
    if kind == z3.Z3_OP_UMINUS:
        return lambda env: -_num(fs[0](env))
    if kind == z3.Z3_OP_DIV and n == 2:
        return lambda env: _div(_num(fs[0](env)), _num(fs[1](env)))
    if kind == z3.Z3_OP_IDIV and n == 2:
        return lambda env: _idiv(_num(fs[0](env)), _num(fs[1](env)))
    if kind == z3.Z3_OP_MOD and n == 2:
        return lambda env: _mod(_num(fs[0](env)), _num(fs[1](env)))
    if kind == z3.Z3_OP_REM and n == 2:
        return lambda env: _rem(_num(fs[0](env)), _num(fs[1](env)))
    if kind == z3.Z3_OP_POWER and n == 2:
        integral = z3.is_int(e)
        return lambda env: _power(_num(fs[0](env)), _num(fs[1](env)), integral)
    if kind == z3.Z3_OP_TO_REAL:
        return lambda env: Fraction(_num(fs[0](env)))
    if kind == z3.Z3_OP_TO_INT:
        return lambda env: math.floor(_num(fs[0](env)))
    if kind == z3.Z3_OP_IS_INT:
        return lambda env: Fraction(_num(fs[0](env))).denominator == 1
    if kind == getattr(z3, "Z3_OP_ABS", -1):
        return lambda env: _abs(_num(fs[0](env)))
    raise _Undecided(f"unsupported operator {e.decl()}")


def _compile(e: z3.ExprRef, memo: dict[int, Fn] | None = None) -> Fn:
    """Compile a quantifier-free z3 term to an exact Python evaluator; ``_Undecided`` if unsupported."""
    memo = {} if memo is None else memo
    key = e.get_id()
    if key in memo:
        return memo[key]
    fn: Fn
    if z3.is_true(e):
        fn = _const(True)
    elif z3.is_false(e):
        fn = _const(False)
    elif z3.is_int_value(e):
        fn = _const(e.as_long())
    elif z3.is_rational_value(e):
        fn = _const(Fraction(e.numerator_as_long(), e.denominator_as_long()))
    elif _is_var(e):
        name = e.decl().name()

        def var(env: Env) -> Value:
            return env[name]

        fn = var
    elif z3.is_app(e) and not z3.is_algebraic_value(e):
        fn = _build(e.decl().kind(), [_compile(c, memo) for c in e.children()], e)
    else:
        raise _Undecided(f"cannot evaluate {e}")
    memo[key] = fn
    return fn


def _z3_value(v: Value, sort: z3.SortRef) -> z3.ExprRef:
    """A z3 literal for a concrete value of the given sort (exact: via the Fraction's string)."""
    if sort.kind() == z3.Z3_BOOL_SORT:
        return z3.BoolVal(bool(v))
    if isinstance(v, str):
        raise _Undecided("no z3 literal for an uninterpreted value")
    if sort.kind() == z3.Z3_INT_SORT:
        f = Fraction(v)
        if f.denominator != 1:
            raise _Undecided("non-integral value for an Int variable")
        return z3.IntVal(int(f))
    return z3.RealVal(str(Fraction(v)))


def _z3_fn(e: z3.ExprRef, consts: dict[str, z3.ExprRef]) -> Fn:
    """Fallback evaluator through z3 substitute + simplify (slow, but handles anything z3 folds)."""

    def run(env: Env) -> Value:
        pairs = [(c, _z3_value(env[n], c.sort())) for n, c in consts.items()]
        r = z3.simplify(z3.substitute(e, *pairs)) if pairs else z3.simplify(e)
        if z3.is_true(r):
            return True
        if z3.is_false(r):
            return False
        raise _Undecided(f"{e} does not fold to a constant")

    return run


_NEGATE: LazyTable[int, int] = LazyTable(lambda: {
    z3.Z3_OP_LT: z3.Z3_OP_GE, z3.Z3_OP_LE: z3.Z3_OP_GT, z3.Z3_OP_GT: z3.Z3_OP_LE, z3.Z3_OP_GE: z3.Z3_OP_LT,
    z3.Z3_OP_EQ: z3.Z3_OP_DISTINCT, z3.Z3_OP_DISTINCT: z3.Z3_OP_EQ})  # fmt: skip


def _linear_term(e: z3.ExprRef) -> tuple[dict[str, Fraction], Fraction] | None:
    """``(coefficients, constant)`` when ``e`` is linear in Real/Int variables, else None."""
    if z3.is_int_value(e):
        return {}, Fraction(e.as_long())
    if z3.is_rational_value(e):
        return {}, Fraction(e.numerator_as_long(), e.denominator_as_long())
    if _is_var(e):
        if e.sort().kind() not in (z3.Z3_REAL_SORT, z3.Z3_INT_SORT):
            return None
        return {_name(e): Fraction(1)}, Fraction(0)
    if not z3.is_app(e) or z3.is_algebraic_value(e):
        return None
    kind = e.decl().kind()
    parts = [_linear_term(c) for c in e.children()]
    if any(q is None for q in parts):
        return None
    ps = [q for q in parts if q is not None]
    if kind == z3.Z3_OP_TO_REAL:
        return ps[0]
    if kind == z3.Z3_OP_UMINUS:
        return _scale(ps[0], Fraction(-1))
    if kind in (z3.Z3_OP_ADD, z3.Z3_OP_SUB):
        coeffs: dict[str, Fraction] = {}
        const = Fraction(0)
        for i, (cs, k) in enumerate(ps):
            sign = -1 if kind == z3.Z3_OP_SUB and i > 0 else 1
            for n, a in cs.items():
                coeffs[n] = coeffs.get(n, Fraction(0)) + sign * a
            const += sign * k
        return {n: a for n, a in coeffs.items() if a != 0}, const
    if kind == z3.Z3_OP_MUL:
        acc: tuple[dict[str, Fraction], Fraction] = ({}, Fraction(1))
        for q in ps:
            if acc[0] and q[0]:
                return None  # product of two non-constants
            acc = _scale(q, acc[1]) if not acc[0] else _scale(acc, q[1])
        return acc
    if kind == z3.Z3_OP_DIV and not ps[1][0] and ps[1][1] != 0:
        return _scale(ps[0], 1 / ps[1][1])
    return None


def _scale(t: tuple[dict[str, Fraction], Fraction], c: Fraction) -> tuple[dict[str, Fraction], Fraction]:
    return ({n: a * c for n, a in t[0].items() if a * c != 0}, t[1] * c)


class _Linear:
    """A linear literal ``Σ a_i·x_i + k  op  0`` with integer a_i, k (scaled by a positive constant).

    Why: evaluating it with integer arithmetic is an order of magnitude faster than Fraction
    closures, and its bounds give each variable's exact interval inside a cube (nice witnesses).
    """

    __slots__ = ("coef", "k", "op")

    def __init__(self, coeffs: dict[str, Fraction], const: Fraction, op: int) -> None:
        scale = math.lcm(const.denominator, *(a.denominator for a in coeffs.values()))
        self.coef = {n: int(a * scale) for n, a in coeffs.items()}
        self.k = int(const * scale)
        self.op = op

    def negated(self) -> _Linear:
        """The complementary literal (same sum, negated comparison)."""
        out = object.__new__(_Linear)
        out.coef, out.k, out.op = self.coef, self.k, _NEGATE[self.op]
        return out

    def holds(self, env: Env) -> bool:
        """Exact truth value at ``env`` (integer arithmetic on numerators and denominators)."""
        num, den = self.k, 1
        for n, a in self.coef.items():
            x = env[n]
            if isinstance(x, bool) or not isinstance(x, int | Fraction):
                raise _Undecided(f"not a number: {x!r}")
            if isinstance(x, int):
                num += a * x * den
            else:
                p, q = x.numerator, x.denominator
                num = num * q + a * p * den
                den *= q
        return _cmp0(num, self.op)

    def scaled_sum(self, xs: dict[str, int], d: int) -> int:
        """``d·(Σ a_i·x_i + k)`` given the point scaled to integers ``xs = d·x``."""
        return self.k * d + sum(a * xs[n] for n, a in self.coef.items())


def _cmp0(num: int, op: int) -> bool:
    if op == z3.Z3_OP_LT:
        return num < 0
    if op == z3.Z3_OP_LE:
        return num <= 0
    if op == z3.Z3_OP_GT:
        return num > 0
    if op == z3.Z3_OP_GE:
        return num >= 0
    if op == z3.Z3_OP_EQ:
        return num == 0
    return num != 0


def _linear_literal(f: z3.ExprRef) -> _Linear | None:
    """``f`` (possibly under ``Not``) as a linear literal, else None."""
    neg = False
    while z3.is_not(f):
        f = f.arg(0)
        neg = not neg
    if not (z3.is_app(f) and f.decl().kind() in _NEGATE and f.num_args() == 2):
        return None
    if not (z3.is_arith(f.arg(0)) and z3.is_arith(f.arg(1))):
        return None
    lhs, rhs = _linear_term(f.arg(0)), _linear_term(f.arg(1))
    if lhs is None or rhs is None:
        return None
    coeffs = dict(lhs[0])
    for n, a in rhs[0].items():
        coeffs[n] = coeffs.get(n, Fraction(0)) - a
    op = f.decl().kind()
    return _Linear({n: a for n, a in coeffs.items() if a != 0}, lhs[1] - rhs[1], _NEGATE[op] if neg else op)


class _Formulas:
    """Exact evaluation of a fixed list of Boolean formulas at concrete points, without the solver.

    Linear literals use integer arithmetic; anything else a Fraction closure, or z3 substitute +
    simplify as the last resort.
    """

    def __init__(self, formulas: Sequence[z3.ExprRef]) -> None:
        self.fns: list[Fn] = []
        self.slow: list[Fn] = []
        self.lin: list[_Linear | None] = []
        self.deps: list[frozenset[str]] = []
        memo: dict[int, Fn] = {}
        for f in formulas:
            consts = _collect_consts([f])
            slow = _z3_fn(f, consts)
            lin = _linear_literal(f)
            if lin is not None:
                fn: Fn = lin.holds
            else:
                try:
                    fn = _compile(f, memo)
                except _Undecided:
                    fn = slow
            self.fns.append(fn)
            self.slow.append(slow)
            self.lin.append(lin)
            self.deps.append(frozenset(consts))

    def __len__(self) -> int:
        return len(self.fns)

    def value(self, i: int, env: Env) -> bool | None:
        """Truth value of formula ``i`` at ``env``; None when it cannot be decided exactly."""
        try:
            return bool(self.fns[i](env))
        except KeyError:
            return None
        except (_Undecided, ZeroDivisionError, TypeError, ValueError):
            pass
        try:  # e.g. a power with a fractional exponent: let z3 fold it if it can
            return bool(self.slow[i](env))
        except (_Undecided, KeyError, z3.Z3Exception):
            return None


def _env(assignment: dict[str, Value | float]) -> Env:
    """Normalise a payload to exact values (floats converted exactly, numeral strings parsed)."""
    out: Env = {}
    for k, v in assignment.items():
        if isinstance(v, bool | int | Fraction):
            out[k] = v
        elif isinstance(v, float):
            out[k] = Fraction(v)
        elif isinstance(v, str):
            try:
                out[k] = Fraction(v)
            except ValueError:
                out[k] = v
        else:
            out[k] = Fraction(v)
    return out


# --------------------------------------------------------------------------------------------------
# Small helpers on z3 terms
# --------------------------------------------------------------------------------------------------


def _is_var(e: z3.ExprRef) -> bool:
    return z3.is_const(e) and e.decl().kind() == z3.Z3_OP_UNINTERPRETED


def _name(v: z3.ExprRef) -> str:
    """A payload variable's name as witnesses and assignments spell it (the z3 declaration name)."""
    return str(v.decl().name())


def _as_bool(e: z3.ExprRef) -> z3.BoolRef:
    assert z3.is_bool(e)
    return e


def _collect_consts(exprs: Sequence[z3.ExprRef]) -> dict[str, z3.ExprRef]:
    """The uninterpreted constants (payload variables) occurring in ``exprs``, by name."""
    out: dict[str, z3.ExprRef] = {}
    seen: set[int] = set()
    stack = list(exprs)
    while stack:
        e = stack.pop()
        if e.get_id() in seen:
            continue
        seen.add(e.get_id())
        if _is_var(e):
            out.setdefault(e.decl().name(), e)
        elif z3.is_app(e):
            stack.extend(e.children())
        elif z3.is_quantifier(e):
            stack.append(e.body())
    return out


def _value_of(val: z3.ExprRef) -> tuple[Value, bool]:
    """A model value as an exact Python value, and whether it is exact (algebraics are approximated)."""
    if z3.is_true(val):
        return True, True
    if z3.is_false(val):
        return False, True
    if z3.is_int_value(val):
        return val.as_long(), True
    if z3.is_rational_value(val):
        try:
            return Fraction(val.numerator_as_long(), val.denominator_as_long()), True
        except ValueError:  # thousands of digits (past Python's int-string limit): an approximation
            return Fraction(val.as_decimal(30).rstrip("?")), False
    if z3.is_algebraic_value(val):
        a = val.approx(12)
        return Fraction(a.numerator_as_long(), a.denominator_as_long()), False
    return str(val), True


def _default(sort: z3.SortRef) -> Value:
    """Value for a variable no predicate constrains (what z3's model completion would pick)."""
    if sort.kind() == z3.Z3_BOOL_SORT:
        return False
    if sort.kind() == z3.Z3_INT_SORT:
        return 0
    return Fraction(0)


_OPS: LazyTable[int, str] = LazyTable(lambda: {
    z3.Z3_OP_LT: "<", z3.Z3_OP_LE: "≤", z3.Z3_OP_GT: ">", z3.Z3_OP_GE: "≥", z3.Z3_OP_EQ: "=",
    z3.Z3_OP_DISTINCT: "≠"})  # fmt: skip
_NEG_OPS: LazyTable[int, str] = LazyTable(lambda: {
    z3.Z3_OP_LT: "≥", z3.Z3_OP_LE: ">", z3.Z3_OP_GT: "≤", z3.Z3_OP_GE: "<", z3.Z3_OP_EQ: "≠",
    z3.Z3_OP_DISTINCT: "="})  # fmt: skip


_INFIX: LazyTable[int, str] = LazyTable(lambda: {
    z3.Z3_OP_ADD: " + ", z3.Z3_OP_SUB: " - ", z3.Z3_OP_MUL: "*", z3.Z3_OP_DIV: "/", z3.Z3_OP_IDIV: " div ",
    z3.Z3_OP_MOD: " mod ", z3.Z3_OP_POWER: "**"})  # fmt: skip


def _term_text(e: z3.ExprRef) -> str:
    """Infix text of an arithmetic term (why: z3's pretty printer costs about 1 ms per call)."""
    if z3.is_int_value(e):
        return str(e.as_long())
    if z3.is_rational_value(e):
        return str(Fraction(e.numerator_as_long(), e.denominator_as_long()))
    if _is_var(e):
        return str(e.decl().name())
    if z3.is_app(e) and not z3.is_algebraic_value(e):
        kind = e.decl().kind()
        if kind == z3.Z3_OP_TO_REAL:
            return _term_text(e.arg(0))
        if kind == z3.Z3_OP_UMINUS:
            return "-" + _paren(e.arg(0), z3.Z3_OP_MUL)
        if kind in _INFIX and e.num_args() >= 2:
            kids = e.children()
            first = _term_text(kids[0]) if kind == z3.Z3_OP_SUB else _paren(kids[0], kind)
            text = _INFIX[kind].join([first, *(_paren(c, kind) for c in kids[1:])])
            return text.replace("+ -", "- ")
    return " ".join(str(e).split())


def _paren(e: z3.ExprRef, parent: int) -> str:
    """Child text, parenthesised where the parent operator binds tighter."""
    t = _term_text(e)
    if parent in (z3.Z3_OP_ADD,) or not z3.is_app(e):
        return t
    kind = e.decl().kind()
    tight = (z3.Z3_OP_MUL, z3.Z3_OP_DIV, z3.Z3_OP_POWER)
    loose = (z3.Z3_OP_ADD, z3.Z3_OP_SUB) if parent == z3.Z3_OP_MUL else (z3.Z3_OP_ADD, z3.Z3_OP_SUB, *tight)
    if parent == z3.Z3_OP_SUB:
        loose = (z3.Z3_OP_ADD, z3.Z3_OP_SUB)
    return f"({t})" if kind in loose else t


def literal_text(p: z3.ExprRef, positive: bool = True) -> str:
    """Readable text of a predicate or its negation: ``x < 1/5``, negated ``x ≥ 1/5``, ``¬(...)``.

    A comparison written constant-first (``RealVal(c) > x``, which is what ``x < RealVal(c)`` builds
    through Python's reflected operators) is shown variable-first.
    """
    while z3.is_not(p):
        p = p.arg(0)
        positive = not positive
    if z3.is_app(p) and p.decl().kind() in _OPS and p.num_args() == 2:
        kind = p.decl().kind()
        lhs, rhs = p.arg(0), p.arg(1)
        if _is_value(lhs) and not _is_value(rhs) and kind in _FLIP:
            lhs, rhs, kind = rhs, lhs, _FLIP[kind]
        op = (_OPS if positive else _NEG_OPS)[kind]
        return f"{_term_text(lhs)} {op} {_term_text(rhs)}"
    if _is_var(p):
        return _term_text(p) if positive else f"¬{_term_text(p)}"
    text = " ".join(str(p).split())
    return text if positive else f"¬({text})"


def _is_value(e: z3.ExprRef) -> bool:
    return z3.is_int_value(e) or z3.is_rational_value(e) or z3.is_algebraic_value(e)


def _describe(texts: Sequence[tuple[str, str]], signs: Sequence[bool]) -> str:
    """Conjunction text from per-predicate ``(negated text, positive text)`` pairs, duplicates dropped."""
    parts: list[str] = []
    seen: set[str] = set()
    for (neg, pos), s in zip(texts, signs, strict=True):
        t = pos if s else neg
        if t not in seen:
            seen.add(t)
            parts.append(t)
    return " ∧ ".join(parts) if parts else "⊤"


def _texts(predicates: Sequence[z3.ExprRef]) -> list[tuple[str, str]]:
    return [(literal_text(p, False), literal_text(p, True)) for p in predicates]


# --------------------------------------------------------------------------------------------------
# Nice rationals
# --------------------------------------------------------------------------------------------------


def simplest_between(lo: Fraction | None, hi: Fraction | None) -> Fraction:
    """The simplest rational strictly inside ``(lo, hi)`` (None = unbounded): least denominator, then
    the integer nearest 0.  Why: witnesses like 1/5 read better than 1717/8589."""
    if lo is not None and hi is not None and not lo < hi:
        raise ValueError(f"empty interval ({lo}, {hi})")
    if (lo is None or lo < 0) and (hi is None or hi > 0):
        return Fraction(0)
    if hi is not None and hi <= 0:
        return -simplest_between(-hi, None if lo is None else -lo)
    assert lo is not None  # here 0 <= lo
    n = math.floor(lo) + 1
    if hi is None or n < hi:
        return Fraction(n)
    fl = math.floor(lo)  # fl <= lo < hi <= fl + 1: recurse on the continued fraction
    y_lo = 1 / (hi - fl)
    y_hi = None if lo == fl else 1 / (lo - fl)
    return fl + 1 / simplest_between(y_lo, y_hi)


def _complexity(v: Fraction | int) -> tuple[int, int]:
    f = Fraction(v)
    return f.denominator, abs(f.numerator)


_DELTAS: tuple[Fraction | None, ...] = (
    None, Fraction(64), Fraction(8), Fraction(1), Fraction(1, 2), Fraction(1, 10), Fraction(1, 100),
    Fraction(1, 1000), Fraction(1, 10**4), Fraction(1, 10**6),
)  # fmt: skip


def _candidates(w: Fraction | int, integral: bool) -> Iterator[Fraction | int]:
    """Simpler values near ``w``, simplest first, stopping before any as complex as ``w`` itself."""
    prev: Fraction | None = None
    for d in _DELTAS:
        if d is None:
            c = Fraction(0)
        elif integral:
            lo, hi = math.floor(w - d) + 1, math.ceil(w + d) - 1
            c = Fraction(0 if lo <= 0 <= hi else (lo if lo > 0 else hi))
        else:
            c = simplest_between(w - d, w + d)
        if _complexity(c) >= _complexity(w):
            return
        if c != prev:
            prev = c
            yield int(c) if integral else c


# --------------------------------------------------------------------------------------------------
# Predicate normalisation (dedupe, negations, constants)
# --------------------------------------------------------------------------------------------------


def _normalise(predicates: Sequence[z3.BoolRef]) -> tuple[list[z3.BoolRef], list[tuple[int, bool]]]:
    """Distinct atoms after ``simplify`` and, per predicate, ``(atom index, negated)``.

    A predicate that simplifies to a constant maps to ``(-1, value)``.  Why: duplicated or negated
    guards (``x < 5`` and ``x >= 5``) must not double the enumeration.
    """
    atoms: list[z3.BoolRef] = []
    index: dict[str, int] = {}
    mapping: list[tuple[int, bool]] = []
    for p in predicates:
        q = z3.simplify(p, arith_lhs=True)
        if z3.is_true(q) or z3.is_false(q):
            mapping.append((-1, z3.is_true(q)))
            continue
        neg = False
        while z3.is_not(q):
            q = q.arg(0)
            neg = not neg
        key = q.sexpr()
        if key not in index:
            index[key] = len(atoms)
            atoms.append(q)
        mapping.append((index[key], neg))
    return atoms, mapping


def _lift(base: tuple[bool, ...], mapping: list[tuple[int, bool]]) -> tuple[bool, ...]:
    return tuple(flag if i < 0 else base[i] != flag for i, flag in mapping)


# --------------------------------------------------------------------------------------------------
# Fast path: thresholds on one real variable
# --------------------------------------------------------------------------------------------------

_FLIP: LazyTable[int, int] = LazyTable(lambda: {
    z3.Z3_OP_LT: z3.Z3_OP_GT, z3.Z3_OP_GT: z3.Z3_OP_LT, z3.Z3_OP_LE: z3.Z3_OP_GE, z3.Z3_OP_GE: z3.Z3_OP_LE,
    z3.Z3_OP_EQ: z3.Z3_OP_EQ})  # fmt: skip


def _threshold(lit: z3.ExprRef) -> tuple[str, int, Fraction, bool, bool] | None:
    """``(var, op, c, negated, integral)`` for a literal ``[¬] var op c`` on a Real or Int variable."""
    neg = False
    while z3.is_not(lit):
        lit = lit.arg(0)
        neg = not neg
    if not (z3.is_app(lit) and lit.decl().kind() in _FLIP and lit.num_args() == 2):
        return None
    a, b = lit.arg(0), lit.arg(1)
    op = lit.decl().kind()
    if not _is_var(_unreal(a)):
        a, b, op = b, a, _FLIP[op]
    a = _unreal(a)
    if not (_is_var(a) and a.sort().kind() in (z3.Z3_REAL_SORT, z3.Z3_INT_SORT)):
        return None
    if not (z3.is_rational_value(b) or z3.is_int_value(b)):
        b = z3.simplify(b)
        if not (z3.is_rational_value(b) or z3.is_int_value(b)):
            return None
    c = Fraction(b.as_long()) if z3.is_int_value(b) else Fraction(b.numerator_as_long(), b.denominator_as_long())
    return a.decl().name(), op, c, neg, a.sort().kind() == z3.Z3_INT_SORT


def _unreal(e: z3.ExprRef) -> z3.ExprRef:
    """``x`` for ``ToReal(x)`` (an Int compared with a real constant), else ``e``."""
    if z3.is_app(e) and e.decl().kind() == z3.Z3_OP_TO_REAL:
        return e.arg(0)
    return e


def _holds(t: tuple[str, int, Fraction, bool, bool], x: Fraction) -> bool:
    _, op, c, neg, _integral = t
    if op == z3.Z3_OP_LT:
        r = x < c
    elif op == z3.Z3_OP_LE:
        r = x <= c
    elif op == z3.Z3_OP_GT:
        r = x > c
    elif op == z3.Z3_OP_GE:
        r = x >= c
    else:
        r = x == c
    return r != neg


def _flatten_and(fs: Sequence[z3.BoolRef]) -> list[z3.BoolRef]:
    out: list[z3.BoolRef] = []
    stack = list(reversed(fs))
    while stack:
        f = stack.pop()
        if z3.is_and(f):
            stack.extend(reversed(f.children()))
        else:
            out.append(f)
    return out


def _threshold_cubes(
    domain: Sequence[z3.BoolRef], atoms: Sequence[z3.BoolRef]
) -> tuple[str, list[tuple[tuple[bool, ...], Fraction | int]]] | None:
    """Solver-free cubes when every atom and domain conjunct thresholds the same Real or Int variable.

    The constants split the line into at most 2m+1 cells (open intervals and points); each predicate
    is constant on a cell, so evaluating it at one exact representative per cell is exact.  For an Int
    variable a cell's representative is its simplest integer, and a cell without one is empty (why:
    `i == 3` and `i == 7` on `int 0..10^9` give 3 cubes from 7 cells, whatever the width).
    Returns the variable name and ``(base signs, simplest witness)`` per feasible sign vector.
    """
    ts = [_threshold(a) for a in atoms]
    doms: list[tuple[str, int, Fraction, bool, bool]] = []
    for d in _flatten_and(domain):
        d = z3.simplify(d, arith_lhs=True)
        if z3.is_true(d):
            continue
        t = _threshold(d)
        if t is None:
            return None
        doms.append(t)
    names = {t[0] for t in ts if t is not None} | {t[0] for t in doms}
    if any(t is None for t in ts) or len(names) != 1:
        return None
    (name,) = names
    tts = [t for t in ts if t is not None]
    integral = any(t[4] for t in tts + doms)
    consts = sorted({t[2] for t in tts} | {t[2] for t in doms})
    cells: list[Fraction] = []
    bounds: list[Fraction | None] = [None, *consts, None]
    for i in range(len(bounds) - 1):
        if integral:
            iv = _Interval(bounds[i], True, bounds[i + 1], True)
            c = _simplest_in(iv, True)
            if c is not None:
                cells.append(Fraction(c))
        else:
            cells.append(simplest_between(bounds[i], bounds[i + 1]))
        if i < len(consts) and (not integral or consts[i].denominator == 1):
            cells.append(consts[i])
    best: dict[tuple[bool, ...], Fraction] = {}
    for x in cells:
        if not all(_holds(t, x) for t in doms):
            continue
        signs = tuple(_holds(t, x) for t in tts)
        if signs not in best or _complexity(x) < _complexity(best[signs]):
            best[signs] = x
    if integral:
        return name, sorted((k, int(v)) for k, v in best.items())
    return name, sorted(best.items())


# --------------------------------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------------------------------

_CACHE_MAX = 512
_CACHE: OrderedDict[tuple[object, ...], tuple[object, tuple[object, ...]]] = OrderedDict()
_STATS = {"hits": 0, "misses": 0}


def _cache_get(key: tuple[object, ...]) -> object | None:
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        _STATS["hits"] += 1
        return hit[0]
    _STATS["misses"] += 1
    return None


def _cache_put(key: tuple[object, ...], value: object, keep: tuple[object, ...]) -> None:
    """Store ``value``; ``keep`` holds the key's terms alive so their ids stay unique."""
    _CACHE[key] = (value, keep)
    while len(_CACHE) > _CACHE_MAX:
        _CACHE.popitem(last=False)


def cache_clear() -> None:
    """Forget every cached enumeration (tests, or after changing z3 settings)."""
    _CACHE.clear()
    _STATS.update(hits=0, misses=0)


def cache_info() -> dict[str, int]:
    """Hits, misses and current size of the enumeration cache."""
    return {**_STATS, "size": len(_CACHE)}


def _sig(e: z3.ExprRef) -> int:
    """Cache key of a term: z3 hash-conses ASTs, so structurally equal terms (equal s-expressions) share
    this id; the cached result keeps the terms alive, so the id cannot be reused meanwhile.  Why not
    ``sexpr()``: printing costs about 0.1 ms per term, the id lookup nothing."""
    return int(e.get_id())


# --------------------------------------------------------------------------------------------------
# Enumeration
# --------------------------------------------------------------------------------------------------


def _witness_from_model(m: z3.ModelRef, variables: Sequence[tuple[str, z3.ExprRef]]) -> tuple[Env, bool]:
    """The model's values of the ``(name, const)`` variables, and whether all are exact."""
    env: Env = {}
    exact = True
    for name, v in variables:
        val, ok = _value_of(m.eval(v, model_completion=True))
        env[name] = val
        exact = exact and ok
    return env, exact


def _named(variables: Sequence[z3.ExprRef]) -> list[tuple[str, z3.ExprRef]]:
    """Variables paired with their names, computed once (z3 name lookups are slow)."""
    return [(_name(v), v) for v in variables]


class _CubeChecker:
    """Exact membership test "this point satisfies domain ∧ cube", used to verify and simplify witnesses."""

    def __init__(
        self, domain: Sequence[z3.BoolRef], atoms: Sequence[z3.BoolRef], variables: Sequence[z3.ExprRef]
    ) -> None:
        kinds = {z3.Z3_REAL_SORT: False, z3.Z3_INT_SORT: True}
        self.numeric = [(_name(v), kinds[v.sort().kind()]) for v in variables if v.sort().kind() in kinds]
        self.dom = _Formulas(domain)
        self.atoms = _Formulas(atoms)
        names = set().union(*self.dom.deps, *self.atoms.deps) if (domain or atoms) else set()
        self.dom_by_var = {n: [j for j, d in enumerate(self.dom.deps) if n in d] for n in names}
        self.atoms_by_var = {n: [i for i, d in enumerate(self.atoms.deps) if n in d] for n in names}

    def ok(self, env: Env, signs: tuple[bool, ...]) -> bool:
        """Full check of every domain constraint and every signed atom."""
        return all(self.dom.value(j, env) is True for j in range(len(self.dom))) and all(
            self.atoms.value(i, env) is s for i, s in enumerate(signs)
        )

    def ok_after(self, env: Env, signs: tuple[bool, ...], name: str) -> bool:
        """Check only what depends on ``name`` (the rest held before it changed)."""
        return all(self.dom.value(j, env) is True for j in self.dom_by_var.get(name, ())) and all(
            self.atoms.value(i, env) is signs[i] for i in self.atoms_by_var.get(name, ())
        )

    def nicen(self, env: Env, signs: tuple[bool, ...], exact: bool) -> bool:
        """Replace each numeric coordinate by the simplest value that keeps the point in the cube.

        Coordinate by coordinate: when everything depending on the variable is linear, its exact
        interval inside the cube (others fixed) gives the simplest value directly; otherwise simpler
        values near it are tried.  Mutates ``env``; returns whether ``env`` is now an exact witness.
        """
        numeric = self.numeric
        exact = self._simplify(env, signs, numeric, exact)
        if exact and _ugliness(env) > (_UGLY, 0):  # stuck near the boundary: centre, then retry
            trial = dict(env)
            self._center(trial, signs, numeric)
            self._simplify(trial, signs, numeric, True)
            if _ugliness(trial) < _ugliness(env):
                env.update(trial)
        return exact

    def _simplify(
        self, env: Env, signs: tuple[bool, ...], numeric: Sequence[tuple[str, bool]], exact: bool
    ) -> bool:
        """Coordinate-wise passes replacing values by simpler ones until nothing changes (3 at most)."""
        for _ in range(3):  # a later coordinate's move can widen an earlier one's interval
            changed = False
            for name, integral in numeric:
                w = env.get(name)
                if isinstance(w, bool) or not isinstance(w, Fraction | int):
                    continue
                c = self._nicer(env, signs, name, w, integral, exact)
                if c is not None:
                    env[name] = c
                    exact = changed = True
            if not changed or _ugliness(env)[0] == 1:  # integers already: another pass gains little
                break
        return exact

    def _center(self, env: Env, signs: tuple[bool, ...], numeric: Sequence[tuple[str, bool]]) -> None:
        """Move real coordinates to the middle of their bounded intervals, twice round.

        Why: solver models sit on the cube's boundary, where every coordinate's interval is tiny;
        from the interior the simplest-value pass finds small denominators.
        """
        for _ in range(2):
            for name, integral in numeric:
                w = env.get(name)
                if integral or not isinstance(w, Fraction):
                    continue
                lits = self._linear_constraints(name, signs)
                iv = None if lits is None else _interval(lits, name, env)
                if iv is None or iv.lo is None or iv.hi is None or not iv.lo < iv.hi:
                    continue
                env[name] = (iv.lo + iv.hi) / 2
                if not self.ok_after(env, signs, name):
                    env[name] = w

    def _nicer(
        self, env: Env, signs: tuple[bool, ...], name: str, w: Fraction | int, integral: bool, exact: bool
    ) -> Fraction | int | None:
        """A simpler value for ``name`` that keeps ``env`` in the cube, or None (``env`` is left as is)."""
        if exact:
            lits = self._linear_constraints(name, signs)
            if lits is not None:
                iv = _interval(lits, name, env)
                c = None if iv is None else _simplest_in(iv, integral)
                if c is None or _complexity(c) >= _complexity(w):
                    return None
                env[name] = c
                ok = self.ok_after(env, signs, name)  # safety net: never leave the cube
                env[name] = w
                return c if ok else None
        for c in _candidates(w, integral):
            env[name] = c
            ok = self.ok_after(env, signs, name) if exact else self.ok(env, signs)
            env[name] = w
            if ok:
                return c
        return None

    def _linear_constraints(self, name: str, signs: tuple[bool, ...]) -> list[_Linear] | None:
        """The linear literals (with the cube's polarity applied) that mention ``name``; None if any
        formula mentioning it is not linear."""
        out: list[_Linear] = []
        for j in self.dom_by_var.get(name, ()):
            lin = self.dom.lin[j]
            if lin is None:
                return None
            out.append(lin)
        for i in self.atoms_by_var.get(name, ()):
            lin = self.atoms.lin[i]
            if lin is None:
                return None
            out.append(lin if signs[i] else lin.negated())
        return out


@dataclass
class _Interval:
    """Where one variable may move inside a cube, the others fixed: bounds and excluded points."""

    lo: Fraction | None = None
    lo_strict: bool = False
    hi: Fraction | None = None
    hi_strict: bool = False
    excluded: set[Fraction] = field(default_factory=set)

    def contains(self, c: Fraction) -> bool:
        return (
            (self.lo is None or c > self.lo or (c == self.lo and not self.lo_strict))
            and (self.hi is None or c < self.hi or (c == self.hi and not self.hi_strict))
            and c not in self.excluded
        )


def _interval(lits: Sequence[_Linear], name: str, env: Env) -> _Interval | None:
    """The interval of ``name`` allowed by the linear literals, other variables as in ``env``.

    Each literal ``a·v + r op 0`` bounds ``v`` by ``-r/a``.  None when an equality pins the value.
    """
    iv = _Interval()
    vals: dict[str, Fraction] = {}
    for lin in lits:
        for n in lin.coef:
            if n not in vals:
                v = env[n]
                if isinstance(v, bool) or not isinstance(v, int | Fraction):
                    return None
                vals[n] = Fraction(v)
    d = math.lcm(*(v.denominator for v in vals.values())) if vals else 1
    xs = {n: v.numerator * (d // v.denominator) for n, v in vals.items()}
    # bounds as integer pairs (numerator, positive denominator): Fractions only for the winners
    lo: tuple[int, int] | None = None
    hi: tuple[int, int] | None = None
    for lin in lits:
        a = lin.coef.get(name, 0)
        if a == 0:
            continue
        num, den = -(lin.scaled_sum(xs, d) - a * xs[name]), a * d
        if den < 0:
            num, den = -num, -den
        op = lin.op if a > 0 else _FLIP.get(lin.op, lin.op)
        if op == z3.Z3_OP_EQ:
            return None
        if op == z3.Z3_OP_DISTINCT:
            iv.excluded.add(Fraction(num, den))
        elif op in (z3.Z3_OP_LT, z3.Z3_OP_LE):
            strict = op == z3.Z3_OP_LT
            if hi is None or num * hi[1] < hi[0] * den or (num * hi[1] == hi[0] * den and strict):
                hi, iv.hi_strict = (num, den), strict
        else:
            strict = op == z3.Z3_OP_GT
            if lo is None or num * lo[1] > lo[0] * den or (num * lo[1] == lo[0] * den and strict):
                lo, iv.lo_strict = (num, den), strict
    iv.lo = None if lo is None else Fraction(*lo)
    iv.hi = None if hi is None else Fraction(*hi)
    return iv


def _simplest_in(iv: _Interval, integral: bool) -> Fraction | int | None:
    """The simplest value in the interval (None if no candidate qualifies)."""
    lo, hi = iv.lo, iv.hi
    options: list[Fraction] = []
    if integral:
        ilo = None if lo is None else (math.floor(lo) + 1 if iv.lo_strict else math.ceil(lo))
        ihi = None if hi is None else (math.ceil(hi) - 1 if iv.hi_strict else math.floor(hi))
        if ilo is not None and ihi is not None and ilo > ihi:
            return None
        if (ilo is None or ilo <= 0) and (ihi is None or ihi >= 0):
            best = 0
        elif ilo is not None and ilo > 0:
            best = ilo
        else:
            assert ihi is not None
            best = ihi
        options = [Fraction(best + d) for d in (0, 1, -1, 2, -2)]
    else:
        if lo is not None and hi is not None and not lo < hi:
            return None
        options = [simplest_between(lo, hi)]
        if lo is not None and not iv.lo_strict:
            options.append(lo)
        if hi is not None and not iv.hi_strict:
            options.append(hi)
        options.sort(key=_complexity)
    for c in options:
        if iv.contains(c):
            return int(c) if integral else c
    return None


_UGLY = 12  # witnesses with a larger denominator are worth one more solver query


def _ugliness(env: Env) -> tuple[int, int]:
    """(largest denominator, total numerator size) of a witness's numbers: smaller reads better."""
    nums = [Fraction(v) for v in env.values() if isinstance(v, Fraction | int) and not isinstance(v, bool)]
    return max((f.denominator for f in nums), default=1), sum(abs(f.numerator) for f in nums)


def _strict(atom: z3.BoolRef, sign: bool) -> z3.BoolRef:
    """The literal ``atom`` (or its negation) with non-strict comparisons made strict: its interior."""
    lit = atom if sign else z3.Not(atom)
    if not (z3.is_app(atom) and atom.num_args() == 2 and z3.is_arith(atom.arg(0))):
        return lit
    a, b = atom.arg(0), atom.arg(1)
    kind = atom.decl().kind()
    if sign:
        return {z3.Z3_OP_LE: a < b, z3.Z3_OP_GE: a > b}.get(kind, lit)
    return {z3.Z3_OP_LT: a > b, z3.Z3_OP_LE: a > b, z3.Z3_OP_GT: a < b, z3.Z3_OP_GE: a < b}.get(kind, lit)


class _Interior:
    """Finds points strictly inside a cube's non-strict boundaries (one query per stuck witness).

    Why: solver models lie on vertices of the cube, where no coordinate can move; from an interior
    point the coordinate-wise simplification reaches small denominators.
    """

    def __init__(self, domain: Sequence[z3.BoolRef], atoms: Sequence[z3.BoolRef], timeout_ms: int) -> None:
        self.solver = z3.Solver()
        self.solver.set("timeout", timeout_ms)
        self.solver.add(*domain)
        self.pos = [z3.FreshBool("cube_in") for _ in atoms]
        self.neg = [z3.FreshBool("cube_out") for _ in atoms]
        for a, p, n in zip(atoms, self.pos, self.neg, strict=True):
            self.solver.add(p == _strict(a, True), n == _strict(a, False))
        self.n_queries = 0

    def find(self, signs: tuple[bool, ...], variables: Sequence[tuple[str, z3.ExprRef]]) -> Env | None:
        """An exact interior point of the cube, or None (no interior, or the query did not answer)."""
        self.n_queries += 1
        lits = [p if s else n for p, n, s in zip(self.pos, self.neg, signs, strict=True)]
        if self.solver.check(*lits) != z3.sat:
            return None
        env, exact = _witness_from_model(self.solver.model(), variables)
        return env if exact else None


def _dfs(
    solver: z3.Solver, bs: Sequence[z3.BoolRef], deadline: float | None = None, *,
    budget: Budget | None = None, phase: str = "enumerating abstract events", max_cubes: int | None = None,
    timeout_ms: int = 2000,
) -> tuple[list[tuple[tuple[bool, ...], z3.ModelRef | None]], int, str | None]:
    """All feasible sign vectors over the indicators ``bs``, by model-guided DFS with assumptions.

    Returns ``(signs, model or None if it rests on unknown)`` per leaf, the query count, and the first
    ``reason_unknown`` seen.  Past ``deadline`` (a ``perf_counter`` time) no more queries are made and
    every open branch counts as unknown: sound, but coarse.  With a ``budget``, every query is preceded
    by ``budget.check(phase)`` (which raises when time or memory is up) and its solver timeout is cut to
    the time left; more than ``max_cubes`` leaves raise :class:`TooManyCubes`.
    """
    nots = [z3.Not(b) for b in bs]
    k = len(bs)
    n_queries = 0
    reason: str | None = None

    def check(lits: list[z3.BoolRef]) -> tuple[bool, z3.ModelRef | None]:
        nonlocal n_queries, reason
        if deadline is not None and time.perf_counter() > deadline:
            reason = reason or "total time budget exhausted"
            return True, None
        if budget is not None:
            budget.check(phase)
            left = budget.remaining()
            if left is not None:
                solver.set("timeout", max(1, min(int(timeout_ms), int(left * 1000))))
        n_queries += 1
        r = solver.check(*lits)
        if r == z3.sat:
            return True, solver.model()
        if r == z3.unknown:
            reason = reason or solver.reason_unknown()
            return True, None
        return False, None

    feasible, model = check([])
    if not feasible:
        return [], n_queries, reason
    leaves: list[tuple[tuple[bool, ...], z3.ModelRef | None]] = []
    stack: list[tuple[tuple[bool, ...], list[z3.BoolRef], z3.ModelRef | None]] = [((), [], model)]
    while stack:
        signs, lits, m = stack.pop()
        d = len(signs)
        if d == k:
            leaves.append((signs, m))
            if max_cubes is not None and len(leaves) > max_cubes:
                raise TooManyCubes(len(leaves), max_cubes)
            continue
        guided: bool | None = None
        if m is not None:
            val = m.eval(bs[d], model_completion=False)
            guided = True if z3.is_true(val) else False if z3.is_false(val) else None
        for sign in (False, True):
            lit = bs[d] if sign else nots[d]
            if guided is not None and sign == guided:
                stack.append(((*signs, sign), [*lits, lit], m))
                continue
            ok, m2 = check([*lits, lit])
            if ok:
                stack.append(((*signs, sign), [*lits, lit], m2))
    return leaves, n_queries, reason


def _threshold_leaves(fast: tuple[str, list[tuple[tuple[bool, ...], Fraction | int]]], variables: list[z3.ExprRef],
                      max_cubes: int | None) -> list[tuple[tuple[bool, ...], Status, Env, bool]]:
    """The solver-free cubes of single-variable thresholds: one exact witness per cell (the variable
    at the cell's value, every other one at its sort's default)."""
    name, cells = fast
    if max_cubes is not None and len(cells) > max_cubes:
        raise TooManyCubes(len(cells), max_cubes)
    leaves: list[tuple[tuple[bool, ...], Status, Env, bool]] = []
    for base, x in cells:
        env: Env = {_name(v): _default(v.sort()) for v in variables}
        env[name] = x
        leaves.append((base, "sat", env, True))
    return leaves


def _solver_leaves(domain: list[z3.BoolRef], atoms: list[z3.BoolRef], variables: list[z3.ExprRef], t0: float, *,
                   timeout_ms: int, nice: bool, total_timeout_ms: int | None, budget: Budget | None, phase: str,
                   max_cubes: int | None) -> tuple[list[tuple[tuple[bool, ...], Status, Env, bool]], int, str | None]:
    """The feasible sign vectors of the normalised ``atoms`` found by the solver (depth first), each
    with a witness checked (and, with ``nice``, simplified) on the formulas: (leaves, queries, why some
    are unknown)."""
    leaves: list[tuple[tuple[bool, ...], Status, Env, bool]] = []
    solver = z3.Solver()
    solver.set("timeout", int(timeout_ms))
    solver.add(*domain)
    bs = [z3.FreshBool("cube_b") for _ in atoms]
    for b, a in zip(bs, atoms, strict=True):
        solver.add(b == a)
    deadline = None if total_timeout_ms is None else t0 + total_timeout_ms / 1000
    raw, n_queries, reason = _dfs(solver, bs, deadline, budget=budget, phase=phase, max_cubes=max_cubes,
                                  timeout_ms=int(timeout_ms))
    checker = _CubeChecker(domain, atoms, variables)
    named = _named(variables)
    interior: _Interior | None = None
    for base, m in raw:
        if budget is not None:
            budget.check(phase)
        if m is None:
            leaves.append((base, "unknown", {}, False))
            continue
        env, exact = _witness_from_model(m, named)
        exact = exact and checker.ok(env, base)
        if nice:
            exact = checker.nicen(env, base, exact)
            if _ugliness(env) > (_UGLY, 0):  # stuck on a vertex: restart from an interior point
                interior = interior or _Interior(domain, atoms, min(int(timeout_ms), 200))
                env2 = interior.find(base, named)
                if env2 is not None and checker.ok(env2, base):
                    checker.nicen(env2, base, True)
                    if _ugliness(env2) < _ugliness(env) or not exact:
                        env, exact = env2, True
        leaves.append((base, "sat", env, exact))
    n_queries += interior.n_queries if interior else 0
    return leaves, n_queries, reason


def enumerate_cubes(
    domain: Sequence[z3.BoolRef],
    predicates: Sequence[z3.BoolRef],
    *,
    timeout_ms: int = 2000,
    variables: Sequence[z3.ExprRef] | None = None,
    fast_path: bool = True,
    nice: bool = True,
    total_timeout_ms: int | None = None,
    budget: Budget | None = None,
    phase: str = "enumerating abstract events",
    max_cubes: int | None = None,
) -> CubeSet:
    """All sign vectors σ with ``domain ∧ ⋀ p_i^σi`` satisfiable (``unknown`` counts as satisfiable).

    ``variables`` names the payload fields that witnesses report (default: every constant in the
    formulas, by name).  ``timeout_ms`` bounds each solver query; ``total_timeout_ms`` (optional) bounds
    the enumeration, after which open branches count as unknown.  ``fast_path`` allows the solver-free
    path for single-variable thresholds; ``nice`` simplifies witnesses (1/5 rather than 1717/8589).
    ``budget`` (a :class:`bpc.compiler.budget.Budget`) is checked before every query and caps each
    query's timeout by the time left; more than ``max_cubes`` feasible cubes raise
    :class:`TooManyCubes` as soon as they are found.
    Results are cached on the formulas (structurally), so a repeated call returns the same object.
    """
    domain = list(domain)
    predicates = list(predicates)
    key = (
        "cubes",
        tuple(_sig(d) for d in domain),
        tuple(_sig(p) for p in predicates),
        None if variables is None else tuple(_sig(v) for v in variables),
        timeout_ms,
        fast_path,
        nice,
        total_timeout_ms,
    )
    hit = _cache_get(key)
    if isinstance(hit, CubeSet):
        return hit

    t0 = time.perf_counter()
    if variables is None:
        found = _collect_consts([*domain, *predicates])
        variables = [found[n] for n in sorted(found)]
    variables = list(variables)
    atoms, mapping = _normalise(predicates)
    fast = (
        _threshold_cubes(domain, atoms)
        if fast_path
        and all(v.sort().kind() in (z3.Z3_REAL_SORT, z3.Z3_INT_SORT, z3.Z3_BOOL_SORT) for v in variables)
        else None
    )
    n_queries: int = 0
    reason: str | None = None
    if fast is not None:
        method = "threshold"
        leaves = _threshold_leaves(fast, variables, max_cubes)
    else:
        method = "dfs"
        leaves, n_queries, reason = _solver_leaves(domain, atoms, variables, t0, timeout_ms=timeout_ms, nice=nice,
                                                   total_timeout_ms=total_timeout_ms, budget=budget, phase=phase,
                                                   max_cubes=max_cubes)

    cubes = []
    texts = _texts(predicates)
    for base, status, env, exact in leaves:
        signs = _lift(base, mapping)
        cubes.append(Cube(signs, status, env, exact, _describe(texts, signs)))
    cubes.sort(key=lambda c: c.signs)
    result = CubeSet(
        domain=domain,
        predicates=predicates,
        variables=variables,
        cubes=cubes,
        n_queries=n_queries,
        seconds=time.perf_counter() - t0,
        method=method,
        unknown_reason=reason,
    )
    if not (budget is not None and result.any_unknown):  # an answer cut short by the budget is not kept
        _cache_put(key, result, (domain, predicates, variables))
    return result


# --------------------------------------------------------------------------------------------------
# Joint feasibility across events (DNN classifier outputs)
# --------------------------------------------------------------------------------------------------


def simplex(scores: Sequence[z3.ArithRef]) -> list[z3.BoolRef]:
    """Constraints making ``scores`` a probability vector: each in [0, 1] and their sum exactly 1."""
    zero, one = z3.RealVal(0), z3.RealVal(1)
    out: list[z3.BoolRef] = []
    for s in scores:
        out += [s >= zero, s <= one]
    out.append(z3.Sum(list(scores)) == one)
    return out


def _group_solver(groups: Sequence[tuple[Sequence[z3.BoolRef], CubeSet]], coupling: Sequence[z3.BoolRef],
                  timeout_ms: int) -> tuple[z3.Solver, list[list[z3.BoolRef]], list[list[list[z3.BoolRef]]],
                                            list[tuple[str, z3.ExprRef]]]:
    """One solver over every group's domain and the coupling, with an indicator per group predicate:
    (solver, indicators per group, each cube's literals over them per group, the named variables)."""
    solver = z3.Solver()
    solver.set("timeout", int(timeout_ms))
    solver.add(*coupling)
    g_bs: list[list[z3.BoolRef]] = []
    g_lits: list[list[list[z3.BoolRef]]] = []
    variables: dict[str, z3.ExprRef] = {}
    for g, (dom, cs) in enumerate(groups):
        solver.add(*dom, *cs.domain)
        bs = [z3.FreshBool(f"grp{g}_b") for _ in cs.predicates]
        for b, p in zip(bs, cs.predicates, strict=True):
            solver.add(b == p)
        g_bs.append(bs)
        g_lits.append([[b if s else z3.Not(b) for b, s in zip(bs, c.signs, strict=True)] for c in cs.cubes])
        for v in cs.variables:
            variables.setdefault(_name(v), v)
    variables.update({n: v for n, v in _collect_consts(list(coupling)).items() if n not in variables})
    return solver, g_bs, g_lits, [(n, variables[n]) for n in sorted(variables)]


def enumerate_combinations(
    groups: Sequence[tuple[Sequence[z3.BoolRef], CubeSet]],
    coupling: Sequence[z3.BoolRef],
    *,
    timeout_ms: int = 2000,
) -> Combinations:
    """Tuples of cube ids (one per group) jointly satisfiable under ``coupling``, with witnesses.

    Each group is ``(extra domain, cube set)``; the cube set's own domain is asserted too.  Groups must
    use distinct variables (see :meth:`CubeSet.substitute`).  Same technique as the cube enumeration:
    one solver, indicators, model-guided DFS over groups with assumptions; ``unknown`` counts feasible.
    """
    key = (
        "combos",
        tuple(
            (tuple(_sig(d) for d in dom), tuple(_sig(d) for d in cs.domain), tuple(_sig(p) for p in cs.predicates),
             tuple(c.signs for c in cs.cubes))
            for dom, cs in groups
        ),
        tuple(_sig(c) for c in coupling),
        timeout_ms,
    )  # fmt: skip
    hit = _cache_get(key)
    if isinstance(hit, Combinations):
        return hit
    t0 = time.perf_counter()
    solver, g_bs, g_lits, var_list = _group_solver(groups, coupling, timeout_ms)
    n_queries = 0

    def check(lits: list[z3.BoolRef]) -> tuple[bool, z3.ModelRef | None]:
        nonlocal n_queries
        n_queries += 1
        r = solver.check(*lits)
        if r == z3.sat:
            return True, solver.model()
        return r == z3.unknown, None

    found: list[tuple[tuple[int, ...], Status, dict[str, Value]]] = []
    ok0, m0 = check([])
    stack: list[tuple[tuple[int, ...], list[z3.BoolRef], z3.ModelRef | None]] = [((), [], m0)] if ok0 else []
    while stack:
        combo, lits, m = stack.pop()
        g = len(combo)
        if g == len(groups):
            if m is None:
                found.append((combo, "unknown", {}))
            else:
                found.append((combo, "sat", _witness_from_model(m, var_list)[0]))
            continue
        cs = groups[g][1]
        free = -1
        if m is not None:
            vals = [m.eval(b, model_completion=True) for b in g_bs[g]]
            free = cs._index.get(tuple(z3.is_true(v) for v in vals), -1)
        for c in range(len(cs.cubes)):
            if c == free:
                stack.append(((*combo, c), [*lits, *g_lits[g][c]], m))
                continue
            ok, m2 = check([*lits, *g_lits[g][c]])
            if ok:
                stack.append(((*combo, c), [*lits, *g_lits[g][c]], m2))
    found.sort(key=lambda t: t[0])
    result = Combinations(
        combos=[f[0] for f in found],
        status=[f[1] for f in found],
        witnesses=[f[2] for f in found],
        n_queries=n_queries,
        seconds=time.perf_counter() - t0,
    )
    _cache_put(key, result, (tuple(groups), tuple(coupling)))
    return result


def feasible_combinations(
    groups: Sequence[tuple[Sequence[z3.BoolRef], CubeSet]],
    coupling: Sequence[z3.BoolRef],
    timeout_ms: int = 2000,
) -> list[tuple[int, ...]]:
    """The jointly feasible tuples of cube ids, one per group (see :func:`enumerate_combinations`)."""
    return enumerate_combinations(groups, coupling, timeout_ms=timeout_ms).combos
