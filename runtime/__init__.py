"""bpc.runtime: execute lowered .bp programs with concrete payloads, DNNs and environments.

Two engines share one plan (:mod:`.plan`) and one semantics: :class:`Executor` runs one episode (the
reference, and the fast incremental path for programs whose events are all known at compile time);
:class:`BatchExecutor` runs N episodes in lockstep with numpy, one model forward per step for all of
them.  :func:`run_episodes` picks between them; :class:`Shield` guards any gymnasium environment.

    from bpc.runtime import run_file
    results = run_file("rules/turtlebot/guarded.bp", episodes=10)

Import-light on purpose: torch and gymnasium load only when a model or the shield is used.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .batch import BatchExecutor
from .dnn import CallableModel, ModelError, load_model
from .env import Environment, OutputBatch, VecEnvironment, get_env, known_envs, register_env
from .executor import EpisodeResult, Executor
from .plan import Plan, PlanError, build_plan
from .runner import RunOptions, load_models, run_episodes
from .selection import UniformStream, episode_generator
from .values import Event

if TYPE_CHECKING:
    from .shield import Shield, ShieldDeadlock


def __getattr__(name: str) -> Any:
    if name in ("Shield", "ShieldDeadlock"):
        from . import shield

        return getattr(shield, name)
    raise AttributeError(name)


def run_file(path: str | Path, *, env: str | None = None, episodes: int = 1, seed: int = 0,
             models: dict[str, Any] | None = None, sets: dict[str, Any] | None = None,
             **options: Any) -> list[EpisodeResult]:
    """Compile and run a .bp file (the Python twin of `bpc run`); ``options`` go to :class:`RunOptions`."""
    from bpc.compiler.frontend import load
    from bpc.compiler.lower import lower

    plan = build_plan(lower(load(path, sets)[1]))
    entry = None
    if plan.inputs:
        name = env or plan.program.environment
        if name is None:
            raise ValueError(f"{path} has input events: pass env=NAME")
        entry = get_env(name)
    return run_episodes(plan, entry, load_models(plan, models), RunOptions(episodes=episodes, seed=seed, **options))


__all__ = [
    "BatchExecutor", "CallableModel", "Environment", "EpisodeResult", "Event", "Executor", "ModelError",
    "OutputBatch", "Plan", "PlanError", "RunOptions", "Shield", "ShieldDeadlock", "UniformStream",
    "VecEnvironment", "build_plan", "episode_generator", "get_env", "known_envs", "load_model", "load_models",
    "register_env", "run_episodes", "run_file",
]
