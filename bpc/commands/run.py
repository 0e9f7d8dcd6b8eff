"""`bpc run FILE.bp`: its options, the record they become (:class:`bpc.runtime.cli_run.RunRequest`),
and how its refusals are shown (``bpc run: error: ...``, exit 2); the body is runtime/cli_run.py."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..compiler.errors import EXIT_INPUT, UsageError
from ..compiler.safeio import printable
from .common import add_set_option, parse_sets


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `run` sub-command to the `bpc` parser."""
    r: argparse.ArgumentParser = subparsers.add_parser(
        "run", help="run a .bp program (with its DNN and environment) and report what the rules changed",
        description="Execute a .bp program with concrete payloads: standalone like BPpy, or against an "
        "environment (a simulator) with its DNN bindings, many episodes batched.",
        epilog="exit codes: 0 ok, 1 an episode deadlocked or violated something, 2 usage or input error",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("file", metavar="FILE.bp", help="the program to run")
    add_env_options(r)
    r.add_argument("--model", metavar="[DNN=]PATH", action="append", default=[],
                   help="model file for a dnn (repeatable; the dnn name may be left out when there is one)")
    add_model_options(r)
    r.add_argument("--episodes", type=int, metavar="N", help="episodes to run (default 1 standalone, 100 with "
                   "an environment)")
    r.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0); episode j uses s + j")
    r.add_argument("--out", metavar="DIR", help="write episodes.csv, summary.json (and trace.jsonl) here")
    r.add_argument("--trace", action="store_true", help="write trace.jsonl: one line per triggered event")
    add_set_option(r, "override a `const` (repeatable), e.g. --set FRONT=0.3")
    add_event_options(r)
    r.add_argument("--resume", action="store_true", help="continue the run recorded in --out")
    add_batch_options(r)
    r.add_argument("-q", "--quiet", action="store_true", help="no progress and no event listing")
    return r


def add_env_options(r: argparse.ArgumentParser) -> None:
    """`--env` and `--env-opt`, shared with `bpc sweep`."""
    r.add_argument("--env", metavar="NAME", help="environment (default: the program's `environment`); "
                   "`random` draws inputs from the declared domains; `gym:ID` is any gymnasium environment "
                   "(e.g. gym:CartPole-v1); `module:factory` loads your own")
    r.add_argument("--env-opt", metavar="KEY=VALUE", action="append", default=[],
                   help="an environment option (repeatable), e.g. --env-opt step_limit=300")


def add_model_options(r: argparse.ArgumentParser) -> None:
    """`--allow-torchscript` and `--model-timeout`, shared with `bpc sweep`."""
    r.add_argument("--allow-torchscript", action="store_true",
                   help="load TorchScript models bpc does not ship: they are code, run at load and in every "
                   "forward (a state_dict needs no trust)")
    r.add_argument("--model-timeout", type=float, metavar="S",
                   help="seconds a model's load and each forward may take before the run stops with exit 2 "
                   "(default 60; 0: no limit)")


def add_event_options(r: argparse.ArgumentParser) -> None:
    """The event bounds, shared with `bpc sweep`."""
    r.add_argument("--max-events", type=int, metavar="N",
                   help="stop an episode after N events (default 10000 standalone, 1000000 with an environment)")
    r.add_argument("--max-events-per-step", type=int, metavar="N",
                   help="end an episode as `livelock` after N events without an environment step "
                   "(default 10000; 0: no bound)")


def add_batch_options(r: argparse.ArgumentParser) -> None:
    """`--batch` and `--engine`, shared with `bpc sweep`."""
    r.add_argument("--batch", type=int, default=64, metavar="N",
                   help="episodes stepped together (default 64, at most 65536)")
    r.add_argument("--engine", choices=("auto", "scalar", "batch"), default="auto",
                   help="auto: batched with an environment, else one episode at a time")


def execute(args: argparse.Namespace) -> int:
    """Run the command line ``args``; a usage, folder or output error is exit 2 with its message."""
    from ..compiler.safeio import OutputError
    from ..runtime.cli_run import RunRequest, room, run_command
    from ..runtime.runfolder import FolderError

    try:
        req = RunRequest(file=args.file, sets=parse_sets(args.set), env=args.env, env_opt=tuple(args.env_opt),
                         model=tuple(args.model), allow_torchscript=args.allow_torchscript,
                         model_timeout=args.model_timeout, episodes=args.episodes, seed=args.seed, out=args.out,
                         trace=args.trace, max_events=args.max_events,
                         max_events_per_step=args.max_events_per_step, resume=args.resume, batch=args.batch,
                         engine=args.engine, quiet=args.quiet)
        return run_command(req)
    except (UsageError, FolderError) as exc:
        sys.stderr.write(f"bpc run: error: {printable(str(exc), keep_newlines=True)}\n")
        return EXIT_INPUT
    except OutputError as exc:
        sys.stderr.write(f"bpc run: error: {printable(str(exc))}" + (
            f"; every episode recorded in {printable(args.out)} is intact: {room(exc)} and continue with "
            f"--resume --out {printable(args.out)}\n" if args.out else "\n"))
        return EXIT_INPUT
