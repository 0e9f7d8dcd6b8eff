"""`bpc check --workers N`: the search over Ray actors gives one process's report, byte for byte.

The reports are compared as JSON documents without what may differ between runs (timings, rates,
memory per state, the distribution's own statistics); the BFS trees are compared array by array on
the benchmark models, with small chunks so every level is cut into several ranges.  A worker killed
mid-search stops the check with exit 3; a bound gives exit 3; no Ray gives exit 2.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ray = pytest.importorskip("ray")
ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.models import counters, philosophers, random_model  # noqa: E402
from bpc.cli import main  # noqa: E402
from bpc.compiler.budget import Exhausted  # noqa: E402
from bpc.verify import search  # noqa: E402
from bpc.verify.distributed import Cluster, batch_winners, chunk_ranges, explore_distributed, owner_of  # noqa: E402
from bpc.verify.explore import explore  # noqa: E402
from bpc.verify.results import ExploreResult  # noqa: E402
from bpc.verify.visited import DenseBits, DenseTags, HashSet, RowSet  # noqa: E402

GOLDEN = ROOT / "tests" / "golden" / "check"
PROGRAMS = [GOLDEN / f"{n}.bp" for n in ("assertion", "blocked_modification", "conflict", "dead_rule", "hot_cycle",
                                         "philosophers")]
PROGRAMS += [ROOT / "rules" / "examples" / "counters.bp", ROOT / "rules" / "turtlebot" / "guarded.bp"]
VARYING = ("seconds", "explore_seconds", "states_per_s", "bytes_per_state", "distributed")


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False)
    yield
    if started:
        ray.shutdown()


def _report(capsys: pytest.CaptureFixture[str], args: list[str]) -> tuple[int, dict[str, Any]]:
    code = main(["check", "--json", "--quiet", *args])
    return code, json.loads(capsys.readouterr().out)


def _steady(doc: dict[str, Any]) -> str:
    stats = doc.get("stats", {})
    for k in VARYING:
        stats.pop(k, None)
    return json.dumps(doc, sort_keys=True)


@pytest.mark.parametrize("path", PROGRAMS, ids=lambda p: p.stem)
def test_report_equals_one_process(path: Path, local_ray: None, capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(path.parent)
    code, local = _report(capsys, [path.name, "--all"])
    dcode, dist = _report(capsys, [path.name, "--all", "--workers", "2"])
    info = dist["stats"]["distributed"]
    assert info["workers"] == 2 and len(info["per_worker"]) == 2
    assert sum(w["states_owned"] for w in info["per_worker"]) == local["stats"]["states"]
    assert len(info["levels"]) >= local["stats"]["depth"]
    assert dist["stats"]["bytes_per_state"] > 0
    assert dcode == code
    assert _steady(dist) == _steady(local)


def _same_tree(a: ExploreResult, b: ExploreResult) -> None:
    assert (a.states, a.transitions, a.terminal_states, a.depth, a.complete) == (
        b.states, b.transitions, b.terminal_states, b.depth, b.complete)
    for x, y in ((a.packed, b.packed), (a.parents, b.parents), (a.selected_events, b.selected_events),
                 (a.final_events, b.final_events), (a.level_offsets, b.level_offsets)):
        assert np.array_equal(x, y)
    assert a.violations == b.violations and a.violation_counts == b.violation_counts


@pytest.mark.parametrize("engine", ["bits", "hash", "wide"])
def test_ranges_keep_the_bfs_order(engine: str, local_ray: None, monkeypatch: pytest.MonkeyPatch) -> None:
    """Chunks of 1,024 states: the levels are split between the workers, and every state keeps its id,
    parent and events (and the cycle checks see the same edges); "wide": states as rows of words."""
    monkeypatch.setattr(search, "CHUNK_BYTES", 1)
    for tables in (counters(4, 6) if engine == "hash" else philosophers(7),):
        a = explore(tables, engine=engine, collect_all=True, store_edges=True)
        b = explore_distributed(tables, cluster=Cluster(workers=2), engine=engine, collect_all=True,
                                store_edges=True)
        _same_tree(a, b)
        assert b.edges is not None and a.edges is not None
        assert all(np.array_equal(x, y) for x, y in zip(a.edges, b.edges, strict=True))
        assert sum(w["states_expanded"] > 0 for w in b.distributed["per_worker"]) == 2


@pytest.mark.parametrize("engine", ["auto", "wide"])
def test_traces_rebuilt_across_partitions(engine: str, local_ray: None, monkeypatch: pytest.MonkeyPatch) -> None:
    """No cycle check to run: only the states on the 803 deadlocks' traces are fetched from their owners
    (the tree stays on the workers), and every violation, trace and depth is one process's."""
    monkeypatch.setattr(search, "CHUNK_BYTES", 1)
    tables = random_model(6, p_blk=0.25, p_req=0.2, seed=5)
    a = explore(tables, collect_all=True, engine=engine)
    b = explore_distributed(tables, cluster=Cluster(workers=2), collect_all=True, engine=engine)
    assert b.distributed["tree"] == "traces" and b.packed.shape[0] < a.states
    assert (a.states, a.transitions, a.depth, a.violation_counts) == (b.states, b.transitions, b.depth,
                                                                     b.violation_counts)
    assert len(a.violations) == 803
    assert [dataclasses.replace(v, state_id=-1) for v in a.violations] == [
        dataclasses.replace(v, state_id=-1) for v in b.violations]
    assert [b.trace(v) for v in b.violations] == [a.trace(v) for v in a.violations]


def test_state_bound_is_exit_3_like_one_process(local_ray: None, capsys: pytest.CaptureFixture[str],
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT / "rules" / "examples")
    code, local = _report(capsys, ["counters.bp", "--max-states", "100"])
    dcode, dist = _report(capsys, ["counters.bp", "--max-states", "100", "--workers", "2"])
    assert code == dcode == 3
    assert dist["stats"]["states"] == local["stats"]["states"] == 100
    assert dist["bound"] == local["bound"] and dist["stop_reason"] == "max_states"


def test_timeout_is_exit_3(local_ray: None, capsys: pytest.CaptureFixture[str]) -> None:
    """The workers' start-up alone outlasts a timeout of 0.05 s (spawning a process and importing numpy take longer): the first level stops, and says so."""
    tables = counters(4, 6)
    res = explore_distributed(tables, cluster=Cluster(workers=2), timeout=0.05)
    assert not res.complete and res.stop_reason == "timeout"
    assert res.stop_message is not None and "time limit of 0.05 s" in res.stop_message
    assert 1 <= res.states < explore(tables).states


def test_a_dead_worker_stops_the_check(local_ray: None) -> None:
    def kill(depth: int, actors: list[Any]) -> None:
        if depth == 3:
            ray.kill(actors[1])

    with pytest.raises(Exhausted) as err:
        explore_distributed(philosophers(6), cluster=Cluster(workers=2), on_level=kill)
    assert err.value.reason == "worker" and err.value.exit_code == 3
    assert "a worker died" in err.value.message and "at depth 3" in err.value.message


def test_text_report_names_the_workers(local_ray: None, capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(GOLDEN)
    assert main(["check", "philosophers.bp", "--quiet", "--workers", "2"]) == 1
    out = capsys.readouterr().out
    assert "distributed over 2 Ray workers (local)" in out
    assert "exchanged per level: " in out and "worker 1 (" in out and "peak memory" in out


def test_without_ray_is_exit_2(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    assert main(["check", str(GOLDEN / "philosophers.bp"), "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "need Ray" in err and "install bpc[ray]" in err


@pytest.mark.parametrize("args", [["--workers", "0"], ["--ray", " "], ["--workers", "2", "--front-end-only"],
                                  ["--ray", "127.0.0.1:1"], ["--ray", "nowhere"]])
def test_bad_options_are_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(GOLDEN / "philosophers.bp"), *args]) == 2
    assert "error" in capsys.readouterr().err


def test_batch_winners_are_the_visited_sets() -> None:
    """Which occurrence of a repeated successor wins, and in what order: as each one-process set says."""
    rng = np.random.default_rng(3)
    succ = rng.integers(0, 40, size=200).astype(np.int64)
    for name, fresh in (("bits", DenseBits(64)), ("dense", DenseTags(64)), ("hash", HashSet(4))):
        got = fresh.insert(succ)
        if name == "hash":
            got = np.sort(got)          # Search.admit's order
        assert np.array_equal(batch_winners(name, succ), got), name
    rows = np.stack([succ, succ % 7], axis=1)
    assert np.array_equal(batch_winners("wide", rows), RowSet(2).insert(rows))


def test_row_store_numbers_a_batch_in_batch_order() -> None:
    """The wide visited set's ids follow the batch (last occurrence of a repeated row), whatever the
    table held before: what lets a partitioned search number wide states as one process does."""
    rng = np.random.default_rng(1)
    store = RowSet(2)
    ids: dict[tuple[int, int], int] = {}
    for _ in range(20):
        keys = rng.integers(0, 40, size=(int(rng.integers(1, 300)), 2)).astype(np.int64)
        new = store.insert(keys)
        last = {tuple(r): p for p, r in enumerate(keys.tolist()) if tuple(r) not in ids}
        assert new.tolist() == sorted(last.values())
        for p in new.tolist():
            ids[tuple(keys[p].tolist())] = len(ids)
        assert store.last_ids.tolist() == [ids[tuple(r)] for r in keys.tolist()]
    assert all(tuple(store.rows[i].tolist()) == r for r, i in ids.items())


def test_owners_and_ranges() -> None:
    codes = np.arange(10_000, dtype=np.int64)
    own = owner_of(codes, 4)
    assert set(own.tolist()) == {0, 1, 2, 3} and np.bincount(own).min() > 2000
    rows = np.stack([codes, codes[::-1]], axis=1)
    assert np.array_equal(owner_of(rows, 3), owner_of(rows.copy(), 3)) and set(owner_of(rows, 3).tolist()) == {0, 1, 2}
    assert chunk_ranges(5000, 1024, 2).tolist() == [0, 2048, 5000]
    assert chunk_ranges(100, 1024, 3).tolist() == [0, 0, 0, 100]
