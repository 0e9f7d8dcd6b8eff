"""The Turtlebot agent ladder drawn from several training runs (docs/turtlebot.md, "The agents").

Why several runs: the checkpoints of one well-tuned run are nearly uniform while weak and sharp only
once good, so ConservativeAction (which acts on an unsure sampled action) never meets a weak agent
that is sure of a wrong action. The runs of ``RUNS`` differ in seed, entropy bonus (negative or zero
sharpens a policy before it is good), learning rate, length, training arena and reward, so the weak
end of the ladder holds confidently wrong policies too (a poor objective trained to convergence, a
run that collapsed, an agent that never saw the obstacles).

* ``RunRecipe`` is one run's settings; a card's ``made`` section is its recipe plus the checkpoint's
  step, so ``remake`` (``bpc train turtlebot --from-card CARD.json``) trains the same run up to that
  step and gets the same weights (training is deterministic on one thread).
* ``build`` trains every run, evaluates every checkpoint with the case study's protocol (100 fixed
  starts, step limit 1500, sampled actions), keeps the checkpoints nearest the paper's success rates,
  spreading the picks over the runs, and writes ``agent-XX.pt`` + ``agent-XX.json`` cards.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy import stats

from ...compiler.errors import UsageError
from ...compiler.safeio import atomic_write_bytes, atomic_write_text, make_dir
from .policy import load_policy
from .train import LOW_SCORE, PAPER_LADDER, EvalResult, PPOConfig, evaluate, steps_of, train
from .world import EVAL_STEP_LIMIT, WorldConfig, default_rects

EVAL_EPISODES, EVAL_SEED = 100, 0               # the card's success_rate: the experiment's starts
HELDOUT_EPISODES, HELDOUT_SEED = 200, 100_000   # an estimate not used to choose the agent
FRESH_EPISODES = 100                            # the size of the evaluation the card's check range is for
LADDER_LEVEL = 0.95                             # chance that every card's check holds for calibrated cards
WINDOW = 3.0                                    # points around a target where sharpness decides
PER_RUN = 3                                     # at most this many agents of one run (while others fit)

# Training arenas: the case study's, and the same walls without the four obstacles.
ARENAS = ("standard", "open")

# Reward fields a run may change (WorldConfig's; the geometry is chosen by arena).
REWARD_FIELDS = ("progress_weight", "step_penalty", "goal_reward", "collision_reward")


def arena_rects(name: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    """The solid rectangles of a training arena: ``standard`` (walls + obstacles) or ``open`` (walls)."""
    rects = default_rects()
    return rects if name == "standard" else rects[:4]


@dataclass(frozen=True)
class RunRecipe:
    """One training run's settings: everything `train` needs to replay the run step for step."""

    name: str
    about: str                                    # why the run is in the table
    seed: int
    total_steps: int
    checkpoint_every: int = 16_384
    ppo: Mapping[str, float] = field(default_factory=dict)      # PPOConfig fields changed
    bc_samples: int = 0                           # teacher labels for a warm start
    arena: str = "standard"
    reward: Mapping[str, float] = field(default_factory=dict)   # REWARD_FIELDS changed
    start: RunRecipe | None = None                # a run whose checkpoint this one starts from
    start_step: int = 0                           # that checkpoint's step

    def ppo_config(self) -> PPOConfig:
        cfg = PPOConfig()
        for k, v in self.ppo.items():
            setattr(cfg, k, type(getattr(cfg, k))(v))
        return cfg

    def world_config(self) -> WorldConfig:
        return WorldConfig(rects=arena_rects(self.arena), **{k: float(v) for k, v in self.reward.items()})

    def last_step(self) -> int:
        """The final checkpoint's step: training stops after the update that reaches total_steps."""
        cfg = self.ppo_config()
        batch = cfg.n_envs * cfg.rollout_len
        return -(-self.total_steps // batch) * batch

    def checkpoint_steps(self) -> list[int]:
        """The steps `train` writes a checkpoint at over the whole run (its own schedule, replayed)."""
        cfg = self.ppo_config()
        batch = cfg.n_envs * cfg.rollout_len
        out, steps, nxt = [0], 0, self.checkpoint_every
        while steps < self.total_steps:
            steps += batch
            if steps >= nxt or steps >= self.total_steps:
                out.append(steps)
                while nxt <= steps:
                    nxt += self.checkpoint_every
        return out

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("start", "start_step")}
        d["ppo"], d["reward"] = dict(self.ppo), dict(self.reward)
        if self.start is not None:
            d["start"] = {**self.start.to_json(), "step": self.start_step}
        return d


_SURVIVE = RunRecipe("survive-s10", "a poor objective trained to convergence: staying alive pays, the target "
                     "nothing", 10, 204_800, ppo={"entropy_coef": 0.0},
                     reward={"progress_weight": 0.0, "goal_reward": 0.0, "step_penalty": -0.001})
_AWAY = RunRecipe("away-s11", "a poor objective trained to convergence: moving away from the target pays",
                  11, 204_800, ppo={"entropy_coef": 0.0}, reward={"progress_weight": -3.0, "goal_reward": 0.0})

_NEG_ENT = RunRecipe("neg-ent-s14", "a strongly negative entropy bonus: the policy turns deterministic (spins "
                     "in place) before it is good", 14, 163_840, checkpoint_every=8192,
                     ppo={"entropy_coef": -0.5, "lr": 1e-3})

RUNS: tuple[RunRecipe, ...] = (
    RunRecipe("base-s1", "the case study's PPO settings, another seed than the one-run ladder", 1, 600_000),
    RunRecipe("sharp-s2", "a negative entropy bonus, meant to sharpen the policy while it is poor (it stayed soft)",
              2, 400_000, ppo={"entropy_coef": -0.02}),
    RunRecipe("collapse-s3", "a more negative entropy bonus and a high learning rate: sharp from about 80 % on, no collapse",
              3, 200_000, checkpoint_every=8192, ppo={"entropy_coef": -0.1, "lr": 3e-3}),
    RunRecipe("zero-ent-s4", "no entropy bonus, a high learning rate", 4, 400_000,
              ppo={"entropy_coef": 0.0, "lr": 1e-3}),
    RunRecipe("open-arena-s5", "trained without the obstacles, so blind to them in the case study's arena",
              5, 300_000, ppo={"entropy_coef": 0.0}, arena="open"),
    RunRecipe("no-crash-cost-s6", "a poor objective: collisions cost nothing, progress pays",
              6, 300_000, ppo={"entropy_coef": 0.0}, reward={"collision_reward": 0.0}),
    RunRecipe("hurry-s7", "a poor objective: a step costs 0.01, so an early crash beats a long way",
              7, 300_000, reward={"step_penalty": 0.01}),
    RunRecipe("bc-s8", "a warm start on the teacher heuristic, then PPO without entropy bonus",
              8, 200_000, ppo={"entropy_coef": 0.0}, bc_samples=20_000),
    RunRecipe("short-s9", "the case study's settings, a third seed, stopped early", 9, 250_000,
              checkpoint_every=8192),
    _SURVIVE,
    _AWAY,
    RunRecipe("refit-survive-s12", "the survive run's last policy retrained on the case study's reward: "
              "its sharp habits unlearned step by step", 12, 204_800, checkpoint_every=8192,
              ppo={"entropy_coef": 0.0}, start=_SURVIVE, start_step=204_800),
    RunRecipe("refit-away-s13", "the away run's last policy retrained on the case study's reward (stuck near 0 %)",
              13, 204_800, checkpoint_every=8192, ppo={"entropy_coef": 0.0}, start=_AWAY, start_step=204_800),
    _NEG_ENT,
    RunRecipe("bc-small-s15", "a warm start on only 1,000 teacher labels, then PPO without entropy bonus",
              15, 122_880, checkpoint_every=8192, ppo={"entropy_coef": 0.0}, bc_samples=1000),
    RunRecipe("refit-neg-ent-s16", "the negative-entropy run, half collapsed (step 24576), retrained on the case "
              "study's reward without entropy bonus", 16, 204_800, checkpoint_every=8192,
              ppo={"entropy_coef": 0.0}, start=_NEG_ENT, start_step=24_576),
    RunRecipe("refit-collapsed-s17", "the negative-entropy run, collapsed (step 32768), retrained on the case "
              "study's reward with a higher learning rate", 17, 204_800, checkpoint_every=8192,
              ppo={"entropy_coef": 0.0, "lr": 1e-3}, start=_NEG_ENT, start_step=32_768),
)


def recipe_of(made: Mapping[str, Any], where: str) -> RunRecipe:
    """The recipe in a card's ``made`` section; a field missing or of the wrong kind is a UsageError."""
    try:
        ppo = {str(k): float(v) for k, v in dict(made.get("ppo", {})).items()}
        reward = {str(k): float(v) for k, v in dict(made.get("reward", {})).items()}
        start = made.get("start")
        parent = None if start is None else recipe_of(start, where)
        recipe = RunRecipe(str(made.get("run", made.get("name"))), str(made.get("about", "")), int(made["seed"]),
                           int(made["total_steps"]), int(made["checkpoint_every"]), ppo,
                           int(made.get("bc_samples", 0)), str(made.get("arena", "standard")), reward,
                           parent, 0 if start is None else int(start["step"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{where}: the card's `made` section is incomplete or malformed ({exc})",
                         help="a card written by `bpc train turtlebot --mixed-ladder` has run, seed, "
                         "total_steps, checkpoint_every, ppo, bc_samples, arena, reward and step") from None
    bad = [k for k in ppo if k not in {f.name for f in fields(PPOConfig)}]
    bad += [k for k in reward if k not in REWARD_FIELDS]
    bad += [] if recipe.arena in ARENAS else [f"arena {recipe.arena}"]
    if bad:
        raise UsageError(f"{where}: unknown setting(s) {', '.join(bad)} in the card's `made`",
                         help=f"PPO fields: {', '.join(f.name for f in fields(PPOConfig))}; reward fields: "
                         f"{', '.join(REWARD_FIELDS)}; arenas: {', '.join(ARENAS)}")
    return recipe


def checkpoint(recipe: RunRecipe, step: int, folder: Path, log: Callable[[str], None] | None = None) -> Path:
    """The run's checkpoint at ``step`` in ``folder``, trained there (up to ``step``) unless it exists."""
    path = folder / f"ckpt-{step:09d}.pt"
    if not path.exists():
        train_run(recipe, folder, stop_at=step, log=log)
    if not path.exists():
        raise UsageError(f"run {recipe.name} has no checkpoint at step {step} (every {recipe.checkpoint_every})",
                         help="a start step must be one of the starting run's checkpoints")
    return path


def train_run(recipe: RunRecipe, out: Path, stop_at: int | None = None,
              log: Callable[[str], None] | None = print) -> list[Path]:
    """Train ``recipe`` into ``out`` (to ``stop_at`` steps, default the whole run); the checkpoints.

    A run that starts from another run's checkpoint finds it in ``out``'s sibling folder named after
    that run (where `build` trains it first), or trains it there."""
    init = None if recipe.start is None else checkpoint(recipe.start, recipe.start_step,
                                                         out.parent / recipe.start.name)
    return train(out, total_steps=recipe.total_steps if stop_at is None else stop_at, seed=recipe.seed,
                 checkpoint_every=recipe.checkpoint_every, ppo=recipe.ppo_config(),
                 bc_samples=recipe.bc_samples, world=recipe.world_config(), init=init, log=log)


# ------------------------------------------------------------------------------------ intervals
def wilson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson's score interval for a success probability after k successes in n trials."""
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (0.0 if k == 0 else centre - half), (1.0 if k == n else centre + half)   # exact at the ends


def check_range(k: int, n: int, m: int, level: float) -> tuple[int, int]:
    """The central ``level`` range of successes in m fresh trials after k in n: the beta-binomial
    predictive distribution of a Jeffreys prior, Beta(k + 1/2, n - k + 1/2)."""
    dist = stats.betabinom(m, k + 0.5, n - k + 0.5)
    return int(dist.ppf((1 - level) / 2)), int(dist.ppf(1 - (1 - level) / 2))


# ------------------------------------------------------------------------------------ selection
@dataclass(frozen=True)
class Candidate:
    """One evaluated checkpoint of one run."""

    run: str
    path: Path
    result: EvalResult

    @property
    def step(self) -> int:
        return steps_of(self.path)


def choose(cands: Sequence[Candidate], targets: Sequence[float] = PAPER_LADDER) -> list[Candidate]:
    """One distinct checkpoint per target success rate (in %), weakest target first.

    Candidates are those within ``WINDOW`` points of the target and inside the targets' range, from runs
    with fewer than ``PER_RUN`` picks so far; the sharpest (highest mean chosen-action score) wins, then
    the nearer rate. So the ladder mixes runs, and where a sharp policy is as good as a soft one it is
    the one shown. With no such candidate, the nearest checkpoint of any run."""
    lo, hi = min(targets), max(targets)
    chosen: list[Candidate] = []
    picks: dict[str, int] = {}
    for target in sorted(targets):
        free = [c for c in cands if c not in chosen]
        if not free:
            break
        near = [c for c in free if abs(100 * c.result.success_rate - target) <= WINDOW
                and lo <= 100 * c.result.success_rate <= hi and picks.get(c.run, 0) < PER_RUN]
        pick = min(near, key=lambda c: (-round(c.result.mean_chosen_score, 3),
                                        abs(100 * c.result.success_rate - target), c.run, c.step)) if near \
            else min(free, key=lambda c: (abs(100 * c.result.success_rate - target), c.run, c.step))
        chosen.append(pick)
        picks[pick.run] = picks.get(pick.run, 0) + 1
    return sorted(chosen, key=lambda c: (c.result.success_rate, c.run, c.step))


def evaluate_file(path: Path, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED,
                  step_limit: int = EVAL_STEP_LIMIT) -> EvalResult:
    """The case study's evaluation of an agent file (sampled actions, one batch)."""
    return evaluate(load_policy(path), n_episodes=episodes, seed=seed, step_limit=step_limit)


def card(name: str, cand: Candidate, recipe: RunRecipe, heldout: EvalResult, n_cards: int,
         card_path: str) -> dict[str, Any]:
    """The card of a chosen checkpoint: its evaluation, confidence profile, intervals and recipe."""
    r = cand.result
    k = round(r.success_rate * r.n_episodes)
    level = 1 - (1 - LADDER_LEVEL) / n_cards
    lo, hi = wilson(k, r.n_episodes)
    clo, chi = check_range(k, r.n_episodes, FRESH_EPISODES, level)
    return {
        "name": name,
        "success_rate": r.success_rate,
        "collision_rate": r.collision_rate,
        "timeout_rate": r.timeout_rate,
        "mean_steps_to_solve": r.mean_steps_to_solve,
        "mean_chosen_score": round(r.mean_chosen_score, 4),
        "low_score_share": round(r.low_score_share, 4),
        "low_score_threshold": LOW_SCORE,
        "success_interval": {"method": "Wilson score", "level": 0.95, "low": round(lo, 4), "high": round(hi, 4)},
        "fresh_check": {
            "about": f"solved episodes a fresh {FRESH_EPISODES}-episode evaluation on other starts should reach: "
                     f"beta-binomial predictive (Jeffreys prior), level {level:.4f} per card so that all "
                     f"{n_cards} cards hold together with {LADDER_LEVEL:.0%}",
            "episodes": FRESH_EPISODES, "level": round(level, 6), "solved_low": clo, "solved_high": chi},
        "eval": {"episodes": r.n_episodes, "seed": r.seed, "step_limit": r.step_limit, "sampling": "stochastic"},
        "heldout": {"episodes": heldout.n_episodes, "seed": heldout.seed, "success_rate": heldout.success_rate,
                    "collision_rate": heldout.collision_rate, "timeout_rate": heldout.timeout_rate,
                    "mean_steps_to_solve": heldout.mean_steps_to_solve},
        "made": {**{"run": recipe.name}, **{k2: v for k2, v in recipe.to_json().items() if k2 != "name"},
                 "step": cand.step,
                 "command": f"bpc train turtlebot --from-card {card_path} --out out/remake"},
        "architecture": "9-32-32-3 ReLU softmax",
        "actions": ["Forward", "Left", "Right"],
    }


def _known_evals(path: Path, names: Sequence[str]) -> dict[str, EvalResult]:
    """The evaluations an earlier `build` wrote for exactly these checkpoints (evaluation is
    deterministic, so they are what a new one would find); none when anything differs."""
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
        if [r["checkpoint"] for r in rows] != list(names):
            return {}
        keys = {f.name for f in fields(EvalResult)} - {"outcomes", "steps"}
        return {r["checkpoint"]: EvalResult(**{k: r[k] for k in keys}, outcomes=[], steps=[]) for r in rows}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def build(runs_dir: Path, ladder_dir: Path, runs: Sequence[RunRecipe] = RUNS,
          targets: Sequence[float] = PAPER_LADDER, log: Callable[[str], None] | None = print,
          card_prefix: str = "models/turtlebot/ladder") -> list[dict[str, Any]]:
    """Train every run into ``runs_dir/<run>``, evaluate its checkpoints, write the ladder's cards.

    A run whose folder already holds its final checkpoint is not trained again (its checkpoints are
    the same; `remake` checks that claim for any card). Every checkpoint's evaluation goes to
    ``runs_dir/<run>/evals.json``; the ladder folder gets ``agent-XX.pt`` and ``agent-XX.json`` only."""
    torch.set_num_threads(1)
    cands: list[Candidate] = []
    for recipe in runs:
        folder = runs_dir / recipe.name
        final = folder / f"ckpt-{recipe.last_step():09d}.pt"
        paths = sorted(folder.glob("ckpt-*.pt")) if final.exists() else train_run(recipe, folder, log=None)
        paths = [p for p in paths if steps_of(p) > 0 or recipe.bc_samples]   # not an untrained network
        known = _known_evals(folder / "evals.json", [p.name for p in paths]) if final.exists() else {}
        evals = []
        for p in paths:
            r = known.get(p.name) or evaluate_file(p)
            cands.append(Candidate(recipe.name, p, r))
            evals.append({"checkpoint": p.name, "steps": steps_of(p), **r.summary()})
        atomic_write_text(folder / "evals.json", json.dumps(evals, indent=1) + "\n")
        if log:
            log(f"{recipe.name}: {len(evals)} checkpoints, success "
                + " ".join(f"{round(100 * e['success_rate'])}" for e in evals))
    chosen = choose(cands, targets)
    by_name = {r.name: r for r in runs}
    make_dir(ladder_dir)
    cards = []
    for i, c in enumerate(chosen):
        name = f"agent-{i:02d}"
        held = evaluate_file(c.path, HELDOUT_EPISODES, HELDOUT_SEED)
        info = card(name, c, by_name[c.run], held, len(chosen), f"{card_prefix}/{name}.json")
        atomic_write_bytes(ladder_dir / f"{name}.pt", c.path.read_bytes())
        atomic_write_text(ladder_dir / f"{name}.json", json.dumps(info, indent=1) + "\n")
        cards.append(info)
        if log:
            log(f"{name}: {c.run} step {c.step}: success {c.result.success_rate:.2f}, "
                f"mean score {c.result.mean_chosen_score:.3f}, low share {c.result.low_score_share:.3f}")
    return cards


# --------------------------------------------------------------------------------------- remake
def read_card(path: Path) -> dict[str, Any]:
    """A card as a dict; unreadable or non-JSON text is a UsageError naming file:line:col."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the card ({exc.strerror or exc})",
                         help="give a card written next to an agent, e.g. models/turtlebot/ladder/agent-00.json") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}:{exc.lineno}:{exc.colno}: the card is not JSON: {exc.msg}",
                         help="a card is the JSON object `bpc train turtlebot --mixed-ladder` writes") from None
    if not isinstance(data, dict) or not isinstance(data.get("made"), dict):
        raise UsageError(f"{path}:1:1: the card has no `made` section, so it does not say how its agent was made",
                         help="only the cards of models/turtlebot/ladder/ (or of `--mixed-ladder`) can be "
                         "re-made; the one-run ladder is re-made by `bpc train turtlebot --ladder DIR`")
    return data


@dataclass(frozen=True)
class Remade:
    """What `remake` produced: the re-made weights, and whether they equal the agent beside the card."""

    weights: Path
    shipped: Path | None                 # the card's own .pt, when it exists
    identical: bool | None               # None: no .pt beside the card to compare with
    result: EvalResult                   # the re-made agent under the card's evaluation


def same_weights(a: Path, b: Path) -> bool:
    """Two state_dict files hold the same tensors exactly (names, shapes, every bit)."""
    sa, sb = (torch.load(p, map_location="cpu", weights_only=True) for p in (a, b))
    return bool(sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa))


def remake(card_path: Path, out: Path, log: Callable[[str], None] | None = print) -> Remade:
    """Train the card's run up to the card's step into ``out/<run>`` (a run it starts from into
    ``out/<that run>``), copy the checkpoint to ``out/<agent>.pt`` and compare it with the card's agent."""
    info = read_card(card_path)
    made = info["made"]
    recipe = recipe_of(made, f"{card_path}:1:1")
    try:
        step = int(made["step"])
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"{card_path}:1:1: the card's `made` has no integer `step`",
                         help="`step` is the training step of the checkpoint the card describes") from None
    if step not in recipe.checkpoint_steps():
        raise UsageError(f"{card_path}:1:1: the run has no checkpoint at step {step} "
                         f"(every {recipe.checkpoint_every} steps up to {recipe.last_step()})",
                         help="the card's step must be one of its run's checkpoint steps")
    if recipe.start is not None and recipe.start_step not in recipe.start.checkpoint_steps():
        raise UsageError(f"{card_path}:1:1: the run {recipe.start.name} it starts from has no checkpoint at "
                         f"step {recipe.start_step}", help="the start step must be one of that run's checkpoints")
    try:
        ev = dict(info.get("eval", {}))
        protocol = (int(ev.get("episodes", EVAL_EPISODES)), int(ev.get("seed", EVAL_SEED)),
                    int(ev.get("step_limit", EVAL_STEP_LIMIT)))
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{card_path}:1:1: the card's `eval` section is malformed ({exc})",
                         help="`eval` holds integer episodes, seed and step_limit") from None
    paths = train_run(recipe, out / recipe.name, stop_at=step, log=log)   # a start run: out/<its name>
    (match,) = [p for p in paths if steps_of(p) == step]
    weights = out / f"{card_path.stem}.pt"          # the card file's name, never text from inside it
    atomic_write_bytes(weights, match.read_bytes())
    shipped = card_path.with_suffix(".pt")
    result = evaluate_file(weights, *protocol)
    if not shipped.exists():
        return Remade(weights, None, None, result)
    return Remade(weights, shipped, same_weights(weights, shipped), result)


# ---------------------------------------------------------------------------------------- tables
def cards_table(ladder_dir: Path) -> str:
    """The ladder's cards as the Markdown table docs/turtlebot.md shows (tests keep the two equal)."""
    lines = ["| agent | run | step | success (95 % interval) | held-out | collisions | timeouts | "
             "mean chosen score | steps below 0.2 | fresh check |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for path in sorted(ladder_dir.glob("agent-*.json")):
        c = json.loads(path.read_text(encoding="utf-8"))
        iv, fc = c["success_interval"], c["fresh_check"]
        lines.append(f"| {c['name']} | {c['made']['run']} | {c['made']['step']} | "
                     f"{round(100 * c['success_rate'])} % ({round(100 * iv['low'])}-{round(100 * iv['high'])}) | "
                     f"{round(100 * c['heldout']['success_rate'])} % | {round(100 * c['collision_rate'])} % | "
                     f"{round(100 * c['timeout_rate'])} % | {c['mean_chosen_score']:.3f} | "
                     f"{100 * c['low_score_share']:.1f} % | {fc['solved_low']}-{fc['solved_high']} |")
    return "\n".join(lines) + "\n"


def runs_table(runs: Sequence[RunRecipe] = RUNS) -> str:
    """The run table (RUNS) as Markdown: name, settings changed from the case study's, and why."""
    lines = ["| run | seed | steps | checkpoint every | settings (changed from the defaults) | why |",
             "|---|---|---|---|---|---|"]
    for r in runs:
        bits = [f"{k} {v:g}" for k, v in r.ppo.items()] + [f"{k} {v:g}" for k, v in r.reward.items()]
        bits += [f"bc_samples {r.bc_samples}"] if r.bc_samples else []
        bits += [f"arena {r.arena}"] if r.arena != "standard" else []
        bits += [f"starts from {r.start.name} step {r.start_step}"] if r.start is not None else []
        lines.append(f"| {r.name} | {r.seed} | {r.last_step():,} | {r.checkpoint_every:,} | {', '.join(bits) or '-'} | "
                     f"{r.about} |")
    return "\n".join(lines) + "\n"
