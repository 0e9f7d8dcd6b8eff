"""Cycle checks over the explored graph: hot cycles, hot systems and livelocks.

*Livelock* (programs with an environment): the program can stay, with positive probability, in a
set of states forever without an environment step (``find_livelocks``: the selection among candidates
is random, DNN values under ``select argmax``, alternatives, modifier outcomes and real-valued
classes of one concrete event are adversarial).  An environment step is a transition whose final
event the environment requests in its source state (an input delivered from its sense state); an
input put in play by a scenario's ``request E replay`` while the environment waits for an output is
not one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .product import ProductModel, has_bit
from .results import Step
from .violations import DETAIL_LIMIT

try:
    from ..compiler.budget import Budget
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import Budget

I64 = np.int64


def _cyclic_sccs(V: int, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The strongly connected components of a sub-graph (edges a -> b over V states) that hold a cycle:
    (component labels, their entry = lowest BFS id, positions of the intra-component edges sorted by
    component, and those edges' component labels)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    g = csr_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(V, V))
    ncomp, label = connected_components(g, directed=True, connection="strong")
    cyclic = np.bincount(label, minlength=ncomp) >= 2
    cyclic[label[a[a == b]]] = True
    if not cyclic.any():
        z = np.zeros(0, dtype=I64)
        return z, z, z, z
    comps = np.flatnonzero(cyclic)
    first_node = np.full(ncomp, -1, dtype=I64)
    rev = np.arange(V - 1, -1, -1)
    first_node[label[rev]] = rev          # the lowest BFS id of each component
    intra = np.flatnonzero((label[a] == label[b]) & cyclic[label[a]])
    intra = intra[np.argsort(label[a[intra]], kind="stable")]
    return comps, first_node[comps], intra, label[a[intra]]


def find_hot_cycles(
    model: ProductModel,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, int, tuple[Step, ...]]], int]:
    """(thread, entry state id, cycle steps) for each cyclic SCC of the sub-graph where the thread is hot.

    The entry state is the SCC's shallowest state (lowest BFS id), so the first entry overall has a
    shortest trace.  Without collect_all only the best one is returned.
    """
    src, dst, e0, fin = edges
    cand_entry: list[np.ndarray] = []
    cand_thread: list[np.ndarray] = []
    cand_comp: list[np.ndarray] = []
    per_thread: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    V = codes.shape[0]
    for i in range(model.N):
        h = model.hot[i]
        if h is None:
            continue
        if budget is not None:
            budget.check("looking for hot cycles")
        hot_state = h[model.component(codes, i)]
        m = np.flatnonzero(hot_state[src] & hot_state[dst])
        if m.size == 0:
            continue
        comps, entry, intra, ilab = _cyclic_sccs(V, src[m], dst[m])
        if comps.size == 0:
            continue
        cand_entry.append(entry)
        cand_thread.append(np.full(comps.size, i, dtype=I64))
        cand_comp.append(comps)
        per_thread[i] = (m[intra], ilab)
    if not cand_entry:
        return [], 0
    entry_all = np.concatenate(cand_entry)
    thread = np.concatenate(cand_thread)
    comp = np.concatenate(cand_comp)
    total = int(entry_all.size)
    order = np.lexsort((thread, entry_all))
    if not collect_all:
        order = order[:1]
    out: list[tuple[int, int, tuple[Step, ...]]] = []
    for n_done, k in enumerate(order.tolist()):
        u, i, c = int(entry_all[k]), int(thread[k]), int(comp[k])
        cyc: tuple[Step, ...] = ()
        if n_done < DETAIL_LIMIT:
            eidx_all, elab = per_thread[i]
            lo, hi = np.searchsorted(elab, [c, c + 1])
            eidx = eidx_all[lo:hi]
            cyc = _cycle_steps(u, src[eidx], dst[eidx], e0[eidx], fin[eidx], model, codes)
        out.append((i, u, cyc))
    return out, total


def concat_choices(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recorded (state, e0, final event) choices as three arrays, states beyond ``n`` dropped."""
    if not parts:
        z = np.zeros(0, dtype=I64)
        return z, z.astype(np.int32), z.astype(np.int32)
    src = np.concatenate([p[0] for p in parts])
    e0 = np.concatenate([p[1] for p in parts])
    f = np.concatenate([p[2] for p in parts])
    keep = src < n
    return src[keep], e0[keep], f[keep]


def _ranges(ptr: np.ndarray, items: np.ndarray) -> np.ndarray:
    """The positions ptr[i] .. ptr[i+1]-1 of every i in ``items``, concatenated (a CSR gather)."""
    starts = ptr[items]
    lens = ptr[items + 1] - starts
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=I64)
    return np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(total, dtype=I64)


def _drop(cnt: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Decrement ``cnt`` once per occurrence in ``idx``; the indices that reached zero."""
    if idx.size == 0:
        return idx
    u, c = np.unique(idx, return_counts=True)
    cnt[u] -= c
    return u[cnt[u] == 0]


def _choice_kinds(model: ProductModel, codes: np.ndarray, cs: np.ndarray, ce: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per recorded choice (state ``cs``, selected ``ce``): whether it is one the run time can make
    (when a DNN's outputs are candidates, it decides among its own outputs, the first DNN first, as
    the candidate tiers of :mod:`bpc.runtime.sync` say), and whether its state chooses adversarially (that DNN has
    `select argmax`: its unknown scores decide)."""
    tables = model.tables
    dnns = [i for i, t in enumerate(tables.threads) if t.kind == "dnn"]
    if not dnns:
        return np.ones(cs.size, dtype=np.bool_), np.zeros(cs.size, dtype=np.bool_)
    argmax = {int(i) for i in tables.meta.get("argmax_threads", ())}  # type: ignore[attr-defined]
    big = len(dnns)
    owner = np.full(cs.size, big, dtype=I64)
    for k in range(len(dnns) - 1, -1, -1):
        i = dnns[k]
        owner[has_bit(model.req[i][model.component(codes, i)[cs]], ce)] = k
    dec = np.full(codes.shape[0], big, dtype=I64)
    np.minimum.at(dec, cs, owner)
    eff = owner == dec[cs]
    adv_k = np.array([dnns[k] in argmax for k in range(big)] + [False], dtype=np.bool_)
    return eff, adv_k[dec[cs]]


def find_hot_systems(
    model: ProductModel,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) for each cyclic SCC of the sub-graph where *some* thread is hot
    in every state (BPjs's hot system).  Only looked for when no single thread has a hot cycle, which
    is the more specific finding."""
    if budget is not None:
        budget.check("looking for hot systems")
    src, dst, e0, fin = edges
    any_hot = np.zeros(codes.shape[0], dtype=np.bool_)
    for i in range(model.N):
        h = model.hot[i]
        if h is not None:
            any_hot |= h[model.component(codes, i)]
    m = np.flatnonzero(any_hot[src] & any_hot[dst])
    if m.size == 0:
        return [], 0
    sccs = _cyclic_sccs(codes.shape[0], src[m], dst[m])
    return _scc_cycles(sccs, m, edges, model, codes, collect_all)


def find_livelocks(
    model: ProductModel,
    codes: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    choices: tuple[np.ndarray, np.ndarray, np.ndarray],
    collect_all: bool,
    budget: Budget | None = None,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) for each cyclic SCC of the sub-graph induced by the states the program
    can stay in forever, with positive probability, without an environment step.

    The run time resolves some choices at random (the selected event among a state's candidates: the
    uniform strategy, priority ties, a DNN's `select sample`) and the rest we cannot know, so they are
    adversarial (a DNN's scores, hence `select argmax`; modifier outcomes; alternative successors;
    which real-valued class a requested event falls in: candidates of one ``choice_groups`` id).  A set S
    is kept when each of its states has no environment step among its choices and, for every random
    choice (one per choice group; a single one in an argmax state), some outcome stays in S.  The
    greatest such S, found inside each cyclic SCC of the non-environment graph by removing failing states
    with counters (each edge, choice and group is touched once), is what is reported.
    """
    if budget is not None:
        budget.check("looking for livelocks")
    src, dst, e0, fin = edges
    V = codes.shape[0]
    step = np.zeros(src.size, dtype=np.bool_)
    for i in model.env:
        step |= model.env_step[i][model.component(codes, i)[src], fin]
    m = np.flatnonzero(~step)
    if m.size == 0:
        return [], 0
    a, b, f = src[m], dst[m], fin[m]
    first = _cyclic_sccs(V, a, b)
    comps, _entry, intra, ilab = first
    if comps.size == 0:
        return [], 0
    region = np.full(V, -1, dtype=I64)
    region[a[intra]] = ilab
    ea, eb, ef = a[intra], b[intra], f[intra]           # edges inside one cyclic SCC

    alive, cs, ce, cf, adv = _region_choices(model, codes, choices, region)
    whole = _remove_failing(model, alive, (cs, ce, cf, adv), (ea, eb, ef), budget)

    keep = np.flatnonzero(alive[a] & alive[b])
    if keep.size == 0:
        return [], 0
    if whole:
        comps, entry, intra, ilab = first
        keep = np.arange(a.size)
    else:
        comps, entry, intra, ilab = _cyclic_sccs(V, a[keep], b[keep])
    return _scc_cycles((comps, entry, intra, ilab), m[keep], edges, model, codes, collect_all)


def _region_choices(model: ProductModel, codes: np.ndarray, choices: tuple[np.ndarray, np.ndarray, np.ndarray],
                    region: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The recorded choices of the states inside a cyclic SCC (``region`` >= 0), deduplicated and kept
    where the run time can make them: (alive, state, selected, final, adversarial).  ``alive`` starts as
    the region less the states with an environment step among their choices."""
    E = model.E
    cs, ce, cf = choices
    sel = np.flatnonzero(region[cs] >= 0)
    cs, ce, cf = cs[sel], ce[sel].astype(I64), cf[sel].astype(I64)
    if cs.size:
        order = np.lexsort((cf, ce, cs))
        cs, ce, cf = cs[order], ce[order], cf[order]
        new = np.ones(cs.size, dtype=np.bool_)
        new[1:] = (np.diff(cs) != 0) | (np.diff(ce) != 0) | (np.diff(cf) != 0)
        cs, ce, cf = cs[new], ce[new], cf[new]
    eff, adv = _choice_kinds(model, codes, cs, ce)
    envc = np.zeros(cs.size, dtype=np.bool_)
    real = np.flatnonzero(cf < E)                        # final event E: "a candidate", no outcome
    for i in model.env:
        envc[real] |= model.env_step[i][model.component(codes, i)[cs[real]], cf[real]]
    alive = region >= 0
    alive[cs[eff & envc]] = False                        # an environment step among its choices
    cs, ce, cf, adv = cs[eff], ce[eff], cf[eff], adv[eff]
    return alive, cs, ce, cf, adv


def _remove_failing(model: ProductModel, alive: np.ndarray,
                    choices: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                    region_edges: tuple[np.ndarray, np.ndarray, np.ndarray], budget: Budget | None) -> bool:
    """Remove from ``alive``, in place, the states that fail: some random choice has no outcome that
    stays alive; repeated (with counters) until none fails.  True when nothing failed at all (the
    SCCs stay as they are)."""
    E = model.E
    V = alive.size
    cs, ce, cf, adv = choices
    ea, eb, ef = region_edges
    groups = _choice_groups(model, E)
    g = np.where(adv, -1, groups[ce])
    G = int(groups.max(initial=0)) + 2

    usf, pair_sf = np.unique(cs * (E + 1) + cf, return_inverse=True)
    use, pair_se = np.unique(cs * E + ce, return_inverse=True)
    se_group = np.zeros(use.size, dtype=I64)
    se_group[pair_se] = g
    usg, se_sg = np.unique((use // E) * G + se_group + 1, return_inverse=True)
    sg_src = usg // G
    has_sg = np.zeros(V, dtype=np.bool_)
    has_sg[sg_src] = True
    alive &= has_sg

    ekey = ea * (E + 1) + ef
    pos = np.minimum(np.searchsorted(usf, ekey), max(usf.size - 1, 0))
    live = (usf.size > 0) & (usf[pos] == ekey) if usf.size else np.zeros(ekey.size, dtype=np.bool_)
    live &= alive[ea] & alive[eb]
    le = np.flatnonzero(live)
    e_sf, e_dst = pos[le], eb[le]
    cnt_sf = np.bincount(e_sf, minlength=usf.size)
    cnt_se = np.bincount(pair_se, weights=cnt_sf[pair_sf] > 0, minlength=use.size).astype(I64)
    cnt_sg = np.bincount(se_sg, weights=cnt_se > 0, minlength=usg.size).astype(I64)
    failing = np.bincount(sg_src, weights=cnt_sg == 0, minlength=V) > 0
    by_dst = np.argsort(e_dst, kind="stable")
    ptr_dst = np.searchsorted(e_dst[by_dst], np.arange(V + 1))
    by_sf = np.argsort(pair_sf, kind="stable")
    ptr_sf = np.searchsorted(pair_sf[by_sf], np.arange(usf.size + 1))
    frontier = np.flatnonzero(alive & failing)
    whole = bool(alive[ea].all()) and frontier.size == 0      # nothing fails: the SCCs stay as they are
    counters = _Counters(cnt_sf, cnt_se, cnt_sg, e_sf, by_dst, ptr_dst, pair_se, by_sf, ptr_sf, se_sg, sg_src)
    while frontier.size:
        if budget is not None:
            budget.check("looking for livelocks")
        alive[frontier] = False
        if frontier.size < SCALAR_FRONTIER:
            # a thin front (a long cycle unravelling state by state): whole rounds cost more in numpy
            # calls than walking the few counters one by one
            frontier = _unravel(frontier.tolist(), alive, counters, budget)
            continue
        zero_sf = _drop(cnt_sf, e_sf[by_dst[_ranges(ptr_dst, frontier)]])
        zero_se = _drop(cnt_se, pair_se[by_sf[_ranges(ptr_sf, zero_sf)]])
        zero_sg = _drop(cnt_sg, se_sg[zero_se])
        hit = np.unique(sg_src[zero_sg])
        frontier = hit[alive[hit]]
    return whole


def _scc_cycles(
    sccs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    positions: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    model: ProductModel,
    codes: np.ndarray,
    collect_all: bool,
) -> tuple[list[tuple[int, tuple[Step, ...]]], int]:
    """(entry state id, cycle steps) per cyclic SCC from :func:`_cyclic_sccs` over the edges at
    ``positions``: the shallowest first, only that one without collect_all; and the SCC count."""
    comps, entry, intra, ilab = sccs
    if comps.size == 0:
        return [], 0
    src, dst, e0, fin = edges
    order = np.argsort(entry, kind="stable")
    if not collect_all:
        order = order[:1]
    out: list[tuple[int, tuple[Step, ...]]] = []
    eidx_all = positions[intra]
    for n_done, k in enumerate(order.tolist()):
        u, c = int(entry[k]), int(comps[k])
        cyc: tuple[Step, ...] = ()
        if n_done < DETAIL_LIMIT:
            lo, hi = np.searchsorted(ilab, [c, c + 1])
            eidx = eidx_all[lo:hi]
            cyc = _cycle_steps(u, src[eidx], dst[eidx], e0[eidx], fin[eidx], model, codes)
        out.append((u, cyc))
    return out, int(comps.size)


SCALAR_FRONTIER = 16       # fewer removed states than this: the livelock check walks them one by one
SCALAR_STACK = 4096        # ... until this many wait, then it goes back to whole vectorized rounds


@dataclass(frozen=True)
class _Counters:
    """The livelock check's removal counters and the indexes that walk them (``_remove_failing``).

    A state survives while each of its random choices (``sg``: state and choice group) keeps a
    selected event (``se``: state and e0) with some final event (``sf``: state and final event) that
    still has a live edge.  The counts live in mutable arrays; the record itself never changes."""

    cnt_sf: np.ndarray      # live edges per (state, final event)
    cnt_se: np.ndarray      # (state, final event) pairs with live edges per (state, e0)
    cnt_sg: np.ndarray      # live (state, e0) pairs per (state, choice group)
    e_sf: np.ndarray        # per live edge: its (state, final event) pair
    by_dst: np.ndarray      # live edges sorted by target ...
    ptr_dst: np.ndarray     # ... and where each target's run starts (CSR)
    pair_se: np.ndarray     # per recorded choice: its (state, e0) pair
    by_sf: np.ndarray       # recorded choices sorted by (state, final event) pair ...
    ptr_sf: np.ndarray      # ... and where each pair's run starts (CSR)
    se_sg: np.ndarray       # per (state, e0) pair: its (state, choice group)
    sg_src: np.ndarray      # per (state, choice group): its state


def _unravel(stack: list[int], alive: np.ndarray, counters: _Counters, budget: Budget | None) -> np.ndarray:
    """The removal of ``find_livelocks`` state by state (depth first), for removed states whose counters are
    already updated except for their in-edges; returns the states still to process (as a vectorized
    frontier, already marked dead) when too many pile up, else an empty array."""
    c = counters
    cnt_sf, cnt_se, cnt_sg, e_sf, by_dst, ptr_dst = c.cnt_sf, c.cnt_se, c.cnt_sg, c.e_sf, c.by_dst, c.ptr_dst
    pair_se, by_sf, ptr_sf, se_sg, sg_src = c.pair_se, c.by_sf, c.ptr_sf, c.se_sg, c.sg_src
    done = 0
    while stack:
        if len(stack) >= SCALAR_STACK:
            return np.asarray(stack, dtype=I64)
        done += 1
        if budget is not None and done % 4096 == 0:
            budget.check("looking for livelocks")
        x = stack.pop()
        for j in range(int(ptr_dst[x]), int(ptr_dst[x + 1])):
            k = int(e_sf[by_dst[j]])
            cnt_sf[k] -= 1
            if cnt_sf[k]:
                continue
            for q in range(int(ptr_sf[k]), int(ptr_sf[k + 1])):
                y = int(pair_se[by_sf[q]])
                cnt_se[y] -= 1
                if cnt_se[y]:
                    continue
                z = int(se_sg[y])
                cnt_sg[z] -= 1
                if cnt_sg[z] == 0:
                    t = int(sg_src[z])
                    if alive[t]:
                        alive[t] = False
                        stack.append(t)
    return np.zeros(0, dtype=I64)


def _choice_groups(model: ProductModel, E: int) -> np.ndarray:
    """``meta["choice_groups"]`` as an array (every event its own group when absent)."""
    cg = model.tables.meta.get("choice_groups")
    if cg is None:
        return np.arange(E, dtype=I64)
    return np.asarray(cg, dtype=I64).reshape(E)


def _cycle_steps(
    u: int,
    src: np.ndarray,
    dst: np.ndarray,
    e0: np.ndarray,
    fin: np.ndarray,
    model: ProductModel,
    codes: np.ndarray,
) -> tuple[Step, ...]:
    """A shortest cycle through state ``u`` inside one SCC's edges, as steps starting after ``u``."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order

    loop = np.flatnonzero((src == u) & (dst == u))
    if loop.size:
        k = int(loop[0])
        return (Step(int(e0[k]), int(fin[k]), model.decode_at(codes, u)),)
    nodes, inv = np.unique(np.concatenate([src, dst]), return_inverse=True)
    a, b = inv[: src.size], inv[src.size:]
    n = nodes.size
    lu = int(np.searchsorted(nodes, u))
    g = csr_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n, n))
    order, pred = breadth_first_order(g, lu, directed=True, return_predecessors=True)
    rank = np.full(n, n + 1, dtype=I64)
    rank[order] = np.arange(order.size)
    into = np.flatnonzero(b == lu)
    last = into[np.argmin(rank[a[into]])]
    path = [int(a[last])]
    while path[-1] != lu:
        path.append(int(pred[path[-1]]))
    path.reverse()                 # lu ... last source
    path.append(lu)
    # the first edge of each step, found by binary search over the (source, target) keys (a scan per
    # step would make long cycles quadratic)
    key = a.astype(I64) * n + b
    by_key = np.argsort(key, kind="stable")
    px, py = np.asarray(path[:-1], dtype=I64), np.asarray(path[1:], dtype=I64)
    ks = by_key[np.searchsorted(key[by_key], px * n + py)]
    return tuple(Step(int(e0[k]), int(fin[k]), model.decode_at(codes, int(nodes[y])))
                 for k, y in zip(ks.tolist(), py.tolist(), strict=True))
