"""Gymnasium front ends of the Turtlebot world: one world (``TurtlebotEnv``) or N (``TurtlebotVecEnv``).

Both are thin wrappers over :class:`.world.World`, so world i of a ``TurtlebotVecEnv`` reset with seed
``s`` replays a ``TurtlebotEnv`` reset with seed ``s + i`` step for step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from .world import (
    ACTION_NAMES,
    OBS_DIM,
    OUTCOME_NAMES,
    RUNNING,
    TRAIN_STEP_LIMIT,
    World,
    WorldConfig,
)

ENV_ID = "bpc/Turtlebot-v0"


def observation_space() -> spaces.Box[np.float32]:
    """Lidar and heading lie in [0, 1]; distance / 5 can reach ~1.64 in the 5.8 x 5.8 free arena."""
    high = np.ones(OBS_DIM, dtype=np.float32)
    high[-1] = 2.0
    return spaces.Box(low=np.zeros(OBS_DIM, dtype=np.float32), high=high, dtype=np.float32)


class TurtlebotEnv(gym.Env[NDArray[Any], np.int64]):
    """Single-world gymnasium env: Box(9) observation, Discrete(3) actions (0 Forward, 1 Left, 2 Right)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, step_limit: int = TRAIN_STEP_LIMIT, config: WorldConfig | None = None) -> None:
        self.world = World(1, step_limit=step_limit, auto_reset=False, config=config)
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(3)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """New episode; the spawn comes from ``self.np_random`` (gymnasium's seeding)."""
        super().reset(seed=seed)
        obs = self.world.reset(rngs=[self.np_random])
        return obs[0].astype(np.float32), self._info()

    def step(
        self, action: int | np.int64
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """One action; ``info['outcome']`` names how the episode ended ('running' while it goes on)."""
        if self.world.done[0]:
            raise RuntimeError("episode is over: call reset()")
        r = self.world.step(np.array([int(action)]))
        info = self._info()
        info["outcome"] = OUTCOME_NAMES[int(r.outcome[0])]
        return (
            r.obs[0].astype(np.float32),
            float(r.reward[0]),
            bool(r.terminated[0]),
            bool(r.truncated[0]),
            info,
        )

    def _info(self) -> dict[str, Any]:
        w = self.world
        return {
            "pos": w.pos[0].copy(),
            "theta": float(w.theta[0]),
            "target": w.target[0].copy(),
            "steps": int(w.steps[0]),
        }


class TurtlebotVecEnv:
    """N worlds stepped together with gymnasium-style ``reset``/``step`` over arrays.

    With ``auto_reset`` (the training setting) a world that ends starts its next episode in the same
    step: the returned observation is the new episode's and ``info['final_obs']`` the last one of the
    old episode. Without it, finished worlds are frozen until ``reset`` (the evaluation setting).
    """

    def __init__(
        self,
        n: int,
        step_limit: int = TRAIN_STEP_LIMIT,
        auto_reset: bool = True,
        config: WorldConfig | None = None,
    ) -> None:
        self.world = World(n, step_limit=step_limit, auto_reset=auto_reset, config=config)
        self.num_envs = n
        self.single_observation_space = observation_space()
        self.single_action_space = spaces.Discrete(3)
        self.action_names = ACTION_NAMES

    def reset(
        self, seed: int | None = None, indices: Sequence[int] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset all worlds (world i seeded ``seed + i``) or only ``indices`` (continuing their RNGs)."""
        obs = self.world.reset(seed=seed, indices=indices)
        return obs.astype(np.float32), {}

    def step(
        self, actions: Sequence[int] | NDArray[np.int64]
    ) -> tuple[
        NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        """Step every world; info holds ``outcome`` codes, ``final_obs`` and ``episode_steps``."""
        r = self.world.step(actions)
        info = {
            "outcome": r.outcome,
            "final_obs": r.final_obs.astype(np.float32),
            "episode_steps": r.episode_steps,
            "ended": r.outcome != RUNNING,
        }
        return r.obs.astype(np.float32), r.reward, r.terminated, r.truncated, info


def register_envs() -> None:
    """Register ``bpc/Turtlebot-v0`` with gymnasium (idempotent); nothing registers at import time."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=f"{__name__}:TurtlebotEnv")
