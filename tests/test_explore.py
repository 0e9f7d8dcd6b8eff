"""The product explorer: known answers on hand-built tables, and a differential test against the naive
reference enumerator on random small programs (every count, every violation kind, shortest traces)."""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench import spin  # noqa: E402
from bench.models import St, counters, hot_cold, modifier, program, random_model, thread  # noqa: E402

try:
    from bpc.verify import explore as explore_module
    from bpc.verify import liveness, product, violations
    from bpc.verify.explore import explore, state_space_size
    from bpc.verify.reference import RefResult, reference_explore
    from bpc.verify.results import ExploreResult, Violation
    from bpc.verify.tables import NONE, ModifierTable, ProductTables, ThreadTable, bitset, members, words
except ImportError:  # source tree, not installed
    from verify import explore as explore_module
    from verify import liveness, product, violations
    from verify.explore import explore, state_space_size
    from verify.reference import RefResult, reference_explore
    from verify.results import ExploreResult, Violation
    from verify.tables import NONE, ModifierTable, ProductTables, ThreadTable, bitset, members, words


def labels_of(res: ExploreResult, v: Violation) -> list[str]:
    assert res.tables is not None
    assert v.trace is not None
    return [res.tables.event_labels[s.event] for s in v.trace]


# ---------------------------------------------------------------------------------------------
# known answers


def test_hot_cold_counts_and_deadlock_trace() -> None:
    res = explore(hot_cold(), collect_all=True)
    assert res.complete
    assert (res.states, res.transitions, res.terminal_states) == (19, 21, 2)
    dead = [v for v in res.violations if v.kind == "deadlock"]
    assert len(dead) == 2 and res.deadlock_states == 2
    first = explore(hot_cold()).first("deadlock")
    assert first is not None
    assert labels_of(res, first) == ["COLD", "COLD", "COLD", "HOT"]
    assert first.blocked and first.blocked[0].event == 0          # HOT
    assert first.blocked[0].requesters == (0,) and first.blocked[0].blockers == (2,)
    assert "AddHot" in first.message and "Control" in first.message
    assert res.trace(first)[-1].state == first.state == res.decode(first.code)


@pytest.mark.parametrize(("n", "k"), [(1, 3), (2, 2), (3, 4), (4, 1)])
@pytest.mark.parametrize("engine", ["dense", "bits", "hash"])
def test_counters(n: int, k: int, engine: str) -> None:
    res = explore(counters(n, k), engine=engine)
    assert res.states == (k + 1) ** n
    assert res.transitions == n * k * (k + 1) ** (n - 1)
    assert res.terminal_states == 1 and not res.violations
    assert res.depth == n * k and res.engine == engine


def test_priority_picks_the_highest_requester() -> None:
    labels = ["X", "Y", "Z"]
    a = thread("A", labels, [St(req=["X", "Z"], on={"X": 1, "Z": 1}, prio=1), St()])
    b = thread("B", labels, [St(req=["Y", "Z"], on={"Y": 1, "Z": 1}, prio=2), St()])
    plain = explore(program(labels, [a, b]))
    prio = explore(program(labels, [a, b], priority=True))
    assert (plain.states, plain.transitions) == (4, 7)
    # B (prio 2) goes first with Y or Z; Z moves both; after Y only A's X, Z remain
    assert (prio.states, prio.transitions) == (3, 4)
    assert members(prio.selected) == [0, 1, 2]
    blk = thread("C", labels, [St(blk=["Y", "Z"])])      # B's requests all blocked: A's prio 1 wins
    res = explore(program(labels, [a, b, blk], priority=True))
    assert res.states == 2 and res.first("deadlock") is not None


def test_modifier_replace_and_blocked_modification() -> None:
    labels = ["A", "B", "C"]
    t = thread("T", labels, [St(req=["A"], on={"A": 1, "B": 1}), St()])
    blocker = thread("Blocker", labels, [St(blk=["C"])])
    m = modifier("M", labels, 2, on={(0, "B"): 1}, replace={(0, "A"): ["B", "C"]})
    res = explore(program(labels, [t, blocker], [m]))
    assert (res.states, res.transitions, res.terminal_states) == (2, 1, 1)
    v = res.first("blocked-modification")
    assert v is not None and v.depth == 0 and (v.event, v.final_event) == (0, 2)
    assert "blocked" in v.message
    assert members(res.triggered) == [1] and members(res.selected) == [0]
    assert res.applied_modifications[0][0, 0] and res.applied_modifications[0].sum() == 1
    assert res.reached_modifier_states[0].tolist() == [True, True]


def test_modifier_pick_uses_enabled_then_fallback() -> None:
    labels = ["A", "B", "C"]
    t = thread("T", labels, [St(req=["A"], on={"A": 1, "B": 1, "C": 1}),
                             St(req=["A"], on={"A": 2, "B": 2, "C": 2}), St()])
    u = thread("U", labels, [St(req=["B"], on={"B": 1}), St()])
    for fallback, final in ((["C"], "C"), ([], "A")):
        m = modifier("P", labels, 1, pick={(0, "A"): (["B", "C"], fallback)})
        res = explore(program(labels, [t, u], [m]))
        # init: A -> pick B (enabled); B -> B: one edge; then only A is enabled -> fallback
        assert (res.states, res.transitions, res.terminal_states) == (3, 2, 1)
        assert members(res.triggered) == sorted({1, labels.index(final)})
        assert members(res.selected) == [0, 1]


def test_nondeterministic_alternatives_cartesian() -> None:
    labels = ["A"]
    t = thread("T", labels, [St(req=["A"], on={"A": [1, 2]}), St(), St()])
    u = thread("U", labels, [St(on={"A": [1, 2, 2]}), St(), St()])
    res = explore(program(labels, [t, u]))
    assert (res.states, res.transitions, res.terminal_states) == (5, 4, 4)


def test_assertion_stops_the_run() -> None:
    labels = ["A", "B"]
    t = thread("T", labels, [St(req=["A"], on={"A": 1}), St(req=["B"], on={"B": 2}), St(req=["A"], on={"A": 0})])
    p = thread("P", labels, [St(on={"B": 1}), St(error="x must stay positive")], kind="property")
    res = explore(program(labels, [t, p]))
    v = res.first("assertion")
    assert v is not None and v.depth == 2 and v.threads == (1,)
    assert labels_of(res, v) == ["A", "B"] and "x must stay positive" in v.message
    assert res.states == 3 and res.terminal_states == 0 and res.transitions == 2


def test_hot_termination() -> None:
    labels = ["A", "B"]
    t = thread("T", labels, [St(on={"A": 1}, hot=True), St()])
    u = thread("U", labels, [St(req=["B"], on={"B": 1}), St()])
    res = explore(program(labels, [t, u]))
    v = res.first("hot-termination")
    assert v is not None and v.depth == 1 and v.threads == (0,)
    assert res.first("hot-cycle") is None


def test_hot_cycle_with_cycle_steps() -> None:
    labels = ["A", "B", "C"]
    t = thread("T", labels, [St(req=["C"], on={"C": 1}), St(req=["A"], on={"A": 2}, hot=True),
                             St(req=["B"], on={"B": 1}, hot=True)])
    res = explore(program(labels, [t]))
    v = res.first("hot-cycle")
    assert v is not None and v.depth == 1 and v.threads == (0,)
    assert [s.event for s in v.cycle] == [0, 1] and v.cycle[-1].state == v.state
    # a hot state that is left for good is no hot cycle
    t2 = thread("T", labels, [St(req=["A"], on={"A": 1}, hot=True), St(req=["B"], on={"B": 1})])
    assert explore(program(labels, [t2])).first("hot-cycle") is None
    assert explore(program(labels, [t]), store_edges=False).first("hot-cycle") is None


def test_low_events_come_last() -> None:
    labels = ["I", "O", "X"]
    env = thread("Env", labels, [St(req=["I"], on={"I": 1}), St(on={"O": 0})], kind="environment")
    ctl = thread("Ctl", labels, [St(on={"I": 1}), St(req=["O"], on={"O": 2}), St()])
    other = thread("Other", labels, [St(req=["X"], on={"X": 1}), St()])
    low = explore(program(labels, [env, ctl, other], low=["I"]))
    plain = explore(program(labels, [env, ctl, other]))
    for res in (low, plain):
        ref = reference_explore(res.tables)
        assert (res.states, res.transitions) == (ref.states, ref.transitions)
    # with low: X strictly before I, so the I-first interleavings disappear
    assert (low.states, low.transitions) == (5, 4)
    assert plain.states > low.states


def test_events_beyond_64_use_two_words() -> None:
    labels = [f"e{i}" for i in range(70)]
    a = thread("A", labels, [St(req=["e65"], on={"e65": 1}), St(req=["e3"], on={"e3": 2}), St()])
    b = thread("B", labels, [St(blk=["e3"], on={"e65": 1}), St()])
    res = explore(program(labels, [a, b]))
    assert (res.states, res.transitions, res.terminal_states) == (3, 2, 1)
    assert members(res.triggered) == [3, 65]


def test_limits_stop_cleanly() -> None:
    res = explore(counters(3, 9), max_states=100)
    assert not res.complete and res.stop_reason == "max_states" and res.states == 100
    res = explore(counters(3, 9), timeout=0.0)
    assert not res.complete and res.stop_reason == "timeout"
    seen: list[dict[str, float]] = []
    explore(counters(3, 3), progress=seen.append, progress_every=0.0)
    assert seen and {"depth", "states", "frontier", "transitions", "states_per_s"} <= set(seen[0])


def test_memory_guard_stops_cleanly() -> None:
    res = explore(counters(3, 9), max_memory=1)
    assert not res.complete and res.stop_reason == "memory" and res.states == 1


def test_store_edges_returns_every_edge() -> None:
    res = explore(hot_cold(), store_edges=True)
    assert res.edges is not None
    src, dst, e0, fin = res.edges
    assert src.size == res.transitions == 21
    assert np.array_equal(e0, fin)                      # no modifiers: selected == triggered
    assert set(range(1, res.states)) <= set(dst.tolist())


def test_violations_past_the_detail_limit_get_lazy_traces(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(violations, "DETAIL_LIMIT", 1)
    res = explore(hot_cold(), collect_all=True)
    lazy = [v for v in res.violations if v.trace is None]
    assert len(lazy) == 1 and lazy[0].kind == "deadlock"
    steps = res.trace(lazy[0])
    assert len(steps) == lazy[0].depth and steps[-1].state == lazy[0].state


def test_product_beyond_int64_takes_the_wide_path() -> None:
    labels = ["A"]
    big = [thread(f"T{i}", labels, [St() for _ in range(256)]) for i in range(8)]
    tables = program(labels, big)
    assert state_space_size(tables) == 2 ** 64
    res = explore(tables)
    assert res.complete and res.engine == "wide" and res.states == 1 and res.packed.shape == (1, 2)


def test_thirty_one_watchers_reach_five_states() -> None:
    """The issue's template: 31 three-step watchers (4 local states each: 4^31 * 4 = 2^64 codes) that reach
    only 4 product states."""
    labels = ["Go", "A", "B", "C"]
    driver = thread("Driver", labels, [St(req=["A"], on={"A": 1}), St(req=["B"], on={"B": 2}),
                                       St(req=["C"], on={"C": 3}), St()])
    watchers = [thread(f"W[{i}]", labels, [St(on={"A": 1}), St(on={"B": 2}), St(on={"C": 3}), St()])
                for i in range(31)]
    tables = program(labels, [driver] + watchers)
    assert state_space_size(tables) > 2 ** 63
    res = explore(tables, collect_all=True)
    assert res.complete and res.engine == "wide" and res.packed.shape[1] >= 2
    assert (res.states, res.transitions, res.terminal_states) == (4, 3, 1)
    assert res.bytes_per_state > 0
    codes = res.codes.tolist()
    assert [res.state_id(c) for c in codes] == list(range(4))
    assert [res.decode(c) for c in codes] == [res.state_at(k) for k in range(4)]
    assert res.decode(codes[3]) == (3,) * 32 and codes[3] > 2 ** 63


def test_many_instances_with_a_deadlock() -> None:
    """200 instances; the wide path finds the same deadlock with a trace like the narrow one."""
    labels = ["Go", "Stop"]
    starter = thread("Starter", labels, [St(req=["Go"], on={"Go": 1}), St(req=["Stop"], on={"Stop": 2}), St()])
    blockers = [thread(f"B[{i}]", labels, [St(on={"Go": 1}), St(blk=["Stop"] if i == 199 else [])])
                for i in range(200)]
    res = explore(program(labels, [starter] + blockers))
    v = res.first("deadlock")
    assert res.engine == "wide" and v is not None and v.depth == 1
    assert res.trace(v)[-1].state == v.state == res.decode(v.code)
    assert res.state_id(v.code) == v.state_id and v.code in set(res.codes.tolist())


def test_hash_engine_on_random_model() -> None:
    t = random_model(6, alphabet=4, p_req=0.4, p_wait=0.5, p_blk=0.02, seed=6)   # 154k states: the hash grows
    a, b, c = explore(t, engine="dense"), explore(t, engine="hash"), explore(t, engine="bits")
    assert a.states == b.states == c.states and a.transitions == b.transitions == c.transitions
    assert np.array_equal(np.sort(a.codes), np.sort(b.codes))


# ---------------------------------------------------------------------------------------------
# differential test against the reference enumerator


def random_tables(seed: int) -> ProductTables:
    """A random small program: threads with masks, alts, hot/error/prio, modifiers of all kinds, low."""
    rng = np.random.default_rng(seed)
    E = int(rng.integers(2, 7)) if rng.random() < 0.9 else int(rng.integers(64, 70))
    W = words(E)
    used = rng.choice(E, size=min(E, 5), replace=False)        # keep wide alphabets sparse
    rich = rng.random() < 0.5          # bigger spaces: few blocks, no errors, less hot
    p_req, p_blk, p_hot = (0.6, 0.05, 0.1) if rich else (0.5, 0.12, 0.3)

    def mask(p: float) -> np.ndarray:
        return bitset([int(e) for e in used if rng.random() < p], E)

    def nxt_table(S: int) -> tuple[np.ndarray, tuple[tuple[int, ...], ...]]:
        nxt = np.tile(np.arange(S, dtype=np.int32)[:, None], (1, E))
        alts: list[tuple[int, ...]] = []
        for s in range(S):
            for e in used:
                r = rng.random()
                if r < 0.6:
                    nxt[s, e] = (s + rng.integers(1, S)) % S if rich and S > 1 else rng.integers(S)
                elif r < 0.7:
                    alts.append(tuple(int(x) for x in rng.integers(S, size=int(rng.integers(1, 4)))))
                    nxt[s, e] = -len(alts)
        return nxt, tuple(alts)

    threads = []
    for i in range(int(rng.integers(1, 5))):
        S = int(rng.integers(2 if rich else 1, 6))
        nxt, alts = nxt_table(S)
        n_err = 0 if rich else int(rng.integers(0, 2))
        threads.append(ThreadTable(
            name=f"T{i}", kind="scenario", state_names=tuple(map(str, range(S))),
            req=np.array([mask(p_req) for _ in range(S)]).reshape(S, W),
            blk=np.array([mask(p_blk) for _ in range(S)]).reshape(S, W),
            nxt=nxt, alts=alts,
            prio=rng.integers(0, 3, size=S).astype(np.int32),
            hot=rng.random(S) < p_hot,
            error=np.where((rng.random(S) < 0.15 * n_err) & (np.arange(S) > 0),
                           rng.integers(0, 2, size=S), NONE).astype(np.int32),
            errors=("boom", "h = 3 is outside 0..2") if n_err else (),
            error_kinds=("assertion", "range") if n_err else (),
        ))
    low = mask(0.3) if rng.random() < 0.3 else None
    if rng.random() < 0.35:   # an environment: sense requests some inputs, act waits for outputs
        k = int(rng.integers(1, min(3, used.size) + 1))
        ins = [int(e) for e in used[:k]]
        outs = [int(e) for e in used[k:]]
        S = 2 if outs else 1
        nxt = np.tile(np.arange(S, dtype=np.int32)[:, None], (1, E))
        req = np.zeros((S, W), dtype=np.uint64)
        req[0] = bitset(ins, E)
        if outs:
            nxt[0, ins] = 1
            nxt[1, outs] = 0
        threads.append(ThreadTable(name="environment", kind="environment", state_names=("sense", "act")[:S],
                                   req=req, blk=np.zeros((S, W), dtype=np.uint64), nxt=nxt))
        low = bitset(ins, E) if rng.random() < 0.8 else low
    mods = []
    for j in range(int(rng.integers(0, 3)) if rng.random() < 0.6 else 0):
        Q = int(rng.integers(1, 4))
        nxt, alts = nxt_table(Q)
        kind = np.zeros((Q, E), dtype=np.int8)
        kind[:, used] = rng.choice([0, 0, 1, 2], size=(Q, used.size))
        m_mask = np.array([[mask(0.4) for _ in range(E)] for _ in range(Q)]).reshape(Q, E, W)
        m_fb = np.array([[mask(0.3) for _ in range(E)] for _ in range(Q)]).reshape(Q, E, W)
        mods.append(ModifierTable(name=f"M{j}", state_names=tuple(map(str, range(Q))), nxt=nxt, kind=kind,
                                  mask=m_mask, fallback=m_fb, alts=alts))
    priority = bool(rng.random() < 0.3)
    # random vs adversarial choices (the livelock check): some threads are DNNs, some of them argmax,
    # events share choice groups; drawn from their own stream so the tables above stay as they were
    side = np.random.default_rng([seed, 13])
    meta: dict[str, object] = {}
    if side.random() < 0.6:
        threads = [replace(t, kind="dnn") if t.kind == "scenario" and side.random() < 0.4 else t for t in threads]
        meta["argmax_threads"] = tuple(i for i, t in enumerate(threads) if t.kind == "dnn" and side.random() < 0.5)
        meta["choice_groups"] = tuple(int(x) for x in side.integers(0, max(1, E // 2), size=E))
    return ProductTables(
        event_labels=tuple(f"e{e}" for e in range(E)),
        threads=tuple(threads),
        modifiers=tuple(mods),
        low=low,
        priority=priority,
        meta=meta,
    )


def check_trace(ref: RefResult, tables: ProductTables, v: Violation, res: ExploreResult) -> None:
    """The trace is a path of real edges from the initial state to the violating state."""
    assert v.trace is not None and len(v.trace) == v.depth
    cur = tuple(0 for _ in res.sizes)
    for step in v.trace:
        assert (cur, step.event, step.state) in ref.edges
        cur = step.state
    assert cur == v.state
    if v.kind == "livelock":
        assert v.cycle
        for step in v.cycle:
            assert (cur, step.event, step.state) in ref.edges
            assert not any(t.kind == "environment" and step.event in members(np.asarray(t.req[cur[j]]))
                           for j, t in enumerate(tables.threads))
            cur = step.state
        assert cur == v.state
    if v.kind == "hot-system":
        assert v.cycle
        for step in v.cycle:
            assert (cur, step.event, step.state) in ref.edges
            assert any(t.hot is not None and t.hot[step.state[j]] for j, t in enumerate(tables.threads))
            cur = step.state
        assert cur == v.state
    if v.kind == "hot-cycle":
        i = v.threads[0]
        hot = tables.threads[i].hot
        assert hot is not None and v.cycle
        for step in v.cycle:
            assert (cur, step.event, step.state) in ref.edges and hot[cur[i]] and hot[step.state[i]]
            cur = step.state
        assert cur == v.state


def compare(tables: ProductTables, engine: str = "auto") -> None:
    ref = reference_explore(tables)
    res = explore(tables, collect_all=True, engine=engine)
    assert res.complete
    assert res.states == ref.states
    assert res.transitions == ref.transitions
    assert res.terminal_states == ref.terminal_states
    assert res.depth == ref.depth
    assert res.kinds() == set(ref.violations)
    for kind, states in ref.violations.items():
        if kind == "hot-cycle":
            assert res.violation_counts[kind] == ref.hot_cycle_sccs
        elif kind == "livelock":
            assert res.violation_counts[kind] == ref.livelock_sccs
        elif kind == "hot-system":
            assert res.violation_counts[kind] == ref.hot_system_sccs
        else:
            assert {v.state for v in res.violations if v.kind == kind} == states
            assert res.violation_counts[kind] == len(states)
    for c, r in enumerate(list(res.reached_thread_states) + list(res.reached_modifier_states)):
        assert set(np.flatnonzero(r).tolist()) == ref.reached[c]
    for j, a in enumerate(res.applied_modifications):
        assert {(int(q), int(e)) for q, e in zip(*np.nonzero(a), strict=True)} == ref.applied[j]
    assert set(members(res.triggered)) == ref.triggered
    assert set(members(res.selected)) == ref.selected
    for v in res.violations:
        check_trace(ref, tables, v, res)
    first = explore(tables, engine=engine)
    assert first.kinds() == set(ref.violations)
    for v in first.violations:
        assert v.depth == ref.first_depth[v.kind], v.kind
        check_trace(ref, tables, v, first)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_matches_reference(seed: int) -> None:
    compare(random_tables(seed))


@pytest.mark.parametrize("seed", range(12))
def test_matches_reference_hash_engine(seed: int) -> None:
    compare(random_tables(seed), engine="hash")


@pytest.mark.parametrize("word_limit", [2, 8, 1 << 20])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_matches_reference_wide_path(seed: int, word_limit: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same programs forced onto rows of words (down to one component per word)."""
    monkeypatch.setattr(product, "WORD_LIMIT", word_limit)
    compare(random_tables(seed), engine="wide")


@pytest.mark.parametrize("engine", ["auto", "wide"])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1))
def test_matches_reference_stacked_tables(seed: int, engine: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The many-thread path (one matrix decode, stacked thread tables) forced on small programs."""
    monkeypatch.setattr(product, "STACK_MIN", 0)
    compare(random_tables(seed), engine=engine)


def test_wide_path_agrees_with_narrow_on_a_big_random_model(monkeypatch: pytest.MonkeyPatch) -> None:
    t = random_model(6, alphabet=4, p_req=0.4, p_wait=0.5, p_blk=0.02, seed=6)   # 154k states
    narrow = explore(t, engine="hash", store_edges=True)
    monkeypatch.setattr(product, "WORD_LIMIT", 65)
    wide = explore(t, engine="wide", store_edges=True)
    assert wide.engine == "wide" and wide.packed.shape[1] == 3
    assert (wide.states, wide.transitions, wide.depth) == (narrow.states, narrow.transitions, narrow.depth)
    assert sorted(wide.codes.tolist()) == sorted(narrow.codes.tolist())
    assert narrow.edges is not None and wide.edges is not None
    assert wide.edges[0].size == narrow.edges[0].size == narrow.transitions


def test_matches_reference_on_random_bp_model() -> None:
    compare(random_model(3, n_states=4, n_events=8, alphabet=4, seed=5))


# ---------------------------------------------------------------------------------------------
# SPIN agrees on counts (+1 state for its init, +2 transitions: the init d_step and the first store)


@pytest.mark.skipif(not spin.available(), reason="spin/gcc not on PATH")
def test_spin_translation_agrees(tmp_path: Path) -> None:
    tables = random_model(3, seed=1)
    res = explore(tables)
    run = spin.run(tables, tmp_path, expected_states=res.states)
    assert run.errors == 0
    assert run.states == res.states + 1
    assert run.transitions == res.transitions + 2


@pytest.mark.parametrize("scalar", [0, 1 << 30])
def test_livelock_removal_vectorized_and_scalar_agree(scalar: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The livelock check removes failing states in vectorized rounds or one by one (thin fronts); both
    ways give the reference's livelocks."""
    monkeypatch.setattr(liveness, "SCALAR_FRONTIER", scalar)
    seen = 0
    for seed in range(400):
        tables = random_tables(seed)
        if not any(t.kind == "environment" for t in tables.threads):
            continue
        ref = reference_explore(tables)
        res = explore(tables, collect_all=True)
        assert res.violation_counts.get("livelock", 0) == ref.livelock_sccs, seed
        assert {v.state for v in res.violations if v.kind == "livelock"} <= ref.violations.get("livelock", set())
        seen += ref.livelock_sccs > 0
    assert seen >= 5


def test_the_abstract_selection_states_the_sync_rules_of_the_architecture_page() -> None:
    """verify/explore.py's docstring gives every rule of docs/architecture.md's "One synchronization" in
    the same words (then what it is on the abstract tables) and cites the runtime module that owns them."""
    section = (ROOT / "docs" / "architecture.md").read_text().split("## One synchronization", 1)[1]
    section = section.split("\n## ", 1)[0]
    rules = re.findall(r"^\d\. (.*?)(?=^\d\. |^\S|\Z)", section, flags=re.M | re.S)
    doc = " ".join((explore_module.__doc__ or "").split())
    assert len(rules) == 6
    for rule in rules:
        assert " ".join(rule.split()) in doc
    assert ":mod:`bpc.runtime.sync`" in doc
