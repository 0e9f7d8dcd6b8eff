"""Start-up benchmark: whole `bpc` processes, interpreter start and imports included, side by side.

Each row is one command run as a new process; the table shows the best of ``--repeats`` runs of its
wall time and of its CPU time (user + system of the child, from ``getrusage(RUSAGE_CHILDREN)``).
Give ``--bpc PATH`` several times to put checkouts side by side in one run (each with the Python of
its own virtual environment, read from the script's ``#!`` line), e.g. main before and a branch after:

    python -m bench.startup_bench --bpc /work/main/.venv/bin/bpc --bpc .venv/bin/bpc

Rows: ``python -c pass`` (the floor), ``bpc --version``, ``bpc --help``, ``bpc check`` on hot/cold
and on dining philosophers N=8 in BPpy's formulation (117,485 states), and ``bpc run`` of a looping
hot/cold for ``--events`` events, whose events per second are set against BPpy 1.0.4's
``BProgram.run()`` on the same program (measured in this process, so BPpy pays no start-up at all).

Byte code: by default every process reads and writes its ``.pyc`` files in a temporary folder
(``PYTHONPYCACHEPREFIX``), filled by one untimed run of each command first, which is what an
installed package does; ``--no-bytecode`` measures with ``PYTHONDONTWRITEBYTECODE=1`` instead (every
run compiles bpc's own sources again).  bpc's parser tables are cached in a temporary
``BPC_CACHE_DIR`` the same way.  Nothing is left behind.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HOT_COLD = ROOT / "rules" / "examples" / "hot_cold.bp"
PHILOSOPHERS = ROOT / "tests" / "corpus" / "bppy_dining_phil.bp"     # BPpy's formulation; N=8: 117,485 states


@dataclass(frozen=True)
class Row:
    """One command: ``argv`` with ``{bpc}``/``{python}``/``{loop}`` placeholders, its expected exit code."""

    label: str
    argv: tuple[str, ...]
    code: int
    target: str = ""


def rows(events: int) -> list[Row]:
    return [
        Row("python -c pass", ("{python}", "-c", "pass"), 0),
        Row("bpc --version", ("{bpc}", "--version"), 0, "CPU < 0.1 s"),
        Row("bpc --help", ("{bpc}", "--help"), 0),
        Row("bpc check hot_cold.bp", ("{bpc}", "check", "-q", str(HOT_COLD)), 1, "wall < 0.35 s"),
        Row("bpc check philosophers N=8", ("{bpc}", "check", "-q", str(PHILOSOPHERS), "--set", "N=8"), 1,
            "wall < 1 s"),
        Row(f"bpc run hot/cold loop, {events:,} ev", ("{bpc}", "run", "-q", "{loop}", "--max-events", str(events)),
            0, ">= 20x BPpy"),
    ]


def interpreter(bpc: Path) -> str:
    """The Python a console script runs with (its ``#!`` line), or this one."""
    try:
        first = bpc.read_text(encoding="utf-8", errors="replace").splitlines()[0]
    except (OSError, IndexError):
        return sys.executable
    return first[2:].strip() if first.startswith("#!") else sys.executable


def timed(argv: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """(wall s, CPU s, exit code) of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.returncode


def bppy_rate(limit: int) -> float | None:
    """BPpy 1.0.4's ``BProgram.run()`` events per second on the looping hot/cold (None: no bppy)."""
    from .runtime_bench import _bppy_programs, bppy_events_per_second

    try:
        programs = _bppy_programs()
    except ImportError:
        return None
    n, seconds = bppy_events_per_second(programs["hot/cold (looping)"], limit)
    return n / seconds if seconds > 0 else None


def label_of(bpc: Path, seen: set[str]) -> str:
    """A short column name: the checkout's folder (``/work/main/.venv/bin/bpc`` -> ``main``)."""
    parts = bpc.resolve().parts
    name = parts[-4] if len(parts) >= 4 and parts[-3] == ".venv" else str(bpc)
    base, i = name, 2
    while name in seen:
        name, i = f"{base}#{i}", i + 1
    seen.add(name)
    return name


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bpc", action="append", metavar="PATH",
                    help="a `bpc` console script to measure (repeatable; default: this environment's)")
    ap.add_argument("--repeats", type=int, default=5, help="runs per command; the best is shown (default 5)")
    ap.add_argument("--events", type=int, default=500_000, help="events of the `bpc run` row (default 500,000)")
    ap.add_argument("--bppy-events", type=int, default=20_000, help="events BPpy runs for its rate (default 20,000)")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="PYTHONDONTWRITEBYTECODE=1: bpc's sources are compiled again in every process")
    ap.add_argument("--quick", action="store_true", help="2 repeats, 100,000 events, 5,000 BPpy events")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats, args.events, args.bppy_events = 2, 100_000, 5_000
    default = Path(sys.executable).parent / "bpc"
    bpcs = [Path(p) for p in (args.bpc or [str(default)])]
    for b in bpcs:
        if not b.is_file():
            print(f"startup_bench: no bpc at {b}", file=sys.stderr)
            return 2
    seen: set[str] = set()
    labels = [label_of(b, seen) for b in bpcs]
    work = Path(tempfile.mkdtemp(prefix="bpc-startup-bench-"))
    try:
        loop = work / "hot_cold_loop.bp"
        from .runtime_bench import HOT_COLD as LOOP_TEXT

        loop.write_text(LOOP_TEXT, encoding="utf-8")
        env = dict(os.environ)
        env["BPC_CACHE_DIR"] = str(work / "cache")
        if args.no_bytecode:
            env["PYTHONDONTWRITEBYTECODE"] = "1"
            env.pop("PYTHONPYCACHEPREFIX", None)
        else:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
        table = rows(args.events)
        # results[row][column] = (best wall, best cpu, exit code)
        results: list[list[tuple[float, float, int]]] = [[] for _ in table]
        for b in bpcs:
            py = interpreter(b)
            cmds = [[a.format(bpc=str(b), python=py, loop=str(loop)) for a in row.argv] for row in table]
            for cmd in cmds:                                  # untimed: byte code, parser tables, numba cache
                timed(cmd, env)
            best = [(float("inf"), float("inf"), 0) for _ in table]
            for _ in range(args.repeats):                     # round robin: a noisy moment hits every row
                for i, cmd in enumerate(cmds):
                    wall, cpu, code = timed(cmd, env)
                    best[i] = (min(best[i][0], wall), min(best[i][1], cpu), code)
            for i in range(len(table)):
                results[i].append(best[i])
        rate = bppy_rate(args.bppy_events)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    head = ["command", "target"] + [f"{lab} {what}" for lab in labels for what in ("wall", "CPU")]
    body: list[list[str]] = []
    bad: list[str] = []
    for row, res in zip(table, results, strict=True):
        cells = [row.label, row.target]
        for lab, (wall, cpu, code) in zip(labels, res, strict=True):
            cells += [f"{wall:.3f} s", f"{cpu:.3f} s"]
            if code != row.code:
                bad.append(f"{lab}: `{row.label}` exited {code}, expected {row.code}")
        body.append(cells)
    if rate is not None:
        body.append(["BPpy 1.0.4 BProgram.run()", "in process", f"{rate:,.0f} ev/s", ""] + [""] * (2 * len(labels) - 2))
    mode = "no .pyc (PYTHONDONTWRITEBYTECODE=1)" if args.no_bytecode else ".pyc cached (as installed)"
    print(f"Start-up, whole processes, best of {args.repeats}, {mode}; {os.cpu_count()} cpus, "
          f"Python {sys.version.split()[0]}")
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    print("  ".join(h.ljust(w) if i < 2 else h.rjust(w) for i, (h, w) in enumerate(zip(head, widths, strict=True))))
    print("  ".join("-" * w for w in widths))
    for r in body:
        print("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    run_wall = [res[0] for res in results[-1]]
    for lab, wall in zip(labels, run_wall, strict=True):
        ours = args.events / wall
        ratio = f", {ours / rate:.1f}x BPpy's in-process rate (target >= 20x)" if rate else ""
        print(f"{lab}: `bpc run` whole process {ours:,.0f} events/s{ratio}")
    for line in bad:
        print(f"WARNING {line}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
