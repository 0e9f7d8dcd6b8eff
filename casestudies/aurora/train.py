"""Training and evaluation of Aurora agents: our own PPO after a behaviour-cloning warm start.

* ``teacher_actions`` is the heuristic of docs/casestudies.md §A on the latest MI: a = -2 if latency ratio >
  1.2 or send ratio > 1.1 or latency inflation > 0.02, else +1.
* ``behaviour_clone`` fits the policy's mean to the teacher by DAgger on the fluid model: the first
  round follows the (noisy) teacher, later rounds the current student, every visited state labelled by
  the teacher, all rounds pooled.
* ``train`` runs PPO (gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, 8192 steps per batch, minibatch
  2048, 4 epochs, as the spec asks) on the packet simulator's training links (seeds ``TRAIN_LINK_SEEDS``..),
  fine-tuning the clone: actor Adam 3e-5 (the spec's 1e-3 wrecks the sharp cloned net in a few updates),
  critic Adam 1e-3, 20 critic-only batches before the actor moves, initial std exp(-1.2) = 0.30, an
  exact-KL stop at 0.01, and each link's ideal per-MI reward subtracted from its rewards
  (``link_reward_baseline``: a per-link constant, so the optimum is unchanged, but the critic no longer has
  to guess the unobserved bandwidth). The warm start and every 10th update are scored on
  packet-simulator validation links (seeds ``VALID_SEED``..) and the best is kept - possibly the warm
  start itself; the final evaluation uses different links. ``train_sim="fluid"`` trains on the fluid model
  instead (faster, but its validation returns drift down after ~1M steps).
* ``evaluate`` runs an agent on fixed links (link j = episode seeded ``seed + j``, by default the 50
  links 0..49) on the packet simulator and reports mean return, link utilisation (ACKed packets /
  (bandwidth x time)), latency ratio (mean RTT / (2 x delay)) and loss (lost / learned packets).

Run ``bpc train aurora --out DIR --ship models/aurora`` (the shipped model came from that with
``--steps 800000``, seed 0, under ``nice -n 19`` with one torch thread; ``--ppo FIELD=VALUE`` overrides a
``PPOConfig`` field, ``--train-sim fluid`` trains on the fluid model).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from ...compiler.safeio import atomic_open, atomic_write_bytes, atomic_write_text, make_dir
from ..ppo import clip_fraction, clipped_surrogate, descend, gae, normalized, value_loss
from .env import AuroraVecEnv, SimName
from .packet import (
    EPISODE_MIS,
    OBS_DIM,
    REWARD_LATENCY,
    REWARD_LOSS,
    REWARD_SCALE,
    REWARD_THROUGHPUT,
    LinkParams,
)
from .policy import PolicyNet, ValueNet, act_fn

# Link seeds: evaluation 0..49, validation for model selection, training and cloning far away.
EVAL_SEED = 0
EVAL_LINKS = 50
VALID_SEED = 500_000
VALID_LINKS = 64
VALID_LINKS_PACKET = 32
TRAIN_LINK_SEEDS = 1_000_000_000
BC_LINK_SEEDS = 2_000_000_000

# Teacher thresholds (on the latest MI's features).
TEACHER_LATENCY_RATIO = 1.2
TEACHER_SEND_RATIO = 1.1
TEACHER_INFLATION = 0.02
TEACHER_DOWN, TEACHER_UP = -2.0, 1.0

ActFn = Callable[[NDArray[np.float32]], NDArray[np.float64]]


# ------------------------------------------------------------------------------------------ teacher
def teacher_actions(obs: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """The warm-start heuristic on the latest MI (the last three numbers of each observation)."""
    last = np.asarray(obs, dtype=np.float64).reshape(-1, OBS_DIM)[:, -3:]
    down = (
        (last[:, 1] > TEACHER_LATENCY_RATIO)
        | (last[:, 2] > TEACHER_SEND_RATIO)
        | (last[:, 0] > TEACHER_INFLATION)
    )
    return np.where(down, TEACHER_DOWN, TEACHER_UP)


def constant_actions(obs: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    """The constant-rate baseline: action 0 keeps the start rate for the whole episode."""
    return np.zeros(len(np.asarray(obs).reshape(-1, OBS_DIM)))


# ---------------------------------------------------------------------------------------- evaluation
@dataclass
class EvalResult:
    """Per-link and mean statistics of one agent on a fixed set of links."""

    sim: str
    n_links: int
    seed: int
    episode_len: int
    mean_return: float
    utilisation: float
    latency_ratio: float
    loss: float
    returns: list[float]
    utilisations: list[float]
    latency_ratios: list[float]
    losses: list[float]

    def summary(self) -> dict[str, Any]:
        """The JSON-friendly part (no per-link lists), rounded."""
        d = asdict(self)
        for k in ("returns", "utilisations", "latency_ratios", "losses"):
            d.pop(k)
        for k in ("mean_return", "utilisation", "latency_ratio", "loss"):
            d[k] = round(d[k], 4)
        return d


def run_links(
    act: ActFn,
    n_links: int = EVAL_LINKS,
    seed: int = EVAL_SEED,
    sim: SimName = "packet",
    episode_len: int = EPISODE_MIS,
) -> EvalResult:
    """Run ``act`` (batch of observations -> actions) for one episode on each of the links."""
    env = AuroraVecEnv(n_links, sim=sim, episode_len=episode_len, auto_reset=False)
    obs, _ = env.reset(seed=seed)
    ret, acked, lost, dur, rtt = (np.zeros(n_links) for _ in range(5))
    for _ in range(episode_len):
        obs, rew, _, _, info = env.step(act(obs))
        mi = info["mi"]
        ret += rew
        acked += mi.acked
        lost += mi.lost
        dur += mi.duration
        rtt += mi.rtt_sum
    bw = env.bandwidth
    base = np.array([2.0 * lk.delay for lk in env.links])
    util = acked / (bw * dur)
    lat = np.where(acked > 0, rtt / np.maximum(acked, 1e-12) / base, 1.0)
    loss = np.where(acked + lost > 0, lost / np.maximum(acked + lost, 1e-12), 0.0)
    return EvalResult(
        sim=sim,
        n_links=n_links,
        seed=seed,
        episode_len=episode_len,
        mean_return=float(ret.mean()),
        utilisation=float(util.mean()),
        latency_ratio=float(lat.mean()),
        loss=float(loss.mean()),
        returns=ret.tolist(),
        utilisations=util.tolist(),
        latency_ratios=lat.tolist(),
        losses=loss.tolist(),
    )


def evaluate(
    model: nn.Module, n_links: int = EVAL_LINKS, seed: int = EVAL_SEED, sim: SimName = "packet"
) -> EvalResult:
    """A policy's mean action (the deployed behaviour) on fixed links."""
    was_training = model.training
    model.eval()
    try:
        return run_links(act_fn(model), n_links, seed, sim)
    finally:
        model.train(was_training)


# ----------------------------------------------------------------------------- behaviour cloning
def behaviour_clone(
    policy: PolicyNet,
    seed: int,
    rounds: int = 6,
    n_envs: int = 32,
    steps_per_round: int = EPISODE_MIS,
    noise: float = 0.5,
    epochs: int = 30,
    lr: float = 3e-3,
) -> dict[str, float]:
    """DAgger on the fluid model; returns the samples used and the final fit (MSE, sign agreement)."""
    rng = np.random.default_rng(seed + 10_000)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    xs: list[NDArray[np.float32]] = []
    ys: list[NDArray[np.float64]] = []
    student = act_fn(policy)
    for k in range(rounds):
        env = AuroraVecEnv(n_envs, sim="fluid", episode_len=steps_per_round, auto_reset=False)
        obs, _ = env.reset(seed=BC_LINK_SEEDS + seed * 100_000 + k * n_envs)
        for _ in range(steps_per_round):
            label = teacher_actions(obs)
            base = label if k == 0 else student(obs)
            xs.append(obs)
            ys.append(label)
            obs, *_ = env.step(base + noise * rng.standard_normal(n_envs))
        x = torch.as_tensor(np.concatenate(xs))
        y = torch.as_tensor(np.concatenate(ys), dtype=torch.float32)
        for _ in range(epochs):
            for mb in torch.randperm(len(x), generator=gen).split(1024):
                loss = (policy(x[mb]) - y[mb]).pow(2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
    with torch.no_grad():
        pred = policy(x)
        mse = float((pred - y).pow(2).mean())
        agree = float(((pred > -0.5) == (y > 0)).float().mean())
    return {"samples": float(len(x)), "mse": mse, "agreement": agree}


# ---------------------------------------------------------------------------------------------- PPO
@dataclass
class PPOConfig:
    """PPO hyper-parameters (n_envs x rollout_len = 8192 steps per batch, as docs/casestudies.md §A asks).

    The spec's Adam 1e-3 for both nets (``lr=1e-3, critic_lr=None``) wrecks the sharp cloned policy in
    its first updates; fine-tuning uses a small actor step, its own critic step, a long critic-only
    warm-up, a narrow exploration noise and a tight KL stop.
    """

    n_envs: int = 32
    rollout_len: int = 256
    epochs: int = 4
    minibatch: int = 2048
    lr: float = 3e-5  # the actor's (and log-std's) Adam step size
    critic_lr: float | None = 1e-3  # the critic's; None = ``lr``
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.01
    max_grad_norm: float = 0.5
    init_log_std: float = -1.2
    reward_scale: float = 0.1  # rewards x this for the critic's targets only; advantages are normalized
    # Subtract each link's ideal per-MI reward (full bandwidth, empty queue, only the random loss) from
    # every step's reward. Episodes have a fixed length, so this shifts each episode's return by a
    # constant of its link and leaves the optimal policy unchanged, but it takes out of the critic's
    # targets what the observation cannot show (the bandwidth scales the reward by up to 5x).
    link_baseline: bool = True
    value_warmup_batches: int = 20
    # Stop an update's epochs once the exact KL to the rollout policy passes this (None: never). Not one
    # of the spec's settings; it bounds how far an update drifts.
    target_kl: float | None = 0.01


def link_reward_baseline(links: Sequence[LinkParams]) -> NDArray[np.float64]:
    """Per-MI reward of an ideal sender on each link: throughput bw (1 - loss), RTT 2 delay, loss = random loss."""
    bw = np.array([lk.bandwidth for lk in links])
    delay = np.array([lk.delay for lk in links])
    p = np.array([lk.loss for lk in links])
    return REWARD_SCALE * (
        REWARD_THROUGHPUT * bw * (1.0 - p) - REWARD_LATENCY * 2.0 * delay - REWARD_LOSS * p
    )


def ppo_update(
    policy: PolicyNet,
    log_std: nn.Parameter,
    value: ValueNet,
    opt_pi: torch.optim.Optimizer | None,
    opt_v: torch.optim.Optimizer,
    batch: dict[str, torch.Tensor],
    cfg: PPOConfig,
    gen: torch.Generator,
) -> dict[str, float]:
    """One PPO update over a flat rollout (obs, act, logp, adv, ret); ``opt_pi=None`` trains the critic only."""
    n = len(batch["obs"])
    adv = normalized(batch["adv"])
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "clip_frac": 0.0, "approx_kl": 0.0}
    count = 0
    stop = False
    for _ in range(cfg.epochs):
        if stop:
            break
        for mb in torch.randperm(n, generator=gen).split(cfg.minibatch):
            obs = batch["obs"][mb]
            if opt_pi is not None:
                dist = torch.distributions.Normal(policy(obs), log_std.exp())
                logp = dist.log_prob(batch["act"][mb])
                pl, ratio = clipped_surrogate(logp, batch["logp"][mb], adv[mb], cfg.clip)
                ent = dist.entropy().mean()
                descend(opt_pi, pl - cfg.entropy_coef * ent, [*policy.parameters(), log_std], cfg.max_grad_norm)
                stats["policy_loss"] += pl.item()
                stats["entropy"] += ent.item()
                stats["clip_frac"] += clip_fraction(ratio, cfg.clip)
                with torch.no_grad():  # exact KL(old || new) of the two Gaussians, not a sample estimate
                    s_old, s_new = batch["std"], log_std.exp()
                    mu_old, mu_new = batch["mean"][mb], dist.loc
                    kl = float(
                        (
                            torch.log(s_new / s_old)
                            + (s_old**2 + (mu_old - mu_new) ** 2) / (2 * s_new**2)
                            - 0.5
                        ).mean()
                    )
                stats["approx_kl"] += kl
                stop = cfg.target_kl is not None and kl > cfg.target_kl
            vl = value_loss(value, obs, batch["ret"][mb])
            descend(opt_v, vl, value.parameters(), cfg.max_grad_norm)
            stats["value_loss"] += vl.item()
            count += 1
            if stop:
                break
    return {k: v / max(count, 1) for k, v in stats.items()}


def collect(
    env: AuroraVecEnv,
    obs: torch.Tensor,
    policy: PolicyNet,
    log_std: nn.Parameter,
    value: ValueNet,
    cfg: PPOConfig,
    episode_returns: list[float],
    running: NDArray[np.float64],
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """One rollout of ``rollout_len`` steps on every link; returns the flat batch and the next observation."""
    t_len, n = cfg.rollout_len, cfg.n_envs
    buf = {
        "obs": torch.zeros((t_len, n, OBS_DIM)),
        "act": torch.zeros((t_len, n)),
        "logp": torch.zeros((t_len, n)),
        "mean": torch.zeros((t_len, n)),
        "rew": torch.zeros((t_len, n)),
        "done": torch.zeros((t_len, n)),
        "val": torch.zeros((t_len, n)),
    }
    std = log_std.detach().exp()
    for t in range(t_len):
        base = link_reward_baseline(env.links) if cfg.link_baseline else 0.0  # before a reset replaces them
        with torch.no_grad():
            dist = torch.distributions.Normal(policy(obs), std)
            act = dist.sample()
            buf["mean"][t] = dist.loc
            buf["logp"][t] = dist.log_prob(act)
            buf["val"][t] = value(obs)
        nobs, rew, term, trunc, info = env.step(act.double().numpy())
        running += rew
        rew_t = torch.as_tensor((rew - base) * cfg.reward_scale, dtype=torch.float32)
        if trunc.any():  # time limit, not failure: bootstrap from the ended episode's last observation
            with torch.no_grad():
                fv = value(torch.as_tensor(info["final_obs"][trunc]))
            rew_t[torch.as_tensor(trunc)] += cfg.gamma * fv
            episode_returns.extend(running[trunc].tolist())
            running[trunc] = 0.0
        buf["obs"][t], buf["act"][t], buf["rew"][t] = obs, act, rew_t
        buf["done"][t] = torch.as_tensor(term | trunc, dtype=torch.float32)
        obs = torch.as_tensor(nobs)
    with torch.no_grad():
        last_v = value(obs)
    adv, ret = gae(buf["rew"], buf["val"], buf["done"], last_v, cfg.gamma, cfg.gae_lambda)
    batch = {
        "obs": buf["obs"].reshape(-1, OBS_DIM),
        "act": buf["act"].reshape(-1),
        "logp": buf["logp"].reshape(-1),
        "mean": buf["mean"].reshape(-1),
        "std": std,
        "adv": adv.reshape(-1),
        "ret": ret.reshape(-1),
    }
    return batch, obs


def train(
    out_dir: str | Path,
    total_steps: int = 1_500_000,
    seed: int = 0,
    *,
    ppo: PPOConfig | None = None,
    bc_rounds: int = 6,
    train_sim: SimName = "packet",
    count_noise: bool = True,
    select_every: int = 10,
    select_links: int = VALID_LINKS_PACKET,
    final_eval: bool = True,
    eval_links: int = EVAL_LINKS,
    log: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Warm start by cloning the teacher, run PPO, keep the best validated policy; write model and card.

    Training runs on ``train_sim`` (the fluid model gets packet-like integer counts unless
    ``count_noise=False``).
    Every update is scored on fluid validation links (logged); the warm start and every
    ``select_every``-th update are scored on ``select_links`` packet-simulator validation links, and the
    best of those is the model. Writes ``aurora.pt`` (the chosen policy's ``state_dict``),
    ``aurora-bc.pt`` (the warm start), ``aurora-last.pt`` (the final PPO policy), ``aurora.json`` (the
    card) and ``train_log.json`` (the curve) into ``out_dir`` and returns the card. ``bc_rounds=0``
    skips the warm start. Sets ``torch.set_num_threads(1)``: these nets are too small to gain from
    threads.
    """
    cfg = ppo or PPOConfig()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out = Path(out_dir)
    make_dir(out)
    t_start = time.perf_counter()
    policy, value = PolicyNet(), ValueNet()
    bc_stats = behaviour_clone(policy, seed, rounds=bc_rounds) if bc_rounds > 0 else None
    _save_weights(policy, out / "aurora-bc.pt")
    bc_seconds = time.perf_counter() - t_start

    def fluid_score() -> float:
        return evaluate(policy, VALID_LINKS, VALID_SEED, sim="fluid").mean_return

    def packet_score() -> float:
        return evaluate(policy, select_links, VALID_SEED, sim="packet").mean_return

    bc_fluid = fluid_score()
    best_score = bc_packet = packet_score()
    best_state = {k: v.clone() for k, v in policy.state_dict().items()}
    best_steps = 0
    if log:
        log(
            f"warm start {bc_stats}: validation fluid {bc_fluid:.1f} packet {bc_packet:.1f} ({bc_seconds:.0f}s)"
        )

    log_std = nn.Parameter(torch.full((), cfg.init_log_std))
    opt_pi = torch.optim.Adam([*policy.parameters(), log_std], lr=cfg.lr)
    opt_v = torch.optim.Adam(value.parameters(), lr=cfg.critic_lr or cfg.lr)
    gen = torch.Generator().manual_seed(seed)
    env = AuroraVecEnv(cfg.n_envs, sim=train_sim, auto_reset=True, count_noise=count_noise)
    obs = torch.as_tensor(env.reset(seed=TRAIN_LINK_SEEDS + seed * 100_000)[0])
    returns: list[float] = []
    running = np.zeros(cfg.n_envs)
    curve: list[dict[str, Any]] = []
    steps = updates = 0
    for _ in range(cfg.value_warmup_batches):  # critic only; these steps count as training steps
        batch, obs = collect(env, obs, policy, log_std, value, cfg, returns, running)
        ppo_update(policy, log_std, value, None, opt_v, batch, cfg, gen)
        steps += cfg.n_envs * cfg.rollout_len
    while steps < total_steps:
        batch, obs = collect(env, obs, policy, log_std, value, cfg, returns, running)
        stats = ppo_update(policy, log_std, value, opt_pi, opt_v, batch, cfg, gen)
        steps += cfg.n_envs * cfg.rollout_len
        updates += 1
        row: dict[str, Any] = {
            "steps": steps,
            "seconds": round(time.perf_counter() - t_start, 1),
            "train_return": round(float(np.mean(returns[-64:])), 2) if returns else None,
            "valid_fluid": round(fluid_score(), 2),
            "std": round(float(log_std.detach().exp()), 4),
            **{k: round(v, 5) for k, v in stats.items()},
        }
        if updates % select_every == 0 or steps >= total_steps:
            row["valid_packet"] = score = round(packet_score(), 2)
            if score > best_score:
                best_score, best_steps = score, steps
                best_state = {k: v.clone() for k, v in policy.state_dict().items()}
        curve.append(row)
        if log:
            log(
                f"steps {steps:>8d} {row['seconds']:>6.1f}s train {row['train_return']} "
                f"fluid {row['valid_fluid']:.1f} packet {row.get('valid_packet', '-')} "
                f"(best {best_score:.1f} @ {best_steps}) std {row['std']:.3f} kl {row['approx_kl']:.4f}"
            )
    train_seconds = time.perf_counter() - t_start
    _save_weights(policy, out / "aurora-last.pt")
    policy.load_state_dict(best_state)
    _save_weights(policy, out / "aurora.pt")
    sim_label = train_sim + (" with integer counts" if count_noise and train_sim == "fluid" else "")
    card: dict[str, Any] = {
        "name": "aurora",
        "file": "aurora.pt: state_dict of PolicyNet (net.0, net.2, net.4); torch.load(weights_only=True)",
        "architecture": "30-32-16-1 tanh, linear mean output (Gaussian in training, mean at run time)",
        "observation": "10 MIs x (latency inflation, latency ratio, send ratio), oldest first, pad [0, 1, 1]",
        "action": "delta = 0.025 a; rate x (1 + delta) if delta >= 0 else rate / (1 - delta)",
        "seed": seed,
        "steps_total": steps,
        "steps_chosen": best_steps,
        "training_simulator": sim_label,
        "train_seconds": round(train_seconds, 1),
        "warm_start": {"method": "DAgger behaviour cloning of the heuristic teacher", **(bc_stats or {})},
        "ppo": asdict(cfg),
        "selection": {
            "simulator": "packet",
            "links": select_links,
            "seed": VALID_SEED,
            "every_updates": select_every,
            "bc_return": round(bc_packet, 2),
            "chosen_return": round(best_score, 2),
        },
        "link_seeds": {
            "train": TRAIN_LINK_SEEDS + seed * 100_000,
            "bc": BC_LINK_SEEDS + seed * 100_000,
            "validation": VALID_SEED,
            "evaluation": EVAL_SEED,
        },
    }
    ppo_scores = [r["valid_packet"] for r in curve if "valid_packet" in r]
    card["selection"]["best_ppo_return"] = max(ppo_scores) if ppo_scores else None
    if best_steps == 0:
        card["note"] = (
            "PPO did not beat the warm start on the packet validation links, so this model IS the "
            "behaviour-cloned warm start (steps_chosen 0)."
        )
    if final_eval:
        card["evaluation"] = compare(out / "aurora.pt", out / "aurora-bc.pt", n_links=eval_links)
    atomic_write_text(out / "aurora.json", json.dumps(card, indent=1) + "\n")
    atomic_write_text(out / "train_log.json", json.dumps({"card": card, "curve": curve}, indent=1) + "\n")
    return card


def _save_weights(policy: torch.nn.Module, path: Path) -> None:
    """A checkpoint replaced atomically: a full disk keeps the previous weights whole (an OutputError)."""
    with atomic_open(path, "wb") as fh:
        torch.save(policy.state_dict(), fh)


def compare(
    model_path: str | Path,
    bc_path: str | Path | None = None,
    n_links: int = EVAL_LINKS,
    seed: int = EVAL_SEED,
) -> dict[str, Any]:
    """The card's evaluation: model, warm start, teacher and constant rate on the same links, both sims."""
    from .policy import load_policy

    agents: dict[str, ActFn] = {"model": act_fn(load_policy(model_path))}
    if bc_path is not None:
        agents["bc_warm_start"] = act_fn(load_policy(bc_path))
    agents["teacher"] = teacher_actions
    agents["constant_rate"] = constant_actions
    result: dict[str, Any] = {"links": n_links, "seed": seed, "episode_mis": EPISODE_MIS}
    sims: tuple[SimName, ...] = ("packet", "fluid")
    for sim in sims:
        result[sim] = {name: run_links(fn, n_links, seed, sim).summary() for name, fn in agents.items()}
        for v in result[sim].values():
            for k in ("sim", "n_links", "seed", "episode_len"):
                v.pop(k)
    return result


def ppo_config(overrides: Mapping[str, str]) -> PPOConfig | None:
    """A PPOConfig with some fields given as JSON text (`bpc train aurora --ppo FIELD=VALUE`); None
    when there are none (the default configuration).  A field it does not have is a ValueError."""
    if not overrides:
        return None
    cfg = PPOConfig()
    for name, text in overrides.items():
        if name not in PPOConfig.__dataclass_fields__:
            raise ValueError(f"no PPOConfig field {name!r}")
        try:
            setattr(cfg, name, json.loads(text))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{name}: {text!r} is not JSON ({exc})") from None
    return cfg


def ship(out: str | Path, dest: str | Path) -> None:
    """Copy a run's ``aurora.pt`` and ``aurora.json`` into ``dest`` (e.g. models/aurora), and export
    ``aurora-rate.pt`` there, the TorchScript model rules/aurora/*.bp bind (:mod:`.rate_model`); each
    file is written atomically."""
    from .rate_model import export

    folder = make_dir(dest)
    for name in ("aurora.pt", "aurora.json"):
        atomic_write_bytes(folder / name, (Path(out) / name).read_bytes())
    export(folder / "aurora.pt", folder / "aurora-rate.pt")
