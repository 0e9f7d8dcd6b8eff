"""``python -m bench.dnn_regions --agent agent-10 --out docs/figures/dnn-regions-agent-10.png``: the
decision regions of a Turtlebot agent over two of its nine inputs, raw and under the rules of
rules/turtlebot/guarded.bp.

The x axis is the central lidar ray (``lidar[3]``), the y axis the heading; the other seven inputs are
fixed (``--ray``, the six other rays; ``--distance``) and printed in the title.  The network is the
agent's state_dict, loaded as ``bpc run`` loads it (bpc.runtime.dnn.load_model: weights only) and run
on the whole grid in one batch.  The thresholds are the program's constants, read through bpc's front
end (``--set`` overrides them as for ``bpc check``), never written here.

The rules act as docs/reference.md §7-8 defines them, with ``select argmax``: ObstacleAhead and
AvoidTurningWhenClear block actions, the agent's highest enabled score is taken (its next-best when its
best is blocked), then ConservativeAction maps a chosen action whose score is below THRESHOLD to a pick
among the enabled actions scoring at least THRESHOLD (here the highest, which is also the pick's most
likely result at run time), else keeps it.  Under argmax the chosen score is the highest enabled one:
when it is below THRESHOLD no enabled action reaches THRESHOLD, so the modifier never changes an argmax
choice.  It matters under the program's own ``select sample``: a draw
may fall on an action scoring below THRESHOLD, and the figure hatches where that can happen (left: the
raw agent draws such an action with positive probability; right: ConservativeAction then replaces it).
The colour of the right panel is also the most likely final action under ``select sample``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from bpc.compiler.types import EnumT

PROGRAM = "rules/turtlebot/guarded.bp"
CENTER, HEADING = 3, 7          # lidar[3] and heading in the flattened input (7 rays, heading, distance)
RULE_CONSTS = ("FRONT", "CLEAR_CENTER", "CLEAR_SIDE", "ALIGNED", "THRESHOLD")


@dataclass(frozen=True)
class Setup:
    """What the regions depend on: the agent, the program's thresholds and the fixed inputs, so one
    setup drawn twice (coarse in the test, fine in the figure) answers the same question."""

    model: Any                   # (B, 9) float64 -> (B, 3) softmax scores
    model_path: Path
    actions: tuple[str, ...]     # enum order = the model's output order
    consts: Mapping[str, float]  # FRONT, CLEAR_CENTER, CLEAR_SIDE, ALIGNED, THRESHOLD
    fixed: tuple[float, ...]     # the nine inputs; CENTER and HEADING are overwritten by the grid


@dataclass(frozen=True)
class Regions:
    """Per grid point (heading index, ray index): the raw and the guarded decision and which rule
    acted there, kept as arrays so the figure and the test read the same computation."""

    rays: np.ndarray             # (R,)
    headings: np.ndarray         # (H,)
    scores: np.ndarray           # (H, R, A) softmax scores
    raw: np.ndarray              # (H, R) argmax action index
    raw_low: np.ndarray          # (H, R) some action scores < THRESHOLD: `select sample` may draw it
    obstacle: np.ndarray         # (H, R) ObstacleAhead blocks Forward
    clear: np.ndarray            # (H, R) AvoidTurningWhenClear blocks Left and Right
    enabled: np.ndarray          # (H, R, A) not blocked
    chosen: np.ndarray           # (H, R) highest enabled score's action (before the modifier)
    final: np.ndarray            # (H, R) after ConservativeAction
    conservative: np.ndarray     # (H, R) a sampled draw below THRESHOLD would be replaced


def load_setup(agent: str, program: str = PROGRAM, *, ray: float = 0.5, distance: float = 0.5,
               sets: Mapping[str, Any] | None = None) -> Setup:
    """The agent ``models/turtlebot/<agent>.pt`` (or a path) under ``program``'s dnn binding."""
    from bpc.runtime.compile import compile_program
    from bpc.runtime.dnn import load_model, resolve_model_path

    compiled = compile_program(program, sets)
    consts = compiled.checked.consts
    missing = [c for c in RULE_CONSTS if c not in consts]
    if missing:
        raise SystemExit(f"{program}: no const {', '.join(missing)} (the rules of guarded.bp need them)")
    dnn = compiled.plan.dnns[0]
    path = Path(agent) if agent.endswith(".pt") else Path("models/turtlebot") / f"{agent}.pt"
    path = resolve_model_path(str(path), program)
    action_enum = next(e for e in compiled.checked.enums.values() if isinstance(e, EnumT) and e.name == "Action")
    fixed = [ray] * 7 + [0.5, distance]
    return Setup(load_model(path, dnn), path, tuple(action_enum.members),
                 {c: float(Fraction(consts[c])) for c in RULE_CONSTS},
                 tuple(fixed))


def regions(setup: Setup, rays: Sequence[float] | np.ndarray, headings: Sequence[float] | np.ndarray) -> Regions:
    """Run the agent on the grid ``headings x rays`` and apply the rules of guarded.bp there."""
    rays = np.asarray(rays, dtype=np.float64)
    headings = np.asarray(headings, dtype=np.float64)
    c = setup.consts
    hh, rr = np.meshgrid(headings, rays, indexing="ij")
    x = np.tile(np.asarray(setup.fixed, dtype=np.float64), (hh.size, 1))
    x[:, CENTER] = rr.ravel()
    x[:, HEADING] = hh.ravel()
    scores = np.asarray(setup.model(x), dtype=np.float64).reshape(*hh.shape, len(setup.actions))
    fwd, left, right = (setup.actions.index(a) for a in ("Forward", "Left", "Right"))
    lidar = x[:, :7].reshape(*hh.shape, 7)
    obstacle: np.ndarray = np.minimum(np.minimum(lidar[..., 2], lidar[..., 3]), lidar[..., 4]) <= c["FRONT"]
    clear: np.ndarray = ((lidar[..., 3] > c["CLEAR_CENTER"]) & (lidar[..., 2] > c["CLEAR_SIDE"])
             & (lidar[..., 4] > c["CLEAR_SIDE"]) & (np.abs(hh - 0.5) < c["ALIGNED"]))
    enabled = np.ones(scores.shape, dtype=bool)
    enabled[..., fwd] &= ~obstacle
    enabled[..., left] &= ~clear
    enabled[..., right] &= ~clear
    if not enabled.any(axis=-1).all():
        raise AssertionError("the rules block every action somewhere: guarded.bp would deadlock")
    t = c["THRESHOLD"]
    masked = np.where(enabled, scores, -np.inf)
    chosen = masked.argmax(axis=-1)
    chosen_score = np.take_along_axis(scores, chosen[..., None], axis=-1)[..., 0]
    high = enabled & (scores >= t)
    best_high = np.where(high, scores, -np.inf).argmax(axis=-1)
    final = np.where((chosen_score < t) & high.any(axis=-1), best_high, chosen)
    conservative = np.asarray((enabled & (scores < t)).any(axis=-1) & high.any(axis=-1))
    raw_low = np.asarray((scores < t).any(axis=-1))
    return Regions(rays, headings, scores, scores.argmax(axis=-1), raw_low,
                   obstacle, clear, enabled, chosen, final, conservative)


COLOURS = ("#4c9f70", "#5b8fd9", "#e0a03a")      # Forward, Left, Right


def draw(setup: Setup, reg: Regions, out: Path, agent: str) -> None:
    """The two panels side by side, written to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Rectangle

    c = setup.consts
    cmap = ListedColormap(COLOURS[: len(setup.actions)])
    ext = (reg.rays[0], reg.rays[-1], reg.headings[0], reg.headings[-1])
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6), sharey=True, constrained_layout=True)
    plt.rcParams["hatch.linewidth"] = 0.6

    def hatch(ax: Any, mask: np.ndarray, pattern: str) -> None:
        if mask.any():
            ax.contourf(reg.rays, reg.headings, mask.astype(float), levels=[0.5, 1.5], colors="none",
                        hatches=[pattern])

    def lines(ax: Any) -> None:
        ax.axvline(c["FRONT"], color="k", lw=1.2)
        ax.text(c["FRONT"], 1.005, f" FRONT={c['FRONT']:g}", transform=ax.get_xaxis_transform(), fontsize=8)
        ax.axvline(c["CLEAR_CENTER"], color="k", lw=1, ls="--")
        ax.text(c["CLEAR_CENTER"], 1.04, f" CLEAR_CENTER={c['CLEAR_CENTER']:g}",
                transform=ax.get_xaxis_transform(), fontsize=8)
        for y in (0.5 - c["ALIGNED"], 0.5 + c["ALIGNED"]):
            ax.axhline(y, color="k", lw=1, ls=":")
        ax.text(1.0, 0.5 + c["ALIGNED"], f"|heading-0.5|={c['ALIGNED']:g} ", ha="right", va="bottom", fontsize=8)
        ax.set_xlabel("central ray lidar[3]")

    ax = axes[0]
    ax.imshow(reg.raw, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=-0.5,
              vmax=len(setup.actions) - 0.5, interpolation="nearest")
    hatch(ax, reg.raw_low, "///")
    lines(ax)
    ax.set_ylabel("heading (0.5 = target straight ahead)")
    ax.set_title(f"{agent} alone: its argmax action", fontsize=10, pad=22)

    ax = axes[1]
    ax.imshow(reg.final, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=-0.5,
              vmax=len(setup.actions) - 0.5, interpolation="nearest")
    hatch(ax, reg.final != reg.raw, "xx")
    hatch(ax, reg.conservative, "..")
    lines(ax)
    ax.add_patch(Rectangle((c["CLEAR_CENTER"], 0.5 - c["ALIGNED"]), 1.0 - c["CLEAR_CENTER"], 2 * c["ALIGNED"],
                           fill=False, lw=1.6, ec="k"))
    ax.text(0.02, 0.5, "ObstacleAhead\nblocks Forward", fontsize=8, va="center")
    ax.text(0.99, 0.5, "AvoidTurningWhenClear blocks Left, Right ", fontsize=8, ha="right", va="center")
    ax.set_title("under guarded.bp (select argmax): the final action", fontsize=10, pad=22)

    handles = [Patch(color=COLOURS[i], label=a) for i, a in enumerate(setup.actions)]
    handles += [Patch(fc="white", ec="k", hatch="///", label=f"some score < THRESHOLD={c['THRESHOLD']:g}"),
                Patch(fc="white", ec="k", hatch="xx", label="a blocking rule changed the action"),
                Patch(fc="white", ec="k", hatch="..", label="ConservativeAction replaces a sampled low-score draw")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9)
    fx = setup.fixed
    fig.suptitle(f"{setup.model_path.name}: other rays lidar[0,1,2,4,5,6] = {fx[0]:g}, distance = {fx[8]:g}; "
                 f"thresholds from {PROGRAM}", fontsize=10)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.dnn_regions", description=__doc__.split("\n\n")[0])
    ap.add_argument("--agent", default="agent-10", help="agent-NN (models/turtlebot/agent-NN.pt) or a .pt path")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/dnn-regions-agent-10.png"))
    ap.add_argument("--program", default=PROGRAM)
    ap.add_argument("--ray", type=float, default=0.5, help="the six other rays (default 0.5)")
    ap.add_argument("--distance", type=float, default=0.5, help="the distance input (default 0.5)")
    ap.add_argument("--grid", type=int, default=400, help="points per axis (default 400)")
    args = ap.parse_args(argv)
    setup = load_setup(args.agent, args.program, ray=args.ray, distance=args.distance)
    axis = np.linspace(0.0, 1.0, args.grid)
    reg = regions(setup, axis, axis)
    draw(setup, reg, args.out, args.agent)
    share = {a: float((reg.final == i).mean()) for i, a in enumerate(setup.actions)}
    print(f"{args.out}: raw argmax = guarded final on {float((reg.raw == reg.final).mean()):.1%} of the grid; "
          f"guarded shares {', '.join(f'{a} {s:.1%}' for a, s in share.items())}; "
          f"ConservativeAction can replace a sampled draw on {float(reg.conservative.mean()):.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
