"""The sweep's figures (matplotlib, Agg), from the table alone.

* Two swept consts: ``heatmap-<metric>.png`` per metric (the outcome rates, the steps per outcome,
  the mean reward, the overrides per rule): the first panel is the mean over the models, then one
  panel per model; a configuration that failed `bpc check` is a grey cell marked ``x`` (never run).
* Any sweep: ``pareto.png``: one point per configuration that passed the check (its mean over the
  models), the non-dominated ones joined and labelled.  Axes: ``--pareto X,Y`` (two metric columns;
  a leading ``-`` means larger is better), by default the collision rate and the mean steps to solve
  where the environment has those outcomes (``rate.collision``, ``steps.goal``), else ``failed_rate``
  and ``mean_env_steps``.

Every file is written atomically (`safeio.atomic_save`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bpc.compiler.errors import UsageError
from bpc.compiler.safeio import atomic_save, make_dir

from .table import Table

HEATMAP_PREFIXES = ("rate.", "steps.", "mean_reward", "overrides.")


def parse_pareto(spec: str) -> tuple[tuple[str, bool], tuple[str, bool]]:
    """`--pareto X,Y`: (column, larger is better) for x and y; malformed is a usage error, found before
    the work (whether the columns exist is known only when the table is)."""
    parts = [p.strip() for p in spec.split(",")]
    if len(parts) != 2 or not all(p.removeprefix("-") for p in parts):
        raise UsageError(f"--pareto {spec}: give two metric columns, X,Y",
                         help="e.g. --pareto rate.collision,steps.goal (a leading - means larger is better)")
    return (parts[0].removeprefix("-"), parts[0].startswith("-")), (parts[1].removeprefix("-"), parts[1].startswith("-"))


def pareto_axes(table: Table, spec: str | None) -> tuple[tuple[str, bool], tuple[str, bool], str]:
    """The Pareto plot's axes and a note (non-empty when --pareto named a column the table lacks and the
    default axes were used instead)."""
    cols = set(table.metric_columns)
    if spec is not None:
        (x, xm), (y, ym) = parse_pareto(spec)
        missing = [c for c in (x, y) if c not in cols]
        if not missing:
            return (x, xm), (y, ym), ""
        note = (f"--pareto {spec}: the table has no metric {', '.join(missing)}; the default axes are drawn "
                f"(its metrics: {', '.join(table.metric_columns)})")
    else:
        note = ""
    if {"rate.collision", "steps.goal"} <= cols:
        return ("rate.collision", False), ("steps.goal", False), note
    return ("failed_rate", False), ("mean_env_steps", False), note


def _num(v: str) -> float:
    return float(v) if v != "" else math.nan


def _configs(table: Table) -> tuple[list[tuple[str, ...]], list[str], dict[str, list[dict[str, str]]]]:
    """The configurations (in table order), the models, and each configuration's rows by key."""
    keys: list[tuple[str, ...]] = []
    models: list[str] = []
    by: dict[str, list[dict[str, str]]] = {}
    for rec in table.records():
        k = tuple(rec[c] for c in table.consts)
        if k not in keys:
            keys.append(k)
        if rec["model"] not in models:
            models.append(rec["model"])
        by.setdefault("\0".join(k), []).append(rec)
    return keys, models, by


def _mean(recs: Sequence[dict[str, str]], col: str) -> float:
    xs = [_num(r.get(col, "")) for r in recs if r["check"] == "ok"]
    xs = [x for x in xs if not math.isnan(x)]
    return sum(xs) / len(xs) if xs else math.nan


def figures(out: Path, table: Table, pareto: str | None, log: Callable[[str], None]) -> list[Path]:
    """Write the figures into ``out`` (made if needed); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    (px, px_max), (py, py_max), note = pareto_axes(table, pareto)
    if note:
        log(note)
    if not table.rows:
        return []
    make_dir(out)
    paths = [_pareto(out / "pareto.png", table, px, px_max, py, py_max)]
    if len(table.consts) == 2:
        for metric in table.metric_columns:
            if metric.startswith(HEATMAP_PREFIXES):
                paths.append(_heatmap(out / f"heatmap-{metric}.png", table, metric))
    return paths


def _pareto(path: Path, table: Table, x: str, x_max: bool, y: str, y_max: bool) -> Path:
    import matplotlib.pyplot as plt

    keys, _models, by = _configs(table)
    pts = []
    for k in keys:
        recs = by["\0".join(k)]
        if all(r["check"] == "ok" for r in recs):
            xv, yv = _mean(recs, x), _mean(recs, y)
            if not (math.isnan(xv) or math.isnan(yv)):
                pts.append((xv, yv, ", ".join(f"{c}={v}" for c, v in zip(table.consts, k, strict=True))))
    sx, sy = (-1 if x_max else 1), (-1 if y_max else 1)
    front = [p for p in pts if not any(sx * q[0] <= sx * p[0] and sy * q[1] <= sy * p[1] and q[:2] != p[:2]
                                       for q in pts)]
    front.sort()
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=18, color="0.6", label="configuration (mean over models)")
    ax.plot([p[0] for p in front], [p[1] for p in front], "o-", color="C3", label="Pareto front")
    for p in front:
        ax.annotate(p[2] or "(program as written)", (p[0], p[1]), fontsize=7, xytext=(4, 4),
                    textcoords="offset points")
    ax.set_xlabel(x + (" (larger is better)" if x_max else ""))
    ax.set_ylabel(y + (" (larger is better)" if y_max else ""))
    failed = sum(1 for k in keys if any(r["check"] != "ok" for r in by["\0".join(k)]))
    ax.set_title(f"{len(pts)} configurations, every one passed bpc check"
                 + (f" ({failed} that failed it not run, not shown)" if failed else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save(path, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)
    return path


def _heatmap(path: Path, table: Table, metric: str) -> Path:
    import matplotlib.pyplot as plt
    import numpy as np

    a, b = table.consts
    keys, models, by = _configs(table)
    av = list(dict.fromkeys(k[0] for k in keys))
    bv = list(dict.fromkeys(k[1] for k in keys))
    panels: list[tuple[str, Any, Any]] = []

    def grid(pick: Any) -> tuple[Any, Any]:
        val = np.full((len(av), len(bv)), np.nan)
        bad = np.zeros((len(av), len(bv)), dtype=bool)
        for i, x in enumerate(av):
            for j, y in enumerate(bv):
                recs = by.get(f"{x}\0{y}", [])
                if any(r["check"] != "ok" for r in recs):
                    bad[i, j] = True
                else:
                    val[i, j] = pick(recs)
        return val, bad

    panels.append(("mean over models" if len(models) > 1 else models[0] or "the program's model",
                   *grid(lambda recs: _mean(recs, metric))))
    if len(models) > 1:
        for m in models:
            panels.append((Path(m).stem, *grid(lambda recs, m=m: _mean([r for r in recs if r["model"] == m],
                                                                          metric))))
    finite = [v for _, val, _ in panels for v in val.ravel() if not np.isnan(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    ncols = min(len(panels), 6)
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.7 * ncols + 1.2, 2.5 * nrows + 0.8), squeeze=False,
                             constrained_layout=True)
    im = None
    for k, (ax, (title, val, bad)) in enumerate(zip(axes.ravel(), panels, strict=False)):
        im = ax.imshow(val, origin="lower", cmap="viridis", vmin=lo, vmax=hi if hi > lo else lo + 1, aspect="auto")
        for i, j in zip(*np.nonzero(bad), strict=True):
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, color="0.75"))
            ax.text(j, i, "x", ha="center", va="center", fontsize=8, color="0.3")
        if title == panels[0][0] and len(av) * len(bv) <= 64:
            for i in range(len(av)):
                for j in range(len(bv)):
                    if not np.isnan(val[i, j]):
                        ax.text(j, i, f"{val[i, j]:.2g}", ha="center", va="center", fontsize=6, color="w")
        ax.set_title(title, fontsize=8)
        ax.set_xticks(range(len(bv)), bv, fontsize=6, rotation=90)
        ax.set_yticks(range(len(av)), av, fontsize=6)
        if k + ncols >= len(panels):              # the lowest panel of its column
            ax.set_xlabel(b, fontsize=7)
        if k % ncols == 0:
            ax.set_ylabel(a, fontsize=7)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label=metric)
    fig.suptitle(f"{metric} over {a} x {b} (grey x: failed bpc check, not run)", fontsize=9)
    atomic_save(path, lambda p: fig.savefig(p, dpi=100))
    plt.close(fig)
    return path


__all__ = ["figures", "pareto_axes", "parse_pareto"]
