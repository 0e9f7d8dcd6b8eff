"""The sweep's table: one row per configuration and model, made from the runs' episodes.csv rows.

Columns (docs/sweep.md lists them for users): one per swept const (its value as `--set` text), then
``model``, ``model_sha256`` (12 hex digits), ``check`` (the `bpc check` verdict: ``ok``, a violation
kind, ``incomplete``, ``error``), ``check_message``, ``episodes`` (0 when the configuration was not
run), ``seed`` (of episode 0), ``run`` (the run's folder under OUT), then the metrics, each computed
from the episodes alone:

* ``rate.<outcome>``: the share of episodes that ended in each outcome any run of the sweep produced
  (0 where none of the run's did; Turtlebot: ``rate.goal``, ``rate.collision``, ``rate.timeout``);
* ``steps.<outcome>``: the mean environment steps of those episodes (``steps.goal`` is the mean number
  of steps to solve), empty where none ended so;
* ``failed_rate`` (episodes `bpc run` counts as failed), ``mean_env_steps``, ``mean_events``,
  ``mean_reward``;
* ``overrides.<rule>``: how often per episode each rule or modifier changed the DNN's choice, and
  ``violations.<scenario>`` per episode.

Every number is written as Python's shortest round-trip text (``repr``) of a value computed in a
fixed order from the rows, so the same runs give the same bytes on every machine and backend.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bpc.compiler.safeio import atomic_open


@dataclass(frozen=True)
class Cell:
    """One configuration with one model: where it sits in the grid, its check, and its episodes."""

    consts: tuple[tuple[str, str], ...]
    model: str
    model_sha256: str
    check: str
    check_message: str
    seed: int
    run: str                                    # its folder, relative to OUT ("" when not run)
    rows: tuple[Mapping[str, str], ...] = field(default=())


def _mean(xs: Sequence[float]) -> str:
    return repr(sum(xs) / len(xs)) if xs else ""


def metrics(rows: Sequence[Mapping[str, str]], outcomes: Sequence[str]) -> dict[str, str]:
    """The metric columns of one run, from its episodes.csv rows (see the module docstring); ``outcomes``:
    every outcome of the sweep (a run where none ended so has rate 0 for it)."""
    from ..executor import VIOLATION_OUTCOMES

    out: dict[str, str] = {}
    n = len(rows)
    if not n:
        return out
    for o in outcomes:
        out[f"rate.{o}"] = repr(sum(r["outcome"] == o for r in rows) / n)
        out[f"steps.{o}"] = _mean([float(r["env_steps"]) for r in rows if r["outcome"] == o])
    failed = sum(r["outcome"] in VIOLATION_OUTCOMES or int(r["violations"]) > 0 for r in rows)
    out["failed_rate"] = repr(failed / n)
    out["mean_env_steps"] = _mean([float(r["env_steps"]) for r in rows])
    out["mean_events"] = _mean([float(r["events"]) for r in rows])
    out["mean_reward"] = _mean([float(r["reward"]) for r in rows])
    for k in rows[0]:
        if k.startswith("override."):
            out["overrides." + k.removeprefix("override.")] = _mean([float(r[k]) for r in rows])
        elif k.startswith("violations."):
            out[k] = _mean([float(r[k]) for r in rows])
    return out


def _order(names: set[str]) -> list[str]:
    """Metric columns: the rates, the steps, the means, then overrides and violations, each sorted."""
    groups = ("rate.", "steps.", "failed_rate", "mean_", "overrides.", "violations.")
    return sorted(names, key=lambda c: (next(i for i, g in enumerate((*groups, "")) if c.startswith(g)), c))


@dataclass(frozen=True)
class Table:
    """The table as columns and rows of text (what sweep.csv holds, cell for cell)."""

    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    consts: tuple[str, ...]                     # the swept consts' columns
    metric_columns: tuple[str, ...]

    def csv_bytes(self) -> bytes:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        w.writerows(self.rows)
        return buf.getvalue().encode("utf-8", "backslashreplace")

    def records(self) -> list[dict[str, str]]:
        return [dict(zip(self.columns, r, strict=True)) for r in self.rows]


def build(consts: Sequence[str], cells: Sequence[Cell]) -> Table:
    """The table of ``cells``, in their order (the grid's, then the models')."""
    outcomes = sorted({r["outcome"] for c in cells for r in c.rows})
    per = [metrics(c.rows, outcomes) for c in cells]
    names = _order({k for m in per for k in m})
    columns = (*consts, "model", "model_sha256", "check", "check_message", "episodes", "seed", "run", *names)
    rows = []
    for c, m in zip(cells, per, strict=True):
        values = dict(c.consts)
        rows.append((*(values[k] for k in consts), c.model, c.model_sha256[:12], c.check, c.check_message,
                     str(len(c.rows)), str(c.seed), c.run, *(m.get(k, "") for k in names)))
    return Table(tuple(columns), tuple(rows), tuple(consts), tuple(names))


def write_csv(path: Path, table: Table) -> None:
    with atomic_open(path, "wb", encoding=None) as fh:
        fh.write(table.csv_bytes())


def write_parquet(path: Path, table: Table) -> bool:
    """sweep.parquet beside the CSV when pyarrow imports (numbers typed, empty cells null); False without it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    cols: dict[str, Any] = {}
    numeric = {*table.metric_columns, "episodes", "seed"}
    for j, name in enumerate(table.columns):
        cells = [r[j] for r in table.rows]
        if name in numeric or (name in table.consts and all(_is_number(v) for v in cells)):
            cols[name] = pa.array([float(v) if v != "" else None for v in cells], type=pa.float64())
            if name in ("episodes", "seed"):
                cols[name] = pa.array([int(v) for v in cells], type=pa.int64())
        else:
            cols[name] = pa.array(cells, type=pa.string())
    with atomic_open(path, "wb", encoding=None) as fh:
        pq.write_table(pa.table(cols), fh)
    return True


def _is_number(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


__all__ = ["Cell", "Table", "build", "metrics", "write_csv", "write_parquet"]
