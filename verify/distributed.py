"""`bpc check --workers N [--ray ADDRESS]`: the breadth-first search spread over Ray actors.

The single-process search (verify/search.py) is the specification: the distributed one returns the
same :class:`~.results.ExploreResult` (the same states, transitions, violations, traces, dead rules),
because every state gets the same BFS id, parent, selected event and final event as it gets there.

**Who owns what.**  ``W`` actors (:class:`Partition`), each playing two roles:

* *hash owner*: the states whose code hashes to it (:func:`owner_of`) live in its visited set; it
  alone decides whether a successor is new;
* *range owner*: each BFS level, in the single-process id order, is cut into ``W`` contiguous ranges
  on the search's chunk grid (multiples of ``Search.chunk_rows()``); the actor holding a range keeps
  those states' codes, parent ids, selected and final events (its part of the BFS tree) and expands
  them as the next frontier.

**One level** (the coordinator, :func:`explore_distributed`, moves only small arrays itself):

1. *expand*: each actor expands its range with the single-process code (``Search.expand_frontier``,
   the same chunks), each batch of successors reduced as one process's visited set reduces it
   (:func:`batch_winners`: which repeated occurrence wins, in what order), numbering what it keeps in
   emission order; the key of a successor is ``(range index << 40) | emission number``.  Ranges are in
   id order and cut on the chunk grid, so the keys sort exactly as one process discovers: the smallest
   key of a state is its first discovery there.  Successors, deduplicated (first occurrence), are
   routed to their hash owner as one set of numpy arrays per destination (code, key, parent, e0,
   final event).
2. *insert*: each hash owner merges its parts by key, keeps the smallest key per state, drops the
   states already visited; it sends the coordinator the keys of its new states (8 bytes a state).
3. *rank*: the coordinator sorts the keys: the rank of a key is the new state's BFS id in the level
   (cut at ``--max-states`` as one process cuts it); it sends each owner the ranks of its states.
4. *distribute*: each owner sends every new state to the range owner of its rank, which places it and,
   in the same call, expands it (step 1 of the next level): the coordinator waits once a level.

Per level each actor ships 32 bytes per routed successor and 32 per new state, the coordinator 16
bytes per new state; ``stats.distributed`` counts them.

**After the search**, the coordinator gathers the counts, the violating ids, the reached local states
and events, and concludes as one process does (``Search.conclude``: the violations, dead rules and
unreached warnings come from the same code).  When a cycle check (hot cycles, hot systems, livelocks)
or the product graph needs every state, the whole BFS tree (24 bytes a state) and the kept edges come
back; otherwise only the states on the violations' traces, fetched level by level from their range
owners (:func:`_rebuild_traces`), as a compact tree in which the violations' ids are renumbered.

**Bounds.**  ``--timeout`` is checked by every worker inside its expansion (the time left is sent
with each level) and by the coordinator between phases; ``--max-memory`` bounds every worker's and
the coordinator's resident memory; ``--max-states`` cuts the level being built at the same state as
one process.  A stopped search still gathers and reports what it found (exit 3, like one process;
its transitions and violations may differ from one process's, which stops inside a level).  A worker
that dies stops the check: :class:`~compiler.budget.Exhausted` with reason ``"worker"`` (exit 3).

Ray is imported only here, and only when a distributed check starts (bpc's start-up is unchanged).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import resource
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .explore import search_bounds
from .results import ExploreResult
from .search import PHASE, PROGRESS_EVERY, Search, _Out
from .tables import ProductTables
from .violations import Found
from .visited import RowSet, splitmix64

try:
    from ..compiler.budget import Budget, Exhausted
    from ..compiler.errors import UsageError
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.budget import Budget, Exhausted
    from compiler.errors import UsageError

__all__ = ["Cluster", "DistributedResult", "Partition", "explore_distributed", "owner_of"]

I64 = np.int64
I32 = np.int32
U64 = np.uint64
SEQ_BITS = 40               # emission numbers per range and level: up to 2**40
WORKER_HINT = ("a Ray worker process ended (killed, out of memory, or its machine left the cluster); "
               "run the check again, with more memory per worker (--max-memory) or more workers")

Part = tuple[np.ndarray, ...]


@dataclass(frozen=True)
class Cluster:
    """Where a distributed check runs: ``workers`` actors on a Ray started here (``address`` None) or on
    the cluster at ``address`` (``workers`` None: one per CPU the cluster has)."""

    workers: int | None = None
    address: str | None = None

    def describe(self) -> str:
        return self.address if self.address is not None else "local"


@dataclass(frozen=True, eq=False)
class DistributedResult(ExploreResult):
    """An exploration's result plus what the distribution cost: per-level exchange and per-worker
    memory and rates (``bpc check --json``: ``stats.distributed``)."""

    distributed: dict[str, Any] = field(default_factory=dict)


def owner_of(codes: np.ndarray, n_workers: int) -> np.ndarray:
    """The hash owner of each state code (int64, or rows of int64 words on the wide path).  The high
    bits of splitmix64 pick the owner; a visited set's slots use the low bits, so each owner's table
    stays evenly filled."""
    if codes.ndim == 1:
        h = splitmix64(codes)
    else:
        h = splitmix64(np.ascontiguousarray(codes[:, 0]))
        for w in range(1, codes.shape[1]):
            h = splitmix64((h ^ np.ascontiguousarray(codes[:, w]).view(U64)).view(I64))
    return ((h >> U64(40)) % U64(n_workers)).astype(I64)


def chunk_ranges(n: int, step: int, n_workers: int) -> np.ndarray:
    """Cut a level of ``n`` states into ``n_workers`` contiguous ranges of whole chunks (``step`` states):
    ``W + 1`` boundaries.  A level of one chunk is one range (its expansion order is the chunk's)."""
    chunks = -(-n // step)
    cuts = [min(n, (chunks * w // n_workers) * step) for w in range(n_workers)]
    return np.array(cuts + [n], dtype=I64)


def _first_of_each(codes: np.ndarray) -> np.ndarray:
    """Positions of the first occurrence of every distinct code (or row), in position order."""
    if codes.shape[0] == 0:
        return np.zeros(0, dtype=I64)
    axis = None if codes.ndim == 1 else 0
    return np.sort(np.unique(codes, axis=axis, return_index=True)[1]).astype(I64)


def _nbytes(part: Sequence[np.ndarray]) -> int:
    return sum(int(a.nbytes) for a in part)


def _concat(parts: Sequence[Part], k: int, empty: np.ndarray) -> np.ndarray:
    arrs = [p[k] for p in parts if p[k].shape[0]]
    if not arrs:
        return empty
    return arrs[0] if len(arrs) == 1 else np.concatenate(arrs)


def batch_winners(engine: str, succ: np.ndarray) -> np.ndarray:
    """The positions one process's visited set of kind ``engine`` returns for a batch none of whose
    states it holds yet: which occurrence of a repeated state wins and in what order (``Search.admit``).
    "bits" keeps the first occurrence and orders by code; "dense", "hash" and "wide" keep the last
    occurrence (its claim is written last) in batch order."""
    n = succ.shape[0]
    if n == 0:
        return np.zeros(0, dtype=I64)
    if engine == "bits":
        return np.unique(succ, return_index=True)[1].astype(I64)
    last = n - 1 - np.unique(succ[::-1], axis=None if succ.ndim == 1 else 0, return_index=True)[1]
    return np.sort(last).astype(I64)


class _Expander(Search):
    """A worker's search: the single-process chunk expansion, each batch of successors reduced as one
    process's visited set reduces it (the hash owner then decides which are new) and kept edges naming
    their targets by code."""

    def admit(self, succ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return batch_winners(self.visited.name, succ), succ


class Partition:
    """One worker: a hash partition of the visited set, and one range of every level (BFS tree and frontier).

    Made a Ray actor by :func:`explore_distributed`; every method returns numpy arrays or plain data."""

    def __init__(self, tables: ProductTables, index: int, n_workers: int, engine: str, collect_all: bool,
                 store_edges: bool | None, max_memory: int | None, chunk_bytes: int) -> None:
        self.index = index
        self.n_workers = n_workers
        self.max_memory = max_memory
        budget = Budget(max_memory=max_memory)
        self.search = _Expander(tables, budget, None, None, None, collect_all, None, store_edges, engine,
                                PROGRESS_EVERY)
        self.search.chunk_bytes = chunk_bytes     # the coordinator's chunk grid
        m = self.search.model
        self.empty = m.empty()
        self.frontier = self.empty
        self.frontier_start = 0
        self.tree: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.pending: Part = ()
        self.edge_levels: list[tuple[int, list[Any]]] = []
        self.cand_levels: list[tuple[int, list[Any]]] = []
        self.busy = 0.0
        self.owned = 0
        self.expanded_rows = 0

    def _owned(self, codes: np.ndarray) -> np.ndarray:
        return owner_of(codes, self.n_workers) == self.index

    def _stop(self) -> dict[str, Any]:
        s = self.search
        return {"reason": s.stop_reason, "message": s.stop_message}

    def seed(self) -> None:
        """The initial state: inserted by its hash owner, stored and expanded by the first range."""
        m = self.search.model
        init = m.initial()
        if self._owned(init).all():
            self.search.visited.insert(init)
            self.owned += 1
        if self.index == 0:
            self.frontier, self.frontier_start = init, 0
            self.tree.append((0, 0, init, np.full(1, -1, dtype=I64), np.full(1, -1, dtype=I32),
                              np.full(1, -1, dtype=I32)))

    def expand(self, depth: int, seconds_left: float | None) -> tuple[Any, ...]:
        """Expand this range of the frontier; return one part per hash owner, then a summary."""
        t = time.perf_counter()
        s = self.search
        s.budget = Budget(timeout=seconds_left, max_memory=self.max_memory)
        s.deadline = s.budget.deadline
        s.out = _Out()
        before = s.transitions
        try:
            done = s.expand_frontier(self.frontier, self.frontier_start)
        except MemoryError:
            s.stop("memory", detail="an allocation failed")
            done = 0
        except Exhausted as exc:
            s.stop(exc.reason, exc.message)
            done = 0
        self.expanded_rows += done
        out = s.out
        s.out = _Out()
        codes = np.concatenate(out.codes) if out.codes else self.empty
        parent = np.concatenate(out.parent) if out.parent else np.zeros(0, dtype=I64)
        e0 = np.concatenate(out.e0) if out.e0 else np.zeros(0, dtype=I32)
        fin = np.concatenate(out.fin) if out.fin else np.zeros(0, dtype=I32)
        emitted = codes.shape[0]
        key = (np.int64(self.index) << np.int64(SEQ_BITS)) | np.arange(emitted, dtype=I64)
        first = _first_of_each(codes)
        codes, key, parent, e0, fin = codes[first], key[first], parent[first], e0[first], fin[first]
        dest = owner_of(codes, self.n_workers)
        parts: list[Part] = []
        for d in range(self.n_workers):
            sel = np.flatnonzero(dest == d)
            parts.append((codes[sel], key[sel], parent[sel], e0[sel], fin[sel]))
        if s.edge_parts:
            self.edge_levels.append((depth, s.edge_parts))
            s.edge_parts = []
        if s.cand_parts:
            self.cand_levels.append((depth, s.cand_parts))
            s.cand_parts = []
        self.busy += time.perf_counter() - t
        summary = {"transitions": s.transitions - before, "emitted": emitted, "routed": int(codes.shape[0]),
                   "sent_bytes": sum(_nbytes(p) for d, p in enumerate(parts) if d != self.index),
                   "expanded": done, **self._stop()}
        return (*parts, summary)

    def insert(self, *parts: Part) -> tuple[np.ndarray, dict[str, Any]]:
        """Merge the parts routed here by key, keep each state's smallest key, drop the visited ones;
        return the keys of the new states (in key order) and a stop record."""
        t = time.perf_counter()
        s = self.search
        codes = _concat(parts, 0, self.empty)
        key = _concat(parts, 1, np.zeros(0, dtype=I64))
        parent = _concat(parts, 2, np.zeros(0, dtype=I64))
        e0 = _concat(parts, 3, np.zeros(0, dtype=I32))
        fin = _concat(parts, 4, np.zeros(0, dtype=I32))
        order = np.argsort(key, kind="stable")
        codes, key, parent, e0, fin = codes[order], key[order], parent[order], e0[order], fin[order]
        first = _first_of_each(codes)
        codes, key, parent, e0, fin = codes[first], key[first], parent[first], e0[first], fin[first]
        try:
            new = np.sort(s.visited.insert(codes)) if codes.shape[0] else np.zeros(0, dtype=I64)
        except MemoryError:
            s.stop("memory", detail="an allocation failed while inserting into the visited set")
            new = np.zeros(0, dtype=I64)
        except Exhausted as exc:
            s.stop(exc.reason, exc.message)
            new = np.zeros(0, dtype=I64)
        self.pending = (codes[new], parent[new], e0[new], fin[new])
        self.owned += int(new.size)
        self.busy += time.perf_counter() - t
        return key[new], self._stop()

    def distribute(self, ranks: np.ndarray, bounds: np.ndarray) -> tuple[Any, ...]:
        """Send each new state to the range owner of its BFS rank (``bounds``: the ranges' boundaries;
        ranks at or past the last one are cut by the state bound); one part per range owner, then the
        bytes sent to the other workers."""
        t = time.perf_counter()
        codes, parent, e0, fin = self.pending
        self.pending = ()
        dest = np.searchsorted(bounds, ranks, side="right") - 1
        parts: list[Part] = []
        for r in range(self.n_workers):
            sel = np.flatnonzero(dest == r)
            parts.append((codes[sel], parent[sel], e0[sel], fin[sel], ranks[sel]))
        self.busy += time.perf_counter() - t
        return (*parts, sum(_nbytes(p) for r, p in enumerate(parts) if r != self.index))

    def receive(self, depth: int, level_start: int, lo: int, hi: int, mark: bool, *parts: Part) -> int:
        """Place the states of ranks [lo, hi) of the new level: this range's tree part and next frontier.
        ``mark``: the search stops at its state bound here, so these states count as reached unexpanded."""
        t = time.perf_counter()
        n = hi - lo
        codes = np.zeros((n,) + self.empty.shape[1:], dtype=I64)
        parent = np.zeros(n, dtype=I64)
        e0 = np.zeros(n, dtype=I32)
        fin = np.zeros(n, dtype=I32)
        got = 0
        for c, p, e, f, rk in parts:
            at = rk - lo
            codes[at], parent[at], e0[at], fin[at] = c, p, e, f
            got += int(rk.size)
        if got != n:
            raise AssertionError(f"worker {self.index}: {got} states for ranks [{lo}, {hi})")
        self.frontier, self.frontier_start = codes, level_start + lo
        if n:
            self.tree.append((depth, level_start + lo, codes, parent, e0, fin))
            if mark:
                self.search.mark_reached(codes)
        self.busy += time.perf_counter() - t
        return n

    def receive_expand(self, depth: int, level_start: int, lo: int, hi: int, seconds_left: float | None,
                       *parts: Part) -> tuple[Any, ...]:
        """:meth:`receive` the new level's range, then :meth:`expand` it (one call: one round trip a level)."""
        placed = self.receive(depth, level_start, lo, hi, False, *parts)
        out = self.expand(depth, seconds_left)
        out[-1]["placed"] = placed
        return out

    def lookup(self, depth: int, ids: np.ndarray) -> Part:
        """Codes, parents, selected and final events of states ``ids`` of level ``depth`` in this range
        (a trace rebuilt across partitions asks each owner for its states on the way)."""
        for d, start, codes, parent, e0, fin in self.tree:
            if d == depth:
                at = ids - start
                return codes[at], parent[at], e0[at], fin[at]
        raise AssertionError(f"worker {self.index} holds no states of level {depth}")

    def collect(self, whole_tree: bool) -> dict[str, Any]:
        """Everything the coordinator concludes from: the tree part (only when ``whole_tree``: the cycle
        checks and the product graph need every state), what the expansion found, the kept edges and
        choices per level, and this worker's memory and time."""
        s = self.search
        tree_bytes = sum(sum(int(a.nbytes) for a in x[2:]) for x in self.tree)
        return {
            "tree": self.tree if whole_tree else [], "hits": s.found.hits, "counts": s.found.counts,
            "terminal_states": s.terminal_states, "transitions": s.transitions, "reached": s.reached_flat,
            "applied": s.applied, "triggered": s.triggered, "selected": s.selected, "blocked_mod": s.blocked_mod,
            "edges": self.edge_levels, "cands": self.cand_levels,
            "worker": {"worker": self.index, "host": socket.gethostname(), "pid": os.getpid(),
                       "states_owned": self.owned, "states_expanded": self.expanded_rows,
                       "visited_bytes": int(s.visited.nbytes()), "tree_bytes": tree_bytes,
                       "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                       "busy_seconds": round(self.busy, 4),
                       "states_per_s": round(self.expanded_rows / self.busy) if self.busy > 0 else None},
        }


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError("--workers and --ray need Ray, which is not installed",
                         help='install bpc[ray] (pip install "bpc[ray]"), or check without --workers') from None
    return ray


def unreachable(address: str) -> str | None:
    """Why a Ray address does not answer (None: its port accepts a connection, or it is "auto")."""
    if address == "auto":
        return None
    host, sep, port = address.split("://", 1)[-1].rpartition(":")
    if not sep or not host or not port.isdigit():
        return "not HOST:PORT (e.g. 10.0.0.1:6379)"
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        return str(exc) or type(exc).__name__
    return None


def _connect(ray: Any, cluster: Cluster) -> bool:
    """Join the Ray a caller already started, the cluster at ``cluster.address``, or start a local one
    with ``cluster.workers`` CPUs; True when this call started it (and must shut it down)."""
    if cluster.address is not None:       # Ray itself retries an address that does not answer for minutes
        why = unreachable(cluster.address)
        if why is not None:
            raise UsageError(f"--ray {cluster.address}: cannot connect: {why}",
                             help="start the head with `ray start --head --port=6379` and pass HEAD_IP:6379, or "
                             "use --workers N alone for a local Ray")
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR,
                          "configure_logging": False}
    quiet = logging.getLogger("ray")
    level = quiet.level
    quiet.setLevel(logging.ERROR)         # Ray's start-up notices are not bpc's report
    try:
        if cluster.address is not None:
            ray.init(address=cluster.address, **kw)
        else:
            ray.init(num_cpus=cluster.workers, **kw)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = cluster.address if cluster.address is not None else "a local Ray"
        raise UsageError(f"--ray {where}: cannot connect: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                         help="start the head with `ray start --head` and pass its address "
                         "(e.g. --ray 10.0.0.1:6379), or use --workers N alone for a local Ray") from None
    finally:
        quiet.setLevel(level)
    return True


def explore_distributed(
    tables: ProductTables,
    *,
    cluster: Cluster,
    max_states: int | None = None,
    timeout: float | None = None,
    collect_all: bool = False,
    progress: Callable[[dict[str, float]], None] | None = None,
    store_edges: bool | None = None,
    engine: str = "auto",
    progress_every: float = PROGRESS_EVERY,
    max_memory: int | None = None,
    budget: Budget | None = None,
    on_level: Callable[[int, list[Any]], None] | None = None,
) -> DistributedResult:
    """:func:`~.explore.explore` over Ray actors (same arguments, same result); ``on_level(depth, actors)``
    is called after every level (tests kill a worker there).  Raises :class:`Exhausted` with reason
    ``"worker"`` when a worker dies, UsageError when Ray is missing or unreachable."""
    ray = _ray()
    budget, limit, deadline, eff_timeout = search_bounds(budget, max_states, timeout, max_memory)
    coord = _Coordinator(tables, budget, limit, deadline, eff_timeout, collect_all, progress, store_edges, engine,
                         progress_every)
    started = _connect(ray, cluster)
    actors: list[Any] = []
    try:
        n_workers = cluster.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        actor_cls = ray.remote(num_cpus=1, max_restarts=0)(Partition)
        # a bound the user gave holds on every worker; else each worker takes its own machine's default
        user_memory = budget.max_memory if budget.memory_source == "--max-memory" else None
        t_start = time.monotonic()
        tables_ref = ray.put(tables)
        actors = [actor_cls.remote(tables_ref, i, n_workers, engine, collect_all, store_edges, user_memory,
                                   coord.chunk_bytes) for i in range(n_workers)]
        timing: dict[str, float] = {}
        levels, ranges = _run_levels(ray, coord, actors, on_level, timing)
        timing["start_seconds"] -= t_start
        timing["levels_seconds"] = time.monotonic() - timing.pop("levels_from")
        t_end = time.monotonic()
        whole = coord.keep_all_edges or coord.keep_hot_edges or coord.keep_live_edges
        gathered = _get(ray, [a.collect.remote(whole) for a in actors], coord, "gathering the results")
        _merge(coord, gathered)
        if whole:
            _install_tree(coord, gathered)
        else:
            coord.compact = _rebuild_traces(ray, coord, actors, ranges)
        res = coord.conclude()
        timing["finish_seconds"] = time.monotonic() - t_end
        return _with_stats(res, gathered, levels, cluster, n_workers, whole, timing)
    finally:
        for a in actors:
            try:
                ray.kill(a)
            except Exception:  # noqa: BLE001 - a dead actor cannot be killed twice; nothing else to do
                pass
        if started:
            ray.shutdown()


def _get(ray: Any, refs: Any, coord: Search, doing: str) -> Any:
    """``ray.get`` that turns a dead worker into the bound ``"worker"`` (exit 3, with what was explored)."""
    try:
        return ray.get(refs)
    except ray.exceptions.RayError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise Exhausted("worker", PHASE, f"a worker died while {doing} at depth {coord.depth} after "
                        f"{coord.stored:,} states ({type(exc).__name__}: {first[:200]})", WORKER_HINT) from None


def _run_levels(ray: Any, coord: Search, actors: list[Any], on_level: Callable[[int, list[Any]], None] | None,
                timing: dict[str, float]) -> tuple[list[dict[str, int]], list[tuple[int, np.ndarray]]]:
    """The level loop; returns each level's exchange volume, and each stored level's first id and range
    boundaries (who holds which state); ``timing`` gets when the workers were ready.  The coordinator's ``level_sizes``,
    ``stored``, ``depth`` and ``transitions`` follow the levels as one process's do.

    One wait a level: the expansion, the routing and the insertion of level k are submitted as one
    chain of Ray tasks, and the placement of level k + 1 runs in the same call as its expansion."""
    W = len(actors)
    step = coord.chunk_rows()
    _get(ray, [a.seed.remote() for a in actors], coord, "starting")
    timing["start_seconds"] = timing["levels_from"] = time.monotonic()
    coord.level_sizes.append(1)
    coord.stored = 1
    levels: list[dict[str, int]] = []
    ranges = [(0, np.array([0] + [1] * W, dtype=I64))]      # the initial state: the first worker's
    level_start, F = 0, 1
    expanded = [a.expand.options(num_returns=W + 1).remote(0, _seconds_left(coord)) for a in actors]
    sent_before: list[Any] = []        # the previous level's distribution: bytes each owner sent
    while True:
        coord.frontier_size = F
        coord.level_base = level_start + F
        inserted = [actors[d].insert.remote(*[expanded[w][d] for w in range(W)]) for d in range(W)]
        got = _get(ray, inserted + [e[W] for e in expanded] + sent_before, coord, "expanding a level")
        keys = [k for k, _ in got[:W]]
        summaries = got[W: 2 * W]
        if levels:
            levels[-1]["distributed_bytes"] = sum(got[2 * W:])
        if levels and sum(sm["placed"] for sm in summaries) != F:
            raise AssertionError(f"the workers placed {sum(sm['placed'] for sm in summaries)} of {F} states")
        coord.transitions += sum(sm["transitions"] for sm in summaries)
        coord.expanded += sum(sm["expanded"] for sm in summaries)
        for stop in [*summaries, *(st for _, st in got[:W])]:
            if stop["reason"] is None or coord.stop_reason is not None:
                continue
            if stop["reason"] == "timeout":       # the coordinator's words for its own --timeout
                coord.stop("timeout")
            else:
                coord.stop_reason, coord.stop_message = stop["reason"], stop["message"]
        counts = [int(k.size) for k in keys]
        all_keys = np.concatenate(keys)
        n = int(all_keys.size)
        rank = np.empty(n, dtype=I64)
        rank[np.argsort(all_keys, kind="stable")] = np.arange(n, dtype=I64)
        next_start = level_start + F
        cut = n
        if coord.max_states is not None and next_start + n >= coord.max_states and n:
            cut = max(0, coord.max_states - next_start)
            coord.stop("max_states")
        bounds = chunk_ranges(cut, step, W)
        offs = np.concatenate([[0], np.cumsum(counts)]).astype(I64)
        dist = [actors[d].distribute.options(num_returns=W + 1).remote(rank[offs[d]: offs[d + 1]], bounds)
                for d in range(W)]
        sent_before = [dist[d][W] for d in range(W)]
        levels.append({"depth": coord.depth + 1, "states": cut, "successors": sum(sm["emitted"] for sm in summaries),
                       "routed_bytes": sum(sm["sent_bytes"] for sm in summaries), "distributed_bytes": 0,
                       "coordinator_bytes": 16 * n})
        if cut:
            ranges.append((next_start, bounds))
            coord.level_sizes.append(cut)
            coord.stored = next_start + cut
            coord.depth += 1
        else:
            coord.stored = next_start
        coord.report(cut, coord.stored)
        if on_level is not None:
            on_level(coord.depth, actors)
        left = _seconds_left(coord)
        if left is not None and left <= 0:
            coord.stop("timeout")
        if not cut or coord.stop_reason is not None:
            mark = coord.stop_reason == "max_states"
            placed = _get(ray, [actors[r].receive.remote(coord.depth, next_start, int(bounds[r]), int(bounds[r + 1]),
                                                         mark, *[dist[d][r] for d in range(W)]) for r in range(W)]
                          + sent_before, coord, "distributing a level")
            levels[-1]["distributed_bytes"] = sum(placed[W:])
            if sum(placed[:W]) != cut:
                raise AssertionError(f"placed {sum(placed[:W])} of {cut} states")
            return levels, ranges
        try:
            coord.budget.check(PHASE)
        except Exhausted as exc:
            coord.stop(exc.reason, exc.message)
        expanded = [actors[r].receive_expand.options(num_returns=W + 1).remote(
            coord.depth, next_start, int(bounds[r]), int(bounds[r + 1]), left, *[dist[d][r] for d in range(W)])
            for r in range(W)]
        level_start, F = next_start, cut


def _seconds_left(coord: Search) -> float | None:
    return None if coord.deadline is None else coord.deadline - time.monotonic()


def _merge_found(found: Found, parts: Sequence[dict[str, Any]]) -> None:
    """The workers' violating ids merged as one search records them: per kind in id order (the first
    only, unless every violation is collected)."""
    kinds: list[str] = []
    for p in parts:
        for k, c in p["counts"].items():
            found.counts[k] = found.counts.get(k, 0) + c
            if k not in kinds:
                kinds.append(k)
    for k in kinds:
        ids = sorted(i for p in parts for i in p["hits"].get(k, []))
        found.hits[k] = ids if found.collect_all else ids[:1]


class _Coordinator(Search):
    """The coordinator's search record: bounds and progress during the levels; afterwards either the
    whole gathered tree or, when no cycle check needs every state, only the states on the violations'
    traces (``compact``), which ``conclude`` turns into the result as one process does."""

    compact: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def fit_for_finish(self) -> None:
        if self.compact is None:
            super().fit_for_finish()

    def _tree(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return super()._tree() if self.compact is None else self.compact


def _merge(coord: Search, gathered: list[dict[str, Any]]) -> None:
    """The workers' findings in the coordinator's search: counts, reached states, events, violations,
    and the kept edges and choices in one process's order (level, then range)."""
    coord.terminal_states = sum(g["terminal_states"] for g in gathered)
    for g in gathered:
        coord.reached_flat |= g["reached"]
        for mine, theirs in zip(coord.applied, g["applied"], strict=True):
            mine |= theirs
        coord.triggered |= g["triggered"]
        coord.selected |= g["selected"]
        coord.blocked_mod.update(g["blocked_mod"])
    _merge_found(coord.found, gathered)
    for attr, key in (("edge_parts", "edges"), ("cand_parts", "cands")):
        per_level = sorted(((d, w, parts) for w, g in enumerate(gathered) for d, parts in g[key]),
                           key=lambda x: (x[0], x[1]))
        setattr(coord, attr, [p for _, _, parts in per_level for p in parts])


def _install_tree(coord: Search, gathered: list[dict[str, Any]]) -> None:
    """The whole BFS tree, level by level, from the ranges the workers hold (wide rows go into the
    coordinator's row store, in BFS order, where one process keeps them; the kept edges' targets,
    rows there, become their ids)."""
    by_level: dict[int, list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}
    for g in gathered:
        for depth, start, codes, parent, e0, fin in g["tree"]:
            by_level.setdefault(depth, []).append((start, codes, parent, e0, fin))
    for depth in sorted(by_level):
        parts = sorted(by_level[depth], key=lambda x: x[0])
        if isinstance(coord.visited, RowSet):
            coord.visited.insert(np.concatenate([p[1] for p in parts]))
        else:
            coord.lv_codes.append(np.concatenate([p[1] for p in parts]))
        coord.lv_parent.append(np.concatenate([p[2] for p in parts]))
        coord.lv_e0.append(np.concatenate([p[3] for p in parts]))
        coord.lv_fin.append(np.concatenate([p[4] for p in parts]))
    if isinstance(coord.visited, RowSet):
        fixed = []
        for src, dst, e0, fin in coord.edge_parts:
            coord.visited.insert(dst)
            fixed.append((src, coord.visited.last_ids.copy(), e0, fin))
        coord.edge_parts = fixed


def _rebuild_traces(ray: Any, coord: Search, actors: list[Any], ranges: list[tuple[int, np.ndarray]]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The states on the shortest traces of every violation, fetched from their range owners one level
    at a time (deepest first, following the parent links), as a compact tree: (codes, parents, e0,
    final events, level offsets) over the ids in BFS order; the violations' ids are renumbered in it."""
    found = coord.found
    offsets = np.concatenate([[0], np.cumsum(coord.level_sizes)]).astype(I64)
    hits = sorted({i for ids in found.hits.values() for i in ids} | set(coord.blocked_mod))
    want = np.array(hits, dtype=I64)
    depth_of = np.searchsorted(offsets, want, side="right") - 1
    got: list[Part] = []
    ids_at: list[np.ndarray] = []
    carry = np.zeros(0, dtype=I64)
    for depth in range(int(depth_of.max()) if want.size else 0, 0, -1):
        cur = np.unique(np.concatenate([want[depth_of == depth], carry]))
        start, bounds = ranges[depth]
        owner = np.minimum(np.searchsorted(start + bounds, cur, side="right") - 1, len(actors) - 1)
        asked = [(w, cur[owner == w]) for w in range(len(actors)) if (owner == w).any()]
        answers = _get(ray, [actors[w].lookup.remote(depth, ids) for w, ids in asked], coord, "rebuilding the traces")
        for (_, ids), part in zip(asked, answers, strict=True):
            ids_at.append(ids)
            got.append(part)
        carry = np.unique(np.concatenate([p[1] for p in answers]))
    init = coord.model.initial()
    ids_at.append(np.zeros(1, dtype=I64))
    got.append((init, np.full(1, -1, dtype=I64), np.full(1, -1, dtype=I32), np.full(1, -1, dtype=I32)))
    gids = np.concatenate(ids_at)
    order = np.argsort(gids, kind="stable")
    gids = gids[order]
    codes, parent, e0, fin = (np.concatenate([p[k] for p in got])[order] for k in range(4))
    cparent = np.where(parent >= 0, np.searchsorted(gids, parent), -1).astype(I64)
    for kind, ids in found.hits.items():
        found.hits[kind] = np.searchsorted(gids, np.array(ids, dtype=I64)).tolist()
    coord.blocked_mod = {int(np.searchsorted(gids, k)): v for k, v in coord.blocked_mod.items()}
    return codes, cparent, e0.astype(I32), fin.astype(I32), np.searchsorted(gids, offsets).astype(I64)


def _with_stats(res: ExploreResult, gathered: list[dict[str, Any]], levels: list[dict[str, int]],
                cluster: Cluster, n_workers: int, whole: bool, timing: dict[str, float]) -> DistributedResult:
    """The result with the distribution's statistics, and memory per state over every worker."""
    edge_bytes = 0 if res.edges is None else sum(int(a.nbytes) for a in res.edges)
    workers = [g["worker"] for g in gathered]
    stored = sum(w["visited_bytes"] + w["tree_bytes"] for w in workers) + edge_bytes
    exchanged = sum(lv["routed_bytes"] + lv["distributed_bytes"] + lv["coordinator_bytes"] for lv in levels)
    info = {"workers": n_workers, "ray": cluster.describe(), "exchanged_bytes": exchanged,
            "exchanged_bytes_per_state": round(exchanged / max(1, res.states), 2),
            "tree": "gathered" if whole else "traces", **{k: round(v, 4) for k, v in timing.items()},
            "levels": levels, "per_worker": workers}
    values = {f.name: getattr(res, f.name) for f in dataclasses.fields(res)}
    values["bytes_per_state"] = stored / max(1, res.states)
    return DistributedResult(**values, distributed=info)
