"""The PPO pieces both case studies share: advantages, the clipped surrogate, one optimizer step, and
the safe loading of their agent files.

The policies differ (Turtlebot: a softmax over three actions; Aurora: a Gaussian around a mean
rate change), so each trainer keeps its own update loop and calls these for the common arithmetic.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TypeVar

import torch
from torch import nn


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation over (T, N) tensors; ``dones[t]`` = episode ended at step t.

    Returns (advantages, returns = advantages + values)."""
    adv = torch.zeros_like(rewards)
    running = torch.zeros_like(last_value)
    next_value = last_value
    for t in reversed(range(rewards.shape[0])):
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        running = delta + gamma * lam * not_done * running
        adv[t] = running
        next_value = values[t]
    return adv, adv + values


def normalized(adv: torch.Tensor) -> torch.Tensor:
    """Advantages with mean 0 and standard deviation 1 over the batch."""
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def clipped_surrogate(logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's clipped policy loss (to minimize) and the probability ratios it used."""
    ratio = torch.exp(logp - old_logp)
    loss = -torch.min(ratio * adv, torch.clamp(ratio, 1 - clip, 1 + clip) * adv).mean()
    return loss, ratio


def clip_fraction(ratio: torch.Tensor, clip: float) -> float:
    return float(((ratio - 1).abs() > clip).float().mean())


def descend(opt: torch.optim.Optimizer, loss: torch.Tensor, params: Iterable[nn.Parameter], max_norm: float) -> None:
    """One optimizer step on ``loss`` with the gradient norm clipped to ``max_norm``."""
    opt.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(list(params), max_norm)
    opt.step()


def value_loss(value: nn.Module, obs: torch.Tensor, ret: torch.Tensor) -> torch.Tensor:
    return 0.5 * (value(obs) - ret).pow(2).mean()


M = TypeVar("M", bound=nn.Module)


def load_weights(model: M, path: str | Path) -> M:
    """Fill ``model`` from a ``torch.save(model.state_dict(), path)`` file, safely (weights only, no
    pickled code), on the CPU, in eval mode; both case studies' agent files are read this way."""
    model.load_state_dict(torch.load(path, weights_only=True, map_location="cpu"))
    model.eval()
    return model

