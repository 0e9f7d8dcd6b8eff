"""Where a sweep's tasks run: local processes (the default) or a Ray cluster (`--ray auto|ADDRESS`).

Both take a list of tasks (a function of this package and its picklable argument) and hand back
each result as it finishes, tagged with its task's index: the caller orders what it writes by that
index, never by arrival, which is why the table's bytes do not depend on the backend or the number
of workers.  A task's own error (a bad model file, say) is raised in the driver as it was raised in
the worker.

A worker that dies (killed, out of memory, a crash in native code) is not a task's error: every task
it may have been running is sent again, up to :data:`ATTEMPTS` times in all, and the log says so.  A
local pool that loses a process is replaced as a whole (Python's pool cannot tell which task the
dead process held, so every task in flight runs again); on Ray only the dead worker's task runs
again, as its own resubmission (not Ray's silent ``max_retries``, so the log can say it).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from bpc.compiler.errors import IncompleteError, UsageError
from bpc.compiler.safeio import printable

#: how many times a task whose worker died is tried in all before the sweep stops (exit 3)
ATTEMPTS = 3

Log = Callable[[str], None]


class WorkerLost(IncompleteError):
    """A task's workers died :data:`ATTEMPTS` times: the sweep stops (exit 3); --resume continues it."""


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(arg)`` in a worker; ``label`` names it in the log."""

    fn: Callable[[Any], Any]
    arg: Any
    label: str


class Backend:
    """The interface: :meth:`run` yields (task index, result) as tasks finish; :meth:`close` ends it."""

    name = "backend"
    workers = 1

    def run(self, tasks: Sequence[Task], log: Log) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        """Free the workers (never raises)."""


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs: a zombie (killed, not yet reaped by its parent) does not."""
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):     # gone, or the pid reused by another user's process
        return False
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):                    # no /proc (not Linux): kill(0) is all we know
        return True


def _watch_driver(driver: int) -> None:
    """A local worker ends itself within a second of its driver's death (a killed `bpc sweep` leaves no
    process behind: a pool's workers would otherwise wait for tasks forever)."""
    import threading
    import time

    def watch() -> None:
        while _alive(driver):
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="bpc-sweep-watch", daemon=True).start()


class LocalBackend(Backend):
    """``workers`` processes of this machine, forked from a clean server process (forkserver) that has
    imported ``preload`` once (torch, z3, the engines: seconds), so a worker that replaces a dead one
    starts in milliseconds; a module that does not import is skipped."""

    name = "local"

    def __init__(self, workers: int, preload: Sequence[str] = ()) -> None:
        self.workers = workers
        self.preload = ["bpc.runtime.sweep.work", *preload]
        self.pool: Any = None

    def _pool(self) -> Any:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        if self.pool is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(self.preload)
            self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_watch_driver,
                                            initargs=(os.getpid(),))
        return self.pool

    def run(self, tasks: Sequence[Task], log: Log) -> Iterator[tuple[int, Any]]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        from .work import call

        attempts = [0] * len(tasks)
        todo = list(range(len(tasks)))[::-1]          # a stack: pop() takes the lowest index first
        flight: dict[Any, int] = {}
        while todo or flight:
            # as many tasks in flight as workers: those are the ones a dead process may have held
            while todo and len(flight) < self.workers:
                k = todo.pop()
                flight[self._pool().submit(call, tasks[k].fn, k, attempts[k], tasks[k].arg)] = k
            done, _ = wait(flight, return_when=FIRST_COMPLETED)
            broken: list[int] = []
            for fut in done:
                k = flight.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    broken.append(k)
                    continue
                yield k, result
            if broken:
                broken += [flight.pop(f) for f in list(flight)]     # the pool is gone: all of them again
                self._replace()
                for k in sorted(broken, reverse=True):
                    attempts[k] += 1
                    if attempts[k] >= ATTEMPTS:
                        raise WorkerLost(f"a worker process died {ATTEMPTS} times while running "
                                         f"{printable(tasks[k].label)}; the finished tasks are kept: "
                                         "continue with --resume")
                    todo.append(k)
                log(f"a worker process died; running again: "
                    f"{', '.join(printable(tasks[k].label) for k in sorted(broken))}")

    def _replace(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = None

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


class RayBackend(Backend):
    """Tasks on a Ray cluster: ``address`` ``auto`` joins the cluster of this machine (`ray start`) or
    starts a local one; anything else is a cluster's address (``HOST:6379`` or ``ray://HOST:10001``).
    Each task asks for one CPU; Ray spreads them over the cluster's machines."""

    name = "ray"

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError:
            raise UsageError("--ray needs Ray, which is not installed",
                             help="pip install 'bpc[ray]' (Ray 2.60), or run without --ray on local processes") \
                from None
        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            try:
                ray.init(address=None if address == "auto" else address, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise UsageError(f"--ray {address}: cannot join the Ray cluster: {printable(str(exc))[:300]}",
                                 help="start one with `ray start --head` and give its address, "
                                 "or use --ray auto for a local one") from None
            self.started = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: Any = None

    def run(self, tasks: Sequence[Task], log: Log) -> Iterator[tuple[int, Any]]:
        from ray.exceptions import NodeDiedError, RayTaskError, WorkerCrashedError

        from .work import call

        ray = self.ray
        if self._remote is None:
            self._remote = ray.remote(num_cpus=1, max_retries=0)(call)
        attempts = [0] * len(tasks)
        refs = {self._remote.remote(t.fn, k, 0, t.arg): k for k, t in enumerate(tasks)}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                k = refs.pop(ref)
                try:
                    result = ray.get(ref)
                except (WorkerCrashedError, NodeDiedError):
                    attempts[k] += 1
                    if attempts[k] >= ATTEMPTS:
                        raise WorkerLost(f"a Ray worker died {ATTEMPTS} times while running "
                                         f"{printable(tasks[k].label)}; the finished tasks are kept: "
                                         "continue with --resume") from None
                    log(f"a Ray worker died; running again: {printable(tasks[k].label)}")
                    refs[self._remote.remote(tasks[k].fn, k, attempts[k], tasks[k].arg)] = k
                    continue
                except RayTaskError as exc:       # the task's own error, raised as in the worker
                    cause = exc.cause if isinstance(exc.cause, BaseException) else exc
                    raise cause from None
                yield k, result

    def close(self) -> None:
        if self.started:
            try:
                self.ray.shutdown()
            except Exception:          # noqa: BLE001 - closing must not hide the sweep's own outcome
                print("bpc sweep: note: Ray did not shut down cleanly", file=sys.stderr)
            self.started = False


def make_backend(ray: str | None, workers: int | None, preload: Sequence[str] = ()) -> Backend:
    """`--ray ADDRESS` or local processes (`--workers N`, default: every core)."""
    if ray is not None:
        if workers is not None:
            raise UsageError("--workers is for local processes; with --ray the cluster's CPUs decide",
                             help="drop --workers (Ray runs one task per CPU of the cluster)")
        return RayBackend(ray)
    n = workers if workers is not None else len(os.sched_getaffinity(0))
    if n < 1:
        raise UsageError(f"--workers must be at least 1, got {n}")
    return LocalBackend(n, preload)


__all__ = ["ATTEMPTS", "Backend", "LocalBackend", "RayBackend", "Task", "WorkerLost", "make_backend"]
