"""Stable-Baselines3 policies (issue 18): `model "ppo_agent.zip"` runs the zip's actor, read without SB3.

* A tiny PPO, trained for a few hundred steps on the Turtlebot gym env, runs under
  rules/turtlebot/guarded.bp by its file name alone, and its scores are SB3's own action probabilities.
* A shipped Turtlebot agent's weights in an SB3 zip run 20 episodes exactly as the torch state_dict:
  the same episodes.csv bytes, every event, action and score the same (tolerance 0: bpc runs the same
  float32 torch ops on the same weights).
* Malformed and mismatched zips are exit 2 naming the dnn, the file and the sizes; a zip loads with
  stable-baselines3 and cloudpickle unimportable and its ``:serialized:`` blobs never decoded.
* `bpc check --dnn` reads the same zip.

Zips for the error cases are written here in SB3's layout (``data`` JSON + ``policy.pth``), so they
run without SB3; the tests that train or compare with SB3 skip when it is not installed.
"""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
import zipfile
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpc.runtime.compile import compile_text
from bpc.runtime.dnn import ModelError, load_model

torch = pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parent.parent
GUARDED = ROOT / "rules" / "turtlebot" / "guarded.bp"
AGENTS = ROOT / "models" / "turtlebot"
PROGRAM = """enum Action { Forward, Left, Right }
input event Observe(lidar: real[7] 0..1, heading: real 0..1, distance: real 0..2)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { select argmax }
scenario Step { loop { wait Observe
  wait Act } }
"""
REGRESSION = """input event Obs(c: real -1..1, s: real -1..1, w: real -8..8)
output event Torque(t: real -2..2)
dnn Pilot: Obs -> Torque { }
scenario Step { loop { wait Obs
  wait Torque } }
"""


# ---------------------------------------------------------------- zips in SB3's layout, without SB3


def box(shape: list[int], low: str, high: str) -> dict[str, Any]:
    """A Box space as SB3's data JSON holds it: a cloudpickle blob and readable keys beside it."""
    return {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": "not base64, never decoded!",
            "dtype": "float32", "_shape": shape, "low": low, "high": high}


def discrete(n: int) -> dict[str, Any]:
    return {":type:": "<class 'gymnasium.spaces.discrete.Discrete'>", ":serialized:": "garbage",
            "dtype": "int64", "n": str(n), "start": "0", "_shape": []}


def data_json(obs: dict[str, Any], act: dict[str, Any], policy: str = "ActorCriticPolicy",
              kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": "garbage",
                             "__module__": "stable_baselines3.common.policies",
                             "__init__": f"<function {policy}.__init__ at 0x7f0000000000>"},
            "policy_kwargs": kwargs or {}, "observation_space": obs, "action_space": act}


def actor_sd(sizes: tuple[int, ...], seed: int = 0, prefix: str = "mlp_extractor.policy_net.") -> dict[str, Any]:
    """An ActorCriticPolicy state_dict: policy_net layers, action_net, and a critic bpc must not read."""
    g = torch.Generator().manual_seed(seed)
    sd: dict[str, Any] = {}
    hidden = sizes[1:-1]
    for i, (a, b) in enumerate(zip(sizes[:-2], hidden, strict=True)):
        sd[f"{prefix}{2 * i}.weight"] = torch.randn(b, a, generator=g) * 0.5
        sd[f"{prefix}{2 * i}.bias"] = torch.randn(b, generator=g) * 0.1
    sd["mlp_extractor.value_net.0.weight"] = torch.randn(7, sizes[0], generator=g)
    sd["mlp_extractor.value_net.0.bias"] = torch.zeros(7)
    sd["action_net.weight"] = torch.randn(sizes[-1], sizes[-2], generator=g) * 0.5
    sd["action_net.bias"] = torch.zeros(sizes[-1])
    sd["value_net.weight"] = torch.randn(1, 7, generator=g)
    sd["value_net.bias"] = torch.zeros(1)
    return sd


TURTLE_OBS = box([9], "[0. 0. 0. 0. 0. 0. 0. 0. 0.]", "[1. 1. 1. 1. 1. 1. 1. 1. 2.]")


def write_zip(path: Path, data: Any, sd: Any, *, drop: tuple[str, ...] = (), raw_data: bytes | None = None) -> Path:
    buf = io.BytesIO()
    torch.save(sd, buf)
    members = {"data": raw_data if raw_data is not None else json.dumps(data, indent=4).encode(),
               "policy.pth": buf.getvalue(), "_stable_baselines3_version": b"2.9.2"}
    with zipfile.ZipFile(path, "w") as z:
        for name, blob in members.items():
            if name not in drop:
                z.writestr(name, blob)
    return path


def turtle_zip(path: Path, sizes: tuple[int, ...] = (9, 16, 3), **kw: Any) -> Path:
    return write_zip(path, data_json(TURTLE_OBS, discrete(sizes[-1]), **kw), actor_sd(sizes))


def test_the_actor_is_the_policy_net_then_the_action_net_with_the_zips_activation(tmp_path: Path) -> None:
    plan = compile_text(PROGRAM, "p.bp")
    sd = actor_sd((9, 16, 12, 3), seed=4)
    path = write_zip(tmp_path / "a.zip", data_json(TURTLE_OBS, discrete(3)), sd)   # default kwargs: Tanh
    m = load_model(path, plan.dnns[0])
    x = np.random.default_rng(0).random((6, 9))
    with torch.no_grad():
        h = torch.as_tensor(x, dtype=torch.float32)
        for i in (0, 2):
            h = torch.tanh(torch.nn.functional.linear(h, sd[f"mlp_extractor.policy_net.{i}.weight"],
                                                      sd[f"mlp_extractor.policy_net.{i}.bias"]))
        want = torch.softmax(torch.nn.functional.linear(h, sd["action_net.weight"], sd["action_net.bias"]), -1)
    y = m(x)
    assert y.shape == (6, 3) and m.activation == "tanh"
    np.testing.assert_array_equal(y, want.double().numpy())
    relu = write_zip(tmp_path / "r.zip", data_json(TURTLE_OBS, discrete(3), kwargs={
        ":type:": "<class 'dict'>", ":serialized:": "garbage", "net_arch": [16, 12],
        "activation_fn": "<class 'torch.nn.modules.activation.ReLU'>"}), sd)
    assert load_model(relu, plan.dnns[0]).activation == "relu"


def test_a_box_action_is_the_mean_clipped_to_the_bounds_or_squashed_into_them(tmp_path: Path) -> None:
    plan = compile_text(REGRESSION, "r.bp")
    obs = box([3], "[-1. -1. -8.]", "[1. 1. 8.]")
    sd = actor_sd((3, 8, 1), seed=1)
    sd["action_net.bias"] = torch.tensor([1.5])
    sd["log_std"] = torch.zeros(1)
    x = np.random.default_rng(2).uniform(-8, 8, (50, 3))
    mean = load_model(write_zip(tmp_path / "m.zip", data_json(obs, box([1], "[-100.]", "[100.]")), sd),
                      plan.dnns[0])(x)
    clipped = load_model(write_zip(tmp_path / "c.zip", data_json(obs, box([1], "[-2.]", "[2.]")), sd),
                         plan.dnns[0])(x)
    assert (np.abs(mean) > 2).any()                      # the clip matters on these inputs
    np.testing.assert_array_equal(clipped, np.clip(mean, -2, 2))
    squashed = load_model(write_zip(tmp_path / "s.zip", data_json(obs, box([1], "[-2.]", "[2.]"), kwargs={
        ":type:": "<class 'dict'>", ":serialized:": "garbage", "squash_output": True}), sd), plan.dnns[0])(x)
    np.testing.assert_allclose(squashed, 2 * np.tanh(mean), rtol=0, atol=1e-6)


def _pickle_with_a_global(tmp: Path) -> str:
    return str(write_zip(tmp / "g.zip", data_json(TURTLE_OBS, discrete(3)), {"w": Fraction(1, 2)}))


def _truncated(tmp: Path) -> str:
    data = turtle_zip(tmp / "full.zip").read_bytes()
    (tmp / "cut.zip").write_bytes(data[: len(data) // 2])
    return str(tmp / "cut.zip")


def _plain_zip(tmp: Path) -> str:
    with zipfile.ZipFile(tmp / "notes.zip", "w") as z:
        z.writestr("notes.txt", "hello")
    return str(tmp / "notes.zip")


def _kw(**kw: Any) -> dict[str, Any]:
    return {":type:": "<class 'dict'>", ":serialized:": "garbage", **kw}


def _with(tmp: Path, name: str, edit: Callable[[dict[str, Any]], None]) -> str:
    sd = actor_sd((9, 16, 3))
    edit(sd)
    return str(write_zip(tmp / name, data_json(TURTLE_OBS, discrete(3)), sd))


CASES: dict[str, tuple[Callable[[Path], str], str]] = {
    "wrong observation size": (
        lambda tmp: str(write_zip(tmp / "o.zip", data_json(box([4], "[0. 0. 0. 0.]", "[1. 1. 1. 1.]"), discrete(3)),
                                  actor_sd((4, 8, 3)))),
        r"PPO/A2C policy .*o.zip observes a Box of shape \(4,\) \(4 numbers\), but its input event `Observe` "
        r"has 9 \(lidar: 7, heading: 1, distance: 1\)"),
    "wrong number of actions": (lambda tmp: str(turtle_zip(tmp / "n.zip", (9, 8, 4))),
                                r"acts in Discrete\(4\) \(4 actions\), but `Act` needs 3"),
    "a box action for a classifier": (
        lambda tmp: str(write_zip(tmp / "b.zip", data_json(TURTLE_OBS, box([3], "[-1. -1. -1.]", "[1. 1. 1.]")),
                                  actor_sd((9, 8, 3)))),
        r"acts in Box\(3,\) \(continuous\), but `Act` is a classifier"),
    "data and weights disagree": (
        lambda tmp: str(write_zip(tmp / "i.zip", data_json(TURTLE_OBS, discrete(3)), actor_sd((8, 8, 3)))),
        r"i.zip is inconsistent: its observation space has shape \(9,\) \(9 numbers\) but the policy's first "
        r"layer takes 8"),
    "no policy.pth": (lambda tmp: str(write_zip(tmp / "p.zip", data_json(TURTLE_OBS, discrete(3)), {},
                                                drop=("policy.pth",))), r"p.zip has no `policy.pth`"),
    "data is not json": (lambda tmp: str(write_zip(tmp / "j.zip", None, actor_sd((9, 3)), raw_data=b"{oops")),
                         r"the zip's `data` is not JSON"),
    "a pickle with a global": (_pickle_with_a_global, r"holds more than tensors"),
    "an unknown activation": (
        lambda tmp: str(turtle_zip(tmp / "a.zip", kwargs=_kw(activation_fn="<class 'torch.nn.GELU'>"))),
        r"the policy's activation is <class 'torch.nn.GELU'>; bpc runs ReLU or Tanh"),
    "a custom features extractor": (
        lambda tmp: str(turtle_zip(tmp / "f.zip", kwargs=_kw(features_extractor_class="<class 'my.Cnn'>"))),
        r"uses the features extractor `Cnn`"),
    "weights of a custom network": (
        lambda tmp: _with(tmp, "w.zip", lambda sd: sd.update({"features_extractor.cnn.0.weight": torch.ones(2, 2)})),
        r"has weights bpc does not know: `features_extractor.cnn.0.weight`"),
    "NaN weights": (lambda tmp: _with(tmp, "nan.zip", lambda sd: sd["action_net.bias"].fill_(float("nan"))),
                    r"the entry `action_net.bias` holds NaN"),
    "net_arch and weights disagree": (lambda tmp: str(turtle_zip(tmp / "arch.zip", (9, 16, 3), kwargs=_kw(
        net_arch={"pi": [32, 32], "vf": [64]}))),
        r"arch.zip is inconsistent: its policy_kwargs say net_arch \{'pi': \[32, 32\], 'vf': \[64\]\} but the "
        r"actor's hidden layers are \[16\]"),
    "a dict observation": (
        lambda tmp: str(write_zip(tmp / "d.zip", data_json({":type:": "<class 'gymnasium.spaces.dict.Dict'>",
                                                            ":serialized:": "x"}, discrete(3)), actor_sd((9, 3)))),
        r"the observation space is a `Dict`"),
    "a SAC policy": (lambda tmp: str(write_zip(tmp / "sac.zip", data_json(TURTLE_OBS, discrete(3), "SACPolicy"),
                                               {"actor.mu.weight": torch.ones(3, 9)})),
                     r"has neither `action_net` \(PPO, A2C\) nor `q_net` \(DQN\) weights"),
    "a zip that is not a model": (_plain_zip, r"is a zip archive holding `notes.txt`: neither a Stable-Baselines3"),
    "truncated": (_truncated, r"is a corrupted zip archive"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_or_mismatched_zip_is_exit_2_naming_the_dnn_and_the_file(case: str, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.cli import main

    prog = tmp_path / "p.bp"
    prog.write_text(PROGRAM, encoding="utf-8")
    make, message = CASES[case]
    path = make(tmp_path)
    code = main(["run", str(prog), "--env", "random", "--episodes", "1", "-q", f"--model=Policy={path}"])
    err = capsys.readouterr().err
    assert code == 2, (case, code, err)
    assert "Traceback" not in err and "internal error" not in err
    assert "dnn `Policy`" in err and re.search(message, err), err


def test_a_member_that_unpacks_past_the_bound_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import bpc.runtime.sb3_model as sb3_model

    monkeypatch.setattr(sb3_model, "MAX_DATA_BYTES", 100)        # the real bound is 64 MiB
    with pytest.raises(ModelError, match=r"the zip member `data` unpacks to \d+ bytes, more than the bound of 100"):
        load_model(turtle_zip(tmp_path / "big.zip"), compile_text(PROGRAM, "p.bp").dnns[0])


def test_declared_options_must_agree_with_the_zip(tmp_path: Path) -> None:
    path = turtle_zip(tmp_path / "a.zip", (9, 16, 3))
    for options, message in (("; layers 9, 32, 3", r"`layers 9, 32, 3` is declared, but .* has layers 9, 16, 3"),
                             ("; activation relu", r"`activation relu` is declared, but .* uses tanh")):
        plan = compile_text(PROGRAM.replace("select argmax", "select argmax" + options), "p.bp")
        with pytest.raises(ModelError, match=message):
            load_model(path, plan.dnns[0])
    plan = compile_text(PROGRAM.replace("select argmax", "select argmax; layers 9, 16, 3; activation tanh"), "p.bp")
    assert load_model(path, plan.dnns[0]).n_out == 3


def test_a_zip_loads_without_stable_baselines3_or_cloudpickle(tmp_path: Path) -> None:
    path = turtle_zip(tmp_path / "a.zip")
    script = f"""
import sys
sys.modules["stable_baselines3"] = None      # importing either now raises ImportError
sys.modules["cloudpickle"] = None
import numpy as np
from bpc.runtime.compile import compile_text
from bpc.runtime.dnn import load_model
plan = compile_text({PROGRAM!r}, "p.bp")
print(load_model({str(path)!r}, plan.dnns[0])(np.zeros((2, 9))).shape)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "(2, 3)", r.stderr


# ---------------------------------------------------------------- with SB3: a trained PPO, a shipped agent


def trace(path: Path) -> list[tuple[str, str, float]]:
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        row = json.loads(line)
        payload = row.get("payload", {})
        out.append((str(row.get("event")), str(payload.get("action", "")), float(payload.get("score", 0.0))))
    return out


@pytest.fixture(scope="module")
def sb3() -> Any:
    return pytest.importorskip("stable_baselines3")


def test_a_ppo_trained_on_the_turtlebot_env_runs_under_guarded_rules_by_file_name(
        sb3: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.casestudies.turtlebot.env import TurtlebotEnv
    from bpc.cli import main

    model = sb3.PPO("MlpPolicy", TurtlebotEnv(), n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=384)
    model.save(tmp_path / "ppo_agent.zip")
    code = main(["run", str(GUARDED), "--model", str(tmp_path / "ppo_agent.zip"), "--episodes", "4",
                 "--seed", "2", "--env-opt", "step_limit=100", "-q", "--out", str(tmp_path / "run")])
    rows = (tmp_path / "run" / "episodes.csv").read_text(encoding="utf-8").splitlines()
    assert code in (0, 1) and len(rows) == 1 + 4, (code, rows, capsys.readouterr().err)
    plan = compile_text(GUARDED.read_text(encoding="utf-8"), str(GUARDED))
    ours = load_model(tmp_path / "ppo_agent.zip", plan.dnns[0])
    x = np.random.default_rng(3).random((64, 9)).astype(np.float32)
    x[:, 8] *= 2
    obs, _ = model.policy.obs_to_tensor(x)
    probs = model.policy.get_distribution(obs).distribution.probs.detach().double().numpy()
    np.testing.assert_allclose(ours(x), probs, rtol=0, atol=1e-6)           # SB3's own distribution
    np.testing.assert_array_equal(ours(x).argmax(1), model.predict(x, deterministic=True)[0])


def test_dqn_and_a_box_ppo_give_sb3s_deterministic_actions(sb3: Any, tmp_path: Path) -> None:
    from bpc.casestudies.turtlebot.env import TurtlebotEnv

    dqn = sb3.DQN("MlpPolicy", TurtlebotEnv(), seed=1, device="cpu")
    dqn.save(tmp_path / "dqn.zip")
    x = np.random.default_rng(4).random((64, 9)).astype(np.float32)
    m = load_model(tmp_path / "dqn.zip", compile_text(PROGRAM, "p.bp").dnns[0])
    np.testing.assert_array_equal(m(x).argmax(1), dqn.predict(x, deterministic=True)[0])
    ppo = sb3.PPO("MlpPolicy", "Pendulum-v1", seed=1, device="cpu", n_steps=64)
    ppo.save(tmp_path / "box.zip")
    m = load_model(tmp_path / "box.zip", compile_text(REGRESSION, "r.bp").dnns[0])
    xs = np.random.default_rng(5).uniform(-8, 8, (64, 3)).astype(np.float32)
    np.testing.assert_allclose(m(xs), ppo.predict(xs, deterministic=True)[0], rtol=0, atol=1e-6)


def shipped_agent_as_sb3(sb3: Any, name: str, path: Path) -> Path:
    """A PPO MlpPolicy (pi 9-32-32-3, ReLU) holding a shipped agent's weights, saved by SB3."""
    from bpc.casestudies.turtlebot.env import TurtlebotEnv

    ppo = sb3.PPO("MlpPolicy", TurtlebotEnv(), seed=0, device="cpu",
                  policy_kwargs={"net_arch": {"pi": [32, 32], "vf": [64, 64]}, "activation_fn": torch.nn.ReLU})
    sd = torch.load(AGENTS / name, weights_only=True)
    with torch.no_grad():
        p = ppo.policy
        for mine, theirs in ((p.mlp_extractor.policy_net[0], "net.0"), (p.mlp_extractor.policy_net[2], "net.2"),
                             (p.action_net, "net.4")):
            mine.weight.copy_(sd[f"{theirs}.weight"])
            mine.bias.copy_(sd[f"{theirs}.bias"])
    ppo.save(path)
    return path


@pytest.mark.parametrize(("agent", "engine"), [("agent-10.pt", "batch"), ("agent-03.pt", "scalar")])
def test_a_shipped_turtlebot_agent_in_an_sb3_zip_runs_its_20_episodes_as_the_state_dict(
        sb3: Any, agent: str, engine: str, tmp_path: Path) -> None:
    from bpc.cli import main

    zipped = shipped_agent_as_sb3(sb3, agent, tmp_path / "agent.zip")
    for name, model in (("pt", AGENTS / agent), ("zip", zipped)):
        assert main(["run", str(GUARDED), "--episodes", "20", "--seed", "1", "--engine", engine, "--trace", "-q",
                     "--model", str(model), "--out", str(tmp_path / name)]) in (0, 1)
    assert (tmp_path / "zip" / "episodes.csv").read_bytes() == (tmp_path / "pt" / "episodes.csv").read_bytes()
    assert trace(tmp_path / "zip" / "trace.jsonl") == trace(tmp_path / "pt" / "trace.jsonl")   # scores exactly


def test_the_dnn_aware_checker_reads_the_same_layers_from_the_zip(sb3: Any, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from test_check_dnn import HEADER, NEVER_FORWARD, OBSTACLE_AHEAD

    from bpc.cli import main
    from bpc.verify.nn.network import NetworkShapeError, load_mlp

    zipped = shipped_agent_as_sb3(sb3, "agent-10.pt", tmp_path / "agent.zip")
    pt, net = load_mlp(AGENTS / "agent-10.pt"), load_mlp(zipped)
    assert (net.activation, net.output, net.widths) == (pt.activation, pt.output, pt.widths)
    for a, b in zip(net.weights + net.biases, pt.weights + pt.biases, strict=True):
        assert np.array_equal(a, b)
    prog = tmp_path / "prog.bp"
    prog.write_text(HEADER.format(model=zipped.as_posix()) + OBSTACLE_AHEAD + NEVER_FORWARD, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(prog), "-q", "--json", "--dnn"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["result"] == "ok" and doc["dnn"]["dnns"][0]["used"]
    obs = box([3], "[-1. -1. -8.]", "[1. 1. 8.]")
    with pytest.raises(NetworkShapeError, match=r"acts in Box\(1,\); DNN-aware checking reads classifiers"):
        load_mlp(write_zip(tmp_path / "b.zip", data_json(obs, box([1], "[-2.]", "[2.]")), actor_sd((3, 4, 1))))
