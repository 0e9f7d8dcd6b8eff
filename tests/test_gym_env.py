"""`bpc run --env gym:ID`: any gymnasium environment, here CartPole-v1 with an untrained policy."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from bpc.cli import main

HEAD = """enum Push { Left, Right }
input  event State(x: real, v: real, angle: real, spin: real)
output event Act(push: Push, score: real 0..1)
dnn Policy: State -> Act {
  model "policy.pt"
  select sample
}
"""
RULES = """rule LeanRight {
  when State as s if s.angle + 0.5 * s.spin > 0
  block Act(Left)
}
rule LeanLeft {
  when State as s if s.angle + 0.5 * s.spin < 0
  block Act(Right)
}
"""


@pytest.fixture
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))
    torch.save(net.state_dict(), tmp_path / "policy.pt")
    (tmp_path / "plain.bp").write_text(HEAD)
    (tmp_path / "shielded.bp").write_text(HEAD + RULES)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(*args: str) -> int:
    return main(["run", *args, "--quiet"])


def test_rules_keep_an_untrained_policy_balancing(folder: Path) -> None:
    assert _run("plain.bp", "--env", "gym:CartPole-v1", "--episodes", "10", "--out", "plain") == 0
    assert _run("shielded.bp", "--env", "gym:CartPole-v1", "--episodes", "10", "--out", "batch") == 0
    plain = json.loads((folder / "plain/summary.json").read_text())
    shielded = json.loads((folder / "batch/summary.json").read_text())
    assert plain["outcomes"] == {"terminated": 10} and plain["mean_reward"] < 50
    assert shielded["outcomes"] == {"truncated": 10} and shielded["mean_reward"] == 500.0
    rows = list(csv.DictReader((folder / "batch/episodes.csv").open()))
    assert all(int(r["env_steps"]) == 500 for r in rows)
    assert sum(int(r["override.LeanRight"]) + int(r["override.LeanLeft"]) for r in rows) > 100
    # the scalar engine writes the same bytes
    assert _run("shielded.bp", "--env", "gym:CartPole-v1", "--episodes", "10", "--out", "scalar",
                "--engine", "scalar") == 0
    assert (folder / "scalar/episodes.csv").read_bytes() == (folder / "batch/episodes.csv").read_bytes()


def test_env_options_go_to_gymnasium_make(folder: Path) -> None:
    assert _run("shielded.bp", "--env", "gym:CartPole-v1", "--episodes", "2", "--out", "short",
                "--env-opt", "max_episode_steps=40") == 0
    rows = list(csv.DictReader((folder / "short/episodes.csv").open()))
    assert [(r["outcome"], r["env_steps"]) for r in rows] == [("truncated", "40")] * 2


@pytest.mark.parametrize(("edit", "shape", "message"), [
    (lambda t: t.replace("spin: real)", "spin: real, extra: real)"), (5, 2),
     "`CartPole-v1` observes 4 numbers, but `State` has 5"),
    (lambda t: t.replace("enum Push { Left, Right }", "enum Push { Left, Right, Stay }"), (4, 3),
     "takes one of 2 actions; `Act` needs an enum field with at most 2 members (it has 3 members)"),
])
def test_mismatched_spaces_are_usage_errors(folder: Path, capsys: pytest.CaptureFixture[str], edit: Any,
                                            shape: tuple[int, int], message: str) -> None:
    torch.save(torch.nn.Sequential(torch.nn.Linear(*shape)).state_dict(), folder / "m.pt")
    (folder / "bad.bp").write_text(edit(HEAD).replace("policy.pt", "m.pt"))
    assert main(["run", "bad.bp", "--env", "gym:CartPole-v1"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_unknown_gym_id_is_a_usage_error(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "plain.bp", "--env", "gym:NoSuchEnv-v0"]) == 2
    assert "gymnasium cannot make `NoSuchEnv-v0`" in capsys.readouterr().err
