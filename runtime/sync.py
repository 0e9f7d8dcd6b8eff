"""One synchronization's event selection: the rules both engines follow, written once.

The rules (docs/architecture.md, "One synchronization"; docs/reference.md §2, §4-§8), in order:

1. **Enabled events**: ``E = requested & ~blocked`` per slot.  Slots that may carry the same
   concrete event are one candidate (the lower slot keeps it, with the higher priority): the batched
   engine merges them before the call (the merged-away slot passed as blocked), the scalar engine
   collects events by key.
2. **Outcome of the state** (:func:`.outcome.state_outcome`, the one rule, also compiled in here):
   nothing requested is ``terminal``, or ``stall`` when the environment automaton is away from its
   sense state (:attr:`.plan.EnvRole.sense`) and the program has output events; something requested
   and nothing enabled is ``deadlock``; else the row is live.
3. **Candidate tiers** (:func:`tier_row`): input events only when nothing else is enabled; under
   ``strategy priority`` only the highest priority; then the first DNN (in declaration order) with a
   candidate output decides among its candidates by its ``select`` (:class:`DnnKind`), or by the
   output a policy outside chose (the Shield, :mod:`.shield`: that output when it is a candidate,
   else the best-scoring candidate; no draw).
4. **The draw** (:func:`pick_row`) from the episode's seeded stream (:mod:`.selection` holds the
   streams): uniform ``int(u * n)`` over the candidates in slot order when two or more
   (:func:`uniform_index`); a classifier's ``sample`` always draws once (inverse CDF over its
   enabled scores, renormalized when some output is blocked, :func:`sample_index`); ``argmax``
   draws nothing (:func:`argmax_index`).  ``raw`` is what the DNN would have chosen with nothing
   blocked (its override is credited to the blocks that hit it).
5. **Modifiers** then map the selected event (in the engines: :mod:`.batch`'s modifier step, the
   executor's ``_step``), and 6. every automaton moves by the event (:func:`.kernels.advance`).

**Written once, run by both engines.**  Steps 3 and 4 are plain Python functions of one row
(:func:`tier_row`, :func:`pick_row` and the index functions they call), written in the subset of
Python that numba compiles: the scalar engine (:mod:`.executor`) calls them as they are on its one
row, a row being its enabled candidates in slot order (Python lists); the batched engine's kernel
(:func:`select`, every row of a sync in one compiled call) is compiled from the same source, the
functions inlined, on their first use (:func:`_kernel`; numba binds a function's calls of the others
to their compiled forms through its globals).  The kernel gathers each live row's enabled slots into
the same one-row lists (arrays) first, so a row's candidates, their order and every comparison and
sum are the same in both engines, bit for bit.  Step 2 is :func:`.outcome.state_outcome`, the same
way.  ``tests/test_kernels.py`` runs the kernel's source compiled and as plain Python on random rows
(several DNNs of every kind, forced choices, priorities, inputs, stalls) and compares both with a
statement of the rules.  Still stated once per engine: step 1's merge of slots that carry the same
event (event keys in the scalar engine, slot pairs in the batched one), and a modifier's ``pick``
(:func:`.kernels.group_pick` and the executor's ``_replace``, the latter through :func:`sample_index`).

Why the scalar engine calls the Python functions and not the kernel at one row (measured on this
2-core machine, 2026-12-17): a call of the compiled selection on one row costs about 2.6 µs from
Python (the numba dispatcher checks every argument), while the scalar engine's whole event on a
looping hot/cold costs 1.6 µs (611,000 events/s, ``python -m bench.runtime_bench --quick``), and
importing numba costs 0.35 s of start-up, the whole of a 100,000-event ``bpc run`` of that program
(``python -m bench.startup_bench --quick``: 0.34 s), against a target of 20x BPpy whole-process.
Importing this module therefore imports no numba (``tests/test_startup.py``).  A static program's
scalar run (:meth:`.executor.Executor._run_static`) calls :func:`tier_row` once per distinct product
state (its cache) and draws per event with :func:`uniform_index`, :func:`pick_row`'s uniform branch
written out (a call of :func:`pick_row` per event, 0.2 µs, would add a fifth to that event's cost).

What sharing the source cost (process CPU time, best of 7 runs of 4 x 20,000 events, before and
after side by side on the same loaded machine, 2026-12-17): the scalar engine's general path
(``--trace``) 17.9 -> 18.0 µs an event on 5 philosophers, 6.8 -> 7.1 µs on a looping hot/cold
(its selection 0.7-1.0 -> 0.9-1.3 µs, :func:`tier_row` 0.35 µs and :func:`pick_row` 0.2 µs of it);
the static path unchanged (0.76 -> 0.77 µs, 1.82 -> 1.83 µs); ``bpc run`` of 200,000 hot/cold events
whole-process 0.424 -> 0.438 s (29.8x -> 28.9x BPpy, ``bench.startup_bench``); the kernel on 64
rows, 8 slots and a ``sample`` DNN 11.9 µs a call before and after.

The kernel's arguments are three named records (:class:`SyncProgram`, :class:`SyncRows`,
:class:`SyncOut`) and the stream (:class:`Draws`).  They cross into compiled code as their fields
(:func:`select` spreads them): passed whole, numba types a NamedTuple argument on every call and
counts a reference each time a compiled loop reads an array out of one, 60-94 µs a sync at 64 rows
and 8 slots, against 11 µs for the fields and 7-9 µs for the 21 arguments of the kernel this one
replaced (same loaded machine, 2026-12-17); in ``bench.runtime_bench``'s Turtlebot steps the
difference is within the noise (0.64 against 0.63 ms a step of 64 episodes).
"""

from __future__ import annotations

import types
from collections.abc import Callable
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np

from .outcome import Outcome, state_outcome

__all__ = ["DnnKind", "Draws", "SyncOut", "SyncProgram", "SyncRows", "argmax_index", "pick_row",
           "sample_index", "select", "tier_row", "uniform_index"]

_LIVE = int(Outcome.LIVE)

Row = Any
"""One row's values, one per candidate (or per DNN, per output), indexed by int: a list in the
scalar engine, a numpy array in the kernel (so no narrower static type fits both)."""
OutRow = Any
"""Scratch a row rule writes into (a list or an array)."""


class DnnKind(IntEnum):
    """How a deciding DNN chooses among its candidate outputs (tier 3 of the module docstring)."""

    SAMPLE = 1
    """A classifier's ``select sample``: one draw, inverse CDF over the enabled scores."""
    ARGMAX = 2
    """A classifier's ``select argmax``: the first highest enabled score, no draw."""
    REGRESSION = 3
    """A regression DNN's outputs (no scores): uniform among its candidates."""


# The decision a row's tiers end in (:func:`tier_row`'s third result), as plain ints: compiled code
# and the scalar engine's per-event comparisons read them as constants.
UNIFORM = 0
"""No DNN decides: uniform among the candidates."""
SAMPLE, ARGMAX, REGRESSION = int(DnnKind.SAMPLE), int(DnnKind.ARGMAX), int(DnnKind.REGRESSION)
FORCED = 4
"""A classifier whose output a policy outside chose (the Shield): that output, else the best score."""


# ---------------------------------------------------------------------- one row: the shared rules
def uniform_index(u: float, n: int) -> int:
    """The uniform choice among ``n`` candidates: ``int(u * n)`` (0 when nothing was drawn)."""
    k = int(u * n)
    return k if k < n else n - 1


def sample_index(u: float, scores: Row, n: int, scale: bool) -> int:
    """Inverse CDF over ``scores[:n]``: the first index whose cumulative score exceeds ``u`` (times
    the total if ``scale``: renormalized); uniform when no score is positive."""
    total = 0.0
    for i in range(n):
        total += scores[i]
    if not total > 0.0:
        return uniform_index(u, n)
    target = u * total if scale else u
    cum = 0.0
    for i in range(n):
        cum += scores[i]
        if target < cum:
            return i
    return n - 1                                 # rounding: the last one


def argmax_index(scores: Row, n: int) -> int:
    """The first highest of ``scores[:n]`` (a NaN loses to any number)."""
    best, bi = scores[0], 0
    for i in range(1, n):
        s = scores[i]
        if s > best or (best != best and s == s):
            best, bi = s, i
    return bi


def tier_row(n: int, is_input: Row, prio: Row, use_prio: bool, dnn: Row, dnn_kind: Row, forced: Row,
             keep: OutRow) -> tuple[int, int, int, bool]:
    """Step 3 on one row of ``n`` enabled candidates in slot order, each with ``is_input``, ``prio``
    (read under ``use_prio``) and ``dnn`` (the DNN whose output it is, -1: none; read when the
    program has DNNs, ``dnn_kind`` per DNN; ``forced`` per DNN: the model column a policy outside
    chose, -1: none).  Writes the candidates that stay into ``keep`` (their indices, ascending) and
    returns (how many, the deciding DNN or -1, the decision: :data:`UNIFORM`, a :class:`DnnKind` or
    :data:`FORCED`, whether it draws a uniform).  Where a DNN decides, only its candidates stay."""
    nonin = False
    for c in range(n):
        if not is_input[c]:
            nonin = True
            break
    m = 0
    best = 0
    for c in range(n):
        if nonin and is_input[c]:
            continue                             # inputs last
        if use_prio:                             # the highest priority only
            p = prio[c]
            if m > 0 and p < best:
                continue
            if m == 0 or p > best:
                best = p
                m = 0
        keep[m] = c
        m += 1
    if len(dnn_kind) == 0:
        return m, -1, UNIFORM, m > 1
    d = -1
    for t in range(m):                           # the first DNN (declaration order) with a candidate
        x = dnn[keep[t]]
        if x >= 0 and (d < 0 or x < d):
            d = x
    if d < 0:
        return m, -1, UNIFORM, m > 1
    md = 0
    for t in range(m):
        c = keep[t]
        if dnn[c] == d:
            keep[md] = c
            md += 1
    kind = dnn_kind[d]
    if forced[d] >= 0 and kind != REGRESSION:
        return md, d, FORCED, False
    return md, d, kind, kind == SAMPLE or (kind == REGRESSION and md > 1)


def pick_row(u: float, kind: int, d: int, forced: Row, m: int, keep: Row, opos: Row, K: int, sc: Row,
             col: Row, w: OutRow) -> tuple[int, int]:
    """Step 4 on one row, after :func:`tier_row` (``u``: the uniform it asked for, else 0.0): (the
    chosen candidate, the deciding DNN's raw choice as a position among its ``K`` outputs, -1: none).
    A DNN's outputs are in slot order: ``opos`` per candidate is its position there, ``sc`` the
    scores (classifiers), ``col`` the model column of each; ``w`` is scratch of ``m`` scores."""
    if kind == UNIFORM:
        return keep[uniform_index(u, m)], -1
    if kind == REGRESSION:
        c = keep[uniform_index(u, m)]
        return c, opos[c]
    for t in range(m):
        w[t] = sc[opos[keep[t]]]
    if kind == FORCED:                           # the policy's output if it is a candidate, else the best
        f = forced[d]
        raw = -1
        for k in range(K):
            if col[k] == f:
                raw = k
                break
        for t in range(m):
            if col[opos[keep[t]]] == f:
                return keep[t], raw
        return keep[argmax_index(w, m)], raw
    if kind == ARGMAX:
        return keep[argmax_index(w, m)], argmax_index(sc, K)
    raw = sample_index(u, sc, K, False)          # sample: one draw, renormalized when some are blocked
    if m == K:
        return keep[raw], raw
    return keep[sample_index(u, w, m, True)], raw


# ---------------------------------------------------------------------- every row: the kernel
class SyncProgram(NamedTuple):
    """What a program fixes about every sync, built once (:class:`.batchplan.BatchProgram`)."""

    is_input: np.ndarray
    """(slots,) bool: the slot carries an input event (tier 1: inputs last)."""
    use_prio: bool
    """``strategy priority``: tier 2 keeps only the highest priority."""
    dnn_slots: np.ndarray
    """Every DNN's output slots, DNN after DNN, each ascending (``dnn_ptr``)."""
    dnn_ptr: np.ndarray
    """(DNNs + 1,): DNN ``d``'s outputs are ``dnn_slots[dnn_ptr[d]:dnn_ptr[d + 1]]``."""
    dnn_kind: np.ndarray
    """(DNNs,) :class:`DnnKind` codes."""
    dnn_col: np.ndarray
    """The model column of each of ``dnn_slots`` (a classifier's score; what ``SyncRows.forced`` names)."""
    env_auto: int
    """The automaton that plays the environment (-1: none, or a program without output events)."""
    env_sense: int
    """That automaton's sense state: away from it, nothing requested is a ``stall``."""


class SyncRows(NamedTuple):
    """One sync's input: which rows take part, what they request and block."""

    part: np.ndarray
    """(rows,) bool: the rows that sync now."""
    req: np.ndarray
    """(slots, rows) bool: requested."""
    blocked: np.ndarray
    """(slots, rows) bool: blocked."""
    prio: np.ndarray
    """(slots, rows) int64: the highest priority of a slot's requests (read only with ``use_prio``)."""
    scores: np.ndarray
    """(sum of the DNNs' outputs, rows): classifier scores in ``dnn_slots`` order (unread for others)."""
    states: np.ndarray
    """(automata, rows): every automaton's state (the environment's decides a stall)."""
    forced: np.ndarray
    """(DNNs, rows) int64: the model column a policy outside chose for a classifier (-1: none)."""


class SyncOut(NamedTuple):
    """What the kernel writes (every array is overwritten on every row)."""

    enabled: np.ndarray
    """(slots, rows) bool: requested and not blocked."""
    live: np.ndarray
    """(rows,) bool: a row of ``part`` whose state is :attr:`.Outcome.LIVE`."""
    outcome: np.ndarray
    """(rows,) int64: the :class:`.Outcome` of each row of ``part`` (LIVE elsewhere)."""
    chosen: np.ndarray
    """(rows,) int64: the selected slot of a live row."""
    raw: np.ndarray
    """(rows,) int64: the deciding DNN's unconstrained choice (-1: no DNN decided, or a forced
    column no output has)."""
    deciding: np.ndarray
    """(rows,) int64: the deciding DNN (-1: none)."""
    counts: np.ndarray
    """(4,) int64: how many rows of each :class:`.Outcome`."""


class Draws(NamedTuple):
    """The episodes' buffered uniforms (:class:`.selection.UniformBuffers`)."""

    buf: np.ndarray
    pos: np.ndarray


def select(prog: SyncProgram, rows: SyncRows, out: SyncOut, draws: Draws) -> bool:
    """One sync's event selection on every row of ``rows.part`` (the module docstring's steps 1-4).
    False, touching nothing, if a row's uniforms are used up (refill them and call again).

    The records cross into compiled code as their fields: inside, numba would count a reference
    each time a loop reads an array out of a record (60 µs a sync at 64 rows, against 2 µs)."""
    kernel = _KERNEL or _kernel()
    return bool(kernel(*prog, *rows, *out, *draws))


def _select_rows(is_input: np.ndarray, use_prio: bool, dnn_slots: np.ndarray, dnn_ptr: np.ndarray,
                 dnn_kind: np.ndarray, dnn_col: np.ndarray, env_auto: int, env_sense: int, part: np.ndarray,
                 req: np.ndarray, blocked: np.ndarray, prio: np.ndarray, scores: np.ndarray, states: np.ndarray,
                 forced: np.ndarray, E: np.ndarray, live: np.ndarray, outcome: np.ndarray, chosen: np.ndarray,
                 raw: np.ndarray, deciding: np.ndarray, counts: np.ndarray, buf: np.ndarray, pos: np.ndarray
                 ) -> bool:
    """:func:`select`, the records' fields in their order (compiled by :func:`_kernel`): each live
    row's enabled slots gathered into one-row arrays, then :func:`tier_row` and :func:`pick_row`."""
    S, n = req.shape
    block = buf.shape[1]
    for i in range(n):
        if part[i] and pos[i] >= block:
            return False
    D = dnn_kind.shape[0]
    slot_dnn = np.empty(S, dtype=np.int64)       # per slot: its DNN (-1) and its place among its outputs
    slot_out = np.zeros(S, dtype=np.int64)
    for j in range(S):
        slot_dnn[j] = -1
    K_max = 1
    for d in range(D):
        p0, p1 = dnn_ptr[d], dnn_ptr[d + 1]
        K_max = max(K_max, p1 - p0)
        for k in range(p0, p1):
            slot_dnn[dnn_slots[k]] = d
            slot_out[dnn_slots[k]] = k - p0
    cslot = np.empty(S, dtype=np.int64)          # one row: its enabled candidates in slot order
    cin = np.empty(S, dtype=np.bool_)
    cprio = np.zeros(S, dtype=np.int64)
    cdnn = np.empty(S, dtype=np.int64)
    copos = np.empty(S, dtype=np.int64)
    keep = np.empty(S, dtype=np.int64)
    frow = np.empty(D, dtype=np.int64)
    sc = np.empty(K_max, dtype=np.float64)       # the deciding DNN's scores and columns, and scratch
    col = np.empty(K_max, dtype=np.int64)
    w = np.empty(K_max, dtype=np.float64)
    for c in range(4):
        counts[c] = 0
    for i in range(n):
        live[i] = False
        outcome[i] = _LIVE
        chosen[i], raw[i], deciding[i] = 0, -1, -1
        requested = enabled = False
        nc = 0
        for j in range(S):
            e = req[j, i] and not blocked[j, i]
            E[j, i] = e
            requested = requested or req[j, i]
            enabled = enabled or e
            if e and part[i]:
                cslot[nc] = j
                cin[nc] = is_input[j]
                if use_prio:
                    cprio[nc] = prio[j, i]
                cdnn[nc] = slot_dnn[j]
                copos[nc] = slot_out[j]
                nc += 1
        state = state_outcome(requested, enabled, env_auto >= 0 and states[env_auto, i] != env_sense).value
        if not part[i]:
            continue
        outcome[i] = state
        counts[state] += 1
        if state != _LIVE:
            continue
        live[i] = True
        for d in range(D):
            frow[d] = forced[d, i]
        m, d, kind, draw = tier_row(nc, cin, cprio, use_prio, cdnn, dnn_kind, frow, keep)
        K = 0
        p0 = 0
        if d >= 0:
            p0 = dnn_ptr[d]
            K = dnn_ptr[d + 1] - p0
            for k in range(K):
                sc[k] = scores[p0 + k, i]
                col[k] = dnn_col[p0 + k]
        u = 0.0
        if draw:
            u = buf[i, pos[i]]
            pos[i] += 1
        c, kr = pick_row(u, kind, d, frow, m, keep, copos, K, sc, col, w)
        chosen[i] = cslot[c]
        if d >= 0:
            deciding[i] = d
            raw[i] = dnn_slots[p0 + kr] if kr >= 0 else -1
    return True


_ROW_RULES = (uniform_index, sample_index, argmax_index, tier_row, pick_row)
_KERNEL: Callable[..., Any] | None = None


def _kernel() -> Callable[..., Any]:
    """:func:`_select_rows` compiled, on the first :func:`select` (numba is imported here, never by
    the scalar engine).  Every row rule is compiled from its own code, inlined, in one namespace
    where the names of the others (and :func:`.outcome.state_outcome`) are their compiled forms.

    numba's on-disk cache of the kernel is keyed by this file's time stamp: the row rules live here
    so that changing one recompiles the kernel (a change of :func:`.outcome.state_outcome` alone
    does not: clear ``runtime/__pycache__`` then)."""
    global _KERNEL
    from .kernels import njit

    ns: dict[str, Any] = dict(globals())
    for fn in _ROW_RULES:
        ns[fn.__name__] = njit(cache=False, nogil=True, inline="always")(
            types.FunctionType(fn.__code__, ns, fn.__name__))
    ns["state_outcome"] = njit(cache=False, nogil=True, inline="always")(state_outcome)
    _KERNEL = njit(cache=True, nogil=True)(types.FunctionType(_select_rows.__code__, ns, _select_rows.__name__))
    return _KERNEL
