"""``python -m bench.fingerprint_bench`` (in ``make bench``): `bpc check --fingerprint` against the exact
mode, side by side in one run on the same models: states per second, their ratio, and the memory per
stored state each mode measures (``ExploreResult.bytes_per_state``: the visited set and, in the exact
mode, the BFS tree; fingerprint mode's tree is on disk).  Targets (issue 17, docs/check.md
"Fingerprint mode"): fingerprint mode at least half the exact mode's throughput, at most 16 bytes a state.

``--big N,K`` then explores the counters program of (K+1)^N states in fingerprint mode alone, in a child
process under ``--max-memory`` (``--memory``), and prints its states, time, rate, bytes per state and the
child's peak resident memory: the docs' 10^9-state run is ``--big 3,999 --memory 17G``.

Timings on a shared machine are noisy: each mode's best of ``--repeats`` runs is taken.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from .__main__ import best_of
from .models import counters, philosophers, random_model

try:
    from bpc.verify.explore import explore
    from bpc.verify.tables import ProductTables
except ImportError:  # source tree, not installed
    from verify.explore import explore
    from verify.tables import ProductTables

ROOT = Path(__file__).resolve().parent.parent


def models(quick: bool) -> list[tuple[str, ProductTables]]:
    """Models of 10^5 to 10^7 states: counters (wide levels, few edges a state), the benchmark's random
    BP programs, dining philosophers (many edges a state); the exact mode explores them all with its
    default visited set."""
    out = [("counters 7x9", counters(6 if quick else 7, 9)),
           ("random-9 (seed 4)", random_model(9, n_states=8, n_events=20, alphabet=4, p_req=0.4, p_wait=0.5,
                                              p_blk=0.02, seed=4)),
           ("philosophers 10", philosophers(8 if quick else 10))]
    return out


def side_by_side(repeats: int, quick: bool) -> bool:
    """The table; True when every count agreed."""
    explore(counters(3, 3), fingerprint=True)      # the compiled insert loop loads (or compiles) once
    rows = []
    ok = True
    for name, tables in models(quick):
        exact, t_exact = best_of(repeats, lambda t=tables: explore(t, store_edges=False))  # type: ignore[misc]
        fp, t_fp = best_of(repeats, lambda t=tables: explore(t, store_edges=False, fingerprint=True))  # type: ignore[misc]
        same = (exact.states, exact.transitions, exact.depth) == (fp.states, fp.transitions, fp.depth)
        ok &= same
        r_exact, r_fp = exact.states / t_exact, fp.states / t_fp
        rows.append([name, f"{exact.states:,}", f"{exact.transitions:,}", exact.engine, f"{t_exact:.2f}",
                     f"{r_exact / 1e6:.2f}M", f"{exact.bytes_per_state:.1f}", f"{t_fp:.2f}", f"{r_fp / 1e6:.2f}M",
                     f"{fp.bytes_per_state:.1f}", f"{r_fp / r_exact:.2f}", "yes" if same else "NO"])
        print(f"   {name}: done", flush=True)
    headers = ["model", "states", "transitions", "exact set", "exact s", "exact st/s", "exact B/st", "fp s",
               "fp st/s", "fp B/st", "fp/exact", "same counts"]
    cells = [headers] + rows
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    for k, r in enumerate(cells):
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    print("   (B/st: memory per stored state as each mode measures it; fingerprint mode also writes 24 bytes a "
          "state to disk.  Targets: fp/exact >= 0.5, fp B/st <= 16.)")
    return ok


def big(n: int, k: int, memory: str, timeout: float) -> int:
    """The counters program with (k+1)^n states through `bpc check --fingerprint` in a child process."""
    prog = ROOT / "rules" / "examples" / "counters.bp"
    cmd = [sys.executable, "-m", "bpc.cli", "check", str(prog), "--set", f"N={n}", "--set", f"K={k}", "--json",
           "--fingerprint", "--max-memory", memory, "--timeout", f"{timeout:g}", "-q"]
    print(f"== {(k + 1) ** n:,} states: {' '.join(cmd[2:])}", flush=True)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    doc = json.loads(done.stdout)
    st = doc.get("stats", {})
    print(f"   exit {done.returncode} ({doc.get('result')}), {st.get('states', 0):,} states, "
          f"{st.get('transitions', 0):,} transitions in {st.get('explore_seconds', 0):.0f} s of search "
          f"({wall:.0f} s in all), {st.get('states_per_s', 0):,} states/s, {st.get('bytes_per_state', 0)} bytes/state "
          f"measured, peak resident memory {peak / 2**30:.2f} GiB; fingerprint: {st.get('fingerprint')}")
    if doc.get("bound"):
        print(f"   bound: {doc['bound']['message']}")
    return done.returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="smaller models")
    ap.add_argument("--big", metavar="N,K", help="also explore counters N,K ((K+1)^N states) in fingerprint mode")
    ap.add_argument("--memory", default="17G", help="--max-memory of the --big run (default 17G)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="--timeout of the --big run (seconds)")
    ap.add_argument("--big-only", action="store_true", help="only the --big run, not the side-by-side table")
    args = ap.parse_args(argv)
    ok = True
    if not args.big_only:
        print("== bpc check --fingerprint against the exact mode (explore, best of "
              f"{args.repeats}; shared machine: noisy)")
        ok = side_by_side(args.repeats, args.quick)
    if args.big:
        n, k = (int(x) for x in args.big.split(","))
        big(n, k, args.memory, args.timeout)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
