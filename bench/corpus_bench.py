"""Tic-tac-toe (O plays by priorities, "X never wins") in bpc and in BPpy's DFS, side by side.

    .venv/bin/python -m bench.corpus_bench [--quick]

bpc: `bpc check` on tests/corpus/bppy_tic_tac_toe.bp and bppy_tic_tac_toe_original.bp, whole process
(start-up included), best of ``--repeats``.  BPpy 1.0.4: the same programs written as b-threads
(tests/corpus/bppy_answers.py), explored by ``DFSBProgram`` in replay mode (what its
``DFSBProgramVerifier`` does: every prefix re-run) and in event-list mode (each b-thread alone first).
Prints states and seconds of each and the ratio BPpy / bpc.  Issue 13's target: bpc under 5 s whole
process, BPpy's verifier needs about 35 s for the 2,654 states of its encoding.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROGRAMS = {"ported": (ROOT / "tests" / "corpus" / "bppy_tic_tac_toe.bp", False),
            "original": (ROOT / "tests" / "corpus" / "bppy_tic_tac_toe_original.bp", True)}


def bpc_run(path: Path, repeats: int, timeout: float) -> tuple[str, float]:
    """(result, best seconds) of `bpc check --json` as a separate process."""
    best, result = float("inf"), "?"
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([sys.executable, "-m", "bpc", "check", str(path), "--json", "-q"], cwd=ROOT,
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"timed out after {timeout:.0f} s", float("nan")
        best = min(best, time.perf_counter() - t0)
        try:
            report = json.loads(proc.stdout)
            result = f"exit {proc.returncode}, {report['stats']['states']:,} states"
        except (json.JSONDecodeError, KeyError):
            why = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[-80:])
            return f"exit {proc.returncode}: {why.strip()[:70]}", float("nan")
    return result, best


def bppy_run(original: bool, replay: bool) -> tuple[str, float]:
    sys.path.insert(0, str(ROOT))
    from tests.corpus.bppy_answers import tic_tac_toe

    t0 = time.perf_counter()
    counts = tic_tac_toe(original=original, replay=replay)
    return f"{counts['states']:,} states", time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip BPpy's replay mode (minutes)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=300.0)
    args = ap.parse_args(argv)
    print(f"{'program':10} {'tool':28} {'result':36} {'seconds':>8}", flush=True)
    for name, (path, original) in PROGRAMS.items():
        res, t_bpc = bpc_run(path, args.repeats, args.timeout)
        print(f"{name:10} {'bpc check (whole process)':28} {res:36} {t_bpc:8.2f}", flush=True)
        modes = [False] if args.quick else [False, True]
        for replay in modes:
            res_b, t_b = bppy_run(original, replay)
            tool = "BPpy DFS " + ("replay (verifier)" if replay else "event list")
            ratio = f"  BPpy/bpc = {t_b / t_bpc:.1f}x" if t_bpc == t_bpc else ""
            print(f"{name:10} {tool:28} {res_b:36} {t_b:8.2f}{ratio}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
