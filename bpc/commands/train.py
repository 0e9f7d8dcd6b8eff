"""`bpc train NAME`: train a case study's agents with bpc's own PPO (casestudies/ppo.py), writing
checkpoints; the one command line of the case studies' training (their train.py modules have no
command line of their own)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from ..compiler.errors import EXIT_OK, EXIT_VIOLATION, UsageError
from .common import claim_out
from .experiment import CASE_STUDIES

#: option -> the one case study it belongs to
_ONLY = {"ladder": "turtlebot", "checkpoint_every": "turtlebot", "bc_samples": "turtlebot",
         "from_card": "turtlebot", "mixed_ladder": "turtlebot",
         "ship": "aurora", "bc_rounds": "aurora", "train_sim": "aurora", "no_final_eval": "aurora", "ppo": "aurora"}


def add_parser(sub: Any) -> None:
    t = sub.add_parser("train", help="train a case study's agents with bpc's own PPO (writes checkpoints)",
                       description="Train agents for a case study with bpc's own PPO.")
    t.add_argument("name", choices=CASE_STUDIES, help="the case study")
    t.add_argument("--out", metavar="DIR", default="out/train", help="output folder (default out/train)")
    t.add_argument("--steps", type=int, metavar="N", help="environment steps to train")
    t.add_argument("--seed", type=int, default=0, metavar="S")
    tb = t.add_argument_group("turtlebot")
    tb.add_argument("--ladder", metavar="DIR", help="also build a graded ladder of agents (agent-XX.pt/json) here")
    tb.add_argument("--checkpoint-every", type=int, metavar="N", help="steps between checkpoints (default 8192)")
    tb.add_argument("--bc-samples", type=int, metavar="N", help="teacher labels for a warm start (default 0)")
    tb.add_argument("--from-card", metavar="CARD", help="re-make the agent a ladder card describes (its run, "
                    "trained to its step) into --out and compare it with the agent beside the card")
    tb.add_argument("--mixed-ladder", metavar="DIR", help="train every run of the mixed ladder (runs in --out) "
                    "and write its cards here (e.g. models/turtlebot/ladder)")
    au = t.add_argument_group("aurora")
    au.add_argument("--ship", metavar="DIR", help="copy aurora.pt and aurora.json here (e.g. models/aurora) and "
                    "export the rules' rate model aurora-rate.pt")
    au.add_argument("--bc-rounds", type=int, metavar="N", help="behaviour-cloning rounds (default 6)")
    au.add_argument("--train-sim", choices=("fluid", "packet"), help="training simulator (default packet)")
    au.add_argument("--no-final-eval", action="store_true", help="skip the 50-link evaluation")
    au.add_argument("--ppo", metavar="FIELD=VALUE", action="append", default=[],
                    help="override a PPOConfig field (repeatable; VALUE is JSON)")


class TrainRequest(NamedTuple):
    """`bpc train`'s command line; the options of the other case study are refused, not ignored."""

    name: str                         # one of CASE_STUDIES
    out: Path
    steps: int | None = None          # None: the case study's default
    seed: int = 0
    ladder: Path | None = None        # turtlebot
    checkpoint_every: int | None = None
    bc_samples: int | None = None
    from_card: Path | None = None
    mixed_ladder: Path | None = None
    ship: Path | None = None          # aurora
    bc_rounds: int | None = None
    train_sim: str | None = None
    final_eval: bool = True
    ppo: Mapping[str, str] = {}       # PPOConfig field -> JSON text


def execute(args: argparse.Namespace) -> int:
    for option, study in _ONLY.items():
        if getattr(args, option) not in (None, False, []) and args.name != study:
            raise UsageError(f"--{option.replace('_', '-')} is an option of `bpc train {study}`")
    ppo: dict[str, str] = {}
    for item in args.ppo:
        field, eq, text = item.partition("=")
        if not eq:
            raise UsageError(f"--ppo expects FIELD=VALUE, got `{item}`")
        ppo[field.strip()] = text
    return train(TrainRequest(args.name, Path(args.out), steps=args.steps, seed=args.seed,
                              ladder=Path(args.ladder) if args.ladder else None,
                              checkpoint_every=args.checkpoint_every, bc_samples=args.bc_samples,
                              from_card=Path(args.from_card) if args.from_card else None,
                              mixed_ladder=Path(args.mixed_ladder) if args.mixed_ladder else None,
                              ship=Path(args.ship) if args.ship else None, bc_rounds=args.bc_rounds,
                              train_sim=args.train_sim, final_eval=not args.no_final_eval, ppo=ppo))


def train(req: TrainRequest) -> int:
    """The body of `bpc train`; returns the exit code."""
    claim_out(req.out, "train_log.json")
    if req.name == "turtlebot":
        return _turtlebot(req)
    return _aurora(req)


def _turtlebot(req: TrainRequest) -> int:
    import json

    from ..casestudies.turtlebot.train import build_ladder
    from ..casestudies.turtlebot.train import train as train_tb

    own = [o for o, v in (("--ladder", req.ladder), ("--steps", req.steps), ("--checkpoint-every",
                                                                              req.checkpoint_every),
                          ("--bc-samples", req.bc_samples), ("--seed", req.seed or None)) if v is not None]
    chosen = [o for o, v in (("--from-card", req.from_card), ("--mixed-ladder", req.mixed_ladder)) if v]
    if len(chosen) > 1 or (chosen and own):
        raise UsageError(f"{' and '.join(chosen + own)} cannot be combined",
                         help="--from-card and --mixed-ladder take every setting from the card or the run table")
    if req.from_card is not None:
        return _remake(req.from_card, req.out)
    if req.mixed_ladder is not None:
        return _mixed(req.out, req.mixed_ladder)
    kw: dict[str, Any] = {}
    if req.checkpoint_every is not None:
        kw["checkpoint_every"] = req.checkpoint_every
    if req.bc_samples is not None:
        kw["bc_samples"] = req.bc_samples
    paths = train_tb(req.out, total_steps=req.steps or 500_000, seed=req.seed, **kw)
    print(f"wrote {len(paths)} checkpoint(s) to {req.out}")
    if req.ladder is not None:
        for card in build_ladder(paths, req.ladder, train_seed=req.seed):
            print(json.dumps(card))
    return EXIT_OK


def _remake(card: Path, out: Path) -> int:
    from ..casestudies.turtlebot.ladder import remake

    done = remake(card, out)
    r = done.result
    print(f"re-made {done.weights}: success {r.success_rate:.2f}, collisions {r.collision_rate:.2f}, "
          f"mean chosen score {r.mean_chosen_score:.3f}, low-score share {r.low_score_share:.3f}")
    if done.shipped is None:
        print(f"no agent beside {card} to compare with")
        return EXIT_OK
    if not done.identical:
        print(f"the re-made weights differ from {done.shipped}")
        return EXIT_VIOLATION
    print(f"identical to {done.shipped}")
    return EXIT_OK


def _mixed(out: Path, ladder: Path) -> int:
    import json

    from ..casestudies.turtlebot.ladder import build

    for card in build(out, ladder, card_prefix=ladder.as_posix()):
        print(json.dumps({k: card[k] for k in ("name", "success_rate", "mean_chosen_score", "low_score_share")}
                         | {"run": card["made"]["run"], "step": card["made"]["step"]}))
    return EXIT_OK


def _aurora(req: TrainRequest) -> int:
    from ..casestudies.aurora.train import ppo_config, ship
    from ..casestudies.aurora.train import train as train_au

    try:
        cfg = ppo_config(req.ppo)
    except ValueError as exc:
        raise UsageError(f"--ppo: {exc}") from None
    kw: dict[str, Any] = {"total_steps": req.steps} if req.steps else {}
    if req.bc_rounds is not None:
        kw["bc_rounds"] = req.bc_rounds
    if req.train_sim is not None:
        kw["train_sim"] = req.train_sim
    train_au(req.out, seed=req.seed, ppo=cfg, final_eval=req.final_eval, **kw)
    print(f"wrote 1 checkpoint(s) to {req.out}")
    if req.ship is not None:
        ship(req.out, req.ship)
        print(f"copied aurora.pt and aurora.json to {req.ship} and exported aurora-rate.pt there")
    return EXIT_OK
