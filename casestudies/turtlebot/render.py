"""PNG pictures of the Turtlebot world and of episode paths.

Uses matplotlib's object API (``Figure`` with the Agg canvas) rather than pyplot, so it needs no
display and never changes the caller's global backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib import rcParams
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from numpy.typing import NDArray
from torch import nn

from .train import ProbFn, sample_actions, torch_prob_fn
from .world import (
    ARENA_HALF,
    EVAL_STEP_LIMIT,
    OUTCOME_NAMES,
    RAY_DEGREES,
    TARGET_RADIUS,
    World,
    WorldConfig,
)


@dataclass
class Episode:
    """A recorded episode: robot positions (T+1, 2), headings (T+1,), actions (T,), target, outcome."""

    positions: NDArray[np.float64]
    headings: NDArray[np.float64]
    actions: NDArray[np.int64]
    target: NDArray[np.float64]
    outcome: str
    seed: int
    lidar: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


def record_episode(
    policy: nn.Module | ProbFn,
    seed: int = 0,
    step_limit: int = EVAL_STEP_LIMIT,
    greedy: bool = False,
    config: WorldConfig | None = None,
) -> Episode:
    """Replay evaluation episode ``seed`` (same spawn and sampling as ``train.evaluate``) and record it."""
    fn = torch_prob_fn(policy) if isinstance(policy, nn.Module) else policy
    world = World(1, step_limit=step_limit, auto_reset=False, config=config)
    obs = world.reset(seed=seed)
    uniforms = world.rngs[0].random(step_limit)
    pos, head, acts = [world.pos[0].copy()], [float(world.theta[0])], []
    t = 0
    while not world.done[0]:
        probs = fn(obs.astype(np.float32))
        a = probs.argmax(axis=1).astype(np.int64) if greedy else sample_actions(probs, uniforms[t : t + 1])
        obs = world.step(a).obs
        acts.append(int(a[0]))
        pos.append(world.pos[0].copy())
        head.append(float(world.theta[0]))
        t += 1
    return Episode(
        positions=np.array(pos),
        headings=np.array(head),
        actions=np.array(acts, dtype=np.int64),
        target=world.target[0].copy(),
        outcome=OUTCOME_NAMES[int(world.outcome[0])],
        seed=seed,
        lidar=obs[0, :7].copy(),
    )


def draw_world(ax: Axes, config: WorldConfig | None = None) -> None:
    """Walls and obstacles as filled rectangles, equal aspect, arena limits."""
    cfg = config or WorldConfig()
    for x0, y0, x1, y1 in np.asarray(cfg.rects):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.35", edgecolor="0.1", lw=0.5))
    lim = ARENA_HALF + 0.2
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)


def draw_episode(
    ax: Axes, ep: Episode, color: str = "tab:blue", rays: bool = True, label_markers: bool = True
) -> None:
    """Path polyline, start marker, target disc, final robot disc and (optionally) its lidar rays."""
    cfg = WorldConfig()
    tgt_label, start_label = ("target", "start") if label_markers else ("_nolegend_", "_nolegend_")
    ax.add_patch(Circle(tuple(ep.target), TARGET_RADIUS, color="tab:green", alpha=0.6, label=tgt_label))
    ax.plot(
        ep.positions[:, 0],
        ep.positions[:, 1],
        "-",
        color=color,
        lw=1.2,
        label=f"seed {ep.seed}: {ep.outcome} in {len(ep.actions)} steps",
    )
    ax.plot(*ep.positions[0], "o", color=color, ms=5, label=start_label)
    end, th = ep.positions[-1], ep.headings[-1]
    ax.add_patch(Circle(tuple(end), cfg.robot_radius, fill=False, color="tab:red", lw=1.2))
    ax.plot([end[0], end[0] + 0.2 * np.cos(th)], [end[1], end[1] + 0.2 * np.sin(th)], color="tab:red", lw=1.2)
    if rays and ep.lidar.size:
        for deg, v in zip(RAY_DEGREES, ep.lidar, strict=True):
            a = th + np.deg2rad(deg)
            r = v * cfg.lidar_range
            ax.plot(
                [end[0], end[0] + r * np.cos(a)], [end[1], end[1] + r * np.sin(a)], color="orange", lw=0.6
            )


def save_png(
    out: str | Path,
    episodes: Sequence[Episode] = (),
    title: str = "",
    config: WorldConfig | None = None,
) -> Path:
    """Write the world with any number of episode paths to a PNG; returns the path."""
    fig = Figure(figsize=(5.5, 5.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_world(ax, config)
    colors = rcParams["axes.prop_cycle"].by_key()["color"]
    for k, ep in enumerate(episodes):
        draw_episode(ax, ep, color=colors[k % len(colors)], rays=len(episodes) == 1, label_markers=k == 0)
    if episodes:
        ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or "Turtlebot3 mapless navigation world")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    return out
