"""`bpc experiment NAME`: reproduce a case study's experiment (CSV, PNG figures, a Markdown report)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, NamedTuple

from ..compiler.errors import EXIT_OK, UsageError
from .common import claim_out, package_root

CASE_STUDIES = ("turtlebot", "aurora")

#: turtlebot's ladders: name -> folder under models/turtlebot (docs/turtlebot.md, "The agents")
LADDERS = {"mixed": "ladder", "one-run": "."}


def add_parser(sub: Any) -> None:
    e = sub.add_parser("experiment", help="reproduce a case study's experiment (figures, CSV, report)",
                       description="Run a case study's experiment and write its CSV, PNG figures and a "
                       "Markdown report into --out.")
    e.add_argument("name", choices=CASE_STUDIES, help="the case study")
    e.add_argument("--out", metavar="DIR", default="out/experiment", help="output folder (default out/experiment)")
    e.add_argument("--quick", action="store_true", help="a small version: 3 agents, 20 episodes, step limit 500 "
                   "(aurora: thresholds divided by 50, 600 MIs)")
    e.add_argument("--episodes", type=int, metavar="N", help="episodes per agent and config (default 100; "
                   "aurora: links in the survey, default 8)")
    e.add_argument("--seed", type=int, default=0, metavar="S")
    e.add_argument("--ray", metavar="auto|ADDRESS",
                   help="run the experiment's runs on Ray (auto: this machine's cluster or a local one; ADDRESS: a "
                   "cluster's head); the files are the same as without it, but for the times they state")
    e.add_argument("--ladder", choices=tuple(LADDERS), default="mixed",
                   help="turtlebot: the agents, mixed (models/turtlebot/ladder: 20 agents from several training "
                   "runs, the default) or one-run (models/turtlebot: 20 checkpoints of one run)")


class ExperimentRequest(NamedTuple):
    """`bpc experiment`'s command line."""

    name: str                         # one of CASE_STUDIES
    out: Path
    quick: bool = False
    episodes: int | None = None       # None: the case study's default
    seed: int = 0
    ray: str | None = None            # --ray: the runs on a Ray cluster (bpc sweep's backend)
    ladder: str = "mixed"             # turtlebot: a key of LADDERS


def execute(args: argparse.Namespace) -> int:
    if args.name != "turtlebot" and args.ladder != "mixed":
        raise UsageError("--ladder is an option of `bpc experiment turtlebot`")
    return experiment(ExperimentRequest(args.name, Path(args.out), quick=args.quick, episodes=args.episodes,
                                        seed=args.seed, ladder=args.ladder, ray=args.ray))


def experiment(req: ExperimentRequest) -> int:
    """The body of `bpc experiment`; returns the exit code."""
    claim_out(req.out, "report.md")
    backend = None
    if req.ray is not None:
        from ..runtime.sweep.backend import make_backend

        backend = make_backend(req.ray, None)
    try:
        if req.name == "aurora":
            return _aurora(req, backend)
        return _turtlebot(req, backend)
    finally:
        if backend is not None:
            backend.close()


def _turtlebot(req: ExperimentRequest, backend: Any) -> int:
    from ..casestudies.turtlebot.experiment import agents, run_experiment, runtime_runner

    root = package_root()
    models = (root / "models" / "turtlebot" / LADDERS[req.ladder]).resolve()
    only = None
    episodes = req.episodes or 100
    step_limit = 1500
    if req.quick:
        ladder = agents(models)
        only = [ladder[0][0], ladder[len(ladder) // 2][0], ladder[-1][0]]
        episodes = req.episodes or 20
        step_limit = 500
    rows = run_experiment(req.out, runtime_runner(), models_dir=models, rules_dir=root / "rules" / "turtlebot",
                          episodes=episodes, seed=req.seed, step_limit=step_limit, only=only,
                          progress=lambda s: sys.stderr.write(f"  {s}\n"), backend=backend)
    print(f"wrote {len(rows)} rows to {req.out / 'results.csv'}, figures collisions.png, solved.png, steps.png, "
          f"improvement.png and {req.out / 'report.md'}")
    return EXIT_OK


def _aurora(req: ExperimentRequest, backend: Any) -> int:
    from ..casestudies.aurora.experiment import make_setup, run_experiment

    rules = package_root() / "rules" / "aurora"
    setup = make_setup(rules, quick=req.quick, seed=req.seed, links=req.episodes)
    res = run_experiment(req.out, setup, rules_dir=rules, progress=lambda s: sys.stderr.write(f"  {s}\n"),
                         backend=backend)
    print(f"wrote {', '.join(p.name for p in res.files)} to {req.out} in {res.seconds:.0f} s ({setup.label()})")
    return EXIT_OK
