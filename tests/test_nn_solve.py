"""verify/nn/solve.py against exact answers on random small ReLU nets.

Every UNSAT is cross-checked by enumerating the activation patterns (one LP per pattern: the net is
affine on each, so a linear condition is feasible with a margin exactly when some LP is) and by dense
sampling; every SAT witness is replayed here on the torch model, independently of the solver."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from bpc.verify.nn.network import Mlp, from_layers
from bpc.verify.nn.query import Condition, Order, Region, Threshold, argmax, conj
from bpc.verify.nn.solve import Budget, Solver, compile_condition

MARGIN = 1e-6


def _net(seed: int, output: str = "softmax") -> Mlp:
    rng = np.random.default_rng(seed)
    n_in = int(rng.integers(2, 5))
    widths = [n_in, 4, 4, 3]
    layers = [(rng.normal(size=(o, i)), rng.normal(size=o) * 0.7) for i, o in zip(widths, widths[1:], strict=False)]
    return from_layers(layers, "relu", output)


def _region(net: Mlp, seed: int, constrained: bool) -> Region:
    rng = np.random.default_rng(1000 + seed)
    lo = rng.uniform(-1, 0, size=net.n_in)
    hi = lo + rng.uniform(0.3, 1.5, size=net.n_in)
    if not constrained:
        return Region.box(lo, hi)
    a = rng.normal(size=(1, net.n_in))
    b = a @ (0.5 * (lo + hi)) + 0.1
    return Region.box(lo, hi, a, b)


def _exact_feasible(net: Mlp, region: Region, cond: Condition) -> bool:
    """Whether some input of the region's closure satisfies the (linear) condition with MARGIN to
    spare, by one LP per activation pattern of the hidden neurons."""
    comp = compile_condition(net, cond)
    assert all(kind == "lin" for kind, *_ in comp.atoms)
    n = net.n_in
    hidden = [w.shape[0] for w in net.weights[:-1]]
    for pattern in itertools.product((0, 1), repeat=sum(hidden)):
        m, c = np.eye(n), np.zeros(n)          # the current layer's values as m x + c
        a_ub: list[np.ndarray] = [*region.a_array]
        b_ub: list[float] = [*region.b_array]
        pos = 0
        for layer, width in enumerate(hidden):
            zm = net.weights[layer] @ m
            zc = net.weights[layer] @ c + net.biases[layer]
            on = np.array(pattern[pos:pos + width], dtype=float)
            pos += width
            for j in range(width):             # on: z >= 0 (-z <= 0); off: z <= 0
                sign = -1.0 if on[j] else 1.0
                a_ub.append(sign * zm[j])
                b_ub.append(-sign * zc[j])
            m, c = zm * on[:, None], zc * on
        zm = net.weights[-1] @ m
        zc = net.weights[-1] @ c + net.biases[-1]
        for _, ids, op, rhs in comp.atoms:
            row = comp.rows[ids[0]]
            sign = -1.0 if op in (">", ">=") else 1.0     # v op rhs with a margin: sign * (v - rhs) <= -MARGIN
            a_ub.append(sign * (row @ zm))
            b_ub.append(sign * (rhs - row @ zc) - MARGIN)
        res = linprog(np.zeros(n), A_ub=np.array(a_ub), b_ub=np.array(b_ub),
                      bounds=list(zip(region.lo, region.hi, strict=True)), method="highs")
        if res.status == 0:
            return True
    return False


def _sampled(net: Mlp, region: Region, cond: Condition, k: int = 20000) -> bool:
    rng = np.random.default_rng(5)
    lo, hi = region.lo_array, region.hi_array
    x = lo + rng.random((k, net.n_in)) * (hi - lo)
    inside = np.array([region.contains(p) for p in x]) if region.a else np.ones(k, dtype=bool)
    return bool(np.any(cond.holds(net.outputs(x[inside]))))


def _replayed(net: Mlp, region: Region, cond: Condition, witness: tuple[float, ...]) -> bool:
    x = np.array(witness)
    assert x.dtype == np.float64 and np.array_equal(x, x.astype(np.float32).astype(np.float64))
    return region.contains(x) and bool(cond.holds(net.model(x[None]))[0])


def _conditions(net: Mlp) -> list[Condition]:
    out = [argmax(k, 3) for k in range(3)]
    out += [conj(Order(0, "<", 1), Order(2, ">=", 1)), conj(Order(1, ">", 2))]
    if net.output == "linear":
        out += [conj(Threshold(0, ">=", 1.0)), conj(Threshold(1, "<", -0.5), Order(0, ">", 2))]
    return out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("constrained", [False, True])
@pytest.mark.parametrize("leaf", [0, 16])
def test_random_relu_nets_agree_with_exact_enumeration(seed: int, constrained: bool, leaf: int) -> None:
    net = _net(seed, "linear" if seed % 2 else "softmax")
    region = _region(net, seed, constrained)
    solver = Solver(net, leaf_unstable=leaf, samples=0 if seed % 3 == 0 else 16)
    for cond in _conditions(net):
        ans = solver.decide(region, cond, Budget(seconds=20))
        assert ans.verdict != "unknown", (cond, ans)
        if ans.verdict == "sat":
            assert ans.witness is not None and _replayed(net, region, cond, ans.witness), (cond, ans)
        else:
            assert not _exact_feasible(net, region, cond), (cond, ans)
            assert not _sampled(net, region, cond), (cond, ans)


@pytest.mark.parametrize("seed", range(4))
def test_softmax_thresholds_against_sampling(seed: int) -> None:
    net = _net(seed)
    region = _region(net, seed, seed % 2 == 1)
    solver = Solver(net, samples=0)
    y = net.outputs(region.lo_array + np.random.default_rng(seed).random((4000, net.n_in))
                    * (region.hi_array - region.lo_array))
    for k in range(3):
        # off the sampled values: a plateau of a dead ReLU region holds one score constant, and a threshold
        # equal to it is decided only up to float32 rounding (unknown is then the right answer)
        for t in (float(np.quantile(y[:, k], 0.02)) + 0.0123, float(np.quantile(y[:, k], 0.98)) - 0.0123, 0.2, 0.9):
            for op in ("<", ">="):
                cond = conj(Threshold(k, op, t))  # type: ignore[arg-type]
                ans = solver.decide(region, cond, Budget(seconds=20))
                assert ans.verdict != "unknown", (cond, ans)
                if ans.verdict == "sat":
                    assert ans.witness is not None and _replayed(net, region, cond, ans.witness)
                else:
                    assert not _sampled(net, region, cond), (cond, ans)


def test_scores_conjunction_and_union() -> None:
    net = _net(3)
    solver = Solver(net)
    whole = _region(net, 3, False)
    lo, hi = whole.lo_array, whole.hi_array
    mid = 0.5 * (lo + hi)
    left = Region.box(lo, np.concatenate([[mid[0]], hi[1:]]))
    right = Region.box(np.concatenate([[mid[0]], lo[1:]]), hi)
    for cond in [conj(Threshold(0, "<", 0.4), Threshold(1, ">=", 0.3)), argmax(2, 3)]:
        one = solver.decide(whole, cond)
        both = solver.decide_any([left, right], cond)
        assert one.verdict == both.verdict != "unknown"


def test_impossible_thresholds_are_unsat_at_once() -> None:
    net = _net(0)
    region = _region(net, 0, False)
    solver = Solver(net)
    assert solver.decide(region, conj(Threshold(0, ">=", 1.5))).verdict == "unsat"
    assert solver.decide(region, conj(Threshold(0, "<", 0.0))).verdict == "unsat"
    assert solver.decide(region, conj(Threshold(0, "<", 1.5))).verdict == "sat"


def test_budget_gives_unknown() -> None:
    net = _net(4)
    region = _region(net, 4, False)
    solver = Solver(net, samples=0, leaf_unstable=0)
    hard = [c for c in _conditions(net) if solver.decide(region, c).boxes > 3]
    if hard:
        assert solver.decide(region, hard[0], Budget(boxes=1)).verdict == "unknown"


def test_tanh_net_unsat_proofs_and_reproduced_witnesses() -> None:
    rng = np.random.default_rng(11)
    layers = [(rng.normal(size=(6, 2)), rng.normal(size=6)), (rng.normal(size=(3, 6)), rng.normal(size=3))]
    net = from_layers(layers, "tanh", "softmax")
    region = Region.box([-1.0, -1.0], [1.0, 1.0])
    solver = Solver(net, samples=0)
    for cond in [argmax(k, 3) for k in range(3)] + [conj(Threshold(1, ">=", 0.6))]:
        ans = solver.decide(region, cond, Budget(seconds=10))
        if ans.verdict == "sat":
            assert ans.witness is not None and _replayed(net, region, cond, ans.witness)
        elif ans.verdict == "unsat":
            assert not _sampled(net, region, cond, 40000)
