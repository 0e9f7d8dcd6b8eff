"""The mixed Turtlebot ladder (models/turtlebot/ladder, docs/turtlebot.md "The agents"): its cards say
what a fresh evaluation finds, how confident each agent is, and how to re-make it, and
`bpc train turtlebot --from-card` re-makes an agent bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from bpc.casestudies.turtlebot.experiment import MEDIOCRE, Row, improvement_figure, improvement_section
from bpc.casestudies.turtlebot.ladder import (
    RUNS,
    Candidate,
    EvalResult,
    cards_table,
    check_range,
    choose,
    evaluate_file,
    recipe_of,
    runs_table,
    same_weights,
    wilson,
)
from bpc.cli import main

ROOT = Path(__file__).resolve().parent.parent
LADDER = ROOT / "models" / "turtlebot" / "ladder"
CARDS = sorted(LADDER.glob("agent-*.json"))
FRESH_SEED = 300_000      # starts no step of the ladder's build looked at (eval 0.., held-out 100000..)


def _card(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_the_ladder_spans_the_papers_range_from_several_runs() -> None:
    cards = [_card(p) for p in CARDS]
    assert len(cards) >= 20
    rates = [c["success_rate"] for c in cards]
    assert min(rates) <= 0.06 and max(rates) >= 0.94 and rates == sorted(rates)
    assert len({c["made"]["run"] for c in cards}) >= 4
    known = {r.name: r for r in RUNS}
    for c in cards:
        assert recipe_of(c["made"], c["name"]) == known[c["made"]["run"]]     # the card names a run of RUNS
        assert 0 < c["mean_chosen_score"] <= 1 and 0 <= c["low_score_share"] <= 1
        lo, hi = c["success_interval"]["low"], c["success_interval"]["high"]
        assert lo <= c["success_rate"] <= hi
    # the weak end holds confidently wrong agents, not only near-uniform ones (issue 19)
    weak = [c for c in cards if c["success_rate"] < MEDIOCRE[0]]
    assert any(c["mean_chosen_score"] > 0.6 for c in weak)


@pytest.mark.slow          # 40 evaluations of 100 episodes, 150 s of CPU here (the weak agents run 1500 steps)
@pytest.mark.parametrize("path", CARDS, ids=lambda p: p.stem)
def test_card_is_reproduced_by_a_fresh_evaluation(path: Path) -> None:
    """The card's own evaluation exactly, and 100 other starts within the card's check range."""
    c = _card(path)
    weights = path.with_suffix(".pt")
    same = evaluate_file(weights, c["eval"]["episodes"], c["eval"]["seed"], c["eval"]["step_limit"])
    assert (same.success_rate, same.collision_rate, same.timeout_rate) == (
        c["success_rate"], c["collision_rate"], c["timeout_rate"])
    assert round(same.mean_chosen_score, 4) == c["mean_chosen_score"]
    assert round(same.low_score_share, 4) == c["low_score_share"]
    check = c["fresh_check"]
    fresh = evaluate_file(weights, check["episodes"], FRESH_SEED, c["eval"]["step_limit"])
    solved = round(fresh.success_rate * check["episodes"])
    assert check["solved_low"] <= solved <= check["solved_high"], (c["name"], solved, check)


def test_from_card_remakes_the_cheapest_agent_bit_for_bit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    card = min(CARDS, key=lambda p: (_card(p)["made"]["step"], p.name))
    out = tmp_path / "remake"
    assert main(["train", "turtlebot", "--from-card", str(card), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"identical to {card.with_suffix('.pt')}" in printed
    remade = out / f"{card.stem}.pt"
    assert same_weights(remade, card.with_suffix(".pt"))
    c = _card(card)
    assert evaluate_file(remade).success_rate == c["success_rate"]


def test_same_weights_sees_one_changed_bit(tmp_path: Path) -> None:
    src = CARDS[0].with_suffix(".pt")
    sd = torch.load(src, weights_only=True)
    key = sorted(sd)[0]
    sd[key] = sd[key].clone()
    sd[key].view(-1)[0] = torch.nextafter(sd[key].view(-1)[0], torch.tensor(float("inf")))
    torch.save(sd, tmp_path / "x.pt")
    assert same_weights(src, src) and not same_weights(src, tmp_path / "x.pt")


def test_from_card_refuses_bad_cards(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{\n "name": "x",\n "made": {"run": 1,,}\n}\n')
    assert main(["train", "turtlebot", "--from-card", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:3:" in err and "help:" in err and "Traceback" not in err
    old = ROOT / "models" / "turtlebot" / "agent-00.json"        # the one-run ladder's card: no recipe
    assert main(["train", "turtlebot", "--from-card", str(old), "--out", str(tmp_path / "o")]) == 2
    assert "no `made` section" in capsys.readouterr().err
    made = _card(CARDS[0])
    made["made"]["ppo"] = {"entropy": 0.1}
    typo = tmp_path / "typo.json"
    typo.write_text(json.dumps(made))
    assert main(["train", "turtlebot", "--from-card", str(typo), "--out", str(tmp_path / "o")]) == 2
    assert "unknown setting(s) entropy" in capsys.readouterr().err
    made["made"]["ppo"], made["made"]["step"] = {}, made["made"]["step"] + 1
    typo.write_text(json.dumps(made))
    assert main(["train", "turtlebot", "--from-card", str(typo), "--out", str(tmp_path / "o")]) == 2
    assert "no checkpoint at step" in capsys.readouterr().err
    assert main(["train", "turtlebot", "--from-card", str(CARDS[0]), "--steps", "10",
                 "--out", str(tmp_path / "o")]) == 2
    assert "cannot be combined" in capsys.readouterr().err
    assert main(["train", "aurora", "--from-card", str(CARDS[0]), "--out", str(tmp_path / "o")]) == 2


def test_wilson_and_check_range() -> None:
    lo, hi = wilson(50, 100)
    assert (round(lo, 4), round(hi, 4)) == (0.4038, 0.5962)       # the textbook value for 50/100
    assert wilson(0, 100)[0] == 0.0 and wilson(100, 100)[1] == 1.0
    a, b = check_range(50, 100, 100, 0.95)
    assert 30 < a < 40 and 60 < b < 70                 # wider than the Wilson interval: two samples' noise
    a2, b2 = check_range(50, 100, 100, 0.9975)
    assert a2 < a and b2 > b and check_range(0, 100, 100, 0.95)[0] == 0


def _result(rate: float, score: float) -> EvalResult:
    return EvalResult(100, 0, 1500, rate, 1 - rate, 0.0, None, score, 0.0, [], [])


def test_choose_spreads_the_picks_over_runs_and_prefers_sharp_policies() -> None:
    cands = [Candidate("a", Path(f"ckpt-{i:09d}.pt"), _result(r, 0.4)) for i, r in enumerate((0.10, 0.11, 0.50))]
    cands.append(Candidate("b", Path("ckpt-000000007.pt"), _result(0.12, 0.9)))
    cands.append(Candidate("b", Path("ckpt-000000008.pt"), _result(0.11, 0.95)))
    picked = choose(cands, targets=(10, 11))
    # target 10: the sharpest within 3 points (b, 0.11); target 11: run a, which has no pick yet
    assert [(c.run, c.result.success_rate) for c in picked] == [("a", 0.11), ("b", 0.11)]
    assert [c.result.success_rate for c in choose(cands, targets=(50,))] == [0.50]
    assert [c.result.success_rate for c in choose(cands, targets=(30,))] == [0.12]   # none near: the nearest


def test_improvement_figure_and_section(tmp_path: Path) -> None:
    rows = []
    for k, (solved, on) in enumerate(((10, 30), (50, 70), (90, 92))):
        name = f"agent-{k:02d}"
        rows.append(Row(name, solved / 100, "off", 100, solved, 100 - solved, 0, 100.0))
        rows.append(Row(name, solved / 100, "conservative", 100, on, 100 - on, 0, 90.0, {"ConservativeAction": 5}))
    assert improvement_figure(tmp_path, rows) == tmp_path / "improvement.png"
    text = "\n".join(improvement_section(rows, {"agent-00": (0.8, 0.1)}))
    assert "mediocre agents (16-70 %) gain most" in text
    assert "| weak | 1 | +20.0 | -20.0 |" in text and "| strong | 1 | +2.0 | -2.0 |" in text
    assert "| agent-00 | 10/100 | 0.800 | 10.0 % | 5 |" in text


def test_plain_program_replays_a_sharp_card() -> None:
    """`bpc run`'s engine with plain.bp on the card's seeds gives the card's evaluation exactly, for an
    agent whose sampled action is often below the threshold (so the replay of the sampling matters)."""
    from bpc.casestudies.turtlebot.experiment import runtime_runner

    path = max(CARDS, key=lambda p: (_card(p)["low_score_share"], p.name))
    c = _card(path)
    ev = c["eval"]
    res = runtime_runner()(ROOT / "rules" / "turtlebot" / "plain.bp", path.with_suffix(".pt"), ev["episodes"],
                           ev["seed"], ev["step_limit"])
    assert res["solved"] == round(c["success_rate"] * ev["episodes"])
    assert res["collisions"] == round(c["collision_rate"] * ev["episodes"])


def test_the_docs_show_the_cards_and_the_runs_as_they_are() -> None:
    """docs/turtlebot.md's tables are the cards' and the run table's (a golden test on the page)."""
    page = (ROOT / "docs" / "turtlebot.md").read_text(encoding="utf-8")
    assert cards_table(LADDER) in page
    assert runs_table() in page


def test_results_csv_round_trips(tmp_path: Path) -> None:
    from bpc.casestudies.turtlebot.experiment import read_csv, write_csv

    rows = [Row("agent-00", 0.04, "off", 100, 4, 21, 75, 721.0, {}, 1.5),
            Row("agent-00", 0.04, "conservative", 100, 0, 0, 100, 0.0, {"ConservativeAction": 27137}, 2.25)]
    write_csv(tmp_path / "r.csv", rows)
    assert read_csv(tmp_path / "r.csv") == rows
