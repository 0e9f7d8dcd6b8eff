"""A deliberately naive enumerator with the semantics of ``verify.explore``, for differential tests.

Error states report their ``ThreadTable.error_kinds`` kind ("assertion" by default, "range"); with an
environment thread, a state requesting nothing while the environment waits (a state of it that requests
nothing) is a "stall", and a cyclic strongly connected piece of the states the program can stay in
forever with positive probability without an environment step (random choices of the selected event
must all stay in, adversarial ones need one that does: see ``_stay_forever``) is a "livelock".

States are tuples of local states (threads, then modifiers), events are Python sets, the visited set
is a dict.  Nothing here is fast or clever, so that it is easy to check by reading.  The rules are the
ones in ``explore``'s module docstring.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from ..compiler.ir import AutomatonKind, ErrorKind
from .tables import NONE, ModifierTable, ProductTables, ThreadTable, members

State = tuple[int, ...]
Choices = dict[int, dict[int, set[State]]]     # selected e0 -> final event -> successors


@dataclass
class RefResult:
    """Everything the tests compare: counts, violating states per kind, depths and coverage sets."""

    states: int = 0
    transitions: int = 0
    terminal_states: int = 0
    depth: int = 0
    violations: dict[str, set[State]] = field(default_factory=dict)
    first_depth: dict[str, int] = field(default_factory=dict)   # shortest trace length per kind
    hot_cycle_sccs: int = 0
    livelock_sccs: int = 0
    hot_system_sccs: int = 0
    reached: list[set[int]] = field(default_factory=list)       # per component
    applied: list[set[tuple[int, int]]] = field(default_factory=list)  # per modifier (q, e)
    triggered: set[int] = field(default_factory=set)
    selected: set[int] = field(default_factory=set)
    dist: dict[State, int] = field(default_factory=dict)
    edges: set[tuple[State, int, State]] = field(default_factory=set)


def _events(mask: np.ndarray) -> set[int]:
    return set(members(np.asarray(mask, dtype=np.uint64)))


def _targets(nxt: np.ndarray, alts: tuple[tuple[int, ...], ...], s: int, e: int) -> list[int]:
    v = int(nxt[s, e])
    return [v] if v >= 0 else sorted(set(alts[-v - 1]))


def _hot(t: ThreadTable, s: int) -> bool:
    return t.hot is not None and bool(t.hot[s])


def _error(t: ThreadTable, s: int) -> bool:
    return t.error is not None and int(t.error[s]) != NONE


def _error_kind(t: ThreadTable, s: int) -> str:
    assert t.error is not None
    k = int(t.error[s])
    return t.error_kinds[k] if 0 <= k < len(t.error_kinds) and t.error_kinds[k] else ErrorKind.ASSERTION


def _env_step(threads: tuple[ThreadTable, ...], s: State, f: int) -> bool:
    """An environment step: an environment thread requests the triggered event in its current state."""
    return any(t.kind == AutomatonKind.ENVIRONMENT and f in _events(t.req[s[i]]) for i, t in enumerate(threads))


def _modify(mods: tuple[ModifierTable, ...], qs: State, e0: int, enabled: set[int],
            applied: list[set[tuple[int, int]]]) -> set[int]:
    """The final events for a selected e0: each modifier maps every current alternative in turn."""
    current = {e0}
    for j, m in enumerate(mods):
        q = qs[j]
        out: set[int] = set()
        for e in current:
            k = int(m.kind[q, e])
            if k != 0:
                applied[j].add((q, e))
            if k == 0:
                out.add(e)
            elif k == 1:
                out |= _events(m.mask[q, e])
            else:           # a pick: its enabled candidates; the `else` unless a sure candidate is enabled
                out |= _events(m.mask[q, e]) & enabled
                sure = m.mask[q, e] if m.sure is None else m.sure[q, e]
                if not (_events(sure) & enabled):
                    out |= _events(m.fallback[q, e]) or {e}
        current = out
    return current


def _stay_forever(tables: ProductTables, comp: set[State], choices: dict[State, Choices]) -> set[State]:
    """The greatest S inside ``comp`` where no state has an environment step among the choices the run
    time can make and every random choice (per choice group; one choice in an argmax DNN's state) has an
    outcome (final event, successor) in S over a non-environment transition."""
    threads = tables.threads
    dnns = [i for i, t in enumerate(threads) if t.kind == AutomatonKind.DNN]
    argmax = {int(i) for i in tables.meta.get("argmax_threads", ())}  # type: ignore[attr-defined]
    cg = tables.meta.get("choice_groups")
    groups_of = list(range(tables.n_events)) if cg is None else [int(x) for x in cg]  # type: ignore[attr-defined]

    def owner(s: State, e0: int) -> int:
        return next((k for k, i in enumerate(dnns) if e0 in _events(threads[i].req[s[i]])), len(dnns))

    plan: dict[State, tuple[bool, list[list[int]]]] = {}   # state -> (adversarial, e0s per group)
    S: set[State] = set()
    for s in comp:
        ch = choices.get(s, {})
        if not ch:
            continue
        dec = min(owner(s, e0) for e0 in ch)
        eff = [e0 for e0 in ch if owner(s, e0) == dec]
        if any(_env_step(threads, s, f) for e0 in eff for f in ch[e0]):
            continue
        adv = dec < len(dnns) and dnns[dec] in argmax
        by_group: dict[int, list[int]] = {}
        for e0 in eff:
            by_group.setdefault(-1 if adv else groups_of[e0], []).append(e0)
        plan[s] = (adv, list(by_group.values()))
        S.add(s)

    def stays(s: State, e0: int) -> bool:
        return any(b in S for f, succ in choices[s][e0].items() if not _env_step(threads, s, f) for b in succ)

    changed = True
    while changed:
        changed = False
        for s in sorted(S):
            if not all(any(stays(s, e0) for e0 in grp) for grp in plan[s][1]):
                S.discard(s)
                changed = True
    return S


def reference_explore(tables: ProductTables) -> RefResult:
    """Breadth-first enumeration with a dict visited set."""
    res = RefResult()
    res.reached = [set() for _ in range(len(tables.threads) + len(tables.modifiers))]
    res.applied = [set() for _ in tables.modifiers]
    dist, edges, choices = _search(tables, res)
    res.states = len(dist)
    res.transitions = len(edges)
    res.depth = max(dist.values())
    res.dist = dist
    res.edges = edges
    _hot_cycles(res, tables.threads, edges, dist)
    if any(t.kind == AutomatonKind.ENVIRONMENT for t in tables.threads):
        _livelocks(res, tables, edges, choices, dist)
    return res


def _search(tables: ProductTables, res: RefResult
            ) -> tuple[dict[State, int], set[tuple[State, int, State]], dict[State, Choices]]:
    """The breadth-first search itself: every state's depth, every transition, and per state the
    outcomes of each candidate (for the livelock check); the safety violations go into ``res``."""
    threads, mods = tables.threads, tables.modifiers
    N = len(threads)
    low = set() if tables.low is None else _events(tables.low)
    init: State = tuple(0 for _ in range(N + len(mods)))
    dist = {init: 0}
    queue = deque([init])
    edges: set[tuple[State, int, State]] = set()
    choices: dict[State, Choices] = {}

    def hit(kind: str, s: State) -> None:
        res.violations.setdefault(kind, set()).add(s)
        res.first_depth[kind] = min(res.first_depth.get(kind, dist[s]), dist[s])

    while queue:
        s = queue.popleft()
        for c, x in enumerate(s):
            res.reached[c].add(x)
        errs = {_error_kind(t, s[i]) for i, t in enumerate(threads) if _error(t, s[i])}
        if errs:
            for kind in errs:
                hit(kind, s)
            continue
        req_by = [_events(t.req[s[i]]) for i, t in enumerate(threads)]
        R = set().union(*req_by) if req_by else set()
        B = set().union(*(_events(t.blk[s[i]]) for i, t in enumerate(threads))) if threads else set()
        en = R - B
        if not R and any(t.kind == AutomatonKind.ENVIRONMENT and not _events(t.req[s[i]]) for i, t in enumerate(threads)):
            hit("stall", s)     # the environment waits for an output and nothing is requested
            continue
        if not R:
            res.terminal_states += 1
            if any(_hot(t, s[i]) for i, t in enumerate(threads)):
                hit("hot-termination", s)
            continue
        if not en:
            hit("deadlock", s)
            continue
        cand = en - low if en - low else set(en)
        if tables.priority:
            prios = [int(t.prio[s[i]]) if t.prio is not None else 0 for i, t in enumerate(threads)]
            touching = [i for i in range(N) if req_by[i] & cand]
            top = max(prios[i] for i in touching)
            cand = cand & set().union(*(req_by[i] for i in touching if prios[i] == top))
        for e0 in sorted(cand):
            res.selected.add(e0)
            outcomes = choices.setdefault(s, {}).setdefault(e0, {})
            for f in sorted(_modify(mods, s[N:], e0, en, res.applied)):
                outcomes[f] = set()
                if f in B:
                    hit("blocked-modification", s)
                    continue
                res.triggered.add(f)
                options = [_targets(np.asarray(t.nxt), t.alts, s[i], f) for i, t in enumerate(threads)]
                options += [_targets(np.asarray(m.nxt), m.alts, s[N + j], f) for j, m in enumerate(mods)]
                for succ in itertools.product(*options):
                    edges.add((s, f, succ))
                    outcomes[f].add(succ)
                    if succ not in dist:
                        dist[succ] = dist[s] + 1
                        queue.append(succ)

    return dist, edges, choices


def _hot_cycles(res: RefResult, threads: tuple[ThreadTable, ...], edges: set[tuple[State, int, State]],
                dist: dict[State, int]) -> None:
    """Hot cycles: per thread, a strongly connected piece of its hot sub-graph with a cycle; then hot
    systems (only without hot cycles): a piece of the sub-graph where some thread is hot in every
    state, with a cycle."""
    for i, t in enumerate(threads):
        if t.hot is None:
            continue
        g: nx.DiGraph = nx.DiGraph()
        for a, _f, b in edges:
            if _hot(t, a[i]) and _hot(t, b[i]):
                g.add_edge(a, b)
        res.hot_cycle_sccs += _mark_cycles(res, "hot-cycle", g, dist)

    if not res.hot_cycle_sccs:
        g = nx.DiGraph()
        for a, _f, b in edges:
            if any(_hot(t, a[i]) for i, t in enumerate(threads)) and any(_hot(t, b[i]) for i, t in enumerate(threads)):
                g.add_edge(a, b)
        res.hot_system_sccs += _mark_cycles(res, "hot-system", g, dist)


def _livelocks(res: RefResult, tables: ProductTables, edges: set[tuple[State, int, State]],
               choices: dict[State, Choices], dist: dict[State, int]) -> None:
    """With an environment, the states the program can stay in forever with positive probability
    without an environment step (explore's ``_livelocks``), by naive iterated removal inside each
    strongly connected piece of the graph of the non-environment transitions."""
    threads = tables.threads
    g = nx.DiGraph()
    for a, f, b in edges:
        if not _env_step(threads, a, f):
            g.add_edge(a, b)
    alive: set[State] = set()
    for comp in nx.strongly_connected_components(g):
        if len(comp) > 1 or any(g.has_edge(x, x) for x in comp):
            alive |= _stay_forever(tables, set(comp), choices)
    h = g.subgraph(alive)
    for comp in nx.strongly_connected_components(h):
        if len(comp) > 1 or any(h.has_edge(x, x) for x in comp):
            res.livelock_sccs += 1
            for x in comp:
                res.violations.setdefault("livelock", set()).add(x)
            d = min(dist[x] for x in comp)
            res.first_depth["livelock"] = min(res.first_depth.get("livelock", d), d)


def _mark_cycles(res: RefResult, kind: str, g: nx.DiGraph, dist: dict[State, int]) -> int:
    """Record every state of each strongly connected piece of ``g`` that holds a cycle as a ``kind``
    violation (with the depth of its shallowest state); the number of such pieces."""
    n = 0
    for comp in nx.strongly_connected_components(g):
        if len(comp) > 1 or any(g.has_edge(x, x) for x in comp):
            n += 1
            for x in comp:
                res.violations.setdefault(kind, set()).add(x)
            d = min(dist[x] for x in comp)
            res.first_depth[kind] = min(res.first_depth.get(kind, d), d)
    return n
