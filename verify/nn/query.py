"""What a query asks: a class of inputs (:class:`Region`) and a condition on the outputs (:class:`Condition`).

Why their own module: the cache keys, the solvers and the wiring into ``bpc check`` all speak these
two types, and both are plain data (tuples of floats), so a key is a stable text.

A region is the box ``lo <= x <= hi`` intersected with linear constraints ``a x <= b`` (``<`` where
``strict``).  The solvers decide the *closure* (strict read as non-strict): an UNSAT answer on the
closure holds for the region, and every SAT witness is checked against the strict constraints
themselves.  A condition is a conjunction of atoms over the network's outputs ``y`` (the scores a
classifier's softmax gives, or the outputs of a tanh/linear head): ``y_i op y_j`` (:class:`Order`)
and ``y_k op t`` (:class:`Threshold`); ``argmax = k`` is :func:`argmax` (ties go to the lowest index,
as ``numpy.argmax`` does in runtime/selection.py).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

Op = Literal["<", "<=", ">", ">="]
OPS: tuple[Op, ...] = ("<", "<=", ">", ">=")


@dataclass(frozen=True)
class Region:
    """``lo <= x <= hi`` and ``a[r] . x <= b[r]`` (``<`` where ``strict[r]``) over the model's inputs."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    a: tuple[tuple[float, ...], ...] = ()
    b: tuple[float, ...] = ()
    strict: tuple[bool, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.lo)
        if len(self.hi) != n or any(len(r) != n for r in self.a) or len(self.a) != len(self.b) \
                or len(self.strict) not in (0, len(self.b)):
            raise ValueError("a region's box and constraints must have matching sizes")

    @staticmethod
    def box(lo: np.ndarray | list[float], hi: np.ndarray | list[float], a: np.ndarray | None = None,
            b: np.ndarray | None = None, strict: list[bool] | None = None) -> Region:
        am = () if a is None else tuple(tuple(float(v) for v in row) for row in np.atleast_2d(a))
        bm = () if b is None else tuple(float(v) for v in np.atleast_1d(b))
        return Region(tuple(float(v) for v in lo), tuple(float(v) for v in hi), am, bm,
                      tuple(strict) if strict is not None else tuple(False for _ in bm))

    @property
    def lo_array(self) -> np.ndarray:
        return np.array(self.lo, dtype=np.float64)

    @property
    def hi_array(self) -> np.ndarray:
        return np.array(self.hi, dtype=np.float64)

    @property
    def a_array(self) -> np.ndarray:
        return np.array(self.a, dtype=np.float64).reshape(len(self.a), len(self.lo))

    @property
    def b_array(self) -> np.ndarray:
        return np.array(self.b, dtype=np.float64)

    def contains(self, x: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``x`` lies in the region itself (strict constraints strictly)."""
        x = np.asarray(x, dtype=np.float64)
        if np.any(x < self.lo_array - tol) or np.any(x > self.hi_array + tol):
            return False
        if not self.a:
            return True
        s = self.a_array @ x - self.b_array
        strict = np.array(self.strict or (False,) * len(self.b), dtype=bool)
        return bool(np.all(np.where(strict, s < tol, s <= tol)))

    def key(self) -> str:
        """A stable text for cache keys (the floats' repr round-trips exactly)."""
        return json.dumps([self.lo, self.hi, self.a, self.b, self.strict])


@dataclass(frozen=True)
class Order:
    """``y_i op y_j``."""

    i: int
    op: Op
    j: int

    def __str__(self) -> str:
        return f"y{self.i} {self.op} y{self.j}"


@dataclass(frozen=True)
class Threshold:
    """``y_k op t``."""

    k: int
    op: Op
    t: float

    def __str__(self) -> str:
        return f"y{self.k} {self.op} {self.t!r}"


Atom = Order | Threshold


@dataclass(frozen=True)
class Condition:
    """A conjunction of atoms over the outputs (empty: true)."""

    atoms: tuple[Atom, ...]

    def __str__(self) -> str:
        return " and ".join(map(str, self.atoms)) or "true"

    def key(self) -> str:
        return str(self)

    def holds(self, y: np.ndarray) -> np.ndarray:
        """Per row of a (B, n_out) array of outputs: whether every atom holds."""
        y = np.atleast_2d(y)
        ok = np.ones(y.shape[0], dtype=bool)
        for a in self.atoms:
            lhs = y[:, a.i] if isinstance(a, Order) else y[:, a.k]
            rhs = y[:, a.j] if isinstance(a, Order) else a.t
            ok &= compare(lhs, a.op, rhs)
        return ok


def compare(lhs: np.ndarray, op: Op, rhs: np.ndarray | float) -> np.ndarray:
    if op == "<":
        return np.asarray(lhs < rhs)
    if op == "<=":
        return np.asarray(lhs <= rhs)
    if op == ">":
        return np.asarray(lhs > rhs)
    return np.asarray(lhs >= rhs)


def argmax(k: int, n: int, among: Sequence[int] | None = None) -> Condition:
    """``argmax y = k`` (over the outputs ``among``, default all: runtime/selection.py picks the first
    highest *enabled* score): ``y_k`` above every earlier output and at least every later one."""
    pool = range(n) if among is None else among
    return Condition(tuple(Order(k, ">" if j < k else ">=", j) for j in pool if j != k))


def conj(*parts: Condition | Atom) -> Condition:
    """The conjunction of conditions and atoms."""
    atoms: list[Atom] = []
    for p in parts:
        atoms.extend(p.atoms if isinstance(p, Condition) else (p,))
    return Condition(tuple(atoms))


def model_key(sha256: str, region: Region | Sequence[Region], cond: Condition) -> str:
    """The cache key of one query: the model's hash, the class (a region or a union of them) and the
    condition."""
    text = region.key() if isinstance(region, Region) else "|".join(r.key() for r in region)
    h = hashlib.sha256(text.encode()).hexdigest()[:32]
    return f"{sha256}|{h}|{cond.key()}"
