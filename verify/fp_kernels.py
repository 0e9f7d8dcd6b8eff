"""The compiled loops of fingerprint mode's table (verify/visited.py's :class:`FingerprintSet`).

Why their own module: numba and llvmlite load in about a second, and a check that does not use
`--fingerprint` must not pay for them (tests/test_startup.py), so verify/visited.py imports this module
only when a fingerprint table is made.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

try:
    from ..runtime.kernels import njit
except ImportError:  # the source tree's verify/ imported as a top-level package
    from runtime.kernels import njit

PREFETCH_AHEAD = 16        # the insert loop asks for the slot of the key this far ahead (measured best here)


@intrinsic
def _prefetch(typingctx: Any, arr: Any, idx: Any) -> Any:
    """LLVM's prefetch of ``arr[idx]`` for writing: a probe misses the cache (the table is far bigger), and
    asking early lets several misses overlap (13 against 6 million inserts a second on 20 million states)."""
    sig = types.void(arr, idx)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]], wraparound=False)
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [ptr.type, i32, i32, i32]),
                                            "llvm.prefetch.p0")
        builder.call(fn, [ptr, ir.Constant(i32, 1), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _home(f: np.uint64, cap: np.uint64) -> np.uint64:
    """The first slot probed for fingerprint ``f``: its high half scaled to the capacity (monotone in f)."""
    return ((f >> np.uint64(32)) * cap) >> np.uint64(32)


@njit(cache=True, nogil=True)
def fp_insert(table: np.ndarray, zero: np.ndarray, fps: np.ndarray, out: np.ndarray) -> int:
    """Insert fingerprints by linear probing; ``out[:n]`` gets the batch positions of those not seen
    before (first occurrences, in batch order) and ``n`` is returned.  0 marks an empty slot, so the
    fingerprint 0 is kept apart in ``zero[0]``."""
    cap = np.uint64(table.size)
    m = fps.size
    n = 0
    for i in range(m):
        if i + PREFETCH_AHEAD < m:
            _prefetch(table, _home(fps[i + PREFETCH_AHEAD], cap))  # type: ignore[call-arg]  # an intrinsic: typingctx is numba's
        f = fps[i]
        if f == 0:
            if zero[0] == 0:
                zero[0] = 1
                out[n] = i
                n += 1
            continue
        s = _home(f, cap)
        while True:
            cur = table[s]
            if cur == 0:
                table[s] = f
                out[n] = i
                n += 1
                break
            if cur == f:
                break
            s += np.uint64(1)
            if s == cap:
                s = np.uint64(0)
    return n


@njit(cache=True, nogil=True)
def fp_move(table: np.ndarray, old: np.ndarray) -> None:
    """Insert the fingerprints of a part of an old table (distinct, 0 = empty slot) into a bigger one."""
    cap = np.uint64(table.size)
    for i in range(old.size):
        f = old[i]
        if f == 0:
            continue
        s = _home(f, cap)
        while table[s] != 0:
            s += np.uint64(1)
            if s == cap:
                s = np.uint64(0)
        table[s] = f


__all__ = ["PREFETCH_AHEAD", "fp_insert", "fp_move"]
