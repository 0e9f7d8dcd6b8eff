"""The batched engine against the scalar reference: the same traces on every shipped and documented
program, several seeds, random inputs and a batch-invariant stand-in for every DNN.

The batched engine is the one `bpc run` uses for many episodes and is the one that gets optimized; the
scalar executor is the plain reading of the semantics.  Any difference in outcome, message, counts or
trace (event by event, with payloads, who changed what and why) is a bug in one of them.
"""

from __future__ import annotations

import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from bpc.compiler.diagnostics import CompileError
from bpc.compiler.frontend import check_source
from bpc.runtime import CallableModel, RunOptions, load_models
from bpc.runtime.batchplan import batch_program
from bpc.runtime.compile import compile_plan, compile_text, plan_of
from bpc.runtime.env import get_env
from bpc.runtime.exprs import Unsupported
from bpc.runtime.plan import Plan, PlanError
from bpc.runtime.runner import run_episodes

ROOT = Path(__file__).resolve().parent.parent
PROGRAMS = sorted([*ROOT.glob("rules/examples/*.bp"), *ROOT.glob("rules/turtlebot/*.bp"),
                   *ROOT.glob("tests/cases/language/*.bp")])


def load_text(text: str) -> Any:
    return check_source(text, "<test>")


def stand_in(plan: Plan, d: int, seed: int) -> CallableModel:
    """Row by row the same bits whatever the batch: a fixed random linear map, softmax for classifiers,
    squashed into (0, 1) for regressions (so outputs stay inside typical declared domains)."""
    dp = plan.dnns[d]
    w = np.random.default_rng(seed + d).normal(size=(max(dp.n_out, 1), dp.n_in)) * 3

    def fn(x: np.ndarray) -> np.ndarray:
        z = (x[:, None, :].astype(np.float64) * w[None]).sum(-1)
        if dp.classifier is not None:
            e = np.exp(z - z.max(1, keepdims=True))
            return e / e.sum(1, keepdims=True)
        return 1 / (1 + np.exp(-z))

    return CallableModel(fn)


def run(plan: Plan, engine: str, seed: int, env: str | None, env_options: dict[str, str]) -> list[Any]:
    models = [stand_in(plan, d, seed) for d in range(len(plan.dnns))]
    opts = RunOptions(episodes=6, seed=seed, batch=6, trace=True, engine=engine, max_events=400,
                      env_options=env_options, record=True)
    return run_episodes(plan, get_env(env) if env else None, models, opts)


@pytest.mark.parametrize("path", PROGRAMS, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_batched_engine_is_the_scalar_engine(path: Path) -> None:
    plan = compile_plan(path)
    env: str | None
    try:
        batch_program(plan)
    except Unsupported as exc:                      # `bpc run` takes the scalar engine for these
        pytest.skip(f"not batched: {exc}")
    if plan.program.environment == "turtlebot":
        env, env_options = "turtlebot", {"step_limit": "60"}
    elif plan.program.environment is not None:
        pytest.skip("the Aurora environment is compared in tests/test_aurora_rules.py")
    elif plan.inputs:
        env, env_options = "random", {"steps": "40"}
    else:
        env, env_options = None, {}
    for seed in (0, 7):
        a_all = run(plan, "scalar", seed, env, env_options)
        b_all = run(plan, "batch", seed, env, env_options)
        assert sum(r.events for r in a_all) > 0
        for a, b in zip(a_all, b_all, strict=True):
            assert (a.outcome, a.message, a.events, a.env_steps, a.overrides, a.violations, a.hot) == \
                (b.outcome, b.message, b.events, b.env_steps, b.overrides, b.violations, b.hot)
            assert a.trace == b.trace
            assert a.triggered is not None and [str(e) for e in a.triggered] == [str(e) for e in b.triggered or []]


CHAINED = """input  event In(x: real 0..1)
output event A(v: real 0..1)
output event B(v: real 0..1)
event Tick
scenario Send { loop { o = wait In
  request A(v = o.x) wait B } }
scenario Ticks { loop { wait In
  request Tick } }
modifier Swap { state s { modify A as a if a.v > 0.5 -> B(v = a.v) } }
modifier Cap  { state s {
  modify B as b if b.v > 0.8 -> B(v = 0.8)
  on Tick -> t }
  state t { on Tick -> s } }
property Bound { loop { e = wait B
  assert e.v <= 0.8, "over" } }
"""


def test_engines_agree_on_chained_modifiers() -> None:
    """A later modifier sees the type an earlier one made (Swap turns A into B, Cap caps B when on)."""
    plan = plan_of(load_text(CHAINED))
    for seed in (0, 3):
        a_all = run(plan, "scalar", seed, "random", {"steps": "30"})
        b_all = run(plan, "batch", seed, "random", {"steps": "30"})
        capped = [ln for r in a_all for ln in r.trace if ln.get("changed_by") == ["Swap", "Cap"]]
        assert capped and all(ln["payload"]["v"] == 0.8 for ln in capped)
        assert any(r.violations for r in a_all)             # Cap is off every other Tick
        for a, b in zip(a_all, b_all, strict=True):
            assert (a.outcome, a.events, a.overrides, a.violations) == (b.outcome, b.events, b.overrides, b.violations)
            assert a.trace == b.trace
            assert a.triggered is not None and [str(e) for e in a.triggered] == [str(e) for e in b.triggered or []]


def test_per_automaton_transitions_match_the_stacked_table() -> None:
    """Programs where padding every automaton to the largest would cost too much take one gather per
    automaton instead of the stacked table; both give the same runs."""
    plan = compile_plan(ROOT / "rules/turtlebot/guarded.bp")
    stacked = run(plan, "batch", 3, "turtlebot", {"step_limit": "60"})
    bp = batch_program(plan)
    assert bp.TT is not None
    bp.TT = None
    try:
        each = run(plan, "batch", 3, "turtlebot", {"step_limit": "60"})
    finally:
        from bpc.runtime import batchplan as batch_mod

        batch_mod._PROGRAMS.pop(id(plan), None)           # later runs rebuild the table
    assert [r.trace for r in stacked] == [r.trace for r in each]


# ------------------------------------------------------------------ mutated programs, both engines
NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d+)?(?![\w.])")
COMPARE = re.compile(r"<=|>=|<|>")


def _mutate(text: str, rnd: random.Random) -> str:
    """Change thresholds and comparisons: a program that still compiles but takes other paths."""
    def number(m: re.Match[str]) -> str:
        if rnd.random() > 0.3:
            return m.group(0)
        x = float(m.group(0))
        y = rnd.choice([0, 1, 2, 3, x / 2, x * 2, x + 1]) if "." not in m.group(0) else rnd.choice([0.0, 0.1, 0.3, 0.5, 0.9, x * 1.5])
        return str(int(y)) if "." not in m.group(0) else f"{y:.3f}"

    def compare(m: re.Match[str]) -> str:
        return rnd.choice(["<", "<=", ">", ">="]) if rnd.random() < 0.3 else m.group(0)

    lines = []
    for line in text.split("\n"):
        code, sep, comment = line.partition("#")
        if "model" not in code and ".." not in code:          # keep model paths and declared domains
            code = COMPARE.sub(compare, NUMBER.sub(number, code))
        lines.append(code + sep + comment)
    return "\n".join(lines)


@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(st.sampled_from(PROGRAMS), st.randoms(use_true_random=False), st.integers(0, 5))
def test_engines_agree_on_mutated_programs(path: Path, rnd: random.Random, seed: int) -> None:
    text = _mutate(path.read_text(), rnd)
    try:
        plan = compile_text(text, str(path))
        batch_program(plan)
    except (CompileError, PlanError, Unsupported):
        assume(False)
        return
    if plan.program.environment not in (None, "turtlebot"):
        assume(False)
    env = "turtlebot" if plan.program.environment == "turtlebot" else ("random" if plan.inputs else None)
    opts = {"step_limit": "25"} if env == "turtlebot" else {"steps": "15"}
    a_all = run(plan, "scalar", seed, env, opts)
    b_all = run(plan, "batch", seed, env, opts)
    for a, b in zip(a_all, b_all, strict=True):
        assert (a.outcome, a.message, a.events, a.env_steps, a.overrides, a.violations, a.hot) == \
            (b.outcome, b.message, b.events, b.env_steps, b.overrides, b.violations, b.hot)
        assert a.trace == b.trace


# ------------------------------------------------------------------ the fused paths of the batched engine
GUARDED = (ROOT / "rules/turtlebot/guarded.bp").read_text()
PICKS = [
    "modify Act as a if a.score < THRESHOLD -> pick Act as b if b.score >= THRESHOLD else a",
    "modify Act as a if a.score < 0.5 -> pick Act(Left) else a",                    # a constant candidate test
    "modify Act as a -> pick Act as b if a.score < 0.4",                             # reads the source only
    "modify Act as a -> pick Act as b if b.score > a.score else a",                  # both
    "modify Act as a if a.action == Forward -> pick Act as b if b.action != Forward",
    "modify Act as a -> pick Act as b if b.score > 2",                               # never: the event stays
]


@pytest.mark.parametrize("clause", PICKS, ids=range(len(PICKS)))
def test_engines_agree_on_every_form_of_a_fast_pick(clause: str) -> None:
    text = re.sub(r"modify Act as a if a\.score < THRESHOLD -> pick [^\n]*", clause, GUARDED)
    assert clause in text
    plan = plan_of(load_text(text))
    (r,) = [r for _, states in batch_program(plan).mod_states for _, rules in states for _, r, _ in rules]
    assert r.fast is not None                                   # the kernel path, not the general one
    for seed in (0, 1):
        a_all = run(plan, "scalar", seed, "turtlebot", {"step_limit": "40"})
        b_all = run(plan, "batch", seed, "turtlebot", {"step_limit": "40"})
        for a, b in zip(a_all, b_all, strict=True):
            assert (a.outcome, a.message, a.events, a.overrides, a.violations) == \
                (b.outcome, b.message, b.events, b.overrides, b.violations)
            assert a.trace == b.trace


@pytest.mark.parametrize("name", ["guarded", "conflict", "obstacle_ahead", "avoid_turning"])
def test_override_counts_do_not_depend_on_tracing(name: str) -> None:
    """Without a trace the batched engine credits blocks straight into the counts (no per-rule masks)."""
    path = ROOT / "rules/turtlebot" / f"{name}.bp"
    plan = compile_text(path.read_text(), str(path))
    models = load_models(plan)                                  # the real agent: the rules do override it
    got = []
    for trace in (False, True):
        opts = RunOptions(episodes=8, seed=4, batch=8, trace=trace, engine="batch", max_events=2000,
                          env_options={"step_limit": "120"})
        got.append([(r.outcome, r.events, r.overrides) for r in run_episodes(plan, get_env("turtlebot"), models, opts)])
    assert got[0] == got[1]
    assert sum(sum(o.values()) for _, _, o in got[0]) > 0
