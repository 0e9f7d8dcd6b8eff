"""``python -m bench.run_baseline``: `bpc run`'s output bytes for every shipped program, against a record.

A refactoring of the engines must not change one byte of what users get.  This runs every shipped
program (rules/**/*.bp) with fixed seeds through both engines, hashes episodes.csv, trace.jsonl and
summary.json, and compares the hashes with bench/baselines/run_outputs.json (``--record`` rewrites the
record; do that only for a change meant to alter outputs, and say so in the commit).  Exit 1 when
something differs, with the program, the settings and the file.

The record depends on the machine: a DNN's float32 arithmetic in torch rounds differently on CPUs with
different vector units, so trace bytes of programs with a model differ between machines.  Before a
refactoring, record on the machine you will compare on, from the commit you start from.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "bench" / "baselines" / "run_outputs.json"
FILES = ("episodes.csv", "trace.jsonl", "summary.json")


def settings(program: Path) -> list[tuple[str, list[str]]]:
    """The runs made of one program: (label, extra arguments).  Few short episodes: bytes, not statistics."""
    text = program.read_text(encoding="utf-8")
    env = "environment " in text or "input event" in text
    if not env:
        return [("seed0", ["--seed", "0", "--max-events", "2000"])]
    episodes = "3" if "aurora" in program.parts else "6"
    base = ["--episodes", episodes, "--env-opt", "step_limit=200"] if "turtlebot" in program.parts else \
        ["--episodes", episodes]
    if "environment " not in text:
        base += ["--env", "random"]
    out = []
    for seed in ("0", "7"):
        out.append((f"seed{seed}-batch", base + ["--seed", seed, "--engine", "batch"]))
        out.append((f"seed{seed}-scalar", base + ["--seed", seed, "--engine", "scalar"]))
    out.append(("seed0-batch1", base + ["--seed", "0", "--engine", "batch", "--batch", "1"]))
    return out


def run_all(quiet: bool, only: str | None = None) -> dict[str, dict[str, str]]:
    results: dict[str, dict[str, str]] = {}
    programs = sorted(p for p in (ROOT / "rules").rglob("*.bp") if only is None or only in p.as_posix())
    with tempfile.TemporaryDirectory(prefix="bpc-baseline-") as tmp:
        for program in programs:
            rel = program.relative_to(ROOT).as_posix()
            for label, extra in settings(program):
                out = Path(tmp) / f"{rel.replace('/', '_')}-{label}"
                cmd = [sys.executable, "-m", "bpc", "run", rel, "--out", str(out), "--trace", "-q", *extra]
                proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
                entry = {"exit": str(proc.returncode)}
                for name in FILES:
                    f = out / name
                    entry[name] = hashlib.sha256(f.read_bytes()).hexdigest() if f.exists() else "missing"
                results[f"{rel} {label}"] = entry
                if not quiet:
                    print(f"{rel:45s} {label:14s} exit {proc.returncode}", file=sys.stderr)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--record", action="store_true", help="rewrite the record with this checkout's outputs")
    ap.add_argument("-q", "--quiet", action="store_true")
    ap.add_argument("--only", metavar="TEXT", help="only programs whose path contains TEXT (compared with the record's)")
    args = ap.parse_args(argv)
    results = run_all(args.quiet, args.only)
    if args.record and args.only:
        print("--record rewrites the whole record: give it without --only", file=sys.stderr)
        return 2
    if args.record:
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"recorded {len(results)} runs in {RECORD.relative_to(ROOT)}")
        return 0
    if not RECORD.exists():
        print(f"no record at {RECORD}; make one with --record", file=sys.stderr)
        return 2
    old = json.loads(RECORD.read_text(encoding="utf-8"))
    if args.only:
        old = {k: v for k, v in old.items() if args.only in k.split()[0]}
    bad = 0
    for key in sorted(set(old) | set(results)):
        a, b = old.get(key), results.get(key)
        if a != b:
            bad += 1
            diff = sorted(k for k in set(a or {}) | set(b or {}) if (a or {}).get(k) != (b or {}).get(k))
            print(f"DIFFERS {key}: {', '.join(diff)}")
    print(f"{len(results)} runs, {bad} differ from {RECORD.relative_to(ROOT)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
