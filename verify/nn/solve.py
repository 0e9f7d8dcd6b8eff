"""Decide "is there an input in this class where the outputs satisfy this condition?" for an MLP.

The route (what the issue's prototype measured as fast): sample the class for a quick witness; then
branch and bound on the inputs over CROWN-style bounds (bounds.py): a box where some atom is false
everywhere is pruned, a box where every atom is true everywhere yields its inner point as a witness,
and a box whose bounds leave few unstable ReLUs (``leaf_unstable``) goes to the exact MILP leaf
(milp.py).  Everything else is split in two along the input with the largest width x sensitivity.
Answers:

* ``sat``: with a concrete input, rounded to float32 (what the runtime feeds torch), inside the class
  (strict constraints strictly), the condition holding on the outputs of **the real torch model**
  (``Mlp.torch_outputs``).  A witness whose float64 and torch outputs differ by more than
  ``REPLAY_TOL`` raises :class:`WitnessMismatch` (the extraction would be wrong: a bug).
* ``unsat``: every box pruned by sound bounds or an infeasible (outer) MILP.  Exact for ReLU nets up
  to floating point: bounds and MILP reason about the float64 network of the float32 weights with
  HiGHS's tolerances (1e-6 feasibility); decisions closer to a boundary than that can go either way.
* ``unknown``: the budget (seconds, boxes) ran out, or a box became too small to split with the
  question still open (tanh nets, where no exact leaf exists; a witness only at a strict boundary).

Leaf solver choice, measured here (shared 2-core CPU, agent-10, 9 -> 32 -> 32 -> 3 ReLU + softmax):

* On leaf-sized boxes (4-24 unstable ReLUs after CROWN), argmax queries
  (``python -m bench.nn_bench --leaves 10``, 12 queries): HiGHS (milp.py) median 21 ms, mean 25,
  max 85; Marabou 2.0.0 (``maraboupy``, same bounds) median 14 ms, mean 15, max 31.  Same verdicts,
  except 2 of 12 where Marabou's "sat" point did not reproduce on the torch model (it stops on the
  decision boundary; the MILP maximises a margin, so its points survive float32 rounding).
* So HiGHS: within 1.5x of Marabou on a leaf, its witnesses replay, softmax thresholds go in as
  tangent/secant rows with cuts added between solves of one model (Marabou's input query has no
  objective and no such incremental rows), and ``highspy`` is one small wheel with a stable API.
  The leaf is used only at <= 8 unstable ReLUs (``leaf_unstable``): on the hardest score query,
  8679 boxes took 4.5 s at 8 and 7.7 s at 0, and ran out of a 30 s budget at 24 (leaves too dear).
* The whole route, guarded.bp's 30 input classes x 11 conditions (3 argmax, 8 score combinations
  at ``THRESHOLD = 0.2``; ``python -m bench.nn_bench --timeout 10``): agent-10, 330 queries in
  19-24 s, 180 sat, 150 unsat, none unknown; agent-00 in 2.2 s, none unknown; agent-19 (the weakest)
  with 5 s per query 272 s, 207 sat, 87 unsat, 36 unknown.  The 4 slowest unsat ones of agent-10 took
  0.8-1.9 s each (5.0 s together); the naive route (one MILP in HiGHS on each whole class with
  interval big-M, 30 s per part) decided none of them and spent 259 s: at least 52x.  Sat queries
  are found by sampling or at a box's bound-guided vertex in 1-14 ms, where the naive MILP takes 1-9 s.
* Implied score bounds (``simplex_implied``) matter most: ``y0 >= .2, y1 < .2, y2 < .2`` implies
  ``y0 >= .6``, which bounds refute alone: one such query went from 18,147 boxes (5.3 s) to 633.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from bpc.compiler.errors import BpcError

from .bounds import LayerBounds, back_batch, concretize_batch, crown_batch, interval_bounds
from .milp import ExpAtom, LinAtom, lp_point, solve_leaf
from .network import Mlp
from .query import Condition, Order, Region, Threshold

Verdict = Literal["sat", "unsat", "unknown"]
REPLAY_TOL = 1e-3          # float64 vs torch outputs at a witness: more than this is a bug
MIN_WIDTH = 1e-7           # a box narrower than this in every input is not split further


class WitnessMismatch(BpcError):
    """The float64 network and the torch model disagree at a witness (an extraction bug: exit 70)."""


@dataclass(frozen=True)
class Budget:
    """Per query: wall seconds, boxes examined, seconds per MILP leaf."""

    seconds: float = 30.0
    boxes: int = 500_000
    leaf_seconds: float = 5.0


@dataclass(frozen=True)
class Answer:
    """One query's verdict, with its witness (sat) and what it cost.

    ``outputs`` are the torch model's outputs at ``witness``.  ``exact``: whether the route is
    complete for this network (ReLU: a larger budget decides an ``unknown``; tanh: only sound bounds,
    so an ``unknown`` may stay one and a verdict resting on it is "possibly spurious").  ``sat`` and
    ``unsat`` are definite either way."""

    verdict: Verdict
    witness: tuple[float, ...] | None = None
    outputs: tuple[float, ...] | None = None
    boxes: int = 0
    leaves: int = 0
    seconds: float = 0.0
    reason: str = ""
    exact: bool = True

    def to_json(self) -> dict[str, object]:
        return {"verdict": self.verdict, "witness": list(self.witness) if self.witness else None,
                "outputs": list(self.outputs) if self.outputs else None, "boxes": self.boxes,
                "leaves": self.leaves, "seconds": round(self.seconds, 6), "reason": self.reason,
                "exact": self.exact}

    @staticmethod
    def from_json(d: dict[str, Any]) -> Answer:
        w, o, v = d.get("witness"), d.get("outputs"), str(d["verdict"])
        if v not in ("sat", "unsat", "unknown"):
            raise ValueError(f"verdict {v!r}")
        return Answer(v, tuple(float(x) for x in w) if isinstance(w, list) else None,  # type: ignore[arg-type]
                      tuple(float(x) for x in o) if isinstance(o, list) else None, int(d.get("boxes", 0)),
                      int(d.get("leaves", 0)), float(d.get("seconds", 0.0)), str(d.get("reason", "")),
                      bool(d.get("exact", True)))


@dataclass(frozen=True)
class _Compiled:
    """The condition as linear forms of the logits: ``rows`` (R, n_out) whose values the atoms test."""

    rows: np.ndarray
    atoms: tuple[tuple[str, tuple[int, ...], str, float], ...]   # (lin|exp|const, row ids, op, rhs)


def compile_condition(net: Mlp, cond: Condition) -> _Compiled:
    """Each atom over the outputs as a test on linear functions of the logits (query.py's module
    docstring; softmax thresholds as sums of exponentials of logit differences)."""
    n = net.n_out
    rows: list[np.ndarray] = []
    atoms: list[tuple[str, tuple[int, ...], str, float]] = []

    def row(v: np.ndarray) -> int:
        rows.append(v)
        return len(rows) - 1

    for a in cond.atoms:
        if isinstance(a, Order):
            v = np.zeros(n)
            v[a.i] += 1.0
            v[a.j] -= 1.0
            atoms.append(("lin", (row(v),), a.op, 0.0))
            continue
        k, op, t = a.k, a.op, float(a.t)
        if net.output == "linear" or (net.output == "tanh" and -1 < t < 1):
            v = np.zeros(n)
            v[k] = 1.0
            atoms.append(("lin", (row(v),), op, t if net.output == "linear" else math.atanh(t)))
        elif net.output == "tanh":            # tanh(z) lies in (-1, 1)
            atoms.append(("const", (), op, float(_const_truth(op, t, -1.0, 1.0))))
        elif n == 1 or t <= 0 or t >= 1:      # a softmax score lies in (0, 1), a single one is 1
            lo_y, hi_y = (1.0, 1.0) if n == 1 else (0.0, 1.0)
            atoms.append(("const", (), op, float(_const_truth(op, t, lo_y, hi_y, closed=n == 1))))
        else:
            ids = []
            for j in range(n):
                if j != k:
                    v = np.zeros(n)
                    v[j] += 1.0
                    v[k] -= 1.0
                    ids.append(row(v))
            flip = {">=": "<=", ">": "<", "<": ">", "<=": ">="}[op]   # y_k >= t <=> sum exp(d) <= 1/t - 1
            atoms.append(("exp", tuple(ids), flip, 1.0 / t - 1.0))
    return _Compiled(np.array(rows).reshape(len(rows), n), tuple(atoms))


def _const_truth(op: str, t: float, lo: float, hi: float, closed: bool = False) -> bool:
    """Whether ``y op t`` holds for every ``y`` in ``(lo, hi)`` (``[lo, hi]`` when ``closed``); the
    caller calls it only where it holds for all or for none."""
    y = lo if closed else (lo if t >= hi else hi)
    return bool({"<": y < t, "<=": y <= t, ">": y > t, ">=": y >= t}[op])


def _attack_points(comp: _Compiled, states: np.ndarray, al: np.ndarray, ah: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per box, the vertex the linear bounds say pushes every open atom towards holding, and the
    point halfway to it from the centre (why: a witness of a rare output lies near a corner the
    bounds point at, where the centre and random samples miss it; two batched evaluations)."""
    direction = np.zeros_like(lo)
    for i, (kind, ids, op, _) in enumerate(comp.atoms):
        if kind == "const":
            continue
        high = op in (">", ">=")          # lin: the row up; exp: the sum (so the rows) up
        grad = ah[:, list(ids), :].sum(axis=1) if high else -al[:, list(ids), :].sum(axis=1)
        scale = np.abs(grad).sum(axis=1, keepdims=True)
        direction += (states[:, i] == 0)[:, None] * grad / np.where(scale > 0, scale, 1.0)
    vertex = np.where(direction > 0, hi, np.where(direction < 0, lo, centers))
    return vertex, 0.5 * (vertex + centers)


def _status_v(op: str, lo: np.ndarray, hi: np.ndarray, rhs: float) -> np.ndarray:
    """Per box: +1 when ``v op rhs`` for every ``v`` in ``[lo, hi]``, -1 for none, 0 open."""
    if op == ">":
        yes, no = lo > rhs, hi <= rhs
    elif op == ">=":
        yes, no = lo >= rhs, hi < rhs
    elif op == "<":
        yes, no = hi < rhs, lo >= rhs
    else:
        yes, no = hi <= rhs, lo > rhs
    return np.where(yes, 1, np.where(no, -1, 0)).astype(np.int8)


@dataclass
class Solver:
    """Decides queries on one network (``leaf_unstable``: at most this many unstable ReLUs send a box
    to the MILP leaf; ``samples``: random points tried first; ``batch``: boxes bounded per numpy call).
    Stateless between queries, so one solver serves every class of a dnn."""

    net: Mlp
    leaf_unstable: int = 8
    samples: int = 256
    seed: int = 0
    batch: int = 128
    on_batch: Callable[[int], None] | None = None     # called with the boxes so far, between batches (progress)

    def decide(self, region: Region, cond: Condition, budget: Budget | None = None) -> Answer:
        budget = budget or Budget()
        t0 = time.monotonic()
        search = cond
        if self.net.output == "softmax" and self.net.n_out > 1:
            implied = simplex_implied(cond, self.net.n_out)
            if implied is None:
                return Answer("unsat", seconds=time.monotonic() - t0, reason="no scores on the simplex satisfy it")
            search = Condition(cond.atoms + implied)
        comp = compile_condition(self.net, search)
        for kind, _, _, rhs in comp.atoms:
            if kind == "const" and not rhs:
                return Answer("unsat", seconds=time.monotonic() - t0, reason="an atom never holds")
        lo0, hi0 = region.lo_array, region.hi_array
        if np.any(lo0 > hi0):
            return Answer("unsat", seconds=time.monotonic() - t0, reason="empty box")
        a_all, b_all = region.a_array, region.b_array
        hit = self._sample(region, cond, lo0, hi0)
        if hit is not None:
            return self._sat(hit, 0, 0, t0, "sampling")
        relu = self.net.activation == "relu"
        net = self.net
        stack_lo: list[np.ndarray] = [lo0]
        stack_hi: list[np.ndarray] = [hi0]
        boxes = leaves = 0
        open_reason = ""
        while stack_lo:
            if time.monotonic() - t0 > budget.seconds:
                return Answer("unknown", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0,
                              reason=f"time budget of {budget.seconds:g} s", exact=relu)
            if boxes >= budget.boxes:
                return Answer("unknown", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0,
                              reason=f"box budget of {budget.boxes}", exact=relu)
            if self.on_batch is not None:
                self.on_batch(boxes)
            take = min(self.batch, len(stack_lo), budget.boxes - boxes)
            lo = np.array(stack_lo[-take:])
            hi = np.array(stack_hi[-take:])
            del stack_lo[-take:], stack_hi[-take:]
            boxes += take
            los, his = crown_batch(net, lo, hi)
            nb = lo.shape[0]
            if comp.rows.shape[0]:
                al, cl, ah, ch = back_batch(net, len(net.weights) - 1, comp.rows, los, his)
                rlo, _ = concretize_batch(al, cl, lo, hi)
                _, rhi = concretize_batch(ah, ch, lo, hi)
            else:
                al = ah = np.zeros((nb, 0, lo.shape[1]))
                rlo = rhi = np.zeros((nb, 0))
            states = np.ones((nb, len(comp.atoms)), dtype=np.int8)
            for i, (kind, ids, op, rhs) in enumerate(comp.atoms):
                if kind == "lin":
                    states[:, i] = _status_v(op, rlo[:, ids[0]], rhi[:, ids[0]], rhs)
                elif kind == "exp":
                    sl = np.exp(np.minimum(rlo[:, list(ids)], 700.0)).sum(axis=1)
                    sh = np.exp(np.minimum(rhi[:, list(ids)], 700.0)).sum(axis=1)
                    states[:, i] = _status_v(op, sl, sh, rhs)
            alive = ~np.any(states == -1, axis=1)
            points = 0.5 * (lo + hi)
            if a_all.shape[0]:
                amin = (np.maximum(a_all, 0) @ lo.T + np.minimum(a_all, 0) @ hi.T).T - b_all
                amax = (np.maximum(a_all, 0) @ hi.T + np.minimum(a_all, 0) @ lo.T).T - b_all
                alive &= ~np.any(amin > 1e-12, axis=1)
            for pts in (points, *_attack_points(comp, states, al, ah, lo, hi, points)):
                cand = alive & cond.holds(net.outputs(pts.astype(np.float32).astype(np.float64)))
                for bi in np.nonzero(cand)[0]:
                    if (w := self._try(pts[bi], region, cond)) is not None:
                        return self._sat(w, boxes, leaves, t0, "branch and bound")
            unstable = sum(((l_ < 0) & (h_ > 0)).sum(axis=1) for l_, h_ in zip(los[:-1], his[:-1], strict=True))
            for bi in np.nonzero(alive)[0]:
                blo, bhi = lo[bi], hi[bi]
                a, b = a_all, b_all
                if a_all.shape[0]:
                    keep = amax[bi] > 0
                    a, b = a_all[keep], b_all[keep]
                    if a.shape[0]:
                        p = lp_point(blo, bhi, a, b)
                        if p is None:
                            continue
                        if (w := self._try(p, region, cond)) is not None:
                            return self._sat(w, boxes, leaves, t0, "branch and bound")
                if np.all(states[bi] == 1) and not a.shape[0]:
                    open_reason = "a witness only at a boundary float32 cannot hit"
                if relu and unstable[bi] <= self.leaf_unstable:
                    leaves += 1
                    atoms: list[LinAtom | ExpAtom] = []
                    erow: list[int] = []
                    for kind, ids, op, rhs in comp.atoms:
                        if kind == "lin":
                            atoms.append(LinAtom(comp.rows[ids[0]], op, rhs))
                        elif kind == "exp":
                            atoms.append(ExpAtom(comp.rows[list(ids)], op, rhs))
                            erow.extend(ids)
                    left = budget.seconds - (time.monotonic() - t0)
                    lb = LayerBounds(tuple(v[bi] for v in los), tuple(v[bi] for v in his))
                    verdict, x = solve_leaf(net, lb, blo, bhi, a, b, atoms, rlo[bi, erow], rhi[bi, erow],
                                            time_limit=max(0.05, min(budget.leaf_seconds, left)))
                    if verdict == "unsat":
                        continue
                    if (w := self._try(x, region, cond)) is not None:
                        return self._sat(w, boxes, leaves, t0, "MILP leaf")
                if np.max(bhi - blo) < MIN_WIDTH:
                    open_reason = open_reason or "a box too small to split"
                    continue
                dim = self._split_dim(blo, bhi, al[bi], ah[bi], comp, list(states[bi]))
                mid = 0.5 * (blo[dim] + bhi[dim])
                left_hi, right_lo = bhi.copy(), blo.copy()
                left_hi[dim] = mid
                right_lo[dim] = mid
                stack_lo.extend((right_lo, blo))
                stack_hi.extend((bhi, left_hi))
        if open_reason:
            return Answer("unknown", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0,
                          reason=open_reason, exact=relu)
        return Answer("unsat", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0,
                      reason="every box pruned")

    def _split_dim(self, lo: np.ndarray, hi: np.ndarray, al: np.ndarray, ah: np.ndarray, comp: _Compiled,
                   states: list[int]) -> int:
        """The input whose width times the open atoms' sensitivity to it is largest."""
        ids = [i for (kind, rows, _, _), s in zip(comp.atoms, states, strict=True) if s == 0 and kind != "const"
               for i in rows]
        width = hi - lo
        if ids:
            score = width * (np.abs(al[ids]).sum(axis=0) + np.abs(ah[ids]).sum(axis=0))
            if np.max(score) > 0:
                return int(np.argmax(score))
        return int(np.argmax(width))

    def _sample(self, region: Region, cond: Condition, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
        if self.samples <= 0:
            return None
        rng = np.random.default_rng(self.seed)
        xs = lo + rng.random((self.samples, lo.shape[0])) * (hi - lo)
        xs = np.vstack([xs, 0.5 * (lo + hi)]).astype(np.float32).astype(np.float64)
        ok = cond.holds(self.net.outputs(xs))
        for x in xs[ok]:
            got = self._try(x, region, cond)
            if got is not None:
                return got
        return None

    def _try(self, x: np.ndarray | None, region: Region, cond: Condition) -> np.ndarray | None:
        """Whether ``x`` (rounded to float32) is a witness: in the region, the condition true on the
        float64 outputs and on the torch model's."""
        if x is None:
            return None
        xr = to_float32_inside(x, region)
        if not region.contains(xr) or not bool(cond.holds(self.net.outputs(xr))[0]):
            return None
        yt = self.net.torch_outputs(xr)
        gap = float(np.max(np.abs(yt - self.net.outputs(xr))))
        if gap > REPLAY_TOL:
            raise WitnessMismatch(f"the torch model and its extracted MLP differ by {gap:g} at {xr.tolist()}")
        return xr if bool(cond.holds(yt)[0]) else None

    def _sat(self, x: np.ndarray, boxes: int, leaves: int, t0: float, how: str) -> Answer:
        xr = np.asarray(x, dtype=np.float64)
        yt = self.net.torch_outputs(xr)[0]
        return Answer("sat", tuple(float(v) for v in xr), tuple(float(v) for v in yt), boxes, leaves,
                      time.monotonic() - t0, how)


    def replay(self, regions: Sequence[Region], cond: Condition, ans: Answer) -> Answer | None:
        """A stored ``sat`` answer re-checked from scratch: its witness must be float32 already, lie in one
        of ``regions`` and satisfy ``cond`` on the torch model's outputs; the answer comes back with the
        torch outputs recomputed, or None (why: a cached witness is data read from a file, so it counts
        only after the same test a fresh one passes)."""
        if ans.verdict != "sat" or ans.witness is None or len(ans.witness) != self.net.n_in:
            return None
        x = np.array(ans.witness, dtype=np.float64)
        if not np.all(np.isfinite(x)) or not np.array_equal(x.astype(np.float32).astype(np.float64), x):
            return None
        for r in regions:
            w = self._try(x, r, cond)
            if w is not None and np.array_equal(w, x):
                yt = self.net.torch_outputs(x)[0]
                return replace(ans, outputs=tuple(float(v) for v in yt))
        return None

    def decide_any(self, regions: Sequence[Region], cond: Condition, budget: Budget | None = None) -> Answer:
        """The query on a union of regions (an input class whose predicates hold a disjunction, e.g.
        ``min(a, b) <= t``): sat as soon as one part is, unsat when every part is; the budget's
        seconds and boxes are shared."""
        budget = budget or Budget()
        t0 = time.monotonic()
        boxes = leaves = 0
        unknown: Answer | None = None
        for r in regions:
            left = Budget(budget.seconds - (time.monotonic() - t0), budget.boxes - boxes, budget.leaf_seconds)
            if left.seconds <= 0 or left.boxes <= 0:
                return Answer("unknown", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0,
                              reason="budget spent on the earlier parts", exact=self.net.activation == "relu")
            got = self.decide(r, cond, left)
            boxes, leaves = boxes + got.boxes, leaves + got.leaves
            if got.verdict == "sat":
                return replace(got, boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0)
            if got.verdict == "unknown":
                unknown = got
        if unknown is not None:
            return replace(unknown, boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0)
        return Answer("unsat", boxes=boxes, leaves=leaves, seconds=time.monotonic() - t0, reason="every part unsat")

    def naive(self, region: Region, cond: Condition, seconds: float) -> Answer:
        """The baseline the issue measured: one MILP on the whole region with interval bounds as
        big-M, no splitting (bench/nn_bench.py compares it with :meth:`decide`)."""
        t0 = time.monotonic()
        comp = compile_condition(self.net, cond)
        lo, hi = region.lo_array, region.hi_array
        ib = interval_bounds(self.net, lo, hi)
        atoms: list[LinAtom | ExpAtom] = []
        erow: list[int] = []
        for kind, ids, op, rhs in comp.atoms:
            if kind == "const" and not rhs:
                return Answer("unsat", seconds=time.monotonic() - t0, reason="an atom never holds")
            if kind == "lin":
                atoms.append(LinAtom(comp.rows[ids[0]], op, rhs))
            elif kind == "exp":
                atoms.append(ExpAtom(comp.rows[list(ids)], op, rhs))
                erow.extend(ids)
        zl, zh = ib.lo[-1], ib.hi[-1]
        rows = comp.rows
        rlo = np.maximum(rows, 0) @ zl + np.minimum(rows, 0) @ zh
        rhi = np.maximum(rows, 0) @ zh + np.minimum(rows, 0) @ zl
        verdict, x = solve_leaf(self.net, ib, lo, hi, region.a_array, region.b_array, atoms, rlo[erow], rhi[erow],
                                time_limit=seconds)
        if verdict == "unsat":
            return Answer("unsat", leaves=1, seconds=time.monotonic() - t0, reason="MILP infeasible")
        if (w := self._try(x, region, cond)) is not None:
            return self._sat(w, 0, 1, t0, "MILP")
        return Answer("unknown", leaves=1, seconds=time.monotonic() - t0,
                      reason="MILP time limit" if verdict == "unknown" else "candidate not a witness")


def _simplex_rows(cond: Condition, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The closure of ``cond`` as ``rows @ y <= rhs`` over the scores."""
    rows: list[np.ndarray] = []
    rhs: list[float] = []
    for a in cond.atoms:
        v = np.zeros(n)
        if isinstance(a, Order):
            v[a.i] += 1.0
            v[a.j] -= 1.0
            t = 0.0
        else:
            v[a.k] = 1.0
            t = float(a.t)
        if a.op in (">", ">="):
            v, t = -v, -t
        rows.append(v)
        rhs.append(t)
    return np.array(rows).reshape(len(rows), n), np.array(rhs)


def simplex_feasible(cond: Condition, n: int) -> bool:
    """Whether some scores ``y >= 0, sum y = 1`` satisfy the closure of ``cond`` (an LP): score
    combinations no softmax can give (every score below 1/n) are unsat without looking at the net."""
    return simplex_implied(cond, n) is not None


@lru_cache(maxsize=4096)
def simplex_implied(cond: Condition, n: int) -> tuple[Threshold, ...] | None:
    """None when no scores on the simplex satisfy the closure of ``cond``; else the bounds on each
    score it implies there, as thresholds (``y_0 >= 0.2, y_1 < 0.2, y_2 < 0.2`` implies ``y_0 >= 0.6``).

    Why: the branch and bound refutes atoms one at a time, and such a conjunction is often false only
    jointly; the implied bound is one atom that the linear bounds refute alone.  Implied by the
    closure, so adding them changes no answer (witnesses are still checked against ``cond``)."""
    from scipy.optimize import linprog

    rows, rhs = _simplex_rows(cond, n)
    if not rows.shape[0]:
        return ()
    out: list[Threshold] = []
    for k in range(n):
        for sign in (1.0, -1.0):
            cost = np.zeros(n)
            cost[k] = sign
            res = linprog(cost, A_ub=rows, b_ub=rhs + 1e-12, A_eq=np.ones((1, n)), b_eq=[1.0],
                          bounds=[(0.0, 1.0)] * n, method="highs")
            if res.status == 2:
                return None
            if res.status != 0:
                continue
            v = float(res.x[k])
            if sign > 0 and v > 1e-9:
                out.append(Threshold(k, ">=", v - 1e-9))
            elif sign < 0 and v < 1 - 1e-9:
                out.append(Threshold(k, "<=", v + 1e-9))
    return tuple(out)


def to_float32_inside(x: np.ndarray, region: Region | None) -> np.ndarray:
    """``x`` rounded to float32 (what the runtime feeds torch), stepped one float32 ulp back inside
    the region's box where the rounding left it (a bound like 0.22 is no float32)."""
    xr = np.asarray(x, dtype=np.float32)
    if region is not None:
        lo, hi = region.lo_array, region.hi_array
        xr = np.where(xr.astype(np.float64) > hi, np.nextafter(xr, np.float32(-np.inf)), xr)
        xr = np.where(xr.astype(np.float64) < lo, np.nextafter(xr, np.float32(np.inf)), xr)
    return np.asarray(xr, dtype=np.float32).astype(np.float64)


def decide(net: Mlp, region: Region, cond: Condition, budget: Budget | None = None) -> Answer:
    """One query with the default solver settings."""
    return Solver(net).decide(region, cond, budget)
