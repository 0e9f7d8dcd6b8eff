"""The explorer on .bp programs (tests/cases/explore/, copies of bench/programs/ where they are benchmarks):
many instances on the wide path, stalls, replay livelocks, and exact counts."""

from __future__ import annotations

from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from bpc.compiler.frontend import load
from bpc.compiler.lower import lower
from bpc.verify.abstraction import abstract
from bpc.verify.explore import explore
from bpc.verify.results import ExploreResult

CASES = Path(__file__).resolve().parent / "cases" / "explore"


def run(name: str, **kw: object) -> tuple[ExploreResult, list[str]]:
    ab = abstract(lower(load(CASES / name, {})[1]))
    res = explore(ab.tables, collect_all=True, **kw)
    return res, [ab.events[s.event].label for v in res.violations[:1] for s in res.trace(v)]


def test_tic_tac_toe_x_never_wins() -> None:
    """O by priorities (win, block, fork, centre, corners): no game of X's reaches XWin."""
    res, _ = run("tictactoe.bp")
    assert res.complete and res.engine == "wide" and len(res.sizes) == 191
    assert (res.states, res.transitions, res.terminal_states) == (1610, 2013, 216)
    assert res.violations == ()


def test_ring_of_200_instances() -> None:
    res, _ = run("ring200.bp")
    assert res.complete and res.engine == "wide" and (res.states, res.transitions) == (201, 201)
    assert res.violations == () and res.bytes_per_state > 0


def test_watchers_beyond_one_word() -> None:
    res, _ = run("watchers.bp")
    assert res.complete and res.engine == "wide" and (res.states, res.transitions, res.terminal_states) == (4, 3, 1)


def test_stall_when_the_guard_fails() -> None:
    """`wait O as o if o.x > 0.5` then `request Act`: an O with x <= 0.5 leaves the environment waiting."""
    res, trace = run("stall.bp")
    assert res.kinds() == {"stall"} and res.terminal_states == 0
    assert trace == ["O(x <= 0.5)"]
    v = res.first("stall")
    assert v is not None and res.tables is not None and res.tables.threads[v.threads[0]].kind == "environment"


def test_replay_loop_is_a_livelock() -> None:
    """A proxy that replays the input while the model is unsure can cycle without the environment: at
    THRESHOLD 0.4 the DNN can score all three actions below it, so every sampled proposal is unsure."""
    res, trace = run("replay_livelock.bp")
    assert res.kinds() == {"livelock"} and res.violation_counts["livelock"] == 1
    v = res.first("livelock")
    assert v is not None and v.cycle and trace == ["Observe"]
    assert res.tables is not None
    labels = [res.tables.event_labels[s.event] for s in v.cycle]
    assert any(lab.startswith("Observe") for lab in labels) and any(lab.startswith("Choose") for lab in labels)
    assert v.cycle[-1].state == v.state


@pytest.mark.parametrize("store_edges", [False])
def test_no_cycle_checks_without_edges(store_edges: bool) -> None:
    res, _ = run("replay_livelock.bp", store_edges=store_edges)
    assert "livelock" not in res.kinds()


def _internal_cycle(res: ExploreResult) -> bool:
    """Whether the non-environment transitions hold a cycle (what the livelock check starts from)."""
    assert res.edges is not None and res.tables is not None
    src, dst, _, fin = res.edges
    env = [i for i, t in enumerate(res.tables.threads) if t.kind == "environment"]
    step = np.zeros(src.size, dtype=np.bool_)
    for i in env:
        req = np.asarray(res.tables.threads[i].req)
        pcs = np.array([res.state_at(int(k))[i] for k in src])
        step |= ((req[pcs, fin // 64] >> (fin % 64).astype(np.uint64)) & np.uint64(1)) != 0
    g = nx.DiGraph(list(zip(src[~step].tolist(), dst[~step].tolist(), strict=True)))
    return any(True for _ in nx.simple_cycles(g))


@pytest.mark.parametrize("name", ["replay_sure.bp", "uniform_retry.bp"])
def test_a_loop_left_with_probability_one_is_no_livelock(name: str) -> None:
    """replay_sure.bp (THRESHOLD 0.2: some action always scores >= 1/3 and is sampled with positive
    probability) and uniform_retry.bp (Retry or Done, drawn uniformly): the internal cycle exists, but
    every round leaves it with positive probability, so the program leaves it with probability 1."""
    res, _ = run(name, store_edges=True)
    assert res.complete and res.violations == () and _internal_cycle(res)


def test_an_adversarial_value_can_keep_a_loop() -> None:
    """regression_retry.bp: a regression DNN's value is unknown (adversarial), not drawn; a model that
    always answers below 0.5 keeps the replay loop going."""
    res, trace = run("regression_retry.bp")
    assert res.kinds() == {"livelock"} and res.violation_counts["livelock"] == 1 and trace == ["Observe"]
    v = res.first("livelock")
    assert v is not None and res.tables is not None
    labels = [res.tables.event_labels[s.event] for s in v.cycle]
    assert labels == ["Estimate(v < 0.5)", "Observe"], labels
