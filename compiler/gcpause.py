"""Pause Python's cyclic garbage collector while a stage builds a large acyclic structure.

Unrolled programs (e.g. the Aurora rules at the paper's thresholds: 17,000 states) allocate millions
of small objects; the collector then rescans the whole heap again and again and takes most of the
time (build_plan 5.1 s -> 1.2 s, batch tables 7.3 s -> 1.0 s without it).  The stages make almost no
cycles, so pausing it loses nothing.  A command that goes on to run for a long time calls
:func:`freeze_built` once everything is built: later collections then skip those objects instead of
rescanning 5 million long-lived ones (2.8 s each).  Library calls do not freeze (a long-lived
process would keep frozen cyclic garbage forever).
"""

from __future__ import annotations

import functools
import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


@contextmanager
def paused_gc() -> Iterator[None]:
    """No automatic collection inside; re-entrant (only the outermost pause turns it back on)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def freeze_built(enable: bool = True) -> None:
    """Move every object alive now out of the collector's sight (they stay freed by refcounting), then
    turn the collector (back) on unless told not to."""
    gc.freeze()
    if enable:
        gc.enable()


def without_gc(fn: Callable[P, R]) -> Callable[P, R]:
    """Decorator form of :func:`paused_gc`."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with paused_gc():
            return fn(*args, **kwargs)

    return wrapper
