"""What the per-call time limit costs (runtime/dnn.py's watchdog stamp and SIGALRM backstop).

Per forward call, best of ``--repeats`` runs of ``--calls`` calls: the shipped Turtlebot policy
(9-32-32-3 MLP from a state_dict, which bpc does not guard: its time is bounded by its size) and the
shipped Aurora rate model (TorchScript), on 1 row (the scalar engine) and 64 rows (a batch): bare,
with the watchdog stamp only (what a TorchScript forward gets) and with the SIGALRM backstop too (what
a Python callable and every TorchScript load get).

    python -m bench.model_guard_bench [--calls N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def per_call(fn: Any, x: np.ndarray, calls: int, repeats: int) -> float:
    for _ in range(50):
        fn(x)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn(x)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    import torch

    from bpc.runtime.compile import compile_text
    from bpc.runtime.dnn import Guarded, load_model

    torch.set_num_threads(1)
    rows = []
    for name, rules in (("turtlebot 9-32-32-3 (state_dict)", "rules/turtlebot/plain.bp"),
                        ("aurora rate (TorchScript)", "rules/aurora/plain.bp")):
        path = ROOT / rules
        plan = compile_text(path.read_text(encoding="utf-8"), str(path))
        dp = plan.dnns[0]
        model_file = ROOT / str(dp.model)
        bare = load_model(model_file, dp)
        bare = bare.model if isinstance(bare, Guarded) else bare
        watch = Guarded(bare, f"dnn `{dp.name}`", 60.0, backstop=False)      # what TorchScript forwards get
        alarm = Guarded(bare, f"dnn `{dp.name}`", 60.0, backstop=True)       # what Python callables get
        for n in (1, 64):
            x = np.random.default_rng(0).uniform(0, 1, size=(n, dp.n_in))
            got = [per_call(f, x, args.calls, args.repeats) for f in (bare, watch, alarm, bare, watch, alarm)]
            a, b, c = (min(got[i], got[i + 3]) for i in range(3))
            rows.append((name, n, a, b, c))
    print(f"{'model':<34} {'rows':>4} {'bare µs':>9} {'+watchdog':>16} {'+watchdog+SIGALRM':>18}")
    for name, n, a, b, c in rows:
        print(f"{name:<34} {n:>4} {a:>9.2f} {b:>8.2f} ({(b - a) / a:+6.1%}) {c:>9.2f} ({(c - a) / a:+6.1%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
