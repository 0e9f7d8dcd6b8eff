"""``python -m bench`` (``make bench``): bpc's explorer side by side with SPIN 6.5.2 and BPpy 1.0.4.

(a) random BP-shaped models (N automata x 8 states over 20 events) translated to Promela, with
    states and transitions checked against SPIN's (SPIN: +1 state for init, +2 transitions);
(b) hot/cold and dining philosophers against ``bppy.utils.dfs.DFSBProgram``, states checked.

Everything is written to a temporary directory that is removed at the end.  A peer that is not
installed is skipped with a message.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from . import bppy_models, spin
from .models import hot_cold, philosophers, random_model

try:
    from bpc.verify.explore import ExploreResult, explore
    from bpc.verify.tables import ProductTables
except ImportError:  # source tree, not installed
    from verify.explore import ExploreResult, explore
    from verify.tables import ProductTables

RandomSpec = tuple[str, int, int]   # (name, automata, seed)
RANDOM_MODELS: list[RandomSpec] = [("rand-6", 6, 6), ("rand-7", 7, 5), ("rand-8", 8, 1), ("rand-9", 9, 4)]
QUICK_RANDOM = 2


def make_random(n: int, seed: int) -> ProductTables:
    """The benchmark's random model family (parameters fixed so runs are reproducible)."""
    return random_model(n, n_states=8, n_events=20, alphabet=4, p_req=0.4, p_wait=0.5, p_blk=0.02, seed=seed)


def best_of(k: int, fn: Callable[[], ExploreResult]) -> tuple[ExploreResult, float]:
    """The result and the fastest wall time of k runs (the machine is shared: take the minimum)."""
    best = float("inf")
    res: ExploreResult | None = None
    for _ in range(k):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    assert res is not None
    return res, best


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain aligned text table."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = "  ".join("-" * w for w in widths)
    out = ["  ".join(c.rjust(w) for c, w in zip(cells[0], widths, strict=True)), line]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells[1:]]
    return "\n".join(out)


def rate(n: float, s: float) -> str:
    return f"{n / s / 1e6:.2f}M" if s > 0 else "-"


def ms(s: float) -> str:
    return f"{s * 1e3:.1f}" if s < 10 else f"{s * 1e3:.0f}"


def bench_spin(models: list[RandomSpec], work: Path, repeats: int) -> bool:
    """Our explorer vs SPIN on the random models; True when every count agreed."""
    print("\n== (a) random BP models: bpc explore vs SPIN (pan -E, -O3 -DSAFETY -DNOREDUCE -DNOBOUNDCHECK)")
    have_spin = spin.available()
    if not have_spin:
        print("   spin or gcc not on PATH: SPIN columns skipped (apt-get install spin)")
    rows: list[list[object]] = []
    ok = True
    for name, n, seed in models:
        tables = make_random(n, seed)
        res, secs = best_of(repeats, lambda t=tables: explore(t))  # type: ignore[misc]
        row: list[object] = [name, n, f"{res.states:,}", f"{res.transitions:,}", res.depth, ms(secs),
                             rate(res.states, secs), rate(res.transitions, secs)]
        if have_spin:
            run = spin.run(tables, work / name, expected_states=res.states)
            agree = run.states == res.states + 1 and run.transitions == res.transitions + 2
            ok &= agree
            row += [ms(run.wall), rate(run.states, run.wall), f"{run.wall / secs:.1f}x",
                    "yes" if agree else f"NO ({run.states:,}/{run.transitions:,})"]
        rows.append(row)
        print(f"   {name}: {res.states:,} states in {secs:.2f} s", flush=True)
    headers = ["model", "N", "states", "transitions", "depth", "bpc ms", "bpc st/s", "bpc tr/s"]
    if have_spin:
        headers += ["spin ms", "spin st/s", "spin/bpc", "counts agree"]
    print(table(headers, rows))
    if have_spin:
        print("   (SPIN's counts include its init state and init d_step: +1 state, +2 transitions; "
              "compile time not included)")
    return ok


def bench_bppy(phil_sizes: Sequence[int], replay_max: int, repeats: int) -> bool:
    """Our explorer vs BPpy's DFSBProgram; True when every state count agreed."""
    print("\n== (b) bpc explore vs BPpy 1.0.4 bppy.utils.dfs.DFSBProgram")
    if not bppy_models.available():
        print("   bppy not installed: skipped (pip install bppy==1.0.4)")
        return True
    models: list[tuple[str, ProductTables, Callable[[], tuple[Callable[[], object], list[object]]], int]] = [
        ("hot/cold", hot_cold(), bppy_models.hot_cold_program, 0)]
    for n in phil_sizes:
        models.append((f"philosophers N={n}", philosophers(n),
                       lambda n=n: bppy_models.philosophers_program(n), n))  # type: ignore[misc]
    rows: list[list[object]] = []
    ok = True
    ex = ROOT / "rules" / "examples"
    end_to_end(ex / "hot_cold.bp", {})  # warm up: the parser tables and z3 load once per process
    for name, tables, prog, n in models:
        res, secs = best_of(repeats, lambda t=tables: explore(t))  # type: ignore[misc]
        e2e_res, e2e = end_to_end(ex / ("hot_cold.bp" if n == 0 else "philosophers.bp"), {"N": n} if n else {})
        e2e_states = e2e_res.states
        gen, events = prog()
        fast = bppy_models.explore_bppy(gen, events)
        agree = fast.states == res.states == e2e_states
        row: list[object] = [name, res.states, fast.states, ms(secs), ms(e2e), ms(fast.seconds),
                             f"{fast.seconds / secs:.0f}x"]
        if n <= replay_max:
            slow = bppy_models.explore_bppy(gen, None)
            agree &= slow.states == res.states
            row += [ms(slow.seconds), f"{slow.seconds / secs:.0f}x"]
        else:
            row += ["-", "-"]
        row.append("yes" if agree else "NO")
        ok &= agree
        rows.append(row)
        print(f"   {name}: done", flush=True)
    print(table(["model", "bpc states", "bppy states", "bpc ms", "check ms", "bppy ms", "bppy/bpc",
                 "replay ms", "replay/bpc", "agree"], rows))
    print("   bpc ms = the explorer on the product tables; check ms = `bpc check` end to end from the .bp file "
          "(parse, lower, z3, explore)")
    print("   bppy = DFSBProgram(gen, event_list=...) (per-b-thread DFS, then product);\n"
          f"   replay = DFSBProgram(gen) without event_list (replays every prefix; what DFSBProgramVerifier "
          f"uses), run up to N={replay_max}")
    return ok


ROOT = Path(__file__).resolve().parent.parent


def end_to_end(path: Path, overrides: dict[str, int]) -> tuple[ExploreResult, float]:
    """(result, seconds) of `bpc check` on a .bp file with --set overrides, compile included."""
    from bpc.compiler.frontend import load
    from bpc.verify.report import check_program

    t0 = time.perf_counter()
    rep = check_program(load(path, dict(overrides))[1])
    return rep.result, time.perf_counter() - t0


def whole_process(path: Path, overrides: dict[str, int]) -> float:
    """Wall seconds of `bpc check -q FILE` as a new process (interpreter start and imports included)."""
    cmd = [sys.executable, "-m", "bpc", "check", "-q", str(path)]
    for k, v in overrides.items():
        cmd += ["--set", f"{k}={v}"]
    t0 = time.perf_counter()
    subprocess.run(cmd, capture_output=True, check=False)
    return time.perf_counter() - t0


def bench_targets() -> None:
    """The issue's end-to-end targets, measured from .bp files."""
    print("\n== (c) bpc check end to end from .bp (parse, lower, z3, explore)")
    rows: list[list[object]] = []
    ex, progs = ROOT / "rules" / "examples", Path(__file__).resolve().parent / "programs"
    for label, path, sets in (("philosophers N=10", ex / "philosophers.bp", {"N": 10}),
                              ("philosophers N=12", ex / "philosophers.bp", {"N": 12}),
                              ("counters N=7 K=7", ex / "counters.bp", {"N": 7, "K": 7}),
                              ("counters N=8 K=7", ex / "counters.bp", {"N": 8, "K": 7}),
                              ("tic-tac-toe, O by priorities", progs / "tictactoe.bp", {}),
                              ("token ring, 200 instances", progs / "ring200.bp", {})):
        res, secs = end_to_end(path, sets)
        automata = len(res.sizes)
        rows.append([label, f"{res.states:,}", automata, res.engine, f"{res.bytes_per_state:.0f}",
                     f"{secs:.2f} s", f"{whole_process(path, sets):.2f} s", rate(res.states, secs)])
    print(table(["model", "states", "automata", "engine", "bytes/state", "check", "process", "states/s"], rows))
    print("   bytes/state = visited set + BFS tree (+ kept edges) per stored state; process = `bpc check -q` "
          "as a new process (start-up and imports included)")


def machine() -> str:
    """One line about the machine and the peers' versions."""
    bits = [platform.python_version(), f"numpy {np.__version__}", f"{os.cpu_count()} cpus",
            platform.processor() or platform.machine()]
    if spin.available():
        v = subprocess.run(["spin", "-V"], capture_output=True, text=True).stdout.strip()
        bits.append(v.split("--")[0].strip())
    if bppy_models.available():
        import bppy

        bits.append(f"bppy {bppy.__version__}")
    return ", ".join(bits)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the two smaller random models, philosophers up to 5")
    ap.add_argument("--no-spin", action="store_true")
    ap.add_argument("--no-bppy", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="bpc runs per model (the best counts)")
    ap.add_argument("--replay-max", type=int, default=4,
                    help="largest philosophers N for BPpy's slow replay mode (N=5 takes ~15 s, N=6 ~4 min)")
    args = ap.parse_args(argv)
    print(f"bpc bench: {machine()}")
    ok = True
    with tempfile.TemporaryDirectory(prefix="bpc-bench-") as tmp:
        if not args.no_spin:
            ok &= bench_spin(RANDOM_MODELS[:QUICK_RANDOM] if args.quick else RANDOM_MODELS, Path(tmp),
                             args.repeats)
        if not args.no_bppy:
            ok &= bench_bppy(range(3, 6) if args.quick else range(3, 7), args.replay_max, args.repeats)
        bench_targets()
    print("\nall counts agree" if ok else "\nCOUNT MISMATCH: see the tables above")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
