"""The Turtlebot agent: policy 9 -> 32 -> 32 -> 3 (ReLU, softmax) as in the case study, plus a critic.

The policy's ``forward`` returns action *probabilities* (the paper's DNN output P_at that rules
inspect); PPO works on ``logits``. Checkpoints hold only the policy's ``state_dict`` (keys ``net.0``,
``net.2``, ``net.4``), so an agent file is small and loads with ``torch.load(path, weights_only=True)``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from bpc.casestudies.ppo import load_weights

from .world import OBS_DIM

N_ACTIONS = 3
HIDDEN = 32


class PolicyNet(nn.Module):
    """Actor: observation (B, 9) -> probabilities over (Forward, Left, Right)."""

    def __init__(self, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(OBS_DIM, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, N_ACTIONS),
        )

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Unnormalized scores; what PPO's ratio and entropy are computed from."""
        out: torch.Tensor = self.net(obs)
        return out

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Softmax probabilities, the DNN output the rules see."""
        return torch.softmax(self.logits(obs), dim=-1)


class ValueNet(nn.Module):
    """Critic used only in training: observation (B, 9) -> state value (B,)."""

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(OBS_DIM, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 1),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(obs).squeeze(-1)
        return out


def load_policy(path: str | Path) -> PolicyNet:
    """Load an agent file written by ``torch.save(policy.state_dict(), path)``; eval mode."""
    return load_weights(PolicyNet(), path)
