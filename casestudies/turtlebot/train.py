"""Training and evaluation of Turtlebot agents: our own PPO with an optional behaviour-cloning warm start.

* ``evaluate`` runs a fixed set of episodes (episode j = world seeded ``seed + j``), all in one batch, one
  forward pass per step. Actions are *sampled* from the policy's probabilities, as the paper's agent
  does, with uniforms drawn from each episode's own generator right after its spawn, so the result does
  not depend on the batch size.
* ``train`` runs PPO (clipped ratio 0.2, GAE, entropy bonus) on a ``TurtlebotVecEnv`` with auto-reset and
  writes policy ``state_dict`` checkpoints along the way.
* ``build_ladder`` evaluates the checkpoints of one run on fixed seeds and keeps a graded set of agents
  (``agent-XX.pt`` + ``agent-XX.json``), the paper's "agents of varying quality".

Run ``bpc train turtlebot --out DIR --ladder models/turtlebot`` for a run plus a ladder (the one-run
ladder came from exactly that: seed 0, 500k steps, a checkpoint per PPO update). The mixed ladder of
``models/turtlebot/ladder``, drawn from several runs, is built by :mod:`.ladder`.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from ...compiler.safeio import atomic_open, atomic_write_bytes, atomic_write_text, make_dir
from ..ppo import clip_fraction, clipped_surrogate, descend, gae, normalized, value_loss
from .env import TurtlebotVecEnv
from .policy import PolicyNet, ValueNet, load_policy
from .world import COLLISION, EVAL_STEP_LIMIT, FORWARD, GOAL, LEFT, RIGHT, TIMEOUT, World, WorldConfig

# Success rates of the paper's 20 graded agents (docs/casestudies.md §B), used as ladder targets.
PAPER_LADDER = (4, 6, 11, 16, 23, 30, 45, 48, 62, 63, 70, 75, 76, 78, 79, 82, 84, 88, 91, 96)

# Training worlds draw their episodes from seeds far from the evaluation seeds (0.., held-out 100000..).
TRAIN_WORLD_SEEDS = 1_000_000_000
BC_WORLD_SEEDS = 2_000_000_000

ProbFn = Callable[[NDArray[np.float32]], NDArray[np.float64]]

# ConservativeAction's threshold (rules/turtlebot/conservative_modifier.bp): an evaluation counts the steps
# whose sampled action scores below it, the steps where that rule would act.
LOW_SCORE = 0.2


# ---------------------------------------------------------------------------------------- evaluation
@dataclass
class EvalResult:
    """Statistics of a fixed batch of episodes (the paper's solved / collisions / timeouts / steps)."""

    n_episodes: int
    seed: int
    step_limit: int
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_steps_to_solve: float | None
    mean_chosen_score: float      # the sampled action's probability, averaged over every step taken
    low_score_share: float        # share of steps whose sampled action's probability is < LOW_SCORE
    outcomes: list[int]
    steps: list[int]

    def summary(self) -> dict[str, Any]:
        """The JSON-friendly part (no per-episode lists)."""
        d = asdict(self)
        d.pop("outcomes")
        d.pop("steps")
        return d


def sample_actions(probs: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.int64]:
    """Inverse-CDF sampling: row i picks the first action whose cumulative probability exceeds u[i]."""
    cdf = np.cumsum(probs, axis=1)
    return np.minimum((u[:, None] >= cdf[:, :-1]).sum(axis=1), probs.shape[1] - 1).astype(np.int64)


def torch_prob_fn(model: nn.Module) -> ProbFn:
    """Wrap a torch policy (obs -> probabilities) as a numpy function, without gradients."""

    def fn(obs: NDArray[np.float32]) -> NDArray[np.float64]:
        with torch.no_grad():
            p = model(torch.as_tensor(obs, dtype=torch.float32))
        return p.double().numpy()

    return fn


def run_episodes(
    prob_fn: ProbFn,
    n_episodes: int = 100,
    seed: int = 0,
    step_limit: int = EVAL_STEP_LIMIT,
    batch: int | None = None,
    greedy: bool = False,
    config: WorldConfig | None = None,
) -> EvalResult:
    """Run episodes ``seed .. seed + n_episodes - 1`` in chunks of ``batch`` (default: all at once)."""
    batch = n_episodes if batch is None else max(1, batch)
    outcomes: list[int] = []
    steps: list[int] = []
    score_sum, low, taken = 0.0, 0, 0
    for start in range(0, n_episodes, batch):
        n = min(batch, n_episodes - start)
        world = World(n, step_limit=step_limit, auto_reset=False, config=config)
        obs = world.reset(seed=seed + start)
        uniforms = np.stack([rng.random(step_limit) for rng in world.rngs])
        t = 0
        while not world.done.all():
            probs = prob_fn(obs.astype(np.float32))
            if greedy:
                actions = probs.argmax(axis=1).astype(np.int64)
            else:
                actions = sample_actions(probs, uniforms[:, t])
            chosen = probs[np.arange(n), actions][~world.done]
            score_sum += float(chosen.sum())
            low += int((chosen < LOW_SCORE).sum())
            taken += len(chosen)
            obs = world.step(actions).obs
            t += 1
        outcomes.extend(int(o) for o in world.outcome)
        steps.extend(int(s) for s in world.steps)
    out = np.array(outcomes)
    st = np.array(steps)
    solved = out == GOAL
    return EvalResult(
        n_episodes=n_episodes,
        seed=seed,
        step_limit=step_limit,
        success_rate=float(solved.mean()),
        collision_rate=float((out == COLLISION).mean()),
        timeout_rate=float((out == TIMEOUT).mean()),
        mean_steps_to_solve=float(st[solved].mean()) if solved.any() else None,
        mean_chosen_score=score_sum / max(taken, 1),
        low_score_share=low / max(taken, 1),
        outcomes=outcomes,
        steps=steps,
    )


def evaluate(
    model: nn.Module,
    n_episodes: int = 100,
    seed: int = 0,
    step_limit: int = EVAL_STEP_LIMIT,
    batch: int | None = None,
    greedy: bool = False,
) -> EvalResult:
    """Success / collision / timeout rates and mean steps to solve of a policy on fixed seeds."""
    was_training = model.training
    model.eval()
    try:
        return run_episodes(torch_prob_fn(model), n_episodes, seed, step_limit, batch, greedy)
    finally:
        model.train(was_training)


# ------------------------------------------------------------------------------------------ teacher
def teacher_actions(obs: NDArray[np.floating[Any]]) -> NDArray[np.int64]:
    """A memoryless heuristic for the warm start: steer to the target, slide along walls that block it.

    Blocked ahead -> turn to the more open side; target off to a side whose ray is clear -> turn to it;
    otherwise go forward (which follows a wall when the target lies behind it).
    """
    lidar = np.asarray(obs[:, :7], dtype=np.float64)
    alpha = (0.5 - np.asarray(obs[:, 7], dtype=np.float64)) * 360.0  # + = target on the left
    front = lidar[:, 2:5].min(axis=1)
    toward = np.clip(np.rint(3 - alpha / 30.0), 0, 6).astype(np.int64)
    ray_to_target = lidar[np.arange(len(lidar)), toward]
    more_left = lidar[:, :3].sum(axis=1) >= lidar[:, 4:].sum(axis=1)
    turn_to_target = np.where(alpha > 0, LEFT, RIGHT)
    act = np.full(len(lidar), FORWARD, dtype=np.int64)
    wants_turn = (np.abs(alpha) > 20.0) & (ray_to_target > 0.5)
    act[wants_turn] = turn_to_target[wants_turn]
    blocked = front < 0.3
    act[blocked] = np.where(more_left[blocked], LEFT, RIGHT)
    return act


def teacher_prob_fn(eps: float = 0.1) -> ProbFn:
    """The teacher as a stochastic policy: its action with 1 - eps (+ eps/3), others eps/3 each."""

    def fn(obs: NDArray[np.float32]) -> NDArray[np.float64]:
        probs = np.full((len(obs), 3), eps / 3.0)
        probs[np.arange(len(obs)), teacher_actions(obs)] += 1.0 - eps
        return probs

    return fn


def behaviour_clone(
    policy: PolicyNet,
    n_samples: int,
    seed: int,
    eps: float = 0.2,
    epochs: int = 10,
    lr: float = 3e-3,
    n_envs: int = 64,
    world: WorldConfig | None = None,
) -> float:
    """Fit the policy to teacher labels on states visited by an eps-noisy teacher; returns the accuracy."""
    rng = np.random.default_rng(seed + 10_000)
    env = TurtlebotVecEnv(n_envs, auto_reset=True, config=world)
    obs, _ = env.reset(seed=BC_WORLD_SEEDS + seed * 10_000)
    xs, ys = [], []
    for _ in range(math.ceil(n_samples / n_envs)):
        label = teacher_actions(obs)
        act = np.where(rng.random(n_envs) < eps, rng.integers(0, 3, n_envs), label)
        xs.append(obs)
        ys.append(label)
        obs, *_ = env.step(act)
    x = torch.as_tensor(np.concatenate(xs))
    y = torch.as_tensor(np.concatenate(ys))
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        for mb in perm.split(512):
            loss = nn.functional.cross_entropy(policy.logits(x[mb]), y[mb])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return float((policy.logits(x).argmax(1) == y).float().mean())


# ---------------------------------------------------------------------------------------------- PPO
@dataclass
class PPOConfig:
    """PPO hyper-parameters; the defaults learn this task in a few million steps."""

    n_envs: int = 32
    rollout_len: int = 256
    epochs: int = 4
    minibatch: int = 2048
    lr: float = 3e-4
    value_lr: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.01
    max_grad_norm: float = 0.5


def ppo_update(
    policy: PolicyNet,
    value: ValueNet,
    opt_pi: torch.optim.Optimizer,
    opt_v: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    cfg: PPOConfig,
    gen: torch.Generator,
) -> dict[str, float]:
    """One PPO update over a flattened rollout (obs, act, logp, adv, ret); returns mean losses."""
    n = len(batch["obs"])
    adv = normalized(batch["adv"])
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "clip_frac": 0.0}
    count = 0
    for _ in range(cfg.epochs):
        for mb in torch.randperm(n, generator=gen).split(cfg.minibatch):
            logits = policy.logits(batch["obs"][mb])
            logp_all = torch.log_softmax(logits, dim=-1)
            logp = logp_all.gather(1, batch["act"][mb, None]).squeeze(1)
            pl, ratio = clipped_surrogate(logp, batch["logp"][mb], adv[mb], cfg.clip)
            ent = -(logp_all.exp() * logp_all).sum(1).mean()
            descend(opt_pi, pl - cfg.entropy_coef * ent, policy.parameters(), cfg.max_grad_norm)
            vl = value_loss(value, batch["obs"][mb], batch["ret"][mb])
            descend(opt_v, vl, value.parameters(), cfg.max_grad_norm)
            stats["policy_loss"] += pl.item()
            stats["value_loss"] += vl.item()
            stats["entropy"] += ent.item()
            stats["clip_frac"] += clip_fraction(ratio, cfg.clip)
            count += 1
    return {k: v / max(count, 1) for k, v in stats.items()}


def _ckpt_path(out: Path, steps: int) -> Path:
    return out / f"ckpt-{steps:09d}.pt"


def train(
    out_dir: str | Path,
    total_steps: int = 500_000,
    seed: int = 0,
    checkpoint_every: int = 8192,
    *,
    ppo: PPOConfig | None = None,
    bc_samples: int = 0,
    bc_epochs: int = 10,
    world: WorldConfig | None = None,
    init: Path | None = None,
    log: Callable[[str], None] | None = print,
) -> list[Path]:
    """Train with PPO (after an optional warm start of ``bc_samples`` teacher labels); return checkpoints.

    Checkpoints ``ckpt-<steps>.pt`` hold ``policy.state_dict()``; the first is the policy before any
    PPO step (after the warm start, if any), the last the final one. ``train_log.json`` records the
    curve: steps, rolling success / collision rate of the last 200 training episodes (limit 300), and
    the PPO losses. ``world`` is the training arena and reward (default: the case study's; agents are
    always evaluated in the case study's); ``init`` a policy file to start from instead of a fresh
    network (the critic starts fresh). Sets ``torch.set_num_threads(1)``: these nets are too small to
    gain from threads.
    """
    cfg = ppo or PPOConfig()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out = Path(out_dir)
    make_dir(out)
    policy, value = PolicyNet(), ValueNet()
    if init is not None:
        policy = load_policy(init).train()
    bc_acc = behaviour_clone(policy, bc_samples, seed, epochs=bc_epochs, world=world) if bc_samples > 0 else None
    opt_pi = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    opt_v = torch.optim.Adam(value.parameters(), lr=cfg.value_lr)
    gen = torch.Generator().manual_seed(seed)
    env = TurtlebotVecEnv(cfg.n_envs, auto_reset=True, config=world)
    obs_np, _ = env.reset(seed=TRAIN_WORLD_SEEDS + seed * 10_000)
    obs = torch.as_tensor(obs_np)
    n, t_len = cfg.n_envs, cfg.rollout_len
    recent: deque[int] = deque(maxlen=200)
    curve: list[dict[str, Any]] = []
    paths: list[Path] = []

    def save(steps: int) -> None:
        p = _ckpt_path(out, steps)
        with atomic_open(p, "wb") as fh:          # a full disk keeps the previous checkpoint whole
            torch.save(policy.state_dict(), fh)
        paths.append(p)

    save(0)
    steps, next_ckpt, t0 = 0, checkpoint_every, time.perf_counter()
    while steps < total_steps:
        buf_obs = torch.zeros((t_len, n, obs.shape[1]))
        buf_act = torch.zeros((t_len, n), dtype=torch.long)
        buf_logp = torch.zeros((t_len, n))
        buf_rew = torch.zeros((t_len, n))
        buf_done = torch.zeros((t_len, n))
        buf_val = torch.zeros((t_len, n))
        for t in range(t_len):
            with torch.no_grad():
                logits = policy.logits(obs)
                dist = torch.distributions.Categorical(logits=logits)
                act = dist.sample()
                buf_logp[t] = dist.log_prob(act)
                buf_val[t] = value(obs)
            nobs, rew, term, trunc, info = env.step(act.numpy())
            rew_t = torch.as_tensor(rew, dtype=torch.float32)
            if trunc.any():  # bootstrap timeouts from the last observation of the ended episode
                with torch.no_grad():
                    fv = value(torch.as_tensor(info["final_obs"][trunc]))
                rew_t[torch.as_tensor(trunc)] += cfg.gamma * fv
            buf_obs[t], buf_act[t], buf_rew[t] = obs, act, rew_t
            buf_done[t] = torch.as_tensor(term | trunc, dtype=torch.float32)
            recent.extend(int(o) for o in info["outcome"][info["ended"]])
            obs = torch.as_tensor(nobs)
        with torch.no_grad():
            last_v = value(obs)
        adv, ret = gae(buf_rew, buf_val, buf_done, last_v, cfg.gamma, cfg.gae_lambda)
        batch = {
            "obs": buf_obs.reshape(-1, obs.shape[1]),
            "act": buf_act.reshape(-1),
            "logp": buf_logp.reshape(-1),
            "adv": adv.reshape(-1),
            "ret": ret.reshape(-1),
        }
        stats = ppo_update(policy, value, opt_pi, opt_v, batch, cfg, gen)
        steps += t_len * n
        outc = np.array(recent) if recent else np.zeros(0)
        row = {
            "steps": steps,
            "seconds": round(time.perf_counter() - t0, 1),
            "train_success": float((outc == GOAL).mean()) if len(outc) else 0.0,
            "train_collision": float((outc == COLLISION).mean()) if len(outc) else 0.0,
            **{k: round(v, 5) for k, v in stats.items()},
        }
        curve.append(row)
        if steps >= next_ckpt or steps >= total_steps:
            save(steps)
            while next_ckpt <= steps:
                next_ckpt += checkpoint_every
            if log:
                log(
                    f"steps {steps:>9d}  {row['seconds']:>7.1f}s  success {row['train_success']:.2f}  "
                    f"collision {row['train_collision']:.2f}  entropy {row['entropy']:.3f}"
                )
    atomic_write_text(
        out / "train_log.json",
        json.dumps(
            {
                "seed": seed,
                "ppo": asdict(cfg),
                "bc_samples": bc_samples,
                "bc_accuracy": bc_acc,
                "curve": curve,
            },
            indent=1,
        )
    )
    return paths


# ------------------------------------------------------------------------------------------- ladder
def steps_of(path: Path) -> int:
    """Training steps encoded in a checkpoint name ``ckpt-<steps>.pt``."""
    return int(path.stem.split("-")[-1])


def select_ladder(rates: Sequence[float], targets: Sequence[float]) -> list[int]:
    """Indices of distinct checkpoints whose success rates are nearest to each target rate (in %)."""
    chosen: list[int] = []
    for target in sorted(targets):
        free = [i for i in range(len(rates)) if i not in chosen]
        if not free:
            break
        chosen.append(min(free, key=lambda i: (abs(100 * rates[i] - target), i)))
    return sorted(set(chosen), key=lambda i: (rates[i], i))


def build_ladder(
    checkpoints: Sequence[str | Path],
    out_dir: str | Path,
    train_seed: int,
    targets: Sequence[float] = PAPER_LADDER,
    n_episodes: int = 100,
    eval_seed: int = 0,
    step_limit: int = EVAL_STEP_LIMIT,
    heldout_seed: int = 100_000,
    heldout_episodes: int = 200,
    log: Callable[[str], None] | None = print,
) -> list[dict[str, Any]]:
    """Evaluate every checkpoint on fixed seeds, keep the ones nearest the target rates, write cards.

    Agents are numbered by increasing evaluated success rate: ``agent-00`` is the weakest. Because the
    choice is made on the same seeds as ``success_rate``, each card also reports rates on held-out
    episodes (``heldout``), an unbiased estimate of the agent's quality.
    """
    torch.set_num_threads(1)

    def heldout_summary(p: Path) -> dict[str, Any]:
        r = evaluate(load_policy(p), n_episodes=heldout_episodes, seed=heldout_seed, step_limit=step_limit)
        return {
            k: r.summary()[k]
            for k in ("success_rate", "collision_rate", "timeout_rate", "mean_steps_to_solve")
        }

    paths = [Path(p) for p in checkpoints]
    results = []
    for p in paths:
        r = evaluate(load_policy(p), n_episodes=n_episodes, seed=eval_seed, step_limit=step_limit)
        results.append(r)
        if log:
            log(f"{p.name}: success {r.success_rate:.2f} collision {r.collision_rate:.2f}")
    rates = [r.success_rate for r in results]
    out = Path(out_dir)
    make_dir(out)
    cards = []
    for k, i in enumerate(select_ladder(rates, targets)):
        r = results[i]
        card = {
            "name": f"agent-{k:02d}",
            "seed": train_seed,
            "steps_trained": steps_of(paths[i]),
            "success_rate": r.success_rate,
            "collision_rate": r.collision_rate,
            "timeout_rate": r.timeout_rate,
            "mean_steps_to_solve": r.mean_steps_to_solve,
            "eval": {
                "episodes": n_episodes,
                "seed": eval_seed,
                "step_limit": step_limit,
                "sampling": "stochastic",
            },
            "heldout": {"episodes": heldout_episodes, "seed": heldout_seed, **heldout_summary(paths[i])},
            "architecture": "9-32-32-3 ReLU softmax",
            "actions": ["Forward", "Left", "Right"],
        }
        atomic_write_bytes(out / f"agent-{k:02d}.pt", paths[i].read_bytes())
        atomic_write_text(out / f"agent-{k:02d}.json", json.dumps(card, indent=1) + "\n")
        cards.append(card)
    all_evals = [
        {"checkpoint": p.name, "steps": steps_of(p), **r.summary()}
        for p, r in zip(paths, results, strict=True)
    ]
    # The evaluation of every checkpoint goes next to the checkpoints, so the ladder folder holds cards only.
    atomic_write_text(paths[0].parent / "ladder_evals.json", json.dumps(all_evals, indent=1) + "\n")
    return cards
