"""Hand-built product tables for tests and benchmarks, until the .bp front end produces them.

``thread`` turns a list of :class:`St` (request / block / ``on`` transitions) into a ``ThreadTable``;
``program`` bundles threads over a label list.  The models: hot/cold (docs/reference.md §11), N counters,
dining philosophers and random BP-shaped automata.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

try:
    from bpc.verify.tables import NONE, ModifierTable, ProductTables, ThreadTable, bitset, words
except ImportError:  # running from a source tree that is not installed
    from verify.tables import NONE, ModifierTable, ProductTables, ThreadTable, bitset, words

Target = int | Sequence[int]   # a state index, or nondeterministic alternatives


@dataclass(frozen=True)
class St:
    """One local state: requested and blocked event labels, ``on`` label -> target (requests and waits)."""

    req: Sequence[str] = ()
    blk: Sequence[str] = ()
    on: Mapping[str, Target] = field(default_factory=dict)
    name: str = ""
    hot: bool = False
    prio: int = 0
    error: str | None = None


def thread(name: str, labels: Sequence[str], states: Sequence[St], kind: str = "scenario") -> ThreadTable:
    """A ThreadTable from state descriptions; a requested event without an ``on`` entry is an error."""
    E = len(labels)
    ix = {lab: i for i, lab in enumerate(labels)}
    S = len(states)
    req = np.zeros((S, words(E)), dtype=np.uint64)
    blk = np.zeros((S, words(E)), dtype=np.uint64)
    nxt = np.tile(np.arange(S, dtype=np.int32)[:, None], (1, E))
    alts: list[tuple[int, ...]] = []
    errors: list[str] = []
    error = np.full(S, NONE, dtype=np.int32)
    for s, st in enumerate(states):
        missing = [r for r in st.req if r not in st.on]
        if missing:
            raise ValueError(f"{name}: state {s} requests {missing} without a transition")
        req[s] = bitset([ix[r] for r in st.req], E)
        blk[s] = bitset([ix[b] for b in st.blk], E)
        for lab, tgt in st.on.items():
            if isinstance(tgt, int):
                nxt[s, ix[lab]] = tgt
            else:
                alts.append(tuple(tgt))
                nxt[s, ix[lab]] = -len(alts)
        if st.error is not None:
            error[s] = len(errors)
            errors.append(st.error)
    return ThreadTable(
        name=name,
        kind=kind,
        state_names=tuple(st.name or str(s) for s, st in enumerate(states)),
        req=req,
        blk=blk,
        nxt=nxt,
        alts=tuple(alts),
        prio=np.array([st.prio for st in states], dtype=np.int32),
        hot=np.array([st.hot for st in states], dtype=np.bool_),
        error=error,
        errors=tuple(errors),
    )


def modifier(name: str, labels: Sequence[str], n_states: int,
             on: Mapping[tuple[int, str], Target] | None = None,
             replace: Mapping[tuple[int, str], Iterable[str]] | None = None,
             pick: Mapping[tuple[int, str], tuple[Iterable[str], Iterable[str]]] | None = None) -> ModifierTable:
    """A ModifierTable: ``replace[(q, e)]`` = events (kind 1), ``pick[(q, e)]`` = (mask, fallback) (kind 2)."""
    E = len(labels)
    W = words(E)
    ix = {lab: i for i, lab in enumerate(labels)}
    nxt = np.tile(np.arange(n_states, dtype=np.int32)[:, None], (1, E))
    alts: list[tuple[int, ...]] = []
    for (q, lab), tgt in (on or {}).items():
        if isinstance(tgt, int):
            nxt[q, ix[lab]] = tgt
        else:
            alts.append(tuple(tgt))
            nxt[q, ix[lab]] = -len(alts)
    kind = np.zeros((n_states, E), dtype=np.int8)
    mask = np.zeros((n_states, E, W), dtype=np.uint64)
    fallback = np.zeros((n_states, E, W), dtype=np.uint64)
    for (q, lab), evs in (replace or {}).items():
        kind[q, ix[lab]] = 1
        mask[q, ix[lab]] = bitset([ix[x] for x in evs], E)
    for (q, lab), (m, fb) in (pick or {}).items():
        kind[q, ix[lab]] = 2
        mask[q, ix[lab]] = bitset([ix[x] for x in m], E)
        fallback[q, ix[lab]] = bitset([ix[x] for x in fb], E)
    return ModifierTable(name=name, state_names=tuple(str(q) for q in range(n_states)), nxt=nxt, kind=kind,
                         mask=mask, fallback=fallback, alts=tuple(alts))


def program(labels: Sequence[str], threads: Sequence[ThreadTable], modifiers: Sequence[ModifierTable] = (),
            low: Iterable[str] = (), priority: bool = False) -> ProductTables:
    """Bundle tables; ``low`` lists the labels that are candidates only when nothing else is enabled."""
    ix = {lab: i for i, lab in enumerate(labels)}
    lows = [ix[x] for x in low]
    return ProductTables(
        event_labels=tuple(labels),
        threads=tuple(threads),
        modifiers=tuple(modifiers),
        low=bitset(lows, len(labels)) if lows else None,
        priority=priority,
    )


# ----------------------------------------------------------------------------------------------
# models with known answers


def hot_cold() -> ProductTables:
    """docs/reference.md §11: AddHot, AddCold (3 requests each) and Control (HOT, then anything but HOT)."""
    labels = ["HOT", "COLD"]
    add_hot = thread("AddHot", labels, [St(req=["HOT"], on={"HOT": s + 1}) for s in range(3)] + [St()])
    add_cold = thread("AddCold", labels, [St(req=["COLD"], on={"COLD": s + 1}) for s in range(3)] + [St()])
    control = thread("Control", labels, [
        St(on={"HOT": 1}, name="waitHot"),
        St(blk=["HOT"], on={"HOT": 0, "COLD": 0}, name="blockHot"),
    ])
    return program(labels, [add_hot, add_cold, control])


def counters(n: int, k: int) -> ProductTables:
    """N independent counters each requesting its own event K times: (K+1)^N states."""
    labels = [f"E{i}" for i in range(n)]
    ths = [thread(f"C[{i}]", labels, [St(req=[labels[i]], on={labels[i]: s + 1}) for s in range(k)] + [St()])
           for i in range(n)]
    return program(labels, ths)


def philosophers(n: int) -> ProductTables:
    """Dining philosophers: Phil[i] takes fork i then i+1 and puts them back; Fork[j] blocks a second take."""
    labels: list[str] = []
    for i in range(n):
        for f in (i, (i + 1) % n):
            labels.append(f"Take({i},{f})")
    for i in range(n):
        for f in (i, (i + 1) % n):
            labels.append(f"Put({i},{f})")
    ths: list[ThreadTable] = []
    for i in range(n):
        r = (i + 1) % n
        steps = [f"Take({i},{i})", f"Take({i},{r})", f"Put({i},{i})", f"Put({i},{r})"]
        ths.append(thread(f"Phil[{i}]", labels, [St(req=[ev], on={ev: (s + 1) % 4}) for s, ev in enumerate(steps)]))
    for j in range(n):
        left = (j - 1) % n           # the philosopher for whom fork j is the right fork
        own, other = f"Take({j},{j})", f"Take({left},{j})"
        ths.append(thread(f"Fork[{j}]", labels, [
            St(on={own: 1, other: 2}, name="free"),
            St(blk=[other], on={f"Put({j},{j})": 0}, name=f"heldBy{j}"),
            St(blk=[own], on={f"Put({left},{j})": 0}, name=f"heldBy{left}"),
        ]))
    return program(labels, ths)


def random_model(n: int, *, n_states: int = 8, n_events: int = 20, alphabet: int = 6, seed: int = 0,
                 p_req: float = 0.35, p_wait: float = 0.35, p_blk: float = 0.04) -> ProductTables:
    """Random BP-shaped automata: each thread cares about ``alphabet`` events; in each state it requests
    some of them, waits for some, blocks a few others, and moves to a random state on those it requests
    or waits for.  Deterministic, no modifiers: the shape SPIN can run too."""
    rng = np.random.default_rng(seed)
    E = n_events
    labels = [f"e{i}" for i in range(E)]
    ths: list[ThreadTable] = []
    for t in range(n):
        alpha = rng.choice(E, size=min(alphabet, E), replace=False)
        states: list[St] = []
        for _ in range(n_states):
            req = [int(e) for e in alpha if rng.random() < p_req]
            wait = [int(e) for e in alpha if int(e) not in req and rng.random() < p_wait]
            blk = [int(e) for e in range(E) if e not in alpha and rng.random() < p_blk]
            on = {labels[e]: int(rng.integers(n_states)) for e in req + wait}
            states.append(St(req=[labels[e] for e in req], blk=[labels[e] for e in blk], on=on))
        ths.append(thread(f"T{t}", labels, states))
    return program(labels, ths)
