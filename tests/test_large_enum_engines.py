"""A large enum carried from an input to an output (issue 15): linear work per event, same rows.

The lowered program has one state per member after `o = wait Obs` and one slot per member of `Act`:
the batched engine's state x slot tables would be quadratic, so `auto` runs it on the scalar engine,
and the scalar engine finds the edge of the received member by lookup (runtime/executor.py
`_edge_index`), not by trying every member's edge.
"""

from __future__ import annotations

import dataclasses

import pytest

from bpc.runtime import RunOptions, executor, get_env
from bpc.runtime import batchplan as batch_mod
from bpc.runtime.compile import compile_text
from bpc.runtime.runner import choose_engine, run_episodes


def program(n: int) -> str:
    members = ", ".join(f"M{i}" for i in range(n))
    return (f"enum Big {{ {members} }}\ninput event Obs(v: Big)\noutput event Act(v: Big)\n"
            "scenario Echo { loop { o = wait Obs\n request Act(v = o.v) } }\n")


def rows(plan: object, env: object, opts: RunOptions) -> list[tuple[object, ...]]:
    return [(r.outcome, r.events, r.message, tuple(r.trace or ())) for r in run_episodes(plan, env, [], opts)]


def test_a_large_enum_runs_on_the_scalar_engine_with_indexed_edges() -> None:
    plan = compile_text(program(3000), "big.bp")
    env = get_env("random")
    opts = RunOptions(episodes=4, seed=3, batch=64, trace=True, max_events=200)
    assert choose_engine(plan, env, opts) == "scalar"     # the tables would hold 3001 x 3001 cells
    fast = rows(plan, env, opts)
    assert all(r[0] == "max-events" and r[1] == 200 for r in fast)
    # the same episodes with every edge tried in order
    slow_exec = dataclasses.replace(opts)
    old = executor.EDGE_INDEX_MIN
    try:
        executor.EDGE_INDEX_MIN = 10**9
        slow = rows(plan, env, slow_exec)
    finally:
        executor.EDGE_INDEX_MIN = old
    assert fast == slow


@pytest.mark.parametrize("n", [5, 40])
def test_small_enums_stay_batched_and_agree(n: int) -> None:
    plan = compile_text(program(n), "small.bp")
    env = get_env("random")
    opts = RunOptions(episodes=6, seed=1, batch=4, trace=True, max_events=60)
    assert choose_engine(plan, env, opts) == "batch"
    batched = rows(plan, env, opts)
    scalar = rows(plan, env, dataclasses.replace(opts, engine="scalar"))
    assert batched == scalar


def test_the_table_bound_is_what_sends_a_program_to_the_scalar_engine(monkeypatch: pytest.MonkeyPatch) -> None:
    plan = compile_text(program(40), "small.bp")
    monkeypatch.setattr(batch_mod, "TABLE_CELLS", 10)
    monkeypatch.setattr(batch_mod, "_PROGRAMS", {})
    assert choose_engine(plan, get_env("random"), RunOptions(episodes=2, batch=4)) == "scalar"
