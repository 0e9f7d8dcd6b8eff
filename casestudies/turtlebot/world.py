"""Vectorized 2-D Turtlebot3 mapless-navigation world (docs/casestudies.md §B).

Everything is numpy over N independent worlds, so a batch of episodes costs one call per step and the
DNN can evaluate all observations in one forward pass.

Conventions (kept identical everywhere in bpc):

* Coordinates in metres; the arena is 6 x 6, its walls are 0.2-thick rectangles centred on x = +-3 and
  y = +-3, so free space is [-2.9, 2.9]^2 minus the four obstacles of ``OBSTACLES``.
* ``theta`` is the robot's heading, counter-clockwise from +x, kept in [-pi, pi).
* Actions: ``FORWARD`` (0) moves 0.05 along the heading; ``LEFT`` (1) turns counter-clockwise by +30 deg;
  ``RIGHT`` (2) turns clockwise by -30 deg. Turning never moves the robot.
* Lidar: 7 rays at +90, +60, +30, 0, -30, -60, -90 deg relative to the heading, so index 0 is the
  leftmost and index 3 looks straight ahead. Each value is hit distance / range (range 1.0), clipped to
  1 (1 = nothing within range). Rays start at the robot centre and are cast exactly (slab test) against
  the axis-aligned rectangles. Because rays are 30 deg apart, a LEFT turn shifts the vector one index to
  the right (new[k] = old[k-1]) and a RIGHT turn one index to the left.
* Heading feature: ``0.5 - alpha / 360`` where alpha (degrees, in [-180, 180)) is the signed angle from
  the forward direction to the target direction, positive counter-clockwise. 0.5 = target straight
  ahead, < 0.5 target on the left, > 0.5 target on the right.
* Distance feature: Euclidean robot-target distance / 5.
* Observation order: ``[lidar_0..lidar_6, heading, distance]`` (9 values).
* Collision: the robot is a disc of radius ``ROBOT_RADIUS`` = 0.08. It collides when the distance from
  its centre to the nearest wall/obstacle is <= 0.08. Hence a ray reading <= 0.08 always means a
  collision, and on head-on contact the front ray reads exactly 0.08 (up to 0.08 / cos 15 deg ~ 0.083
  for an oblique flat wall, since rays are 30 deg apart). With 0.05 steps the check at the end of each
  step cannot tunnel through an obstacle (all are >= 0.2 thick).
* Goal: the target is a disc of diameter 0.3; the robot reaches it when the centre distance is
  < 0.15 + 0.08 = 0.23 (the discs touch). If a step both collides and reaches the goal, the collision
  wins (the conservative reading).
* Reward per step: 3 x (distance decrease) - 0.0001, plus +1 on goal and -1 on collision.
* Episode ends on goal or collision (terminated) or at the step limit (truncated; 300 in training,
  1500 in the paper's evaluation).
* Spawn: the target, then the robot, are drawn uniformly in [-2.5, 2.5]^2 by rejection until their
  clearance from every obstacle/wall is >= ``SPAWN_CLEARANCE`` (0.2) and the robot starts at least
  ``MIN_START_DISTANCE`` (0.5) from the target; the heading is uniform in [-pi, pi).
* Seeding: world i owns its own ``numpy.random.Generator``. ``reset(seed=s)`` gives world i the generator
  ``default_rng(s + i)``, so world i of a batch replays exactly the single world seeded ``s + i`` and an
  evaluation episode is identified by one integer seed, independent of the batch size. With auto-reset
  a world draws its next episodes from the same generator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FORWARD, LEFT, RIGHT = 0, 1, 2
ACTION_NAMES = ("Forward", "Left", "Right")

ARENA_HALF = 3.0
WALL_THICKNESS = 0.2
STEP_LENGTH = 0.05
TURN_DEG = 30.0
RAY_DEGREES = (90.0, 60.0, 30.0, 0.0, -30.0, -60.0, -90.0)
LIDAR_RANGE = 1.0
ROBOT_RADIUS = 0.08
TARGET_RADIUS = 0.15
GOAL_RADIUS = TARGET_RADIUS + ROBOT_RADIUS
DISTANCE_SCALE = 5.0
SPAWN_HALF = 2.5
SPAWN_CLEARANCE = 0.2
MIN_START_DISTANCE = 0.5
TRAIN_STEP_LIMIT = 300
EVAL_STEP_LIMIT = 1500
N_RAYS = len(RAY_DEGREES)
OBS_DIM = N_RAYS + 2

# Outcome codes of an episode.
RUNNING, GOAL, COLLISION, TIMEOUT = 0, 1, 2, 3
OUTCOME_NAMES = ("running", "goal", "collision", "timeout")

# Obstacles as (centre x, centre y, width along x, height along y).
OBSTACLES: tuple[tuple[float, float, float, float], ...] = (
    (0.7, -1.5, 2.0, 0.2),
    (0.7, 1.5, 2.0, 0.2),
    (-1.5, 0.0, 0.2, 3.0),
    (2.0, 0.0, 0.4, 0.4),
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def _box(cx: float, cy: float, w: float, h: float) -> tuple[float, float, float, float]:
    return (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def default_rects() -> FloatArray:
    """All solid rectangles as rows ``[xmin, ymin, xmax, ymax]``: 4 walls, then the obstacles."""
    a, t, full = ARENA_HALF, WALL_THICKNESS, 2 * ARENA_HALF + WALL_THICKNESS
    walls = [_box(a, 0.0, t, full), _box(-a, 0.0, t, full), _box(0.0, a, full, t), _box(0.0, -a, full, t)]
    obstacles = [_box(*o) for o in OBSTACLES]
    return np.array(walls + obstacles, dtype=np.float64)


@dataclass(frozen=True)
class WorldConfig:
    """Geometry and episode parameters; the defaults are the case study's (see module docstring)."""

    rects: FloatArray = field(default_factory=default_rects)
    step_length: float = STEP_LENGTH
    turn_deg: float = TURN_DEG
    lidar_range: float = LIDAR_RANGE
    robot_radius: float = ROBOT_RADIUS
    goal_radius: float = GOAL_RADIUS
    spawn_half: float = SPAWN_HALF
    spawn_clearance: float = SPAWN_CLEARANCE
    min_start_distance: float = MIN_START_DISTANCE
    progress_weight: float = 3.0
    step_penalty: float = 1e-4
    goal_reward: float = 1.0
    collision_reward: float = -1.0


def clearance(points: FloatArray, rects: FloatArray) -> FloatArray:
    """Distance from each point (..., 2) to the nearest rectangle (0 inside one)."""
    px = points[..., 0, None]
    py = points[..., 1, None]
    dx = np.maximum(np.maximum(rects[:, 0] - px, px - rects[:, 2]), 0.0)
    dy = np.maximum(np.maximum(rects[:, 1] - py, py - rects[:, 3]), 0.0)
    return np.sqrt(dx * dx + dy * dy).min(axis=-1)


def cast_rays(origins: FloatArray, angles: FloatArray, rects: FloatArray, max_range: float) -> FloatArray:
    """Exact hit distance of rays (origins (N, 2), angles (N, R)) against rectangles, capped at max_range.

    Slab method: a ray meets a box iff the intervals where it is inside the x-slab and the y-slab
    overlap; the entry parameter is the hit distance (0 if the origin is inside the box).
    """
    dx = np.cos(angles)[..., None]
    dy = np.sin(angles)[..., None]
    tiny = 1e-12
    dx = np.where(np.abs(dx) < tiny, np.where(dx < 0, -tiny, tiny), dx)
    dy = np.where(np.abs(dy) < tiny, np.where(dy < 0, -tiny, tiny), dy)
    ox = origins[:, 0, None, None]
    oy = origins[:, 1, None, None]
    tx1 = (rects[:, 0] - ox) / dx
    tx2 = (rects[:, 2] - ox) / dx
    ty1 = (rects[:, 1] - oy) / dy
    ty2 = (rects[:, 3] - oy) / dy
    t_near = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    hit = (t_near <= t_far) & (t_far >= 0.0)
    t = np.where(hit, np.maximum(t_near, 0.0), np.inf).min(axis=-1)
    return np.minimum(t, max_range)


def wrap_angle(a: FloatArray) -> FloatArray:
    """Wrap radians to [-pi, pi)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def make_rngs(seed: int | None, n: int) -> list[np.random.Generator]:
    """World i gets ``default_rng(seed + i)`` (fresh entropy for every world when seed is None)."""
    if seed is None:
        return [np.random.default_rng() for _ in range(n)]
    return [np.random.default_rng(seed + i) for i in range(n)]


@dataclass
class StepResult:
    """What one batched step returns; arrays have a leading axis of N.

    ``outcome`` is the code of episodes that ended on this step (RUNNING otherwise). With auto-reset,
    ``obs`` already belongs to the next episode for those worlds and ``final_obs`` holds the last
    observation of the episode that ended (equal to ``obs`` elsewhere).
    """

    obs: FloatArray
    reward: FloatArray
    terminated: BoolArray
    truncated: BoolArray
    outcome: IntArray
    final_obs: FloatArray
    episode_steps: IntArray


class World:
    """N independent Turtlebot worlds stepped together.

    Without auto-reset a finished world is frozen: further steps leave it unchanged, give reward 0 and
    report no new termination, so a batch of evaluation episodes can run until all are finished.
    """

    def __init__(
        self,
        n: int = 1,
        *,
        step_limit: int = TRAIN_STEP_LIMIT,
        auto_reset: bool = False,
        config: WorldConfig | None = None,
    ) -> None:
        if n < 1:
            raise ValueError("need at least one world")
        self.n = n
        self.step_limit = step_limit
        self.auto_reset = auto_reset
        self.config = config or WorldConfig()
        self.rects = np.asarray(self.config.rects, dtype=np.float64)
        self._ray_offsets = np.deg2rad(np.array(RAY_DEGREES))
        self._turn = np.deg2rad(self.config.turn_deg)
        self.rngs: list[np.random.Generator] = make_rngs(None, n)
        self.pos = np.zeros((n, 2))
        self.theta = np.zeros(n)
        self.target = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.done = np.ones(n, dtype=bool)
        self.outcome = np.zeros(n, dtype=np.int64)
        self._dist = np.zeros(n)

    # ----------------------------------------------------------------- spawning
    def _spawn_one(self, i: int) -> None:
        cfg, rng = self.config, self.rngs[i]
        h = cfg.spawn_half
        while True:
            target = rng.uniform(-h, h, size=2)
            if clearance(target[None], self.rects)[0] >= cfg.spawn_clearance:
                break
        while True:
            pos = rng.uniform(-h, h, size=2)
            if (
                clearance(pos[None], self.rects)[0] >= cfg.spawn_clearance
                and np.hypot(*(pos - target)) >= cfg.min_start_distance
            ):
                break
        self.target[i] = target
        self.pos[i] = pos
        self.theta[i] = rng.uniform(-np.pi, np.pi)
        self.steps[i] = 0
        self.done[i] = False
        self.outcome[i] = RUNNING
        self._dist[i] = np.hypot(*(pos - target))

    def reset(
        self,
        seed: int | None = None,
        *,
        rngs: Sequence[np.random.Generator] | None = None,
        indices: Sequence[int] | IntArray | None = None,
    ) -> FloatArray:
        """Start new episodes (all worlds, or ``indices``) and return all N observations.

        ``seed`` re-seeds world i with ``default_rng(seed + i)``; ``rngs`` supplies generators directly
        (one per world); with neither, each world continues its own generator.
        """
        if rngs is not None:
            if len(rngs) != self.n:
                raise ValueError(f"need {self.n} generators, got {len(rngs)}")
            self.rngs = list(rngs)
        elif seed is not None:
            self.rngs = make_rngs(seed, self.n)
        idx = range(self.n) if indices is None else [int(i) for i in indices]
        for i in idx:
            self._spawn_one(i)
        return self.observe()

    def set_state(self, pos: FloatArray, theta: FloatArray, target: FloatArray) -> FloatArray:
        """Place robots and targets explicitly (tests, rule experiments); starts fresh episodes."""
        self.pos = np.array(pos, dtype=np.float64).reshape(self.n, 2)
        self.theta = wrap_angle(np.array(theta, dtype=np.float64).reshape(self.n))
        self.target = np.array(target, dtype=np.float64).reshape(self.n, 2)
        self.steps[:] = 0
        self.done[:] = False
        self.outcome[:] = RUNNING
        self._dist = np.hypot(*(self.pos - self.target).T)
        return self.observe()

    # -------------------------------------------------------------- observation
    def lidar(self, idx: IntArray | slice = slice(None)) -> FloatArray:
        """Normalized lidar (N, 7), index 0 = +90 deg (left)."""
        angles = self.theta[idx, None] + self._ray_offsets[None, :]
        dist = cast_rays(self.pos[idx], angles, self.rects, self.config.lidar_range)
        return dist / self.config.lidar_range

    def heading_feature(self, idx: IntArray | slice = slice(None)) -> FloatArray:
        """0.5 - (signed angle forward -> target, CCW positive, degrees) / 360."""
        d = self.target[idx] - self.pos[idx]
        alpha = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - self.theta[idx])
        return 0.5 - np.rad2deg(alpha) / 360.0

    def observe(self, idx: IntArray | slice = slice(None)) -> FloatArray:
        """Observation (N, 9) (or of the worlds ``idx``): 7 lidar, heading feature, distance / 5."""
        d = self.target[idx] - self.pos[idx]
        dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
        return np.concatenate(
            [self.lidar(idx), self.heading_feature(idx)[:, None], (dist / DISTANCE_SCALE)[:, None]], axis=1
        )

    def clearance(self) -> FloatArray:
        """Distance of each robot centre to the nearest wall or obstacle."""
        return clearance(self.pos, self.rects)

    # --------------------------------------------------------------------- step
    def step(self, actions: Sequence[int] | IntArray) -> StepResult:
        """Apply one action per world; finished worlds are frozen unless auto-reset is on."""
        cfg = self.config
        a = np.asarray(actions, dtype=np.int64).reshape(self.n)
        if np.any((a < 0) | (a > 2)):
            raise ValueError("actions must be 0 (Forward), 1 (Left) or 2 (Right)")
        live = ~self.done
        fwd = live & (a == FORWARD)
        self.pos[fwd, 0] += cfg.step_length * np.cos(self.theta[fwd])
        self.pos[fwd, 1] += cfg.step_length * np.sin(self.theta[fwd])
        turn = np.where(a == LEFT, self._turn, np.where(a == RIGHT, -self._turn, 0.0))
        self.theta = np.where(live, wrap_angle(self.theta + turn), self.theta)
        self.steps += live

        dist = np.hypot(*(self.target - self.pos).T)
        collided = live & (self.clearance() <= cfg.robot_radius)
        reached = live & ~collided & (dist < cfg.goal_radius)
        timeout = live & ~collided & ~reached & (self.steps >= self.step_limit)
        reward = np.where(live, cfg.progress_weight * (self._dist - dist) - cfg.step_penalty, 0.0)
        reward += np.where(collided, cfg.collision_reward, 0.0) + np.where(reached, cfg.goal_reward, 0.0)
        self._dist = dist

        outcome = np.full(self.n, RUNNING, dtype=np.int64)
        outcome[reached] = GOAL
        outcome[collided] = COLLISION
        outcome[timeout] = TIMEOUT
        ended = outcome != RUNNING
        self.outcome[ended] = outcome[ended]
        self.done |= ended
        episode_steps = self.steps.copy()

        obs = self.observe()
        final_obs = obs
        if self.auto_reset and ended.any():
            final_obs = obs.copy()
            idx = np.flatnonzero(ended)
            for i in idx:
                self._spawn_one(int(i))
            obs[idx] = self.observe(idx)
        return StepResult(
            obs=obs,
            reward=reward,
            terminated=reached | collided,
            truncated=timeout,
            outcome=outcome,
            final_obs=final_obs,
            episode_steps=episode_steps,
        )
