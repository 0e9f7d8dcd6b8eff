"""The Turtlebot rules: checked free of deadlocks, the proxy and modifier forms of ConservativeAction
agree (exactly in distribution on recorded scores, statistically in the experiment), and the
experiment runs end to end in its quick form."""

from __future__ import annotations

from collections import Counter
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from bpc.compiler.frontend import load
from bpc.compiler.lower import lower
from bpc.runtime import CallableModel, run_file
from bpc.verify.abstraction import abstract
from bpc.verify.explore import explore
from bpc.verify.report import check_program
from bpc.verify.tables import members

ROOT = Path(__file__).resolve().parent.parent
RULES = ROOT / "rules" / "turtlebot"
ACTIONS = ("Forward", "Left", "Right")


@pytest.mark.parametrize("path", sorted(RULES.glob("*.bp")), ids=lambda p: p.stem)
def test_every_rules_file_checks(path: Path) -> None:
    rep = check_program(load(path)[1])
    kinds = {v["kind"] for v in rep.violations}
    if path.stem == "conflict":
        assert kinds == {"deadlock"}
        step = rep.violations[0]["trace"][0]
        lidar = step["payload"]["lidar"]
        assert min(lidar[2:5]) <= 0.22 and lidar[0] < 0.3 and lidar[6] < 0.3
    else:
        assert not kinds, rep.violations


@pytest.mark.parametrize("select", ["sample", "argmax"])
def test_conservative_proxy_livelocks_when_the_dnn_can_stay_unsure(select: str, tmp_path: Path) -> None:
    """At THRESHOLD 0.2 the proxy is free of livelock (above: scores of 3 actions sum to 1, so one is
    >= 1/3 and a sampled proposal leaves the replay loop with probability >= 1/3).  At 0.4 all three can be
    unsure (0.35/0.35/0.30): the DNN can keep every round unsure, a livelock, whether it samples or takes
    the argmax; the livelock's DNN state is that joint choice, every action below 0.4."""
    text = (RULES / "conservative_proxy.bp").read_text(encoding="utf-8")
    text = text.replace("select sample", f"select {select}").replace('"models/', f'"{ROOT}/models/')
    path = tmp_path / "proxy.bp"
    path.write_text(text, encoding="utf-8")
    checked = load(path, {"THRESHOLD": Fraction(2, 5)})[1]
    rep = check_program(checked)
    assert [v["kind"] for v in rep.violations] == ["livelock"], rep.violations
    assert rep.violations[0]["cycle"] == ["Choose(Forward; score < 0.4)", "Observe"]
    ab = abstract(lower(checked))
    res = explore(ab.tables)
    v = res.first("livelock")
    assert v is not None and res.tables is not None
    k = next(i for i, t in enumerate(res.tables.threads) if t.kind == "dnn")
    proposals = [ab.events[e].label for e in members(np.asarray(res.tables.threads[k].req[v.state[k]]))]
    assert sorted(proposals) == [f"Choose({a}; score < 0.4)" for a in ACTIONS], proposals


def _actions(path: Path, scores: tuple[float, float, float], steps: int, seed: int) -> Counter[str]:
    """Actuated actions with a DNN that always gives ``scores``, driven by random observations."""
    model = CallableModel(lambda x: np.tile(np.array(scores), (x.shape[0], 1)), n_in=9, n_out=3)
    res = run_file(path, env="random", episodes=1, seed=seed, models={"Policy": model}, record=True, engine="scalar",
                   env_options={"steps": str(steps)})
    triggered = res[0].triggered or []
    return Counter(e.p["action"].member for e in triggered if e.name == "Act")


@pytest.mark.parametrize("scores", [(0.15, 0.35, 0.5), (0.6, 0.1, 0.3), (0.19, 0.2, 0.61)])
def test_proxy_and_modifier_forms_have_the_same_action_distribution(scores: tuple[float, float, float]) -> None:
    """Both forms equal the DNN's distribution restricted to actions scoring >= THRESHOLD, renormalized:
    re-querying until a confident sample comes up (proxy) and picking a confident action weighted by
    score (modifier) are the same law."""
    threshold = 0.2
    keep = np.array([s >= threshold for s in scores])
    expected = np.where(keep, scores, 0.0) / np.sum(np.where(keep, scores, 0.0))
    steps = 3000
    for k, path in enumerate((RULES / "conservative_proxy.bp", RULES / "conservative_modifier.bp")):
        counts = _actions(path, scores, steps, seed=11 + k)
        observed = np.array([counts.get(a, 0) for a in ACTIONS])
        n = observed.sum()
        assert n == steps
        assert all(observed[i] == 0 for i in range(3) if not keep[i])  # never an unsure action
        live = keep & (expected > 0)
        chi = stats.chisquare(observed[live], expected[live] * n)
        assert chi.pvalue > 1e-3, (path.name, observed, expected * n)


def test_plain_program_replays_the_raw_agent_card() -> None:
    """The O_DNN adds nothing: plain.bp on the card's seeds gives the card's evaluation exactly."""
    import json

    from bpc.casestudies.turtlebot.experiment import runtime_runner

    card = json.loads((ROOT / "models" / "turtlebot" / "agent-05.json").read_text())
    res = runtime_runner()(RULES / "plain.bp", ROOT / "models" / "turtlebot" / "agent-05.pt",
                           card["eval"]["episodes"], card["eval"]["seed"], card["eval"]["step_limit"])
    n = card["eval"]["episodes"]
    assert res["solved"] == round(card["success_rate"] * n)
    assert res["collisions"] == round(card["collision_rate"] * n)
    assert res["avg_steps_to_solve"] == pytest.approx(card["mean_steps_to_solve"])


def test_experiment_quick(tmp_path: Path) -> None:
    from bpc.casestudies.turtlebot.experiment import run_experiment, runtime_runner

    rows = run_experiment(tmp_path, runtime_runner(), models_dir=ROOT / "models" / "turtlebot" / "ladder",
                          rules_dir=RULES, episodes=8, step_limit=300, only=["agent-05", "agent-15"])
    assert len(rows) == 6
    for name in ("results.csv", "collisions.png", "solved.png", "steps.png", "improvement.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0
    text = (tmp_path / "report.md").read_text()
    assert "ConservativeAction on" in text and "mediocre agents (16-70 %) gain most" in text
    assert "| agent-05 |" in text.split("Confidence profile")[1]          # the cards' profile, per agent
    on = [r for r in rows if r.config == "conservative"]
    assert all(r.solved + r.collisions + r.timeouts == 8 for r in rows)
    assert sum(r.overrides.get("ConservativeAction", 0) for r in on) > 0


def test_proxy_and_modifier_experiments_agree_statistically() -> None:
    """Same agents and seeds, both forms: outcome counts are statistically indistinguishable."""
    from bpc.casestudies.turtlebot.experiment import runtime_runner

    run = runtime_runner()
    weights = ROOT / "models" / "turtlebot" / "agent-06.pt"
    a = run(RULES / "conservative_proxy.bp", weights, 60, 0, 600)
    b = run(RULES / "conservative_modifier.bp", weights, 60, 0, 600)
    table = np.array([[a["solved"], 60 - a["solved"]], [b["solved"], 60 - b["solved"]]])
    assert stats.fisher_exact(table).pvalue > 0.01, (a, b)


def test_the_proxy_livelock_at_0_4_replays_as_definite() -> None:
    """The replayed `Observe` of the proxy is not an environment step, and the kept `Choose` made in
    the first round is the same in the next: the concrete replay reproduces the livelock."""
    rep = check_program(load(RULES / "conservative_proxy.bp", {"THRESHOLD": Fraction(2, 5)})[1])
    (v,) = [v for v in rep.violations if v["kind"] == "livelock"]
    assert not v["possibly_spurious"] and v["replay"]["reproduced"] and rep.exit_code == 1
