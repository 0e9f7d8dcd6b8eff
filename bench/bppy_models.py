"""The benchmark models written as BPpy 1.0.4 b-threads, explored with ``bppy.utils.dfs.DFSBProgram``.

The b-threads mirror ``bench.models`` state for state.  BPpy identifies a b-thread state by its sync
statement *including the generator's local variables*, so the code below avoids locals that would
carry history (``del e`` after branching) and the counts stay comparable.
"""

from __future__ import annotations

import importlib.util
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any


def available() -> bool:
    """True when bppy is importable."""
    return importlib.util.find_spec("bppy") is not None


@dataclass(frozen=True)
class BppyRun:
    """States BPpy's DFS visited and how long it took."""

    states: int
    seconds: float
    mode: str


def _bp() -> Any:
    import bppy

    return bppy


def hot_cold_program() -> tuple[Callable[[], Any], list[Any]]:
    """(b-program generator, event list) for hot/cold (docs/reference.md §11)."""
    bp = _bp()
    hot, cold = bp.BEvent("HOT"), bp.BEvent("COLD")

    @bp.thread
    def add_hot() -> Iterator[Any]:
        for _ in range(3):
            yield bp.sync(request=hot)

    @bp.thread
    def add_cold() -> Iterator[Any]:
        for _ in range(3):
            yield bp.sync(request=cold)

    @bp.thread
    def control() -> Iterator[Any]:
        while True:
            yield bp.sync(waitFor=hot)
            yield bp.sync(waitFor=bp.All(), block=hot)

    def gen() -> Any:
        return bp.BProgram(bthreads=[add_hot(), add_cold(), control()],
                           event_selection_strategy=bp.SimpleEventSelectionStrategy())

    return gen, [hot, cold]


def philosophers_program(n: int) -> tuple[Callable[[], Any], list[Any]]:
    """(b-program generator, event list) for dining philosophers as in ``bench.models.philosophers``."""
    bp = _bp()

    def take(i: int, f: int) -> Any:
        return bp.BEvent(f"Take({i},{f})")

    def put(i: int, f: int) -> Any:
        return bp.BEvent(f"Put({i},{f})")

    @bp.thread
    def phil(i: int) -> Iterator[Any]:
        r = (i + 1) % n
        while True:
            yield bp.sync(request=take(i, i))
            yield bp.sync(request=take(i, r))
            yield bp.sync(request=put(i, i))
            yield bp.sync(request=put(i, r))

    @bp.thread
    def fork(j: int) -> Iterator[Any]:
        left = (j - 1) % n
        while True:
            e = yield bp.sync(waitFor=[take(j, j), take(left, j)])
            if e == take(j, j):
                del e
                yield bp.sync(waitFor=put(j, j), block=take(left, j))
            else:
                del e
                yield bp.sync(waitFor=put(left, j), block=take(j, j))

    events = [take(i, f) for i in range(n) for f in (i, (i + 1) % n)]
    events += [put(i, f) for i in range(n) for f in (i, (i + 1) % n)]

    def gen() -> Any:
        return bp.BProgram(bthreads=[phil(i) for i in range(n)] + [fork(j) for j in range(n)],
                           event_selection_strategy=bp.SimpleEventSelectionStrategy())

    return gen, events


def explore_bppy(gen: Callable[[], Any], events: list[Any] | None, max_trace_length: int = 10_000) -> BppyRun:
    """Run DFSBProgram; with ``events`` BPpy first explores each b-thread, then their product (its fast
    mode); without, it replays every prefix (the mode DFSBProgramVerifier uses)."""
    from bppy.utils.dfs import DFSBProgram

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, visited = DFSBProgram(gen, event_list=events, max_trace_length=max_trace_length).run()
    return BppyRun(states=len(visited), seconds=time.perf_counter() - t0,
                   mode="event_list" if events else "replay")
