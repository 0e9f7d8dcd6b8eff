"""Resource bounds that hold in every phase: lowering, abstraction (cube enumeration) and the search.

One :class:`Budget` is made per `bpc check` and handed to every stage.  A stage calls
:meth:`Budget.check` wherever it may spend a lot (inside loops, not only between phases); when a
bound is hit it raises :class:`Exhausted`, which the report turns into exit 3 ("incomplete") with the
statistics gathered so far, the bound that was hit and how to raise it.  A ``MemoryError`` anywhere is
turned into the same thing by :func:`memory_error`.

Memory is the process's resident set (``/proc/self/statm``), compared with the smallest of: the
user's ``--max-memory``, else 80 % of what the host has available, the process's address-space limit
(``RLIMIT_AS``) and its cgroup's ``memory.max``.  Reading the host's free memory alone is not enough: a
process started under ``ulimit -v`` or in a container dies long before the host runs out.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import IncompleteError

__all__ = ["Budget", "Exhausted", "default_memory_limit", "memory_error", "parse_size", "rss_bytes"]

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """Resident set size of this process in bytes (0 where /proc is not available)."""
    try:
        with open("/proc/self/statm", "rb") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except (OSError, ValueError, IndexError):
        return 0


def _vm_bytes() -> int:
    """Virtual size of this process in bytes (what RLIMIT_AS bounds)."""
    try:
        with open("/proc/self/statm", "rb") as fh:
            return int(fh.read().split()[0]) * _PAGE
    except (OSError, ValueError, IndexError):
        return 0


def _mem_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_limit() -> int | None:
    """The cgroup (v2, else v1) memory limit of this process, or None when unlimited or unknown."""
    try:
        rel = ""
        for line in Path("/proc/self/cgroup").read_text().splitlines():
            parts = line.split(":", 2)
            if len(parts) == 3 and parts[0] == "0":
                rel = parts[2].strip()
        for cand in (Path("/sys/fs/cgroup") / rel.lstrip("/") / "memory.max", Path("/sys/fs/cgroup/memory.max"),
                     Path("/sys/fs/cgroup/memory/memory.limit_in_bytes")):
            if cand.is_file():
                text = cand.read_text().strip()
                if text and text != "max":
                    value = int(text)
                    if value < 1 << 60:
                        return value
    except (OSError, ValueError):
        pass
    return None


def _rlimit_as() -> int | None:
    try:
        soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
    except (OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY or soft < 0 else int(soft)


def default_memory_limit() -> tuple[int, str]:
    """The default resident-memory bound and where it comes from (for the message when it is hit)."""
    cands: list[tuple[int, str]] = []
    avail = _mem_available()
    if avail is not None:
        cands.append((int(0.8 * (avail + rss_bytes())), "80% of the memory available on this machine"))
    cg = _cgroup_limit()
    if cg is not None:
        cands.append((int(0.85 * cg), "85% of the cgroup's memory.max"))
    rl = _rlimit_as()
    if rl is not None:
        # RLIMIT_AS bounds the virtual size, which runs ahead of the resident size by what the
        # interpreter and its libraries map without touching; leave that headroom.
        headroom = max(0, _vm_bytes() - rss_bytes())
        cands.append((max(1 << 26, int(0.85 * (rl - headroom))), "the address-space limit (ulimit -v)"))
    if not cands:
        return 8 << 30, "a fixed default of 8 GiB"
    return min(cands)


_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1 << 10, "kib": 1 << 10, "m": 1 << 20, "mb": 1 << 20, "mib": 1 << 20,
          "g": 1 << 30, "gb": 1 << 30, "gib": 1 << 30, "t": 1 << 40, "tb": 1 << 40, "tib": 1 << 40}


def parse_size(text: str) -> int:
    """``"4G"``, ``"512M"``, ``"1.5GiB"``, ``"1000000"`` -> bytes; ValueError with a readable message."""
    s = text.strip().lower().replace("_", "")
    num = s.rstrip("abcdefghijklmnopqrstuvwxyz")
    unit = s[len(num):]
    if unit not in _UNITS or not num:
        raise ValueError(f"not a size: {text!r} (write e.g. 4G, 512M or a number of bytes)")
    try:
        value = float(num)
    except ValueError:
        raise ValueError(f"not a size: {text!r} (write e.g. 4G, 512M or a number of bytes)") from None
    if not value > 0 or value * _UNITS[unit] > 1 << 62:
        raise ValueError(f"size out of range: {text!r}")
    return int(value * _UNITS[unit])


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


class Exhausted(IncompleteError):
    """A bound was hit.  ``reason`` is one of "timeout", "memory", "max_states", "max_classes"."""

    def __init__(self, reason: str, phase: str, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.reason = reason
        self.phase = phase
        self.message = message
        self.hint = hint


HINTS = {
    "timeout": "raise --timeout (seconds), or shrink the program",
    "memory": "raise --max-memory (e.g. --max-memory 16G), or shrink the program",
    "max_states": "raise --max-states, or shrink the program",
    "max_classes": "raise --max-classes, or simplify the guards on that event",
}


@dataclass
class Budget:
    """The bounds of one check.  ``None`` means unbounded; memory always has a bound (the default)."""

    timeout: float | None = None           # seconds, from ``t0``
    max_states: int | None = None
    max_memory: int | None = None          # bytes of resident memory; None: default_memory_limit()
    max_classes: int | None = None         # abstract events per event type
    t0: float = field(default_factory=time.monotonic)
    memory_source: str = ""
    _next_mem_check: float = 0.0

    def __post_init__(self) -> None:
        if self.max_memory is None:
            self.max_memory, self.memory_source = default_memory_limit()
        elif not self.memory_source:
            self.memory_source = "--max-memory"

    @property
    def deadline(self) -> float | None:
        return None if self.timeout is None else self.t0 + self.timeout

    def remaining(self) -> float | None:
        """Seconds left before the deadline (None: no deadline)."""
        d = self.deadline
        return None if d is None else max(0.0, d - time.monotonic())

    def expired(self) -> bool:
        d = self.deadline
        return d is not None and time.monotonic() >= d

    def memory_left(self) -> int:
        """Bytes the process may still grow by before the memory bound."""
        assert self.max_memory is not None
        return self.max_memory - rss_bytes()

    def fits(self, extra_bytes: int) -> bool:
        """Whether allocating ``extra_bytes`` more keeps the process inside the memory bound."""
        return extra_bytes <= self.memory_left()

    def check(self, phase: str) -> None:
        """Raise :class:`Exhausted` when the deadline passed or resident memory is over the bound.

        Cheap enough to call in inner loops: memory is read at most every 50 ms.
        """
        now = time.monotonic()
        d = self.deadline
        if d is not None and now >= d:
            raise self.exhausted("timeout", phase)
        if now >= self._next_mem_check:
            self._next_mem_check = now + 0.05
            if self.max_memory is not None and rss_bytes() > self.max_memory:
                raise self.exhausted("memory", phase)

    def exhausted(self, reason: str, phase: str, detail: str = "") -> Exhausted:
        """The exception for a bound hit in ``phase``, with a message saying which bound and how to raise it."""
        if reason == "timeout":
            msg = f"the time limit of {self.timeout:g} s was reached while {phase}"
        elif reason == "memory":
            assert self.max_memory is not None
            msg = (f"the memory bound of {human_bytes(self.max_memory)} ({self.memory_source}) was reached "
                   f"while {phase}")
        elif reason == "max_states":
            msg = (f"the state bound of {self.max_states:,} was reached while {phase}" if self.max_states is not None
                   else f"a state bound was reached while {phase}")
        elif self.max_classes is not None:
            msg = f"the bound on abstract events per event type ({self.max_classes:,}) was reached while {phase}"
        else:
            msg = f"the default bound on abstract events per event type was reached while {phase}"
        if detail:
            msg += f": {detail}"
        return Exhausted(reason, phase, msg, HINTS.get(reason, ""))


def memory_error(phase: str, budget: Budget | None = None) -> Exhausted:
    """A ``MemoryError`` (or a failed allocation) in ``phase`` as an :class:`Exhausted` bound."""
    if budget is not None:
        return budget.exhausted("memory", phase, "an allocation failed")
    return Exhausted("memory", phase, f"the system refused memory while {phase}", HINTS["memory"])
