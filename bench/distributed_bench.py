"""``python -m bench.distributed_bench`` (``make bench``): `bpc check --workers 2` against one process.

On the benchmark models (bench/models.py: hot/cold, counters, dining philosophers, the random
BP-shaped models of ``python -m bench``), in one run, side by side:

* one process (``explore``) and 2 local Ray workers (``explore_distributed``) on the same tables,
  with the hash visited set (the engine of the state spaces that outgrow one machine);
* that the counts, the BFS tree and the violations are the same (the run fails otherwise);
* the overhead per state and per level, the bytes exchanged per state and per level, memory per
  state over the workers, and each worker's rate (states expanded per busy second);
* from the largest model's numbers, a projection of the states per second and of the largest state
  space for 16 and 64 machines of this machine's size (2 cores, 24 GB), assumptions printed with it.

docs/check.md ("Distributed checking") quotes one run.  The machine is shared: every time is the
best of ``--repeats`` runs and still noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .__main__ import make_random, table
from .models import counters, hot_cold, philosophers

try:
    from bpc.verify.distributed import Cluster, DistributedResult, explore_distributed
    from bpc.verify.explore import explore
    from bpc.verify.results import ExploreResult
    from bpc.verify.tables import ProductTables
except ImportError:  # source tree, not installed
    from verify.distributed import Cluster, DistributedResult, explore_distributed
    from verify.explore import explore
    from verify.results import ExploreResult
    from verify.tables import ProductTables

ENGINE = "hash"
MACHINE_CORES = 2                 # the machine of the projection: this one
MACHINE_BYTES = 24 * 10**9
USABLE = 0.8                      # bpc's default memory bound: 80 % of what is available
NIC_BYTES_S = 1.25e9              # assumed: 10 Gbit/s per machine, full duplex
COORDINATOR_BYTES = 16            # keys in, ranks out, per new state (verify/distributed.py)


@dataclass(frozen=True)
class Row:
    """One model measured both ways."""

    name: str
    local: ExploreResult
    local_s: float
    dist: DistributedResult
    dist_s: float


def models(quick: bool) -> list[tuple[str, Callable[[], ProductTables]]]:
    out: list[tuple[str, Callable[[], ProductTables]]] = [
        ("hot/cold", hot_cold), ("counters 4x6", lambda: counters(4, 6)), ("philosophers 8", lambda: philosophers(8)),
        ("rand-6", lambda: make_random(6, 6)), ("rand-7", lambda: make_random(7, 5))]
    if not quick:
        out.append(("rand-8", lambda: make_random(8, 1)))
    return out


def best(k: int, fn: Callable[[], Any]) -> tuple[Any, float]:
    res, low = None, float("inf")
    for _ in range(k):
        t0 = time.perf_counter()
        res = fn()
        low = min(low, time.perf_counter() - t0)
    return res, low


def same(a: ExploreResult, b: ExploreResult) -> bool:
    """Counts, violations and their traces (a state's id is in the compact tree the traces come back in)."""
    return ((a.states, a.transitions, a.terminal_states, a.depth, a.violation_counts)
            == (b.states, b.transitions, b.terminal_states, b.depth, b.violation_counts)
            and [dataclasses.replace(v, state_id=-1) for v in a.violations]
            == [dataclasses.replace(v, state_id=-1) for v in b.violations])


def measure(specs: Sequence[tuple[str, Callable[[], ProductTables]]], repeats: int) -> list[Row]:
    rows = []
    for name, make in specs:
        tables = make()
        # no cycle check on these models: the traces are rebuilt across the partitions, the tree stays
        # on the workers (tests/test_check_distributed.py compares whole trees)
        local, ls = best(repeats, functools.partial(explore, tables, engine=ENGINE))
        dist, ds = best(repeats, functools.partial(explore_distributed, tables, cluster=Cluster(workers=2),
                                                   engine=ENGINE))
        if not same(local, dist):
            raise SystemExit(f"distributed_bench: {name}: the distributed search differs from one process")
        rows.append(Row(name, local, ls, dist, ds))
        print(f"  {name}: {local.states:,} states, {ls:.2f} s vs {ds:.2f} s", file=sys.stderr, flush=True)
    return rows


PROGRAMS = ("bench/programs/ring200.bp", "bench/programs/tictactoe.bp", "rules/examples/philosophers.bp",
            "rules/examples/hot_cold.bp", "rules/turtlebot/guarded.bp")
VARYING = ("seconds", "explore_seconds", "states_per_s", "bytes_per_state", "distributed")


def check_programs(paths: Sequence[str]) -> str:
    """`bpc check` on .bp programs both ways (the shipped benchmark programs are wide: rows of words):
    the JSON reports must be equal but for timings and the distribution's statistics."""
    try:
        from bpc.compiler.budget import Budget
        from bpc.compiler.frontend import load
        from bpc.verify.report import check_program, to_json
    except ImportError:  # source tree, not installed
        from compiler.budget import Budget
        from compiler.frontend import load
        from verify.report import check_program, to_json

    def steady(doc: dict[str, Any]) -> str:
        for k in VARYING:
            doc["stats"].pop(k, None)
        return json.dumps(doc, sort_keys=True)

    rows = []
    root = Path(__file__).resolve().parent.parent
    for rel in paths:
        _, checked = load(str(root / rel), {})
        t0 = time.perf_counter()
        local = check_program(checked, budget=Budget())
        ls = time.perf_counter() - t0
        t0 = time.perf_counter()
        dist = check_program(checked, budget=Budget(), cluster=Cluster(workers=2))
        ds = time.perf_counter() - t0
        assert isinstance(dist.result, DistributedResult)
        info = dist.result.distributed
        if steady(to_json(local)) != steady(to_json(dist)):
            raise SystemExit(f"distributed_bench: {rel}: the distributed report differs from one process's")
        rows.append([rel, f"{local.result.states:,}", local.result.engine, info["tree"], len(local.violations),
                     f"{ls:.2f}", f"{ds:.2f}", "yes"])
        print(f"  {rel}: {local.result.states:,} states, {ls:.2f} s vs {ds:.2f} s", file=sys.stderr, flush=True)
    return table(["program", "states", "engine", "tree", "violations", "1 process s", "2 workers s",
                  "same report"], rows)


def worker_rate(r: Row) -> float:
    """States expanded per busy second, the mean over the workers that expanded any."""
    rates = [w["states_expanded"] / w["busy_seconds"] for w in r.dist.distributed["per_worker"]
             if w["busy_seconds"] > 0 and w["states_expanded"]]
    return sum(rates) / len(rates) if rates else 0.0


def level_latency(r: Row) -> float:
    """Seconds a level costs beyond the work: (the level loop's wall time - the busiest worker's busy
    time) / levels."""
    info = r.dist.distributed
    busy = max(w["busy_seconds"] for w in info["per_worker"])
    return max(0.0, info["levels_seconds"] - busy) / max(1, len(info["levels"]))


def overhead(r: Row) -> float:
    """Seconds per state the distributed search adds, its workers' start-up left out."""
    return (r.dist_s - r.dist.distributed["start_seconds"] - r.local_s) / max(1, r.local.states)


def report(rows: list[Row]) -> str:
    out = [f"bpc check --workers 2 (local Ray, {ENGINE} visited sets) vs one process; {platform.machine()}, "
           f"{os.cpu_count()} cores, Python {platform.python_version()}; best of the runs, shared machine (noisy)", ""]
    out.append(table(
        ["model", "states", "levels", "1 process s", "2 workers s", "start s", "ratio", "overhead us/state",
         "s/level", "exchanged B/state", "max B/level", "B/state (workers)", "worker states/s", "same"],
        [[r.name, f"{r.local.states:,}", len(r.dist.distributed["levels"]), f"{r.local_s:.2f}", f"{r.dist_s:.2f}",
          f"{r.dist.distributed['start_seconds']:.2f}", f"{r.dist_s / r.local_s:.1f}x", f"{1e6 * overhead(r):,.1f}",
          f"{level_latency(r) * 1000:.1f} ms", f"{r.dist.distributed['exchanged_bytes_per_state']:.1f}",
          f"{max(lv['routed_bytes'] + lv['distributed_bytes'] + lv['coordinator_bytes'] for lv in r.dist.distributed['levels']):,}",
          f"{r.dist.bytes_per_state:.1f}", f"{worker_rate(r):,.0f}", "yes"] for r in rows]))
    big = max(rows, key=lambda r: r.local.states)
    out += ["", projection(big)]
    return "\n".join(out)


def rank_rate(workers: int, n: int = 2_000_000) -> float:
    """Keys per second the coordinator ranks: the stable argsort of ``workers`` sorted runs (one per
    hash owner), as each level does (the best of 3)."""
    rng = np.random.default_rng(0)
    runs = [np.sort(rng.integers(0, 1 << 50, size=n // workers)) for _ in range(workers)]
    keys = np.concatenate(runs)
    _, secs = best(3, lambda: np.argsort(keys, kind="stable"))
    return n / secs


def projection(r: Row) -> str:
    """States/s and the largest state space for 16 and 64 machines, from one model's measured numbers."""
    info = r.dist.distributed
    rate = worker_rate(r)
    b = info["exchanged_bytes_per_state"]
    mem = r.dist.bytes_per_state
    lat = level_latency(r)
    lines = [f"projection from {r.name} ({r.local.states:,} states): {rate:,.0f} states/s per worker, "
             f"{b:.1f} B exchanged per state, {mem:.1f} B per state over the workers (visited set + tree), "
             f"{lat * 1000:.1f} ms per level",
             f"assumptions: {MACHINE_CORES} workers per machine ({MACHINE_CORES} cores, {MACHINE_BYTES / 1e9:.0f} GB), "
             f"{USABLE:.0%} of memory usable, {NIC_BYTES_S * 8 / 1e9:.0f} Gbit/s per machine, a share (M-1)/M of "
             f"the exchange leaving each machine, the coordinator {COORDINATOR_BYTES} B per state through its link and "
             "ranking each level's keys at the rate measured here, the per-worker rate and bytes per state of this model, the per-level latency added per level"]
    rows = []
    for machines in (16, 64):
        compute = MACHINE_CORES * machines * rate
        network = machines * NIC_BYTES_S / (b * (machines - 1) / machines)
        coordinator = min(NIC_BYTES_S / COORDINATOR_BYTES, rank_rate(MACHINE_CORES * machines))
        rate_m = min(compute, network, coordinator)
        limit = {compute: "workers' CPU", network: "network", coordinator: "coordinator (link, ranking)"}[rate_m]
        largest = machines * USABLE * MACHINE_BYTES / mem
        gathered = USABLE * MACHINE_BYTES / 24
        secs = largest / rate_m
        rows.append([machines, MACHINE_CORES * machines, f"{rate_m:,.0f}", limit, f"{largest:.2e}",
                     f"{gathered:.1e}", f"{secs / 3600:.1f} h"])
    lines.append(table(["machines", "workers", "states/s", "bound by", "largest state space",
                        "with a gathered tree (hot/env/--dot)", "time to fill it"], rows))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="skip the largest model (rand-8, about 2 million states)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per measurement; the fastest is kept")
    args = ap.parse_args(argv)
    try:
        import ray
    except ImportError:
        print("distributed_bench: skipped: Ray is not installed (pip install \"bpc[ray]\")", file=sys.stderr)
        return 0

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rows = measure(models(args.quick), args.repeats)
        programs = check_programs(PROGRAMS)
    finally:
        ray.shutdown()
    print(report(rows))
    print()
    print("bpc check on .bp programs, 1 process vs 2 workers (whole check: lowering, abstraction, search, replay)")
    print(programs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
