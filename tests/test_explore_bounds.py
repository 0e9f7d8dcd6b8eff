"""Bounds inside the search: states, time and memory stop it cleanly (complete=False, a stop_reason and
a stop_message), inside a level, and a MemoryError anywhere in the search never escapes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.models import St, counters, program, thread  # noqa: E402
from bpc.compiler.budget import Budget  # noqa: E402
from bpc.verify import product, search  # noqa: E402
from bpc.verify.explore import explore  # noqa: E402


def test_state_bound_stops_inside_a_level() -> None:
    """20 counters: level 1 alone has 20 states, one per event; a bound of 5 stops after the fifth."""
    full = explore(counters(20, 1))
    assert full.complete and full.level_offsets[2] - full.level_offsets[1] == 20
    res = explore(counters(20, 1), max_states=5)
    assert not res.complete and res.stop_reason == "max_states" and res.states == 5
    assert res.transitions == 4 < full.transitions           # it did not finish the level first
    assert res.stop_message is not None and "state bound of 5" in res.stop_message and "--max-states" in res.stop_message


def test_budget_bounds_are_used() -> None:
    res = explore(counters(3, 9), budget=Budget(max_states=50))
    assert res.stop_reason == "max_states" and res.states == 50
    res = explore(counters(3, 9), budget=Budget(max_states=500), max_states=40)   # the tighter one wins
    assert res.states == 40
    res = explore(counters(3, 9), budget=Budget(timeout=0.0))
    assert res.stop_reason == "timeout" and res.stop_message is not None and "time limit" in res.stop_message
    res = explore(counters(3, 9), budget=Budget(max_memory=1))
    assert res.stop_reason == "memory" and res.states == 1 and res.stop_message is not None
    assert "memory bound" in res.stop_message and "--max-memory" in res.stop_message


def test_memory_bound_inside_a_level(monkeypatch: pytest.MonkeyPatch) -> None:
    """The resident-memory check runs after every event: a bound crossed mid-level stops there."""
    calls = {"n": 0}
    budget = Budget()

    def check(phase: str) -> None:
        calls["n"] += 1
        if calls["n"] >= 3:
            raise budget.exhausted("memory", phase)

    monkeypatch.setattr(budget, "check", check)
    res = explore(counters(20, 1), budget=budget)
    assert res.stop_reason == "memory" and res.transitions == 3 and res.states == 4


@pytest.mark.parametrize("engine", ["hash", "wide", "bits"])
def test_memory_error_in_the_search_ends_it_cleanly(engine: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A failed allocation in the middle of a level: the levels stored so far are the result."""
    real = product.ProductModel.successors
    calls = {"n": 0}

    def failing(self: object, *args: object) -> object:
        calls["n"] += 1
        if calls["n"] == 7:
            raise MemoryError
        return real(self, *args)

    monkeypatch.setattr(product.ProductModel, "successors", failing)
    res = explore(counters(3, 4), engine=engine)
    assert not res.complete and res.stop_reason == "memory" and res.stop_message is not None
    assert res.states == res.level_offsets[-1] == res.packed.shape[0] == res.parents.size
    assert 1 < res.states < 10 ** 4
    for k in range(res.states):   # every stored state's trace is a path from the initial state
        assert len(res.trace_to(k)) == int(np.searchsorted(res.level_offsets, k, side="right")) - 1


def test_memory_error_while_assembling_gives_statistics(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: object, **kwargs: object) -> object:
        raise MemoryError

    monkeypatch.setattr(search.Search, "finish", boom)
    res = explore(counters(3, 4))
    assert not res.complete and res.stop_reason == "memory" and res.states == 125 and res.violations == ()


def test_hash_growth_is_refused_before_allocating(monkeypatch: pytest.MonkeyPatch) -> None:
    budget = Budget()
    monkeypatch.setattr(budget, "fits", lambda n: n < 1 << 20 or n >= 32 << 20)   # no room for a 2 MiB table
    res = explore(counters(5, 9), engine="hash", budget=budget)
    assert res.stop_reason == "memory" and 0 < res.states < 10 ** 5
    assert res.stop_message is not None and "visited set" in res.stop_message


def test_bytes_per_state_is_reported() -> None:
    narrow = explore(counters(4, 9), engine="hash")
    wide = explore(counters(4, 9), engine="wide")
    assert narrow.states == wide.states == 10 ** 4
    assert 24 <= narrow.bytes_per_state < 200 and 24 <= wide.bytes_per_state < 200


def test_many_instances_stop_cleanly_under_a_small_state_bound() -> None:
    """30 independent counters: 6^30 codes (the wide path) and a state bound of 1000."""
    res = explore(counters(30, 5), max_states=1000, timeout=30)
    assert res.engine == "wide" and res.stop_reason == "max_states" and res.states == 1000


def test_stall_and_error_kinds_on_tables() -> None:
    labels = ["In", "Out"]
    env = thread("environment", labels, [St(req=["In"], on={"In": 1}, name="sense"), St(on={"Out": 0}, name="act")],
                 kind="environment")
    res = explore(program(labels, [env, thread("Idle", labels, [St()])], low=["In"]))
    v = res.first("stall")
    assert v is not None and v.depth == 1 and v.threads == (0,) and res.terminal_states == 0
    assert "environment waits for an output" in v.message
