"""One synchronization's event selection, slot by slot: the rules both engines follow, compiled once.

The rules (docs/architecture.md, "One synchronization"; docs/reference.md §2, §4-§8), in order:

1. **Enabled events**: ``E = requested & ~blocked`` per slot.  Slots that may carry the same
   concrete event are one candidate (the lower slot keeps it, with the higher priority): the batched
   engine merges them before the call (``SyncRows.merged``), the scalar engine collects events by key.
2. **Outcome of the state** (:func:`.outcome.state_outcome`, the one rule, also compiled in here):
   nothing requested is ``terminal``, or ``stall`` when the environment automaton is away from its
   sense state (:attr:`.plan.EnvRole.sense`) and the program has output events; something requested
   and nothing enabled is ``deadlock``; else the row is live.
3. **Candidate tiers**: input events only when nothing else is enabled; under ``strategy priority``
   only the highest priority; then the first DNN (in declaration order) with a candidate output
   decides among its candidates by its ``select`` (:class:`DnnKind`).
4. **The draw** from the episode's seeded stream (:mod:`.selection` holds the streams and the
   scalar index functions): uniform ``int(u * n)`` over the candidates in slot order when two or
   more; a classifier's ``sample`` always draws once (inverse CDF over its enabled scores,
   renormalized when some output is blocked); ``argmax`` draws nothing.  ``raw`` is what the DNN
   would have chosen with nothing blocked (its override is credited to the blocks that hit it).
5. **Modifiers** then map the selected event (in the engines: :mod:`.batch`'s modifier step, the
   executor's ``_step``), and 6. every automaton moves by the event (:func:`.kernels.advance`).

Why one compiled kernel, and why the scalar engine does not call it per event (measured on this
2-core machine, 2026-12-17): a call of the compiled selection on one row costs about 2.6 µs from
Python (the numba dispatcher checks every argument), while the scalar engine's whole event on a
looping hot/cold costs 1.6 µs (611,000 events/s, ``python -m bench.runtime_bench --quick``), and
importing numba costs 0.35 s of start-up, the whole of a 100,000-event ``bpc run`` of that program
(``python -m bench.startup_bench --quick``: 0.34 s), against a target of 20x BPpy whole-process.  So
the scalar engine keeps its per-product-state cache of the enabled list (static programs:
priority then uniform, the only tiers such a program has) and its event-keyed collection; both
state the tiers of this docstring in the same order and draw through the same index arithmetic
(:func:`.selection.uniform_index`, :func:`.selection.sample_index`, :func:`.selection.argmax_index`,
which the kernels here repeat operation for operation, ``tests/test_kernels.py``), and
``tests/test_engines.py`` compares the two engines' traces on shipped and mutated programs.

The kernel's arguments are three named records (:class:`SyncProgram`, :class:`SyncRows`,
:class:`SyncOut`) and the stream (:class:`Draws`): numba passes a NamedTuple of arrays as a tuple,
at the cost of its fields (``python -m bench.runtime_bench``: no change, see the closing note of
issue 14).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from .kernels import LOW, _kth, _sample_col, njit
from .outcome import Outcome

__all__ = ["DnnKind", "Draws", "SyncOut", "SyncProgram", "SyncRows", "select"]

_LIVE, _TERMINAL, _DEADLOCK, _STALL = (int(Outcome.LIVE), int(Outcome.TERMINAL), int(Outcome.DEADLOCK),
                                      int(Outcome.STALL))


class DnnKind(IntEnum):
    """How a deciding DNN chooses among its candidate outputs (tier 3 of the module docstring)."""

    SAMPLE = 1
    """A classifier's ``select sample``: one draw, inverse CDF over the enabled scores."""
    ARGMAX = 2
    """A classifier's ``select argmax``: the first highest enabled score, no draw."""
    REGRESSION = 3
    """A regression DNN's outputs (no scores): uniform among its candidates."""


class SyncProgram(NamedTuple):
    """What a program fixes about every sync, built once (:class:`.batchplan.BatchProgram`)."""

    is_input: np.ndarray
    """(slots,) bool: the slot carries an input event (tier 1: inputs last)."""
    use_prio: bool
    """``strategy priority``: tier 2 keeps only the highest priority."""
    dnn_slots: np.ndarray
    """Every DNN's output slots, DNN after DNN, each in the order of its scores (``dnn_ptr``)."""
    dnn_ptr: np.ndarray
    """(DNNs + 1,): DNN ``d``'s outputs are ``dnn_slots[dnn_ptr[d]:dnn_ptr[d + 1]]``."""
    dnn_kind: np.ndarray
    """(DNNs,) :class:`DnnKind` codes."""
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
    merged: bool
    """``SyncOut.enabled`` already holds the enabled slots, with equal events merged (see step 1)."""


class SyncOut(NamedTuple):
    """What the kernel writes (every array is overwritten on every row)."""

    enabled: np.ndarray
    """(slots, rows) bool: requested and not blocked (an input when ``SyncRows.merged``)."""
    cand: np.ndarray
    """(slots, rows) bool: scratch, the candidate tiers."""
    dnn_cand: np.ndarray
    """(sum of the DNNs' outputs, rows) bool: scratch, a DNN's candidate outputs."""
    live: np.ndarray
    """(rows,) bool: a row of ``part`` whose state is :attr:`.Outcome.LIVE`."""
    outcome: np.ndarray
    """(rows,) int64: the :class:`.Outcome` of each row of ``part`` (LIVE elsewhere)."""
    chosen: np.ndarray
    """(rows,) int64: the selected slot of a live row."""
    raw: np.ndarray
    """(rows,) int64: the deciding DNN's unconstrained choice (-1: no DNN decided)."""
    deciding: np.ndarray
    """(rows,) int64: the deciding DNN (-1: none)."""
    counts: np.ndarray
    """(4,) int64: how many rows of each :class:`.Outcome`."""


class Draws(NamedTuple):
    """The episodes' buffered uniforms (:class:`.selection.UniformBuffers`)."""

    buf: np.ndarray
    pos: np.ndarray


@njit(cache=True, nogil=True, inline="always")
def _count(mask: np.ndarray, i: int) -> int:
    c = 0
    for j in range(mask.shape[0]):
        if mask[j, i]:
            c += 1
    return c


@njit(cache=True, nogil=True, inline="always")
def _row_outcome(prog: SyncProgram, rows: SyncRows, out: SyncOut, i: int) -> tuple[int, bool]:
    """Step 1 and 2 on row ``i``: the enabled slots, the row's :class:`.Outcome`, and whether a
    non-input event is enabled."""
    S = rows.req.shape[0]
    requested = enabled = nonin = False
    for j in range(S):
        if rows.merged:
            e = out.enabled[j, i]
        else:
            e = rows.req[j, i] and not rows.blocked[j, i]
            out.enabled[j, i] = e
        requested = requested or rows.req[j, i]
        enabled = enabled or e
        nonin = nonin or (e and not prog.is_input[j])
    if not requested:
        if prog.env_auto >= 0 and rows.states[prog.env_auto, i] != prog.env_sense:
            return _STALL, nonin
        return _TERMINAL, nonin
    if not enabled:
        return _DEADLOCK, nonin
    return _LIVE, nonin


@njit(cache=True, nogil=True, inline="always")
def _tiers(prog: SyncProgram, rows: SyncRows, out: SyncOut, i: int, nonin: bool) -> None:
    """Step 3's first two tiers on row ``i``: inputs last, then the highest priority (``out.cand``)."""
    S = rows.req.shape[0]
    best = LOW
    for j in range(S):
        c = out.enabled[j, i] and (not nonin or not prog.is_input[j])
        out.cand[j, i] = c
        if c and prog.use_prio and rows.prio[j, i] > best:
            best = rows.prio[j, i]
    if prog.use_prio:
        for j in range(S):
            if out.cand[j, i] and rows.prio[j, i] != best:
                out.cand[j, i] = False


@njit(cache=True, nogil=True, inline="always")
def _draw(draws: Draws, i: int) -> float:
    u = draws.buf[i, draws.pos[i]]
    draws.pos[i] += 1
    return u


@njit(cache=True, nogil=True, inline="always")
def _dnn_decides(prog: SyncProgram, rows: SyncRows, out: SyncOut, draws: Draws, i: int) -> bool:
    """Step 3's DNN tier and step 4 on row ``i``: the first DNN with a candidate output chooses (its
    choice in ``out.chosen``, its unconstrained one in ``out.raw``); False when none has one."""
    for d in range(prog.dnn_kind.shape[0]):
        p0, p1 = prog.dnn_ptr[d], prog.dnn_ptr[d + 1]
        Dm = out.dnn_cand[p0:p1]
        Sc = rows.scores[p0:p1]
        K = p1 - p0
        anyd = False
        for k in range(K):
            Dm[k, i] = out.cand[prog.dnn_slots[p0 + k], i]
            anyd = anyd or Dm[k, i]
        if not anyd:
            continue
        kind = prog.dnn_kind[d]
        if kind == 1:                            # sample: one draw, renormalized when some are blocked
            u = _draw(draws, i)
            kr = _sample_col(u, Sc, Dm, False, False, i)
            k = kr if _count(Dm, i) == K else _sample_col(u, Sc, Dm, True, True, i)
        elif kind == 2:                          # argmax: the first best, among the enabled and overall
            k, bv = 0, Sc[0, i] if Dm[0, i] else -np.inf
            kr, br = 0, Sc[0, i]
            for j in range(1, K):
                v = Sc[j, i] if Dm[j, i] else -np.inf
                if v > bv:
                    k, bv = j, v
                if Sc[j, i] > br:
                    kr, br = j, Sc[j, i]
        else:                                    # a regression DNN's candidates: uniform
            many = _count(Dm, i) > 1
            k = _kth(Dm, i, _draw(draws, i) if many else 0.0, many)
            kr = k if K > 1 else 0
        out.deciding[i] = d
        out.chosen[i] = prog.dnn_slots[p0 + k]
        out.raw[i] = prog.dnn_slots[p0 + kr]
        return True
    return False


@njit(cache=True, nogil=True)
def select(prog: SyncProgram, rows: SyncRows, out: SyncOut, draws: Draws) -> bool:
    """One sync's event selection on every row of ``rows.part`` (the module docstring's steps 1-4).
    False, touching nothing, if a row's uniforms are used up (refill them and call again)."""
    S, n = rows.req.shape
    block = draws.buf.shape[1]
    for i in range(n):
        if rows.part[i] and draws.pos[i] >= block:
            return False
    for c in range(4):
        out.counts[c] = 0
    for i in range(n):
        out.live[i] = False
        out.outcome[i] = _LIVE
        out.chosen[i], out.raw[i], out.deciding[i] = 0, -1, -1
        state, nonin = _row_outcome(prog, rows, out, i)
        if not rows.part[i]:
            continue
        out.outcome[i] = state
        out.counts[state] += 1
        if state != _LIVE:
            continue
        out.live[i] = True
        _tiers(prog, rows, out, i, nonin)
        if _dnn_decides(prog, rows, out, draws, i):
            continue
        many = _count(out.cand, i) > 1
        out.chosen[i] = _kth(out.cand, i, _draw(draws, i) if many else 0.0, many)
    return True
