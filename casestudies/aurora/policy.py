"""The Aurora agent: policy 30 -> 32 -> 16 -> 1 (tanh hidden layers, linear output) plus a critic.

The policy's output is the *mean* action, what runs at deployment and what rules see; in training the
action is Gaussian around it with a state-independent standard deviation that lives in the trainer, not
in the agent file. Agent files hold only the policy's ``state_dict`` (keys ``net.0``, ``net.2``,
``net.4``) and load with ``torch.load(path, weights_only=True)``. Inputs are the raw features, as in
PCC-RL (no normalization layer), so the file is a plain MLP any adapter can rebuild.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from bpc.casestudies.ppo import load_weights

from .packet import OBS_DIM

HIDDEN = (32, 16)


def _mlp() -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(OBS_DIM, HIDDEN[0]),
        nn.Tanh(),
        nn.Linear(HIDDEN[0], HIDDEN[1]),
        nn.Tanh(),
        nn.Linear(HIDDEN[1], 1),
    )


class PolicyNet(nn.Module):
    """Actor: observation (B, 30) -> mean action (B,)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = _mlp()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(obs).squeeze(-1)
        return out


class ValueNet(nn.Module):
    """Critic used only in training, the same shape as the actor: observation (B, 30) -> value (B,)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = _mlp()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(obs).squeeze(-1)
        return out


def load_policy(path: str | Path) -> PolicyNet:
    """Load an agent file written by ``torch.save(policy.state_dict(), path)``; eval mode."""
    return load_weights(PolicyNet(), path)


def act_fn(model: nn.Module) -> Callable[[NDArray[np.floating]], NDArray[np.float64]]:
    """Wrap a policy as ``obs (30,) or (B, 30) -> mean action(s)`` in numpy, without gradients."""

    def fn(obs: NDArray[np.floating]) -> NDArray[np.float64]:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            out = model(x.reshape(-1, OBS_DIM))
        return out.double().numpy().reshape(np.shape(obs)[:-1])

    return fn
