"""The Turtlebot world as a `bpc run` environment (``--env turtlebot``).

Input event ``Observe(lidar: real[7], heading: real, distance: real)`` (the world's 9 features, as
float32 like the raw agent sees them), output event ``Act(action: Action{Forward, Left, Right}, ...)``
mapped by member name to the world's actions (0 Forward, 1 Left, 2 Right).  Episode ``j`` of a run
seeded ``s`` is the world seeded ``s + j`` (as in :func:`.train.run_episodes`), and the agent's
sampling draws from that world's generator, so ``rules/turtlebot/plain.bp`` replays the raw agent's
evaluation exactly.  Options: ``step_limit`` (1500, the paper's evaluation), ``input``, ``output``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bpc.compiler.ir import Program
from bpc.runtime.env import EnvEntry, OutputBatch

from .world import ACTION_NAMES, EVAL_STEP_LIMIT, N_RAYS, OUTCOME_NAMES, World

_OUTCOMES = np.array(OUTCOME_NAMES, dtype=object)


def _obs_dict(obs: np.ndarray, name: str) -> dict[str, dict[str, np.ndarray]]:
    o = obs.astype(np.float32).astype(np.float64)
    return {name: {"lidar": o[:, :N_RAYS], "heading": o[:, N_RAYS], "distance": o[:, N_RAYS + 1]}}


class TurtlebotVec:
    """N Turtlebot worlds (VecEnvironment protocol of :mod:`bpc.runtime.env`)."""

    def __init__(self, program: Program | None, n: int, options: Mapping[str, str] | None = None) -> None:
        options = options or {}
        self.num_envs = n
        self.input = str(options.get("input", "Observe"))
        self.output = str(options.get("output", "Act"))
        self.world = World(n, step_limit=int(options.get("step_limit", EVAL_STEP_LIMIT)), auto_reset=False)
        if program is not None and self.input not in program.events:
            raise ValueError(f"the turtlebot environment delivers `{self.input}`, which the program does not declare")

    def reset(self, seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
        obs = self.world.reset(rngs=[np.random.default_rng(int(s)) for s in seeds])
        return _obs_dict(obs, self.input)

    def selection_generators(self) -> list[np.random.Generator]:
        return self.world.rngs

    def step(self, rows: np.ndarray, outputs: OutputBatch
             ) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray, dict[str, Any]]:
        actions = np.zeros(self.num_envs, dtype=np.int64)
        members = outputs.enums.get("action", ACTION_NAMES)
        lookup = np.array([ACTION_NAMES.index(m) for m in members], dtype=np.int64)
        if "action" in outputs.fields and len(rows):
            actions[rows] = lookup[np.asarray(outputs.fields["action"], dtype=np.int64)]
        r = self.world.step(actions)
        done = r.outcome[rows] != 0
        info = {"outcome": _OUTCOMES[r.outcome[rows]], "reward": r.reward[rows]}
        obs = _obs_dict(r.obs[rows], self.input)
        return obs, done, info


class TurtlebotSingle:
    """One Turtlebot world (Environment protocol), the same episodes as row i of :class:`TurtlebotVec`."""

    def __init__(self, program: Program | None, options: Mapping[str, str] | None = None) -> None:
        self.vec = TurtlebotVec(program, 1, options)

    def reset(self, seed: int | None) -> dict[str, dict[str, Any]]:
        obs = self.vec.reset([0 if seed is None else seed])
        return {k: _row(v) for k, v in obs.items()}

    def selection_generator(self) -> np.random.Generator:
        return self.vec.world.rngs[0]

    def step(self, output: Any) -> tuple[dict[str, dict[str, Any]], bool, dict[str, Any]]:
        member = output.p["action"].member if output is not None else "Forward"
        ob = OutputBatch([self.vec.output], {"action": np.array([0])}, {"action": (member,)})
        obs, done, info = self.vec.step(np.array([0]), ob)
        return ({k: _row(v) for k, v in obs.items()}, bool(done[0]),
                {"outcome": str(info["outcome"][0]), "reward": float(info["reward"][0])})


def _row(fields: Mapping[str, np.ndarray]) -> dict[str, Any]:
    return {"lidar": tuple(float(x) for x in fields["lidar"][0]), "heading": float(fields["heading"][0]),
            "distance": float(fields["distance"][0])}


#: `--env turtlebot` (listed in bpc.casestudies.ENVIRONMENTS)
ENVIRONMENT = EnvEntry("turtlebot", single=lambda program, options: TurtlebotSingle(program, options),
                       vec=lambda program, n, options: TurtlebotVec(program, n, options),
                       description="2-D Turtlebot3 mapless navigation (Observe -> Act); option step_limit=N (1500)",
                       options=("step_limit", "input", "output"))
