"""The explorer on .bp programs (tests/cases/explore/, copies of bench/programs/ where they are benchmarks):
many instances on the wide path, stalls, replay livelocks, and exact counts."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpc.compiler.frontend import load
from bpc.compiler.lower import lower
from bpc.verify.abstraction import abstract
from bpc.verify.explore import ExploreResult, explore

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
    """A proxy that replays the input while the model is unsure can cycle without the environment."""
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
