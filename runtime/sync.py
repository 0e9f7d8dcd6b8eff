"""One synchronization's event selection, slot by slot: the rules both engines follow, compiled once.

The rules (docs/architecture.md, "One synchronization"; docs/reference.md §2, §4-§8), in order:

1. **Enabled events**: ``E = requested & ~blocked`` per slot.  Slots that may carry the same
   concrete event are one candidate (the lower slot keeps it, with the higher priority): the batched
   engine merges them before the call (the merged-away slot passed as blocked), the scalar engine
   collects events by key.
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
:class:`SyncOut`) and the stream (:class:`Draws`).  They cross into compiled code as their fields
(:func:`select` spreads them): passed whole, numba types a NamedTuple argument on every call and
counts a reference each time a compiled loop reads an array out of one, 60-94 µs a sync at 64 rows
and 8 slots, against 11 µs for the fields and 7-9 µs for the 21 arguments of the kernel this one
replaced (same loaded machine, 2026-12-17); in ``bench.runtime_bench``'s Turtlebot steps the
difference is within the noise (0.64 against 0.63 ms a step of 64 episodes).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from .kernels import LOW, _kth, _sample_col, njit
from .outcome import Outcome, state_outcome

__all__ = ["DnnKind", "Draws", "SyncOut", "SyncProgram", "SyncRows", "select"]

_LIVE, _TERMINAL, _DEADLOCK, _STALL = (int(Outcome.LIVE), int(Outcome.TERMINAL), int(Outcome.DEADLOCK),
                                      int(Outcome.STALL))


_state_outcome = njit(cache=True, nogil=True, inline="always")(state_outcome)   # the scalar engine's rule, compiled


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


class SyncOut(NamedTuple):
    """What the kernel writes (every array is overwritten on every row)."""

    enabled: np.ndarray
    """(slots, rows) bool: requested and not blocked."""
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
def _tiers(E: np.ndarray, is_input: np.ndarray, use_prio: bool, prio: np.ndarray, cand: np.ndarray, i: int,
           nonin: bool) -> None:
    """Step 3's first two tiers on row ``i``: inputs last, then the highest priority (``cand``)."""
    S = E.shape[0]
    best = LOW
    for j in range(S):
        c = E[j, i] and (not nonin or not is_input[j])
        cand[j, i] = c
        if c and use_prio and prio[j, i] > best:
            best = prio[j, i]
    if use_prio:
        for j in range(S):
            if cand[j, i] and prio[j, i] != best:
                cand[j, i] = False


@njit(cache=True, nogil=True, inline="always")
def _draw(buf: np.ndarray, pos: np.ndarray, i: int) -> float:
    u = buf[i, pos[i]]
    pos[i] += 1
    return u


@njit(cache=True, nogil=True, inline="always")
def _dnn_decides(dnn_slots: np.ndarray, dnn_ptr: np.ndarray, dnn_kind: np.ndarray, scores: np.ndarray,
                 cand: np.ndarray, dnn_cand: np.ndarray, buf: np.ndarray, pos: np.ndarray, i: int
                 ) -> tuple[int, int, int]:
    """Step 3's DNN tier and step 4 on row ``i``: the first DNN with a candidate output chooses;
    (the DNN, its choice, its unconstrained choice), (-1, 0, -1) when none has a candidate."""
    for d in range(dnn_kind.shape[0]):
        p0, p1 = dnn_ptr[d], dnn_ptr[d + 1]
        Dm = dnn_cand[p0:p1]
        Sc = scores[p0:p1]
        K = p1 - p0
        anyd = False
        for k in range(K):
            Dm[k, i] = cand[dnn_slots[p0 + k], i]
            anyd = anyd or Dm[k, i]
        if not anyd:
            continue
        kind = dnn_kind[d]
        if kind == 1:                            # sample: one draw, renormalized when some are blocked
            u = _draw(buf, pos, i)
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
            k = _kth(Dm, i, _draw(buf, pos, i) if many else 0.0, many)
            kr = k if K > 1 else 0
        return d, dnn_slots[p0 + k], dnn_slots[p0 + kr]
    return -1, 0, -1


def select(prog: SyncProgram, rows: SyncRows, out: SyncOut, draws: Draws) -> bool:
    """One sync's event selection on every row of ``rows.part`` (the module docstring's steps 1-4).
    False, touching nothing, if a row's uniforms are used up (refill them and call again).

    The records cross into compiled code as their fields: inside, numba would count a reference
    each time a loop reads an array out of a record (60 µs a sync at 64 rows, against 2 µs)."""
    return _select(*prog, *rows, *out, *draws)


@njit(cache=True, nogil=True)
def _select(is_input: np.ndarray, use_prio: bool, dnn_slots: np.ndarray, dnn_ptr: np.ndarray,
            dnn_kind: np.ndarray, env_auto: int, env_sense: int, part: np.ndarray, req: np.ndarray,
            blocked: np.ndarray, prio: np.ndarray, scores: np.ndarray, states: np.ndarray, E: np.ndarray, cand: np.ndarray, dnn_cand: np.ndarray, live: np.ndarray, outcome: np.ndarray,
            chosen: np.ndarray, raw: np.ndarray, deciding: np.ndarray, counts: np.ndarray, buf: np.ndarray,
            pos: np.ndarray) -> bool:
    """:func:`select`, the records' fields in their order."""
    n = req.shape[1]
    block = buf.shape[1]
    for i in range(n):
        if part[i] and pos[i] >= block:
            return False
    for c in range(4):
        counts[c] = 0
    for i in range(n):
        live[i] = False
        outcome[i] = _LIVE
        chosen[i], raw[i], deciding[i] = 0, -1, -1
        requested = enabled = nonin = False
        for j in range(req.shape[0]):
            e = req[j, i] and not blocked[j, i]
            E[j, i] = e
            requested = requested or req[j, i]
            enabled = enabled or e
            nonin = nonin or (e and not is_input[j])
        state = _state_outcome(requested, enabled, env_auto >= 0 and states[env_auto, i] != env_sense).value
        if not part[i]:
            continue
        outcome[i] = state
        counts[state] += 1
        if state != _LIVE:
            continue
        live[i] = True
        _tiers(E, is_input, use_prio, prio, cand, i, nonin)
        if dnn_kind.shape[0]:
            d, k, kr = _dnn_decides(dnn_slots, dnn_ptr, dnn_kind, scores, cand, dnn_cand, buf, pos, i)
            if d >= 0:
                deciding[i], chosen[i], raw[i] = d, k, kr
                continue
        many = _count(cand, i) > 1
        chosen[i] = _kth(cand, i, _draw(buf, pos, i) if many else 0.0, many)
    return True
