"""A new query answered from the cached answers of the same (model, input class), without a search.

Why: changing one threshold (``--set THRESHOLD=0.25`` after a check at 0.2) changes every score
condition, so no cached answer has the new key, yet the class was already explored:

* **sat for free.** Every witness cached for the class is an input of it that the torch model was run
  on; if its scores satisfy the new condition it is a witness of it (replayed on torch by the caller,
  as every witness is).
* **unsat by covering.** When the scores the new condition allows, on the softmax simplex, lie inside
  the union of conditions already proved unsat for the class, no input of the class reaches them.  With
  the old threshold's cells (``y_k >= 0.2`` or ``< 0.2`` for each score) that is: every old cell the new
  condition meets is unsat.  The inclusion is decided exactly (z3, rational arithmetic over the
  scores; the thresholds are the floats the conditions hold), so the answer is as sound as the cached
  ones it rests on.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from fractions import Fraction

from .query import OPS, Condition, Op, Order, Threshold

_ORDER = re.compile(r"y(\d+) (<=|>=|<|>) y(\d+)")
_THRESHOLD = re.compile(r"y(\d+) (<=|>=|<|>) (\S+)")


def parse_condition(text: str) -> Condition | None:
    """The condition a cache key's text names (the inverse of ``str(Condition)``), or None."""
    if text == "true":
        return Condition(())
    atoms: list[Order | Threshold] = []
    for part in text.split(" and "):
        if m := _ORDER.fullmatch(part):
            atoms.append(Order(int(m[1]), _op(m[2]), int(m[3])))
        elif m := _THRESHOLD.fullmatch(part):
            try:
                atoms.append(Threshold(int(m[1]), _op(m[2]), float(m[3])))
            except ValueError:
                return None
        else:
            return None
    return Condition(tuple(atoms))


def _op(text: str) -> Op:
    assert text in OPS
    return text


def covered(cond: Condition, unsat: Sequence[Condition], n: int) -> bool:
    """Whether every softmax score vector (``y > 0``, ``sum y = 1``) satisfying ``cond`` satisfies one
    of ``unsat`` (z3 decides it exactly; ``unknown`` counts as not covered)."""
    if not unsat:
        return False
    import z3

    ys = [z3.Real(f"y{k}") for k in range(n)]
    s = z3.Solver()
    s.set("timeout", 2000)
    s.add(*(y > 0 for y in ys), z3.Sum(ys) == 1)
    s.add(_z3(cond, ys))
    for u in unsat:
        s.add(z3.Not(_z3(u, ys)))
    return bool(s.check() == z3.unsat)


def _z3(cond: Condition, ys: list) -> object:
    import z3

    parts = []
    for a in cond.atoms:
        lhs = ys[a.i] if isinstance(a, Order) else ys[a.k]
        rhs = ys[a.j] if isinstance(a, Order) else z3.RealVal(Fraction(a.t))
        parts.append({"<": lhs < rhs, "<=": lhs <= rhs, ">": lhs > rhs, ">=": lhs >= rhs}[a.op])
    return z3.And(*parts) if parts else z3.BoolVal(True)
