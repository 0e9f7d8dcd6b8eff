"""verify/nn on a shipped Turtlebot agent (9 -> 32 -> 32 -> 3 ReLU + softmax): answers checked both
ways (the branch and bound and the whole-region MILP agree; witnesses replayed; unsat vs sampling)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bpc.verify.nn.network import load_mlp
from bpc.verify.nn.query import Region, Threshold, argmax, conj
from bpc.verify.nn.solve import Budget, Solver

AGENT = Path(__file__).resolve().parent.parent / "models" / "turtlebot" / "agent-10.pt"
FORWARD, LEFT, RIGHT = 0, 1, 2


@pytest.fixture(scope="module")
def solver() -> Solver:
    return Solver(load_mlp(AGENT))


def _front_blocked() -> Region:
    """lidar[2], lidar[3], lidar[4] <= 0.22 (the obstacle right ahead), everything else free."""
    hi = [1.0] * 7 + [1.0, 2.0]
    hi[2:5] = [0.22] * 3
    return Region.box([0.0] * 9, hi)


def test_raw_agent_can_drive_forward_into_an_obstacle(solver: Solver) -> None:
    region = _front_blocked()
    ans = solver.decide(region, argmax(FORWARD, 3), Budget(seconds=20))
    assert ans.verdict == "sat" and ans.witness is not None and ans.outputs is not None
    x = np.array(ans.witness)
    assert region.contains(x) and max(x[2:5]) <= 0.22
    y = solver.net.model(x[None])[0]
    assert int(np.argmax(y)) == FORWARD and np.allclose(y, ans.outputs)


def test_forward_is_never_unlikely_in_front_of_an_obstacle(solver: Solver) -> None:
    region = _front_blocked()
    cond = conj(Threshold(FORWARD, "<", 0.2))
    ans = solver.decide(region, cond, Budget(seconds=30))
    assert ans.verdict == "unsat", ans
    rng = np.random.default_rng(0)
    x = region.lo_array + rng.random((50000, 9)) * (region.hi_array - region.lo_array)
    assert not np.any(cond.holds(solver.net.outputs(x)))


def test_branch_and_bound_and_whole_region_milp_agree(solver: Solver) -> None:
    region = Region.box([0.5] * 7 + [0.45, 1.0], [0.6] * 7 + [0.55, 1.2])
    for k in (FORWARD, LEFT, RIGHT):
        ours = solver.decide(region, argmax(k, 3), Budget(seconds=20))
        naive = solver.naive(region, argmax(k, 3), 20)
        assert ours.verdict == naive.verdict != "unknown", (k, ours, naive)


def test_linear_input_constraint(solver: Solver) -> None:
    """A class with a relational predicate: lidar[3] - lidar[2] >= 0.5 (a_row . x <= b form)."""
    a = np.zeros((1, 9))
    a[0, 2], a[0, 3] = 1.0, -1.0
    region = Region.box([0.0] * 9, [1.0] * 7 + [1.0, 2.0], a, [-0.5])
    for k in (FORWARD, LEFT, RIGHT):
        ans = solver.decide(region, argmax(k, 3), Budget(seconds=20))
        assert ans.verdict != "unknown"
        if ans.verdict == "sat":
            assert ans.witness is not None
            x = np.array(ans.witness)
            assert x[3] - x[2] >= 0.5 and int(np.argmax(solver.net.model(x[None])[0])) == k
