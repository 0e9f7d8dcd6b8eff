"""`bpc sweep` throughput: configurations per second on 1 and 2 local workers and on Ray, side by side.

One sweep (default: the Turtlebot rules over a FRONT x THRESHOLD grid, two agents, a few short
episodes each) is run end to end, in this process, once per backend: checks, runs, the table
(figures off: they are the same work on every backend).  Each row is the wall time of the whole
command and configurations (grid points x models) per second; the last
columns set 2 local workers against 1 (target: at least 1.8x) and Ray against local processes with
the same number of CPUs (target: within 15 %).  Start-up is not counted, on either side: a small
untimed sweep first starts the local fork server (which imports bpc, torch and z3 once for every
later pool) and Ray's workers (`ray.init` and their imports), as a cluster and a fork server serve
many sweeps; what is timed is a sweep on a warm backend, its pool's start included.  The tables of
all backends are compared byte for byte before anything is reported.

    python -m bench.sweep_bench                     # the default sweep (about a minute here)
    python -m bench.sweep_bench --episodes 2 --front 0.15:0.30:0.05   # smaller or larger

The numbers depend on the machine and its load: on a shared machine run it twice and report both.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GUARDED = ROOT / "rules" / "turtlebot" / "guarded.bp"


def _sweep(argv: list[str], out: Path) -> float:
    from bpc.cli import main

    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["sweep", *argv, "--out", str(out), "-q", "--no-figures"])
    seconds = time.perf_counter() - t0
    if code not in (0, 1):
        raise SystemExit(f"bpc sweep exited {code}")
    return seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--front", default="0.15:0.30:0.05", help="FRONT's grid (default 0.15:0.30:0.05)")
    ap.add_argument("--threshold", default="0.1,0.2,0.3", help="THRESHOLD's grid (default 0.1,0.2,0.3)")
    ap.add_argument("--models", default=str(ROOT / "models" / "turtlebot" / "agent-1[05].pt"))
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--step-limit", type=int, default=200)
    ap.add_argument("--no-ray", action="store_true", help="local workers only")
    args = ap.parse_args(argv)
    sweep = [str(GUARDED), "--grid", f"FRONT={args.front}", "--grid", f"THRESHOLD={args.threshold}",
             "--models", args.models, "--episodes", str(args.episodes), "--env-opt", f"step_limit={args.step_limit}"]
    import glob

    from bpc.runtime.sweep.grid import parse_grid

    configs = len(glob.glob(args.models))
    for a in parse_grid([f"FRONT={args.front}", f"THRESHOLD={args.threshold}"]):
        configs *= len(a.values)
    rows: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="bpc-sweep-bench-") as tmp:
        outs = []
        warm = [str(GUARDED), "--grid", "FRONT=0.2", "--models", args.models, "--episodes", "1",
                            "--env-opt", "step_limit=20"]
        _sweep(warm + ["--workers", "2"], Path(tmp) / "warm-local")      # starts the fork server: not timed
        for label, extra in (("local, 1 worker", ["--workers", "1"]), ("local, 2 workers", ["--workers", "2"])):
            out = Path(tmp) / label.replace(" ", "").replace(",", "-")
            rows.append((label, _sweep(sweep + extra, out)))
            outs.append(out)
        if not args.no_ray:
            try:
                import ray
            except ImportError:
                print("ray is not installed: local rows only (pip install 'bpc[ray]')", file=sys.stderr)
            else:
                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
                try:
                    _sweep(warm + ["--ray", "auto"], Path(tmp) / "warm-ray")     # Ray's workers start: not timed
                    out = Path(tmp) / "ray"
                    rows.append(("Ray, 2 CPUs", _sweep(sweep + ["--ray", "auto"], out)))
                    outs.append(out)
                finally:
                    ray.shutdown()
        tables = {(o / "sweep.csv").read_bytes() for o in outs}
        if len(tables) != 1:
            raise SystemExit("the backends' tables differ: a bug (tests/test_sweep.py should have failed)")
    one = rows[0][1]
    two = rows[1][1]
    print(f"bpc sweep {GUARDED.relative_to(ROOT)}: {configs} configurations (grid x models), {args.episodes} "
          f"episodes each, step limit {args.step_limit}; same table bytes on every backend")
    print(f"{'backend':<18} {'wall s':>8} {'configs/s':>10} {'vs 1 worker':>12} {'vs local 2':>11}")
    for label, s in rows:
        vs_two = f"{two / s:.2f}x" if label.startswith("Ray") else ""
        print(f"{label:<18} {s:>8.1f} {configs / s:>10.2f} {one / s:>11.2f}x {vs_two:>11}")
    print("targets: 2 local workers >= 1.8x 1 worker; Ray within 15 % of local (0.87x or more)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
