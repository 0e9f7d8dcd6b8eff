"""bpc.runtime: execute lowered .bp programs with concrete payloads, DNNs and environments.

Two engines share one plan (:mod:`.plan`) and one semantics: :class:`Executor` runs one episode (the
reference, and the fast incremental path for programs whose events are all known at compile time);
:class:`BatchExecutor` runs N episodes in lockstep with numpy, one model forward per step for all of
them.  :func:`run_episodes` picks between them; :class:`Shield` guards any gymnasium environment.

    from bpc.runtime import run_file
    results = run_file("rules/turtlebot/guarded.bp", episodes=10)

Import-light on purpose: importing this package loads nothing but this file.  Each public name is
loaded from its module on first use (module ``__getattr__``, PEP 562), so ``from bpc.runtime import
compile_plan`` loads no numpy or numba (which :mod:`.batch` and :mod:`.kernels` need), and torch and
gymnasium load only when a model or the shield is used.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .batch import BatchExecutor
    from .compile import Compiled, compile_plan, compile_text, plan_of
    from .dnn import CallableModel, ModelError, load_model
    from .env import Environment, OutputBatch, VecEnvironment, get_env, known_envs, register_env
    from .executor import EpisodeResult, Executor
    from .plan import Plan, PlanError, build_plan
    from .runner import RunOptions, load_models, run_episodes
    from .selection import UniformStream, episode_generator
    from .shield import Shield, ShieldDeadlock
    from .values import Event

# public name -> the submodule that defines it (loaded on first access)
_LAZY = {
    "BatchExecutor": "batch",
    "Compiled": "compile", "compile_plan": "compile", "compile_text": "compile", "plan_of": "compile",
    "CallableModel": "dnn", "ModelError": "dnn", "load_model": "dnn",
    "Environment": "env", "OutputBatch": "env", "VecEnvironment": "env", "get_env": "env",
    "known_envs": "env", "register_env": "env",
    "EpisodeResult": "executor", "Executor": "executor",
    "Plan": "plan", "PlanError": "plan", "build_plan": "plan",
    "RunOptions": "runner", "load_models": "runner", "run_episodes": "runner",
    "UniformStream": "selection", "episode_generator": "selection",
    "Shield": "shield", "ShieldDeadlock": "shield",
    "Event": "values",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value          # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


def run_file(path: str | Path, *, env: str | None = None, episodes: int = 1, seed: int = 0,
             models: dict[str, Any] | None = None, sets: dict[str, Any] | None = None,
             **options: Any) -> list[EpisodeResult]:
    """Compile and run a .bp file (the Python twin of `bpc run`); ``options`` go to :class:`RunOptions`."""
    from .compile import compile_plan
    from .env import get_env
    from .runner import RunOptions, load_models, run_episodes

    plan = compile_plan(path, sets)
    entry = None
    if plan.inputs:
        name = env or plan.program.environment
        if name is None:
            raise ValueError(f"{path} has input events: pass env=NAME")
        entry = get_env(name)
    return run_episodes(plan, entry, load_models(plan, models), RunOptions(episodes=episodes, seed=seed, **options))


__all__ = [
    "BatchExecutor", "CallableModel", "Compiled", "Environment", "EpisodeResult", "Event", "Executor",
    "ModelError", "OutputBatch", "Plan", "PlanError", "RunOptions", "Shield", "ShieldDeadlock", "UniformStream",
    "VecEnvironment", "build_plan", "compile_plan", "compile_text", "episode_generator", "get_env", "known_envs",
    "load_model", "load_models", "plan_of", "register_env", "run_episodes", "run_file",
]
