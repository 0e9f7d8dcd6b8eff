"""`bpc sweep FILE.bp`: its options (the environment and engine options are `bpc run`'s own), the record
they become (:class:`bpc.runtime.sweep.body.SweepRequest`); the body is runtime/sweep/body.py."""

from __future__ import annotations

import argparse
from typing import Any

from .run import add_batch_options, add_env_options, add_event_options, add_model_options

EPILOG = """exit codes: 0 every configuration passed bpc check and every episode ended normally, 1 some
configuration failed its check (reported in the table, not run) or some episode failed, 2 usage or
input error (bad --grid, a value the program refuses, a locked or tampered --out folder), 3 a task's
workers died 3 times (the finished runs are kept: continue with --resume)"""


def add_parser(sub: Any) -> None:
    s: argparse.ArgumentParser = sub.add_parser(
        "sweep", help="check and run a program over a grid of consts and a set of models: one table, figures",
        description="Check every configuration of a grid of consts (the `bpc check` verdict), run the ones "
        "that pass with every model (the `bpc run` of the same options), and write one tidy table "
        "(sweep.csv, sweep.parquet) with heat maps and a Pareto plot; on local processes or a Ray cluster.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file", metavar="FILE.bp", help="the program to sweep")
    s.add_argument("--grid", metavar="NAME=SPEC", action="append", default=[],
                   help="a const and its values (repeatable; the grid is their product): START:STOP:STEP "
                   "(both ends included, exact decimals), e.g. FRONT=0.15:0.30:0.05, or a list V1,V2,...")
    s.add_argument("--models", metavar="[DNN=]GLOB",
                   help="run every configuration with each model file GLOB matches (in place of the dnn's "
                   "model; DNN= names the dnn when the program has several); default: the program's own")
    s.add_argument("--episodes", type=int, default=100, metavar="N",
                   help="episodes per configuration and model (default 100)")
    s.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed (default 0): every run's episode j uses S + j, so the cells differ by their "
                   "configuration, not by their draws")
    s.add_argument("--independent-seeds", action="store_true",
                   help="give each configuration and model its own seed (derived from S, the consts and the model)")
    s.add_argument("--out", metavar="DIR", default="out/sweep",
                   help="output folder (default out/sweep): sweep.csv, sweep.parquet, figures/, a bpc run "
                   "folder per run under runs/")
    s.add_argument("--resume", action="store_true",
                   help="continue the sweep recorded in --out (every finished run verified and kept)")
    add_env_options(s)
    add_model_options(s)
    add_event_options(s)
    add_batch_options(s)
    s.add_argument("--check-timeout", type=float, metavar="S",
                   help="seconds each configuration's bpc check may take (default: no limit; a check that "
                   "stops is `incomplete` and its configuration is not run)")
    s.add_argument("--pareto", metavar="X,Y",
                   help="the Pareto plot's two metric columns (a leading - means larger is better); default "
                   "rate.collision,steps.goal where those exist, else failed_rate,mean_env_steps")
    s.add_argument("--no-figures", action="store_true", help="write the table only (no matplotlib)")
    s.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: every core)")
    s.add_argument("--ray", metavar="auto|ADDRESS",
                   help="run on Ray: auto joins this machine's cluster (`ray start`) or starts a local one; "
                   "ADDRESS joins a cluster's head (HOST:6379); needs bpc[ray]")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")


def execute(args: argparse.Namespace) -> int:
    from ..runtime.sweep.body import SweepRequest, sweep_command
    from ..runtime.sweep.work import RunSettings

    if args.check_timeout is not None and not 0 < args.check_timeout < 1e9:
        from ..compiler.errors import UsageError

        raise UsageError(f"--check-timeout must be a positive number of seconds, got {args.check_timeout}")
    return sweep_command(SweepRequest(
        file=args.file, out=args.out, grid=tuple(args.grid), models=args.models, episodes=args.episodes,
        seed=args.seed, independent_seeds=args.independent_seeds,
        run=RunSettings(env=args.env, env_opt=tuple(args.env_opt), batch=args.batch, max_events=args.max_events,
                        max_events_per_step=args.max_events_per_step, model_timeout=args.model_timeout,
                        allow_torchscript=args.allow_torchscript, engine=args.engine),
        check_timeout=args.check_timeout, pareto=args.pareto, figures=not args.no_figures, resume=args.resume, workers=args.workers,
        ray=args.ray, quiet=args.quiet))
