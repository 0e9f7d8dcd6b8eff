"""`bpc experiment turtlebot`: the paper's Turtlebot experiment on a ladder of agents.

Every agent of a ladder (``models/turtlebot/ladder``, the mixed ladder, by default; ``models/turtlebot``,
the one-run ladder, on request) runs the same fixed starting points with the rules off (the plain O_DNN
program) and on (ConservativeAction, as in the paper, and ObstacleAhead as its own column), step limit
1500.  Results: ``results.csv``, three figures like the paper's (collisions, solved, average steps to
solve; off vs on per agent, ordered by success rate), a fourth with each rule's gain against the raw
agent's success rate (the paper's "the improvement rate decreases as success increases"), and
``report.md``.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ...compiler.safeio import atomic_open, atomic_save, atomic_write_text, make_dir

CONFIGS: tuple[tuple[str, str, str], ...] = (
    ("off", "plain.bp", "rules off (the O_DNN alone)"),
    ("conservative", "conservative_modifier.bp", "ConservativeAction on"),
    ("obstacle", "obstacle_ahead.bp", "ObstacleAhead on"),
)


@dataclass
class Row:
    agent: str
    success_rate: float          # the agent card's evaluated success rate (orders the figures)
    config: str
    episodes: int
    solved: int
    collisions: int
    timeouts: int
    avg_steps_to_solve: float
    overrides: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


Runner = Callable[[Path, Path, int, int, int], dict[str, Any]]
"""(rules file, agent file, episodes, seed, step limit) -> {solved, collisions, timeouts,
avg_steps_to_solve, overrides}"""


# The paper's claim the fourth figure is set against: the band of "mediocre" agents that gain most.
MEDIOCRE = (0.16, 0.70)


def profiles(models_dir: Path) -> dict[str, tuple[float, float]]:
    """name -> (mean chosen-action score, share of steps below the threshold) for cards that report it."""
    out = {}
    for card in sorted(models_dir.glob("agent-*.json")):
        info = json.loads(card.read_text(encoding="utf-8"))
        if "mean_chosen_score" in info and "low_score_share" in info:
            out[str(info.get("name", card.stem))] = (float(info["mean_chosen_score"]), float(info["low_score_share"]))
    return out


def agents(models_dir: Path) -> list[tuple[str, Path, float]]:
    """(name, weights, card success rate) for every agent with a card, weakest first."""
    out = []
    for card in sorted(models_dir.glob("agent-*.json")):
        info = json.loads(card.read_text(encoding="utf-8"))
        out.append((info.get("name", card.stem), card.with_suffix(".pt"), float(info["success_rate"])))
    return sorted(out, key=lambda a: (a[2], a[0]))


def run_experiment(out: Path, runner: Runner, *, models_dir: Path, rules_dir: Path, episodes: int = 100,
                   seed: int = 0, step_limit: int = 1500, only: Sequence[str] | None = None,
                   progress: Callable[[str], None] | None = None, backend: Any = None) -> list[Row]:
    """Run every (agent, config), writing results.csv as it goes, then the figures and the report.

    ``backend`` (a :class:`bpc.runtime.sweep.backend.Backend`, `bpc experiment --ray`): the runs go to
    its workers and come back in any order; results.csv, the figures and the report keep the agents'
    order, so they are the in-process run's (but for the ``seconds`` column: each run's own time).
    Every file is replaced atomically (`safeio`): a full disk leaves the previous file whole and is an
    `OutputError` (exit 2), never a truncated CSV."""
    make_dir(out)
    ladder = agents(models_dir)
    if only:
        ladder = [a for a in ladder if a[0] in only]
    cases = [(name, weights, rate, config, rules) for name, weights, rate in ladder for config, rules, _ in CONFIGS]
    done: list[Row | None] = [None] * len(cases)

    def finish(k: int, res: dict[str, Any], seconds: float) -> None:
        name, _weights, rate, config, _rules = cases[k]
        done[k] = Row(name, rate, config, episodes, int(res["solved"]), int(res["collisions"]), int(res["timeouts"]),
                      float(res["avg_steps_to_solve"]), dict(res.get("overrides", {})), seconds)
        write_csv(out / "results.csv", [r for r in done if r is not None])
        if progress:
            progress(f"{name} {config}: solved {res['solved']}/{episodes}, collisions {res['collisions']}")

    if backend is None:
        for k, (_name, weights, _rate, _config, rules) in enumerate(cases):
            finish(k, *timed_run((runner, rules_dir / rules, weights, episodes, seed, step_limit)))
    else:
        from ...runtime.sweep.backend import Task

        tasks = [Task(timed_run, (runner, rules_dir / rules, weights, episodes, seed, step_limit), f"{name} {config}")
                 for name, weights, _rate, config, rules in cases]
        for k, (res, seconds) in backend.run(tasks, progress or (lambda _s: None)):
            finish(k, res, seconds)
    rows = [r for r in done if r is not None]
    render(out, rows, episodes, seed, step_limit, models_dir)
    return rows


def timed_run(arg: tuple[Any, ...]) -> tuple[dict[str, Any], float]:
    """One (agent, config) run and its seconds: ``arg`` is (runner, rules, weights, episodes, seed, step limit)."""
    runner, *rest = arg
    t0 = time.perf_counter()
    res = runner(*rest)
    return res, time.perf_counter() - t0


def write_csv(path: Path, rows: Sequence[Row]) -> None:
    rules = sorted({r for row in rows for r in row.overrides})
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "success_rate", "config", "episodes", "solved", "collisions", "timeouts",
                    "avg_steps_to_solve"] + [f"overrides_{r}" for r in rules] + ["seconds"])
        for row in rows:
            d = asdict(row)
            w.writerow([d["agent"], f"{row.success_rate:.2f}", row.config, row.episodes, row.solved, row.collisions,
                        row.timeouts, f"{row.avg_steps_to_solve:.1f}"] + [row.overrides.get(r, 0) for r in rules]
                       + [f"{row.seconds:.2f}"])


def _by(rows: Sequence[Row], config: str) -> list[Row]:
    return [r for r in rows if r.config == config]


def figures(out: Path, rows: Sequence[Row]) -> list[Path]:
    """Three bar charts, off vs on per agent (ordered by success rate), as in the paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    paths = []
    off = _by(rows, "off")
    names = [r.agent.replace("agent-", "") + f"\n{round(100 * r.success_rate)}%" for r in off]
    x = np.arange(len(off))
    for metric, title, ylabel in (("collisions", "Collisions", "episodes ending in a collision"),
                                  ("solved", "Solved", "episodes reaching the target"),
                                  ("avg_steps_to_solve", "Average steps to solve", "steps (solved episodes)")):
        fig, ax = plt.subplots(figsize=(max(8, 0.55 * len(off) + 2), 4.2))
        configs = [c for c, _, _ in CONFIGS if _by(rows, c)]
        width = 0.8 / len(configs)
        for k, (config, _, label) in enumerate(c for c in CONFIGS if c[0] in configs):
            vals = [getattr(r, metric) for r in _by(rows, config)]
            ax.bar(x + (k - (len(configs) - 1) / 2) * width, vals, width, label=label)
        ax.set_xticks(x, names, fontsize=7)
        ax.set_xlabel("agent (evaluated success rate of the raw agent)")
        ax.set_ylabel(ylabel)
        eps = off[0].episodes if off else 0
        ax.set_title(f"Turtlebot: {title.lower()} per agent, rules off vs on ({eps} episodes each)")
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        p = out / f"{metric.replace('avg_steps_to_solve', 'steps')}.png"
        try:
            atomic_save(p, lambda tmp, fig=fig: fig.savefig(tmp, dpi=120))
        finally:
            plt.close(fig)
        paths.append(p)
    return paths


def gains(rows: Sequence[Row], config: str) -> list[tuple[Row, int, int]]:
    """(raw row, solved gain, collision change) per agent that ran both off and ``config``, weakest first."""
    on = {r.agent: r for r in _by(rows, config)}
    return [(r, on[r.agent].solved - r.solved, on[r.agent].collisions - r.collisions)
            for r in sorted(_by(rows, "off"), key=lambda r: (r.solved, r.agent)) if r.agent in on]


def _band(rate: float) -> str:
    lo, hi = MEDIOCRE
    return "weak" if rate < lo else ("mediocre" if rate <= hi else "strong")


def improvement_figure(out: Path, rows: Sequence[Row], profile: dict[str, tuple[float, float]] | None = None
                       ) -> Path | None:
    """Gain in solved and change in collisions (per 100 episodes) against the raw agent's success rate.

    One marker per agent and rule; with the cards' confidence profile, ConservativeAction's markers are
    coloured by the raw agent's mean chosen-action score (how sharp it is)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profile = profile or {}
    series = [(c, label, gains(rows, c)) for c, _, label in CONFIGS[1:]]
    if not any(g for _, _, g in series):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharex=True)
    scatter = None
    for ax, solved, title in ((axes[0], True, "gain in solved"), (axes[1], False, "change in collisions")):
        ax.axvspan(100 * MEDIOCRE[0], 100 * MEDIOCRE[1], color="0.92", label="paper: mediocre agents gain most")
        for config, label, g in series:
            if not g:
                continue
            x = [100 * r.solved / r.episodes for r, _, _ in g]
            y = [100 * (ds if solved else dc) / r.episodes for r, ds, dc in g]
            if config == "conservative" and all(r.agent in profile for r, _, _ in g):
                scatter = ax.scatter(x, y, c=[profile[r.agent][0] for r, _, _ in g], cmap="viridis", vmin=1 / 3,
                                     vmax=1.0, marker="o", s=36, edgecolors="k", linewidths=0.5, label=label, zorder=3)
            else:
                ax.scatter(x, y, marker="o" if config == "conservative" else "s", s=22 if config != "conservative"
                           else 36, alpha=0.55 if config != "conservative" else 1.0, label=label, zorder=2)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel("raw agent's success rate (%, rules off)")
        ax.set_ylabel(f"{title} (per 100 episodes)")
        ax.set_title(f"{title[0].upper()}{title[1:]} against raw success")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left", framealpha=0.9)
    fig.tight_layout()
    if scatter is not None:
        fig.colorbar(scatter, ax=axes, fraction=0.025, pad=0.015, label="raw agent's mean chosen score")
    p = out / "improvement.png"
    try:
        atomic_save(p, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight"))
    finally:
        plt.close(fig)
    return p


def read_csv(path: Path) -> list[Row]:
    """The rows of a ``results.csv`` written by `write_csv` (to redraw figures and the report)."""
    rows = []
    with path.open(encoding="utf-8", newline="") as fh:
        for d in csv.DictReader(fh):
            ov = {k[len("overrides_"):]: int(v) for k, v in d.items() if k.startswith("overrides_") and int(v)}
            rows.append(Row(d["agent"], float(d["success_rate"]), d["config"], int(d["episodes"]), int(d["solved"]),
                            int(d["collisions"]), int(d["timeouts"]), float(d["avg_steps_to_solve"]), ov,
                            float(d["seconds"])))
    return rows


def render(out: Path, rows: Sequence[Row], episodes: int, seed: int, step_limit: int, models_dir: Path) -> None:
    """Every figure and the report of a finished set of rows (what `run_experiment` ends with)."""
    prof = profiles(models_dir)
    figures(out, rows)
    improvement_figure(out, rows, prof)
    atomic_write_text(out / "report.md", report(rows, episodes, seed, step_limit, prof))


def report(rows: Sequence[Row], episodes: int, seed: int, step_limit: int,
           profile: dict[str, tuple[float, float]] | None = None) -> str:
    """A short Markdown report stating what the figures show, with the numbers behind it."""
    profile = profile or {}
    off = {r.agent: r for r in _by(rows, "off")}
    lines = ["# Turtlebot experiment", "",
             f"{len(off)} agents × {episodes} episodes (seeds {seed}..{seed + episodes - 1}), step limit {step_limit}; "
             "configs: " + ", ".join(label for c, _, label in CONFIGS if _by(rows, c)) + ".", "",
             "| agent | card | config | solved | collisions | timeouts | steps to solve | overrides |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ov = ", ".join(f"{k} {v}" for k, v in sorted(r.overrides.items())) or "-"
        lines.append(f"| {r.agent} | {round(100 * r.success_rate)}% | {r.config} | {r.solved} | {r.collisions} | "
                     f"{r.timeouts} | {r.avg_steps_to_solve:.1f} | {ov} |")
    lines.append("")
    for config, _, label in CONFIGS[1:]:
        on = {r.agent: r for r in _by(rows, config)}
        common = [a for a in off if a in on]
        if not common:
            continue
        fewer = sum(on[a].collisions < off[a].collisions for a in common)
        same = sum(on[a].collisions == off[a].collisions for a in common)
        more_solved = sum(on[a].solved > off[a].solved for a in common)
        dcol = sum(on[a].collisions - off[a].collisions for a in common)
        dsol = sum(on[a].solved - off[a].solved for a in common)
        lines += [f"## {label}", "",
                  f"- collisions fall for {fewer} of {len(common)} agents (equal for {same}); "
                  f"in total {dcol:+d} collisions over {len(common) * episodes} episodes.",
                  f"- solved rises for {more_solved} of {len(common)} agents; in total {dsol:+d} solved.", ""]
        steps_off = [off[a].avg_steps_to_solve for a in common if off[a].solved and on[a].solved]
        steps_on = [on[a].avg_steps_to_solve for a in common if off[a].solved and on[a].solved]
        if steps_off:
            lines.append(f"- mean steps to solve over agents: {sum(steps_off) / len(steps_off):.1f} off, "
                         f"{sum(steps_on) / len(steps_on):.1f} on.")
            lines.append("")
    lines += improvement_section(rows, profile)
    return "\n".join(lines) + "\n"


def improvement_section(rows: Sequence[Row], profile: dict[str, tuple[float, float]]) -> list[str]:
    """The fourth figure in numbers: each rule's gain per band of raw success, next to the paper's claim."""
    from scipy import stats

    lo, hi = MEDIOCRE
    lines = ["## Improvement against the raw agent's success (improvement.png)", "",
             f"The paper: the improvement rate decreases as success increases; mediocre agents "
             f"({round(100 * lo)}-{round(100 * hi)} %) gain most.", ""]
    for config, _, label in CONFIGS[1:]:
        g = gains(rows, config)
        if not g:
            continue
        lines.append(f"{label}, mean per agent and band (raw success rate):")
        lines.append("")
        lines.append("| band | agents | gain in solved | change in collisions |")
        lines.append("|---|---|---|---|")
        for band in ("weak", "mediocre", "strong"):
            sel = [t for t in g if _band(t[0].solved / t[0].episodes) == band]
            if sel:
                lines.append(f"| {band} | {len(sel)} | {sum(t[1] for t in sel) / len(sel):+.1f} | "
                             f"{sum(t[2] for t in sel) / len(sel):+.1f} |")
        if len(g) >= 3 and len({t[0].solved for t in g}) > 1:
            rho = stats.spearmanr([t[0].solved for t in g], [t[1] for t in g]).statistic
            lines += ["", f"Spearman's rank correlation of the gain in solved with the raw success rate: "
                      f"{rho:+.2f} over {len(g)} agents."]
        lines.append("")
    if profile:
        lines += ["Confidence profile of the raw agents (from their cards) and how often ConservativeAction "
                  "replaced an action:", "",
                  "| agent | raw success | mean chosen score | steps below 0.2 | ConservativeAction overrides |",
                  "|---|---|---|---|---|"]
        on = {r.agent: r for r in _by(rows, "conservative")}
        for r in sorted(_by(rows, "off"), key=lambda r: (r.solved, r.agent)):
            if r.agent in profile:
                m, share = profile[r.agent]
                ov = on[r.agent].overrides.get("ConservativeAction", 0) if r.agent in on else "-"
                lines.append(f"| {r.agent} | {r.solved}/{r.episodes} | {m:.3f} | {100 * share:.1f} % | {ov} |")
        lines.append("")
    return lines


def runtime_runner(batch: int = 100) -> Runner:
    """The experiment's runner: `bpc run`'s engine on the Turtlebot world, all episodes batched."""
    from bpc.runtime.compile import compile_plan
    from bpc.runtime.env import get_env
    from bpc.runtime.runner import RunOptions, load_models, run_episodes

    plans: dict[Path, Any] = {}

    def run(rules: Path, weights: Path, episodes: int, seed: int, step_limit: int) -> dict[str, Any]:
        if rules not in plans:
            plans[rules] = compile_plan(rules)
        plan = plans[rules]
        models = load_models(plan, {d.name: str(weights) for d in plan.dnns})
        opts = RunOptions(episodes=episodes, seed=seed, batch=min(batch, episodes),
                          env_options={"step_limit": str(step_limit)})
        results = run_episodes(plan, get_env("turtlebot"), models, opts)
        solved = [r for r in results if r.outcome == "goal"]
        overrides: dict[str, int] = {}
        for r in results:
            for k, v in r.overrides.items():
                overrides[k] = overrides.get(k, 0) + v
        return {"solved": len(solved), "collisions": sum(r.outcome == "collision" for r in results),
                "timeouts": sum(r.outcome == "timeout" for r in results),
                "avg_steps_to_solve": sum(r.env_steps for r in solved) / len(solved) if solved else 0.0,
                "overrides": overrides, "outcomes": sorted({r.outcome for r in results})}

    return run
