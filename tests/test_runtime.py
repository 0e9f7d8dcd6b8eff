"""The runtime (`bpc run`): strategies, O_DNN, modifiers, proxies, both engines, the shield, resume."""

from __future__ import annotations

import argparse
import re
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats

from bpc.commands.run import add_parser, execute
from bpc.compiler.frontend import check_source
from bpc.compiler.lower import lower
from bpc.runtime import CallableModel, Executor, RunOptions, UniformStream, episode_generator
from bpc.runtime.cli_run import RunWriter
from bpc.runtime.compile import compile_plan, compile_text
from bpc.runtime.dnn import ModelError, load_model
from bpc.runtime.env import get_env, register_env
from bpc.runtime.runner import run_episodes
from bpc.runtime.shield import Shield, ShieldDeadlock

ROOT = Path(__file__).resolve().parent.parent
ACT = """enum Action { Forward, Left, Right }
input  event Observe(x: real[2] 0..1, t: real)
output event Act(action: Action, score: real 0..1)
"""


def plan_of(text: str, file: str = "<test>"):
    return compile_text(text, file)


def plan_file(path: str | Path):
    return compile_plan(path)


def run_one(plan, seed: int = 0, max_events: int | None = 1000, **kw: Any):
    ex = Executor(plan, stream=UniformStream(episode_generator(seed, 0)), record=True, max_events=max_events, **kw)
    return ex.run()


class SeqEnv:
    """Observe(x=(0.5, 0.25), t=step/1000) for `steps` steps; records the actions it receives."""

    def __init__(self, program: Any = None, options: Any = None) -> None:
        self.steps = int((options or {}).get("steps", 40))
        self.t = 0
        self.actions: list[str] = []

    def obs(self) -> dict[str, Any]:
        return {"x": (0.5, 0.25), "t": self.t / 1000}

    def reset(self, seed: int | None) -> dict[str, Any]:
        self.t = 0
        return self.obs()

    def step(self, output: Any) -> tuple[dict[str, Any], bool, dict[str, Any]]:
        self.t += 1
        self.actions.append(output.p["action"].member)
        done = self.t >= self.steps
        return self.obs(), done, {"outcome": "done", "reward": 1.0} if done else {"reward": 1.0}


register_env("test-seq", single=lambda program, options: SeqEnv(program, options))


def fixed_scores(*scores: float) -> CallableModel:
    return CallableModel(lambda x: np.tile(np.array(scores), (x.shape[0], 1)))


def acts(results) -> list[list[tuple[str, float]]]:
    return [[(line["payload"]["action"], line["payload"]["score"]) for line in r.trace if line.get("event") == "Act"]
            for r in results]


# ---------------------------------------------------------------- standalone programs

def test_hot_cold_uniform_is_seeded_and_follows_control() -> None:
    plan = plan_file(ROOT / "rules/examples/hot_cold.bp")
    outcomes = Counter()
    for seed in range(30):
        a, b = run_one(plan, seed), run_one(plan, seed)
        assert [str(e) for e in a.triggered] == [str(e) for e in b.triggered]
        names = [e.name for e in a.triggered]
        assert all(not (x == y == "HOT") for x, y in zip(names, names[1:], strict=False))  # Control blocks HOT
        assert names.count("HOT") <= 3 and names.count("COLD") <= 3
        outcomes[a.outcome] += 1
        if a.outcome == "deadlock":
            assert names.count("HOT") < 3 and "requested by AddHot, blocked by Control" in a.message
        else:
            assert a.outcome == "terminal" and len(names) == 6
    assert outcomes["terminal"] and outcomes["deadlock"]


def test_traced_and_fast_paths_agree() -> None:
    plan = plan_file(ROOT / "rules/examples/philosophers.bp")
    for seed in range(5):
        fast = run_one(plan, seed, max_events=200)
        slow = run_one(plan, seed, max_events=200, trace=True)
        assert [str(e) for e in fast.triggered] == [str(e) for e in slow.triggered]
        assert (fast.outcome, fast.message) == (slow.outcome, slow.message)


def test_priority_strategy_takes_the_highest_priority() -> None:
    plan = plan_of("""strategy priority
event A
event B
scenario Low { repeat 2 { request B priority 1 } }
scenario High { repeat 2 { request A priority 5 } }
""")
    for seed in range(5):
        assert [e.name for e in run_one(plan, seed).triggered] == ["A", "A", "B", "B"]


def test_counters_terminate_with_every_event() -> None:
    r = run_one(plan_file(ROOT / "rules/examples/counters.bp"), 3)
    assert r.outcome == "terminal" and r.events == 12
    assert Counter(str(e) for e in r.triggered) == {f"E(i={i})": 3 for i in range(4)}


def test_families_expand_and_properties_count_every_violation() -> None:
    plan = plan_of("""enum Side { L, R }
event T(s: Side)
event A
scenario S { loop { request T
  request A } }
property P { loop { x = wait T(_)
  if x is T(R) { assert false, "went right" } } }
""")
    r = run_one(plan, 0, max_events=200)
    rights = sum(1 for e in r.triggered if str(e) == "T(s=R)")
    assert 20 < rights < 80 and r.violations == {"P": rights}


# ---------------------------------------------------------------- O_DNN

@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 3))
    path = tmp_path_factory.mktemp("models") / "tiny.pt"
    torch.save(net.state_dict(), path)
    return path


def dnn_program(model: Path | None = None, select: str = "sample", rules: str = "") -> str:
    opt = f'model "{model}"\n' if model else ""
    return ACT + f"dnn Policy: Observe -> Act {{ {opt} select {select} }}\n" + rules


def test_dnn_with_torch_model_same_seed_same_trace(tiny_model: Path) -> None:
    plan = plan_of(dnn_program(tiny_model))
    model = load_model(tiny_model, plan.dnns[0])
    for engine in ("scalar", "batch"):
        runs = [run_episodes(plan, get_env("test-seq"), [model], RunOptions(episodes=4, seed=7, engine=engine,
                                                                          batch=4, trace=True)) for _ in range(2)]
        assert [r.trace for r in runs[0]] == [r.trace for r in runs[1]]
        assert all(r.outcome == "done" and r.env_steps == 40 and r.events == 80 for r in runs[0])
    y = model(np.array([[0.5, 0.25, 0.0]], dtype=np.float32))
    assert y.shape == (1, 3) and abs(y.sum() - 1) < 1e-6          # a classifier: softmax by default


def test_argmax_takes_the_next_best_when_the_best_is_blocked() -> None:
    plan = plan_of(dnn_program(select="argmax", rules="rule NoForward { block Act(Forward) }\n"))
    rs = run_episodes(plan, get_env("test-seq"), [fixed_scores(0.6, 0.3, 0.1)],
                      RunOptions(episodes=2, trace=True, engine="scalar"))
    for r in rs:
        lines = [x for x in r.trace if x.get("event") == "Act"]
        assert {x["payload"]["action"] for x in lines} == {"Left"}
        assert all(x["choice"]["payload"]["action"] == "Forward" and x["changed_by"] == ["NoForward"] for x in lines)
        assert r.overrides == {"NoForward": 40}


@pytest.mark.parametrize("blocked", [None, "Right"])
def test_sample_draws_from_the_renormalized_scores(blocked: str | None) -> None:
    rules = f"rule NoRight {{ block Act({blocked}) }}\n" if blocked else ""
    plan = plan_of(dnn_program(select="sample", rules=rules))
    rs = run_episodes(plan, get_env("test-seq"), [fixed_scores(0.5, 0.3, 0.2)],
                      RunOptions(episodes=64, seed=11, batch=64, trace=True, env_options={"steps": "50"}))
    counts = Counter(a for ep in acts(rs) for a, _ in ep)
    names = ["Forward", "Left", "Right"] if not blocked else ["Forward", "Left"]
    probs = np.array([0.5, 0.3, 0.2][: len(names)])
    probs = probs / probs.sum()
    observed = np.array([counts[k] for k in names])
    assert observed.sum() == 64 * 50 and (blocked is None or counts[blocked] == 0)
    assert stats.chisquare(observed, probs * observed.sum()).pvalue > 1e-3


def test_nan_from_the_model_is_an_outcome() -> None:
    plan = plan_of(dnn_program())
    nan = CallableModel(lambda x: np.full((x.shape[0], 3), np.nan))
    for engine in ("scalar", "batch"):
        rs = run_episodes(plan, get_env("test-seq"), [nan], RunOptions(episodes=2, engine=engine, batch=2))
        assert [r.outcome for r in rs] == ["nan", "nan"] and "Policy" in rs[0].message


@pytest.mark.filterwarnings("ignore::DeprecationWarning")   # torch.jit's own deprecation notice
def test_model_shape_errors_name_the_event_and_sizes(tmp_path: Path, tiny_model: Path) -> None:
    plan = plan_of(ACT.replace("real[2]", "real[5]") + "dnn Policy: Observe -> Act { }\n")
    with pytest.raises(ModelError, match=r"takes 3 inputs, but its input event `Observe` has 6 \(x: 5, t: 1\)"):
        load_model(tiny_model, plan.dnns[0])
    scripted = tmp_path / "scripted.pt"
    torch.jit.script(torch.nn.Sequential(torch.nn.Linear(6, 3), torch.nn.Softmax(dim=-1))).save(str(scripted))
    assert load_model(scripted, plan.dnns[0], allow_torchscript=True)(np.zeros((2, 6), dtype=np.float32)).shape == (2, 3)
    with pytest.raises(ModelError, match="does not accept 3 inputs"):
        load_model(scripted, plan_of(dnn_program()).dnns[0], allow_torchscript=True)



class _Carry(torch.nn.Module):
    """A scripted model that keeps its last input in double precision (like Aurora's rate model)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.double()[:, :3] * 1.0


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_gets_float64_when_it_accepts_it(tmp_path: Path) -> None:
    plan = plan_of(ACT.replace("real[2]", "real[5]") + "dnn Policy: Observe -> Act { }\n")
    x = np.full((1, 6), 1 + 1e-12)                          # not representable in float32
    carry, linear = tmp_path / "carry.pt", tmp_path / "linear.pt"
    torch.jit.script(_Carry()).save(str(carry))
    torch.jit.script(torch.nn.Sequential(torch.nn.Linear(6, 3))).save(str(linear))
    m64, m32 = (load_model(carry, plan.dnns[0], allow_torchscript=True),
                load_model(linear, plan.dnns[0], allow_torchscript=True))
    assert (m64.dtype, m32.dtype) == (np.float64, np.float32)
    assert m64(x)[0, 0] == 1 + 1e-12                          # the double came through unrounded
    assert m32(x).shape == (1, 3)

# ---------------------------------------------------------------- modifiers and proxies

RATE = """const CAP = 5
input event Reading(x: real 0..10)
event Rate(r: real 0..10)
scenario Send { loop { o = wait Reading
  request Rate(r = o.x) wait Rate } }
property Bound { loop { r = wait Rate
  assert r.r <= CAP, "over the cap" } }
"""
CAP = """modifier Cap { state s { modify Rate as u if u.r > CAP -> Rate(r = min(u.r, CAP)) } }
"""


def test_rate_cap_modifier_in_both_engines() -> None:
    opts = dict(episodes=4, seed=2, batch=4, trace=True, env_options={"steps": "40"})
    capped = {e: run_episodes(plan_of(RATE + CAP), get_env("random"), [], RunOptions(engine=e, **opts))
              for e in ("scalar", "batch")}
    assert [r.trace for r in capped["scalar"]] == [r.trace for r in capped["batch"]]
    rates = [line for r in capped["scalar"] for line in r.trace if line.get("event") == "Rate"]
    assert rates and all(line["payload"]["r"] <= 5 for line in rates)
    changed = [line for line in rates if "proposed" in line]
    assert changed and all(line["changed_by"] == ["Cap"] and line["proposed"]["payload"]["r"] > 5 for line in changed)
    assert sum(r.overrides.get("Cap", 0) for r in capped["scalar"]) == len(changed)
    assert not any(r.violations for r in capped["scalar"])
    free = run_episodes(plan_of(RATE), get_env("random"), [], RunOptions(**opts))
    assert sum(r.violations.get("Bound", 0) for r in free) > 0


def test_blocked_modification_ends_the_episode() -> None:
    plan = plan_of("""event A
event B
scenario S { request A }
scenario NoB { block B until A }
modifier M { state s { modify A -> B } }
""")
    r = run_one(plan)
    assert r.outcome == "blocked-modification" and "produced B, blocked by NoB" in r.message


class RecordedScores:
    """A recorded DNN: at step t the confident action is t % 3 (score 0.8), the others 0.1."""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t = np.rint(x[:, 2] * 1000).astype(int)
        y = np.full((x.shape[0], 3), 0.1)
        y[np.arange(x.shape[0]), t % 3] = 0.8
        return y


def conservative(form: str) -> Any:
    text = re.sub(r"select \w+", "select sample", (ROOT / f"rules/turtlebot/conservative_{form}.bp").read_text())
    text = text.replace("lidar: real[7] 0..1, heading: real 0..1, distance: real 0..2", "x: real[2] 0..1, t: real")
    return plan_of(text, f"conservative_{form}.bp")


def test_proxy_and_modifier_conservative_rules_give_the_same_actions() -> None:
    traces = {}
    for form in ("modifier", "proxy"):
        plan = conservative(form)
        for engine in ("scalar", "batch"):
            rs = run_episodes(plan, get_env("test-seq"), [CallableModel(RecordedScores())],
                              RunOptions(episodes=6, seed=5, batch=3, trace=True, engine=engine))
            traces[form, engine] = acts(rs)
            assert all(r.overrides.get("ConservativeAction", 0) > 0 for r in rs)
    expected = [[("Forward Left Right".split()[t % 3], 0.8) for t in range(40)]] * 6
    assert all(t == expected for t in traces.values())


def test_engines_agree_on_the_turtlebot_rules() -> None:
    w = np.random.default_rng(1).normal(size=(3, 9)) * 3

    def policy(x: np.ndarray) -> np.ndarray:          # batch-invariant, so both engines see the same bits
        z = (x[:, None, :].astype(np.float64) * w[None]).sum(-1)
        e = np.exp(z - z.max(1, keepdims=True))
        return e / e.sum(1, keepdims=True)

    for name in ("guarded", "conservative_proxy", "conflict"):
        plan = plan_file(ROOT / f"rules/turtlebot/{name}.bp")
        out = [run_episodes(plan, get_env("turtlebot"), [CallableModel(policy)],
                            RunOptions(episodes=5, seed=9, batch=5, trace=True, engine=e,
                                       env_options={"step_limit": "150"})) for e in ("scalar", "batch")]
        for a, b in zip(*out, strict=True):
            assert (a.outcome, a.message, a.events, a.overrides, a.violations) == \
                (b.outcome, b.message, b.events, b.overrides, b.violations)
            assert a.trace == b.trace


# ---------------------------------------------------------------- the Turtlebot agent, wrapped

@pytest.mark.parametrize("select", ["argmax", "sample"])
def test_wrapped_turtlebot_agent_without_rules_is_the_raw_agent(select: str) -> None:
    from bpc.casestudies.turtlebot.policy import load_policy
    from bpc.casestudies.turtlebot.train import run_episodes as raw_episodes
    from bpc.casestudies.turtlebot.train import torch_prob_fn

    torch.set_num_threads(1)
    text = re.sub(r"select \w+", f"select {select}", (ROOT / "rules/turtlebot/plain.bp").read_text())
    text = re.sub(r"agent-\d+", "agent-08", text)
    plan = plan_of(text, str(ROOT / "rules/turtlebot/plain.bp"))
    from bpc.runtime import load_models

    models = load_models(plan)
    raw_model = load_policy(ROOT / "models/turtlebot/agent-08.pt")
    names = ("running", "goal", "collision", "timeout")
    for engine, batch in (("batch", 8), ("scalar", 1)):
        mine = run_episodes(plan, get_env("turtlebot"), models,
                            RunOptions(episodes=8, seed=0, batch=batch, engine=engine, env_options={"step_limit": "300"}))
        raw = raw_episodes(torch_prob_fn(raw_model), 8, 0, 300, batch=batch, greedy=select == "argmax")
        assert [(r.outcome, r.env_steps) for r in mine] == [(names[o], s) for o, s in zip(raw.outcomes, raw.steps,
                                                                                        strict=True)]


# ---------------------------------------------------------------- the shield

class Corridor(gym.Env):  # type: ignore[type-arg]
    """Position 0..10; action 0 forward, 1 back, 2 stay; reaching 10 ends the episode (a crash)."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.pos, self.t = 0, 0
        return np.array([0.0], dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.pos = min(10, max(0, self.pos + (1, -1, 0)[int(action)]))
        self.t += 1
        return np.array([self.pos / 10], dtype=np.float32), 1.0, self.pos >= 10, self.t >= 30, {}


SHIELD = """enum Action { Forward, Back, Stay }
input event Observe(x: real 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { }
rule Wall { when Observe as o if o.x >= 0.5 block Act(Forward) }
"""


class AlwaysForward:
    """A stand-in for a stable-baselines3 model: ``predict(obs) -> (action, state)``."""

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[int, None]:
        return 0, None


def test_shield_keeps_a_policy_off_the_wall(tmp_path: Path) -> None:
    path = tmp_path / "wall.bp"
    path.write_text(SHIELD)
    env = Shield(Corridor(), path)
    obs, _ = env.reset(seed=0)
    policy, changed, positions = AlwaysForward(), 0, []
    for _ in range(30):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        positions.append(env.unwrapped.pos)
        if info["shield"]["changed_by"]:
            assert info["shield"]["changed_by"] == ["Wall"] and info["shield"]["executed"] == 1
            changed += 1
        if terminated or truncated:
            break
    assert max(positions) <= 6 and changed >= 10 and not terminated and env.overrides["Wall"] == changed


def test_shield_raises_on_deadlock() -> None:
    program = lower(check_source(SHIELD + "rule Cornered { when Observe as o if o.x >= 0.5 "
                                          "block Act(Back), Act(Stay) }\n"))
    env = Shield(Corridor(), program)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ShieldDeadlock, match="Act"):
        for _ in range(10):
            obs, *_ = env.step(0)
    passing = Shield(Corridor(), program, on_deadlock="pass")
    passing.reset(seed=0)
    infos = [passing.step(0)[4]["shield"] for _ in range(8)]
    assert any(i["deadlock"] for i in infos)


# ---------------------------------------------------------------- the command line

def cli(*argv: str) -> int:
    p = argparse.ArgumentParser(prog="bpc")
    add_parser(p.add_subparsers(dest="command"))
    return execute(p.parse_args(["run", *argv]))


def test_cli_standalone_prints_events_and_how_it_ended(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(str(ROOT / "rules/examples/hot_cold.bp"), "--seed", "0") == 0
    out = capsys.readouterr().out
    assert "terminated after 6 events" in out and out.count("HOT") == 3
    assert cli(str(ROOT / "rules/examples/hot_cold.bp"), "--seed", "1") == 1
    assert "deadlock after" in capsys.readouterr().out


def test_cli_reports_bad_models_as_input_errors(tmp_path: Path, tiny_model: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "p.bp"
    prog.write_text(ACT.replace("real[2]", "real[4]") + f'dnn Policy: Observe -> Act {{ model "{tiny_model}" }}\n')
    assert cli(str(prog), "--env", "test-seq", "--episodes", "1") == 2
    assert "`Observe` has 5 (x: 4, t: 1)" in capsys.readouterr().err


def test_cli_env_options_are_checked(capsys: pytest.CaptureFixture[str]) -> None:
    turtle = str(ROOT / "rules/turtlebot/plain.bp")
    assert cli(turtle, "--episodes", "1", "--env-opt", "step_limt=50") == 2
    err = capsys.readouterr().err
    assert "no option `step_limt`; did you mean `step_limit`?" in err and "Traceback" not in err
    assert cli(turtle, "--episodes", "1", "--env-opt", "step_limit=abc") == 2
    err = capsys.readouterr().err
    assert "cannot run this program with step_limit=abc: invalid literal" in err
    assert cli(turtle, "--episodes", "1", "--env-opt", "step_limit=5", "--quiet") == 0


def test_resume_after_an_interruption_gives_the_same_bytes(tmp_path: Path, tiny_model: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    prog = tmp_path / "p.bp"
    prog.write_text(dnn_program(tiny_model, rules="rule NoLeft { when Observe as o if o.t > 0.01 "
                                                  "block Act(Left) }\n"))
    args = [str(prog), "--env", "test-seq", "--episodes", "10", "--batch", "4", "--trace", "-q", "--seed", "3"]
    assert cli(*args, "--out", str(tmp_path / "a")) == 0
    real_write, calls = RunWriter.write, [0]

    def interrupted(self: RunWriter, r: Any) -> None:
        calls[0] += 1
        if calls[0] == 6:
            raise KeyboardInterrupt
        real_write(self, r)

    monkeypatch.setattr(RunWriter, "write", interrupted)
    assert cli(*args, "--out", str(tmp_path / "b")) == 130
    monkeypatch.setattr(RunWriter, "write", real_write)
    with open(tmp_path / "b" / "episodes.csv", "a") as f:
        f.write("5,8,do")                                   # a row cut short
    assert cli(*args, "--out", str(tmp_path / "b"), "--resume") == 0
    for name in ("episodes.csv", "trace.jsonl", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert (tmp_path / "a" / "episodes.csv").read_text().count("\n") == 11


class _OutOfDomain:
    """Delivers x = 2 for an input declared `real 0..1`, then x = 0.5: one bad input per episode."""

    def __init__(self, program: Any, options: Any) -> None:
        self.t = 0

    def reset(self, seed: int | None) -> dict[str, dict[str, Any]]:
        self.t = 0
        return {"O": {"x": 2.0}}

    def step(self, output: Any) -> tuple[dict[str, dict[str, Any]], bool, dict[str, Any]]:
        self.t += 1
        return {"O": {"x": 0.5}}, self.t >= 3, {"outcome": "done"} if self.t >= 3 else {}


def test_inputs_outside_their_domain_are_reported() -> None:
    """`bpc check` proved the program for declared domains only: the runtime says when reality leaves them."""
    from bpc.runtime import register_env

    register_env("test-out-of-domain", single=lambda program, options: _OutOfDomain(program, options))
    plan = plan_of("input event O(x: real 0..1)\nscenario S { loop { wait O } }\n", "dom.bp")
    for engine in ("scalar", "batch"):
        rs = run_episodes(plan, get_env("test-out-of-domain"), [], RunOptions(episodes=2, seed=0, batch=2,
                                                                              engine=engine))
        assert [r.violations.get("input-domain") for r in rs] == [1, 1], engine
        assert all(r.failed for r in rs)


def test_env_factory_from_the_working_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`--env module:Factory` finds module.py in the current folder; a 3-argument factory is vectorized."""
    (tmp_path / "myenvs.py").write_text("from bpc.casestudies.turtlebot.runtime_env import TurtlebotVec as Vec\n"
                                        "def bad(program):\n    return None\n")
    from bpc.runtime import load_models

    monkeypatch.chdir(tmp_path)
    entry = get_env("myenvs:Vec")
    assert entry.vec is not None and entry.single is None
    plan = plan_file(ROOT / "rules/turtlebot/plain.bp")
    rs = run_episodes(plan, entry, load_models(plan), RunOptions(episodes=2, seed=0, batch=2,
                                                                 env_options={"step_limit": "40"}))
    assert len(rs) == 2 and all(r.env_steps > 0 for r in rs)
    from bpc.runtime.env import EnvNotFound

    with pytest.raises(EnvNotFound, match="must take"):
        get_env("myenvs:bad")


HOT_END = """event A
event B
scenario Obliged { wait A hot
  request B }
scenario Once { request B }
"""


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_terminating_while_hot_is_a_liveness_violation(engine: str) -> None:
    rs = run_episodes(plan_of(HOT_END), None, [], RunOptions(episodes=2, engine=engine, batch=2))
    for r in rs:
        assert (r.outcome, r.hot, r.violations) == ("terminal", ["Obliged"], {"Obliged": 1})
        assert r.message == "terminated while hot: Obliged" and r.failed


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_an_episode_cut_while_hot_lists_it_without_a_violation(engine: str) -> None:
    text = ACT + """dnn Policy: Observe -> Act { }
scenario Eventually { loop { wait Act(Left) hot
  wait Act(Right) } }
"""
    rs = run_episodes(plan_of(text), get_env("test-seq"), [fixed_scores(0.6, 0.3, 0.1)],
                      RunOptions(episodes=2, engine=engine, batch=2, env_options={"steps": "5"}))
    # argmax always says Forward: Eventually stays hot until the environment ends the episode
    assert [(r.outcome, r.hot, r.violations) for r in rs] == [("done", ["Eventually"], {})] * 2


def test_cli_summary_quotes_the_first_failed_episode(capsys: pytest.CaptureFixture[str]) -> None:
    conflict = str(ROOT / "rules/turtlebot/conflict.bp")
    assert cli(conflict, "--env", "random", "--episodes", "3") == 1
    out = capsys.readouterr().out
    assert "first failed episode 0, deadlock (and 2 more failed episodes):" in out
    assert "requested by Policy, blocked by ObstacleAhead" in out


def test_cli_standalone_hot_termination_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "hot.bp"
    prog.write_text(HOT_END)
    assert cli(str(prog)) == 1
    out = capsys.readouterr().out
    assert "terminated while hot: Obliged (a liveness violation)" in out
    assert "violations (failed assertions, terminated while hot): Obliged 1" in out
