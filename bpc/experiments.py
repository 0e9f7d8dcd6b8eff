"""`bpc experiment NAME` and `bpc train NAME`: the case studies' commands behind one face."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def _root() -> Path:
    """Where rules/ and models/ live: the checkout when run from one, else the installed package data."""
    here = Path(__file__).resolve().parent.parent
    if (here / "rules").is_dir() and (here / "models").is_dir():
        return here
    from importlib import resources

    return Path(str(resources.files("bpc")))


def add_parsers(sub: Any) -> None:
    e = sub.add_parser("experiment", help="reproduce a case study's experiment (figures, CSV, report)",
                       description="Run a case study's experiment and write its CSV, PNG figures and a "
                       "Markdown report into --out.")
    e.add_argument("name", choices=("turtlebot", "aurora"), help="the case study")
    e.add_argument("--out", metavar="DIR", default="out/experiment", help="output folder (default out/experiment)")
    e.add_argument("--quick", action="store_true", help="a small version: 3 agents, 20 episodes, step limit 500 "
                   "(aurora: thresholds divided by 50, 600 MIs)")
    e.add_argument("--episodes", type=int, metavar="N", help="episodes per agent and config (default 100; "
                   "aurora: links in the survey, default 8)")
    e.add_argument("--seed", type=int, default=0, metavar="S")
    t = sub.add_parser("train", help="train a case study's agents with bpc's own PPO (writes checkpoints)",
                       description="Train agents for a case study with bpc's own PPO.")
    t.add_argument("name", choices=("turtlebot", "aurora"), help="the case study")
    t.add_argument("--out", metavar="DIR", default="out/train", help="output folder (default out/train)")
    t.add_argument("--steps", type=int, metavar="N", help="environment steps to train")
    t.add_argument("--seed", type=int, default=0, metavar="S")


def _claim_out(out: Path, first: str) -> None:
    """Find an output folder that cannot be written (a file in the way, read-only, full) before the
    minutes of work, not after them; every file is then replaced atomically (an OutputError is exit 2)."""
    from .cli import probe_writable
    from .compiler.safeio import make_dir

    make_dir(out)
    probe_writable(out / first)


def cmd_experiment(args: argparse.Namespace) -> int:
    _claim_out(Path(args.out), "report.md")
    if args.name == "aurora":
        return _aurora_experiment(args)
    from .casestudies.turtlebot.experiment import agents, run_experiment, runtime_runner

    root = _root()
    models = root / "models" / "turtlebot"
    only = None
    episodes = args.episodes or 100
    step_limit = 1500
    if args.quick:
        ladder = agents(models)
        only = [ladder[0][0], ladder[len(ladder) // 2][0], ladder[-1][0]]
        episodes = args.episodes or 20
        step_limit = 500
    out = Path(args.out)
    rows = run_experiment(out, runtime_runner(), models_dir=models, rules_dir=root / "rules" / "turtlebot",
                          episodes=episodes, seed=args.seed, step_limit=step_limit, only=only,
                          progress=lambda s: sys.stderr.write(f"  {s}\n"))
    print(f"wrote {len(rows)} rows to {out / 'results.csv'}, figures collisions.png, solved.png, steps.png and "
          f"{out / 'report.md'}")
    return 0


def _aurora_experiment(args: argparse.Namespace) -> int:
    from .casestudies.aurora.experiment import make_setup, run_experiment

    rules = _root() / "rules" / "aurora"
    setup = make_setup(rules, quick=args.quick, seed=args.seed, links=args.episodes)
    out = Path(args.out)
    res = run_experiment(out, setup, rules_dir=rules, progress=lambda s: sys.stderr.write(f"  {s}\n"))
    print(f"wrote {', '.join(p.name for p in res.files)} to {out} in {res.seconds:.0f} s ({setup.label()})")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    out = Path(args.out)
    _claim_out(out, "train_log.json")
    if args.name == "turtlebot":
        from .casestudies.turtlebot.train import train as train_tb

        paths = train_tb(out, total_steps=args.steps or 500_000, seed=args.seed)
    else:
        from .casestudies.aurora.train import train as train_au

        paths = train_au(out, seed=args.seed, **({"total_steps": args.steps} if args.steps else {}))
    print(f"wrote {len(paths) if isinstance(paths, list) else 1} checkpoint(s) to {out}")
    return 0
