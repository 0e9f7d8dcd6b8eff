"""bench/dnn_regions.py: the guarded regions of agent-10 obey the rules of guarded.bp on a coarse grid."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
PROGRAM = str(ROOT / "rules/turtlebot/guarded.bp")

from bench.dnn_regions import CENTER, HEADING, Regions, Setup, load_setup, regions  # noqa: E402


@pytest.fixture(scope="module")
def reg() -> tuple[Setup, Regions]:
    setup = load_setup("agent-10", PROGRAM)
    axis = np.linspace(0.0, 1.0, 20)
    return setup, regions(setup, axis, axis)


def test_thresholds_come_from_the_program(reg: tuple[Setup, Regions]) -> None:
    setup, _ = reg
    assert setup.consts == {"FRONT": 0.22, "CLEAR_CENTER": 0.35, "CLEAR_SIDE": 0.3, "ALIGNED": 0.1,
                            "THRESHOLD": 0.2}
    assert setup.actions == ("Forward", "Left", "Right")
    assert load_setup("agent-10", PROGRAM, sets={"FRONT": 0.5}).consts["FRONT"] == 0.5


def test_never_forward_below_front(reg: tuple[Setup, Regions]) -> None:
    setup, r = reg
    near = np.broadcast_to(r.rays <= setup.consts["FRONT"], r.final.shape)
    assert near.any() and (r.final[near] != setup.actions.index("Forward")).all()
    assert (r.raw[near] == 0).any()         # the raw agent does drive forward there: the rule matters


def test_final_is_raw_where_no_rule_applies(reg: tuple[Setup, Regions]) -> None:
    setup, r = reg
    raw_score = np.take_along_axis(r.scores, r.raw[..., None], axis=-1)[..., 0]
    free = ~r.obstacle & ~r.clear & (raw_score >= setup.consts["THRESHOLD"])
    assert free.any() and (r.final[free] == r.raw[free]).all()
    assert (r.final != r.raw).any()


def test_scores_are_the_models(reg: tuple[Setup, Regions]) -> None:
    setup, r = reg
    x = np.asarray(setup.fixed, dtype=np.float64)[None, :].copy()
    x[0, CENTER], x[0, HEADING] = r.rays[7], r.headings[3]
    np.testing.assert_allclose(setup.model(x)[0], r.scores[3, 7], rtol=1e-6)
    np.testing.assert_allclose(r.scores.sum(axis=-1), 1.0, rtol=1e-5)
