"""`bpc train NAME`: train a case study's agents with bpc's own PPO (casestudies/ppo.py), writing checkpoints."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, NamedTuple

from ..compiler.errors import EXIT_OK
from .common import claim_out
from .experiment import CASE_STUDIES


def add_parser(sub: Any) -> None:
    t = sub.add_parser("train", help="train a case study's agents with bpc's own PPO (writes checkpoints)",
                       description="Train agents for a case study with bpc's own PPO.")
    t.add_argument("name", choices=CASE_STUDIES, help="the case study")
    t.add_argument("--out", metavar="DIR", default="out/train", help="output folder (default out/train)")
    t.add_argument("--steps", type=int, metavar="N", help="environment steps to train")
    t.add_argument("--seed", type=int, default=0, metavar="S")


class TrainRequest(NamedTuple):
    """`bpc train`'s command line."""

    name: str                         # one of CASE_STUDIES
    out: Path
    steps: int | None = None          # None: the case study's default
    seed: int = 0


def execute(args: argparse.Namespace) -> int:
    return train(TrainRequest(args.name, Path(args.out), steps=args.steps, seed=args.seed))


def train(req: TrainRequest) -> int:
    """The body of `bpc train`; returns the exit code."""
    claim_out(req.out, "train_log.json")
    if req.name == "turtlebot":
        from ..casestudies.turtlebot.train import train as train_tb

        paths = train_tb(req.out, total_steps=req.steps or 500_000, seed=req.seed)
    else:
        from ..casestudies.aurora.train import train as train_au

        paths = train_au(req.out, seed=req.seed, **({"total_steps": req.steps} if req.steps else {}))
    print(f"wrote {len(paths) if isinstance(paths, list) else 1} checkpoint(s) to {req.out}")
    return EXIT_OK
