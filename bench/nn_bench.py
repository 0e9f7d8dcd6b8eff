"""``python -m bench.nn_bench [--agent models/turtlebot/agent-10.pt]``: DNN-aware queries for one
Turtlebot agent, bpc's route (verify/nn/solve.py: sampling, branch and bound over CROWN bounds, MILP
leaves) side by side with the naive one (one MILP in HiGHS on the whole class with interval bounds
as big-M; Marabou 2.0 the same way when ``maraboupy`` is importable), each with a timeout.

The queries are those of rules/turtlebot/guarded.bp: every input class (a cube of its five
predicates over the lidar and heading, as a union of boxes) x every output condition the checker
asks (``argmax = a`` for each action, and each combination of ``score_a < 0.2`` / ``>= 0.2``).
Hard queries: the unsat ones the route needed more than ``--hard-boxes`` boxes for (a sat one is
found by sampling in milliseconds either way); the slowest ``--naive N`` go to the naive solvers
(``--naive-timeout S`` each, per part of the class).  Then the first ``--naive`` argmax queries,
where both naive solvers are exact (a softmax threshold is not linear: the naive MILP has only its
outer bounds, Marabou no encoding of it here).  A naive answer
that disagrees with a decided one is printed as a mismatch.  ``make bench`` runs it with 10 s per query
and 3 hard queries for the naive route (20 s each).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

from bpc.verify.nn.network import Mlp, load_mlp
from bpc.verify.nn.query import Condition, Order, Region, Threshold, argmax, conj
from bpc.verify.nn.solve import Answer, Budget, Solver

ACTIONS = ("Forward", "Left", "Right")
FRONT, CLEAR_CENTER, CLEAR_SIDE, ALIGNED, THRESHOLD = 0.22, 0.35, 0.30, 0.1, 0.2
LO = [0.0] * 9
HI = [1.0] * 8 + [2.0]


def _boxes(pred: int, positive: bool) -> list[dict[int, tuple[float, float]]]:
    """One predicate of guarded.bp (or its negation) as a union of boxes: input -> (lo, hi).
    Strict bounds are read as closed (the closure; solve.py checks witnesses strictly)."""
    if pred == 0:       # min(lidar[2], lidar[3], lidar[4]) <= FRONT
        return [{i: (0.0, FRONT)} for i in (2, 3, 4)] if positive else [{2: (FRONT, 1.0), 3: (FRONT, 1.0), 4: (FRONT, 1.0)}]
    if pred in (1, 2, 3):   # lidar[3] > CLEAR_CENTER, lidar[2] > CLEAR_SIDE, lidar[4] > CLEAR_SIDE
        i, t = {1: (3, CLEAR_CENTER), 2: (2, CLEAR_SIDE), 3: (4, CLEAR_SIDE)}[pred]
        return [{i: (t, 1.0)}] if positive else [{i: (0.0, t)}]
    # abs(heading - 0.5) < ALIGNED
    return [{7: (0.5 - ALIGNED, 0.5 + ALIGNED)}] if positive else [{7: (0.0, 0.5 - ALIGNED)}, {7: (0.5 + ALIGNED, 1.0)}]


def classes() -> list[tuple[str, list[Region]]]:
    """The feasible cubes of guarded.bp's predicates, each as a list of boxes (empty ones dropped)."""
    names = ("front<=.22", "l3>.35", "l2>.30", "l4>.30", "aligned")
    out = []
    for signs in itertools.product((True, False), repeat=5):
        parts = []
        for choice in itertools.product(*[_boxes(p, s) for p, s in enumerate(signs)]):
            lo, hi = list(LO), list(HI)
            for piece in choice:
                for i, (a, b) in piece.items():
                    lo[i], hi[i] = max(lo[i], a), min(hi[i], b)
            if all(a < b for a, b in zip(lo, hi, strict=True)):
                parts.append(Region.box(lo, hi))
        if parts:
            out.append((" ".join(n if s else "!" + n for n, s in zip(names, signs, strict=True)), parts))
    return out


def conditions() -> list[tuple[str, Condition]]:
    out = [(f"argmax={a}", argmax(k, 3)) for k, a in enumerate(ACTIONS)]
    for signs in itertools.product((True, False), repeat=3):
        atoms = [Threshold(k, "<" if s else ">=", THRESHOLD) for k, s in enumerate(signs)]
        out.append(("scores " + ",".join("<" if s else ">=" for s in signs), conj(*atoms)))
    return out


def marabou_decide(net: Mlp, region: Region, cond: Condition, seconds: float) -> Answer:
    """The naive route in Marabou: the whole region, ReLU constraints, argmax/order atoms as linear
    (in)equations over the logits; score thresholds are not linear (reported unknown)."""
    from maraboupy import Marabou, MarabouCore

    t0 = time.monotonic()
    if any(isinstance(a, Threshold) for a in cond.atoms) or region.a:
        return Answer("unknown", seconds=0.0, reason="not encoded (softmax threshold / constraints)")
    q = MarabouCore.InputQuery()
    count = 0

    def var(lo: float, hi: float) -> int:
        nonlocal count
        q.setNumberOfVariables(count + 1)
        q.setLowerBound(count, lo)
        q.setUpperBound(count, hi)
        count += 1
        return count - 1

    from bpc.verify.nn.bounds import interval_bounds

    ib = interval_bounds(net, region.lo_array, region.hi_array)
    prev = [var(a, b) for a, b in zip(region.lo, region.hi, strict=True)]
    for layer, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        cur = []
        for j in range(w.shape[0]):
            z = var(float(ib.lo[layer][j]) - 1e-6, float(ib.hi[layer][j]) + 1e-6)
            eq = MarabouCore.Equation()
            for i, v in enumerate(w[j]):
                eq.addAddend(float(v), prev[i])
            eq.addAddend(-1.0, z)
            eq.setScalar(-float(b[j]))
            q.addEquation(eq)
            if layer < len(net.weights) - 1:
                f = var(0.0, max(0.0, float(ib.hi[layer][j])) + 1e-6)
                MarabouCore.addReluConstraint(q, z, f)
                cur.append(f)
            else:
                cur.append(z)
        prev = cur
    for a in cond.atoms:
        assert isinstance(a, Order)
        eq = MarabouCore.Equation(MarabouCore.Equation.GE if a.op in (">", ">=") else MarabouCore.Equation.LE)
        eq.addAddend(1.0, prev[a.i])
        eq.addAddend(-1.0, prev[a.j])
        eq.setScalar(0.0)
        q.addEquation(eq)
    opts = Marabou.createOptions(timeoutInSeconds=max(1, int(seconds)), verbosity=0)
    code, vals, _ = MarabouCore.solve(q, opts, "")
    took = time.monotonic() - t0
    if code == "unsat":
        return Answer("unsat", seconds=took, reason="Marabou")
    if code == "sat":
        x = np.array([vals[i] for i in range(net.n_in)])
        y = net.torch_outputs(x.astype(np.float32).astype(np.float64))
        ok = bool(cond.holds(y)[0])
        return Answer("sat" if ok else "unknown", tuple(x), seconds=took,
                      reason="Marabou" if ok else "Marabou's point does not reproduce in torch")
    return Answer("unknown", seconds=took, reason=f"Marabou: {code}")


def leaf_comparison(net: Mlp, n: int, seconds: float) -> None:
    """The leaf solver choice: HiGHS (milp.py, CROWN bounds as big-M) vs Marabou on ``n`` random
    leaf-sized boxes (4 to 24 unstable ReLUs after CROWN), every argmax query on each."""
    from bpc.verify.nn.bounds import crown
    from bpc.verify.nn.milp import ExpAtom, LinAtom, solve_leaf
    from bpc.verify.nn.solve import compile_condition

    rng = np.random.default_rng(2)
    times: dict[str, list[float]] = {"HiGHS": [], "Marabou": []}
    agree = done = 0
    while done < n:
        w = rng.uniform(0.05, 0.3)
        c = rng.uniform(0, 1, 9) * np.array(HI)
        lo, hi = np.clip(c - w / 2, 0, None), np.minimum(c + w / 2, HI)
        lb = crown(net, lo, hi)
        if not 4 <= lb.unstable <= 24:
            continue
        for k in range(3):
            cond = argmax(k, 3)
            comp = compile_condition(net, cond)
            atoms: list[LinAtom | ExpAtom] = [LinAtom(comp.rows[i[0]], op, r) for _, i, op, r in comp.atoms]
            t0 = time.monotonic()
            v, _ = solve_leaf(net, lb, lo, hi, np.zeros((0, 9)), np.zeros(0), atoms, np.zeros(0), np.zeros(0),
                              time_limit=seconds)
            times["HiGHS"].append(time.monotonic() - t0)
            t0 = time.monotonic()
            m = marabou_decide(net, Region.box(lo, hi), cond, seconds)
            times["Marabou"].append(time.monotonic() - t0)
            hv = {"unsat": "unsat", "candidate": "sat"}.get(v, "unknown")
            agree += hv == m.verdict
            done += 1
            print(f"unstable={lb.unstable:2d} argmax={ACTIONS[k]:7} HiGHS {hv:7} {times['HiGHS'][-1]:.3f}s   "
                  f"Marabou {m.verdict:7} {times['Marabou'][-1]:.3f}s")
    for name, v in times.items():
        print(f"{name}: median {np.median(v):.3f} s, mean {np.mean(v):.3f} s, max {np.max(v):.3f} s")
    print(f"same verdict on {agree} of {done} (Marabou 'unknown': its point did not reproduce in torch)")


def _compare(net: Mlp, solver: Solver, rows: list[tuple[str, str, list[Region], Condition, Answer]], seconds: float,
             marabou: bool) -> None:
    """Our answers next to the naive route's on the same queries, with the total ratio."""
    head = f"{'class':42} {'condition':22} {'ours':>16} {'HiGHS whole':>20}" + (f" {'Marabou whole':>22}" if marabou else "")
    print(head)
    ours_t = naive_t = 0.0
    decided = 0
    for cname, qname, parts, cond, ans in rows:
        t0 = time.monotonic()
        naive = [solver.naive(p, cond, seconds) for p in parts]
        nt = time.monotonic() - t0
        nv = "sat" if any(n.verdict == "sat" for n in naive) else (
            "unsat" if all(n.verdict == "unsat" for n in naive) else "unknown")
        line = f"{cname:42} {qname:22} {ans.verdict:>7} {ans.seconds:7.2f}s {nv:>9} {nt:9.2f}s"
        if marabou:
            t1 = time.monotonic()
            mb = [marabou_decide(net, p, cond, seconds) for p in parts]
            mt = time.monotonic() - t1
            mv = "sat" if any(m.verdict == "sat" for m in mb) else (
                "unsat" if all(m.verdict == "unsat" for m in mb) else
                "n/a" if any(m.reason.startswith("not encoded") for m in mb) else "unknown")
            line += f" {mv:>11} {mt:9.2f}s"
        if nv != "unknown" and ans.verdict != "unknown" and nv != ans.verdict:
            line += "  MISMATCH"
        print(line)
        ours_t += ans.seconds
        naive_t += nt
        decided += nv != "unknown"
    if ours_t > 0:
        print(f"on these {len(rows)} queries: ours {ours_t:.2f} s, naive HiGHS {naive_t:.2f} s as spent, deciding "
              f"{decided} of {len(rows)} (an undecided one counts its time spent, so the ratio is a lower bound "
              f"when it is not all): {naive_t / ours_t:.0f}x")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agent", default=str(Path(__file__).resolve().parent.parent / "models/turtlebot/agent-10.pt"))
    ap.add_argument("--timeout", type=float, default=30.0, help="our route, per query (s)")
    ap.add_argument("--naive", type=int, default=6, help="how many hard queries to give the naive solvers")
    ap.add_argument("--naive-timeout", type=float, default=20.0, help="per naive query (s)")
    ap.add_argument("--hard-boxes", type=int, default=200)
    ap.add_argument("--no-marabou", action="store_true")
    ap.add_argument("--leaves", type=int, default=0, help="only compare the leaf solvers on N boxes x 3 queries")
    args = ap.parse_args(argv)
    net = load_mlp(args.agent)
    if args.leaves:
        leaf_comparison(net, args.leaves, args.naive_timeout)
        return 0
    solver = Solver(net)
    cls, conds = classes(), conditions()
    print(f"agent {Path(args.agent).name} ({net.sha256[:12]}), {len(cls)} input classes x {len(conds)} conditions")
    t_all = time.monotonic()
    rows = []
    tally = {"sat": 0, "unsat": 0, "unknown": 0}
    for cname, parts in cls:
        for qname, cond in conds:
            ans = solver.decide_any(parts, cond, Budget(seconds=args.timeout))
            tally[ans.verdict] += 1
            rows.append((cname, qname, parts, cond, ans))
    total = time.monotonic() - t_all
    print(f"our route: {len(rows)} queries in {total:.1f} s: {tally}")
    hard = sorted((r for r in rows if r[4].verdict == "unsat" and r[4].boxes > args.hard_boxes),
                  key=lambda r: -r[4].seconds)
    print(f"hard queries (unsat after more than {args.hard_boxes} boxes): {len(hard)}; the naive route on the "
          f"{min(args.naive, len(hard))} slowest")
    try:
        import maraboupy  # noqa: F401
        marabou = not args.no_marabou
    except ImportError:
        marabou = False
        print("(maraboupy not installed: Marabou column skipped)")
    _compare(net, solver, hard[: args.naive], args.naive_timeout, marabou)
    exact = [r for r in rows if r[1].startswith("argmax")][: args.naive]
    print(f"argmax queries (linear: the naive MILP and Marabou are exact on them), the first {len(exact)}:")
    _compare(net, solver, exact, args.naive_timeout, marabou)
    return 0


if __name__ == "__main__":
    sys.exit(main())
