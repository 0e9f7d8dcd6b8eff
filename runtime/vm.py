"""Guards of the batched engine as one compiled call: a small stack machine over the rows.

A guard such as ``o.lidar[3] > 0.35 and o.lidar[2] > 0.30 and abs(o.heading - 0.5) < 0.1`` is nine
numpy calls as closures (:func:`.exprs.compile_vec`), each about a microsecond at 64 rows whatever
it computes.  Here the IR expression is compiled once into postfix code; :func:`run` evaluates it
row by row in one numba call.  The arithmetic is numpy's, operation for operation (IEEE division,
NaN-propagating ``min``/``max`` folded left, truthiness of ``and``/``or``/``not``/``if``), so results
are the closures' bit for bit.

Only what pays and fits is compiled: reads of the matched event's fields and of locals, literals,
arithmetic, comparisons, logic, ``min``/``max``/``abs``/``clip``/``if``, with at least
:data:`MIN_OPS` operations and at most four distinct arrays read.  Everything else, and any call
whose arrays are not one value per row (a static slot's constants, a `pick`'s candidates), stays
with the closures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bpc.compiler.errors import BpcError
from bpc.compiler.ir import EVENT, EvField, IExpr, Lit, Local, Op

from .kernels import njit

MIN_OPS = 3            # below this, the closures' few numpy calls cost less than one compiled call
MAX_ARRAYS = 4
MAX_DEPTH = 32

CONST, LOAD = 0, 1
_BIN = {"+": 10, "-": 11, "*": 12, "/": 13, "<": 14, "<=": 15, ">": 16, ">=": 17, "==": 18, "!=": 19,
        "and": 20, "or": 21, "min": 22, "max": 23}
NEG, ABS, NOT = 30, 31, 32
IF, CLIP = 40, 41


@njit(cache=True, nogil=True, error_model="numpy")
def run(code: np.ndarray, consts: np.ndarray, a0: np.ndarray, a1: np.ndarray, a2: np.ndarray, a3: np.ndarray,
        out: np.ndarray) -> None:
    """``out[i]``: the program's value on row ``i`` is true (non-zero).  ``LOAD`` reads column
    ``arg % 1024`` of array ``arg // 1024``."""
    stack = np.empty(32)
    L = code.shape[0] // 2
    for i in range(out.shape[0]):
        sp = 0
        for pc in range(L):
            op, arg = code[2 * pc], code[2 * pc + 1]
            if op == 0:
                stack[sp] = consts[arg]
                sp += 1
            elif op == 1:
                k, c = arg // 1024, arg % 1024
                if k == 0:
                    v = float(a0[i, c])
                elif k == 1:
                    v = float(a1[i, c])
                elif k == 2:
                    v = float(a2[i, c])
                else:
                    v = float(a3[i, c])
                stack[sp] = v
                sp += 1
            elif op < 30:
                b = stack[sp - 1]
                a = stack[sp - 2]
                sp -= 1
                if op == 10:
                    r = a + b
                elif op == 11:
                    r = a - b
                elif op == 12:
                    r = a * b
                elif op == 13:
                    r = a / b
                elif op == 14:
                    r = 1.0 if a < b else 0.0
                elif op == 15:
                    r = 1.0 if a <= b else 0.0
                elif op == 16:
                    r = 1.0 if a > b else 0.0
                elif op == 17:
                    r = 1.0 if a >= b else 0.0
                elif op == 18:
                    r = 1.0 if a == b else 0.0
                elif op == 19:
                    r = 1.0 if a != b else 0.0
                elif op == 20:
                    r = 1.0 if (a != 0.0 and b != 0.0) else 0.0
                elif op == 21:
                    r = 1.0 if (a != 0.0 or b != 0.0) else 0.0
                elif op == 22:
                    r = a if (a < b or a != a) else b          # np.minimum: NaN wins, else the second on ties
                else:
                    r = a if (a > b or a != a) else b          # np.maximum
                stack[sp - 1] = r
            elif op < 40:
                a = stack[sp - 1]
                if op == 30:
                    r = -a
                elif op == 31:
                    r = abs(a)
                else:
                    r = 1.0 if a == 0.0 else 0.0
                stack[sp - 1] = r
            elif op == 40:                                   # if c then t else o
                o, t, c = stack[sp - 1], stack[sp - 2], stack[sp - 3]
                sp -= 2
                stack[sp - 1] = t if c != 0.0 else o
            else:                                            # clip(x, lo, hi) = min(max(x, lo), hi)
                hi, lo, x = stack[sp - 1], stack[sp - 2], stack[sp - 3]
                sp -= 2
                m = x if (x > lo or x != x) else lo
                stack[sp - 1] = m if (m < hi or m != m) else hi
        out[i] = stack[0] != 0.0


@dataclass(frozen=True)
class VmGuard:
    """A compiled guard: call it like a closure; ``None`` when the arrays do not fit (then the
    caller evaluates its closure)."""

    code: np.ndarray
    consts: np.ndarray
    arrays: tuple[tuple[str, str, bool], ...]     # ("e" | "loc", name, read by column)

    def __call__(self, ev: Any, loc: Any, caps: Any, src: Any) -> np.ndarray | None:
        got = []
        n = -1
        for where, name, by_column in self.arrays:
            x = ev.get(name) if where == "e" else loc.get(name)
            if not isinstance(x, np.ndarray) or x.ndim != (2 if by_column else 1):
                return None
            if n < 0:
                n = x.shape[0]
            elif x.shape[0] != n:
                return None
            got.append(x if by_column else x.reshape(n, 1))
        while len(got) < MAX_ARRAYS:
            got.append(_NONE)
        out = np.empty(n, dtype=bool)
        run(self.code, self.consts, got[0], got[1], got[2], got[3], out)
        return out


_NONE = np.zeros((1, 1))


class _Unfit(BpcError):
    """This guard has no stack-machine form: the closures evaluate it (caught in this module)."""


def compile_guard(e: IExpr, codes: Any) -> VmGuard | None:
    """The stack-machine form of a guard, or None where the closures are the better (or only) way."""
    code: list[int] = []
    consts: list[float] = []
    arrays: list[tuple[str, str, bool]] = []
    ops = 0
    depth = 0
    peak = 0

    def push(op: int, arg: int, delta: int) -> None:
        nonlocal depth, peak
        code.extend((op, arg))
        depth += delta
        peak = max(peak, depth)

    def array(where: str, name: str, by_column: bool) -> int:
        key = (where, name, by_column)
        if key not in arrays:
            if (where, name, not by_column) in arrays:
                raise _Unfit                    # a field read both whole and by column: leave it
            arrays.append(key)
        if len(arrays) > MAX_ARRAYS:
            raise _Unfit
        return arrays.index(key)

    def emit(x: IExpr) -> None:
        nonlocal ops
        if isinstance(x, Lit):
            v = codes.code(x.value)
            if not isinstance(v, (bool, int, float)):
                raise _Unfit
            consts.append(float(v))
            push(CONST, len(consts) - 1, 1)
        elif isinstance(x, EvField):
            if x.var != EVENT:
                raise _Unfit
            k = array("e", x.field, x.index is not None)
            push(LOAD, k * 1024 + (x.index or 0), 1)
            if x.index is not None and not 0 <= x.index < 1024:
                raise _Unfit
        elif isinstance(x, Local):
            push(LOAD, array("loc", x.name, False) * 1024, 1)
        elif isinstance(x, Op):
            op, args = x.op, x.args
            ops += max(len(args) - 1, 1)
            if op in ("min", "max") and len(args) >= 2:
                emit(args[0])
                for a in args[1:]:                # numpy's reduce: a left fold
                    emit(a)
                    push(_BIN[op], 0, -1)
            elif op in _BIN and len(args) == 2:
                emit(args[0])
                emit(args[1])
                push(_BIN[op], 0, -1)
            elif op in ("neg", "abs", "not") and len(args) == 1:
                emit(args[0])
                push({"neg": NEG, "abs": ABS, "not": NOT}[op], 0, 0)
            elif op in ("if", "clip") and len(args) == 3:
                for a in args:
                    emit(a)
                push(IF if op == "if" else CLIP, 0, -2)
            else:
                raise _Unfit
        else:
            raise _Unfit

    try:
        emit(e)
    except (_Unfit, KeyError, TypeError):
        return None
    if ops < MIN_OPS or not arrays or peak > MAX_DEPTH:
        return None
    return VmGuard(np.array(code, dtype=np.int64), np.array(consts or [0.0], dtype=np.float64), tuple(arrays))
