"""Turtlebot3 mapless navigation case study: simulator, gymnasium env, policy, PPO training.

The geometry and conventions (action numbering, lidar order, heading feature, collision and goal rules)
are documented once, in :mod:`.world`.
"""

from .world import (
    ACTION_NAMES,
    COLLISION,
    EVAL_STEP_LIMIT,
    FORWARD,
    GOAL,
    LEFT,
    OBS_DIM,
    RIGHT,
    RUNNING,
    TIMEOUT,
    TRAIN_STEP_LIMIT,
    World,
    WorldConfig,
)

__all__ = [
    "ACTION_NAMES",
    "COLLISION",
    "EVAL_STEP_LIMIT",
    "FORWARD",
    "GOAL",
    "LEFT",
    "OBS_DIM",
    "RIGHT",
    "RUNNING",
    "TIMEOUT",
    "TRAIN_STEP_LIMIT",
    "World",
    "WorldConfig",
]
