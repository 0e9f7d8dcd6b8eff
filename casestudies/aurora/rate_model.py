"""The Aurora agent as the DNN of `rules/aurora/*.bp`: (10-MI history, current rate) -> next rate.

Rules reason about sending rates, not about Aurora's raw action, so the shipped TorchScript model
folds PCC-RL's rate update into the network: ``rate' = clip(rate·(1+δ) or rate/(1−δ))`` with
``δ = 0.025·policy(history)``.  The policy runs in float32 on the float32-rounded history (as the raw
agent does, :func:`policy.act_fn`) and the update in float64 on the double-precision rate, so the model
is exactly the raw agent plus the simulator's own update (:func:`packet.apply_action`), bit for bit,
which a test checks in closed loop.  bpc's runtime feeds it float64 because it accepts float64.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ...compiler.safeio import atomic_save
from .packet import DELTA_SCALE, MAX_RATE, MIN_RATE, OBS_DIM
from .policy import PolicyNet, load_policy


class RateModel(nn.Module):
    """(B, 31) float64: 30 features then the current rate -> (B, 1) next rate (float64)."""

    def __init__(self, policy: PolicyNet):
        super().__init__()
        self.policy = policy
        self.obs_dim = int(OBS_DIM)
        self.scale = float(DELTA_SCALE)
        self.lo = float(MIN_RATE)
        self.hi = float(MAX_RATE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.double()
        hist = x[:, : self.obs_dim].float()
        rate = x[:, self.obs_dim]
        delta = self.scale * self.policy(hist).double()
        up = rate * (1.0 + delta)
        down = rate / (1.0 - delta)
        new = torch.where(delta >= 0, up, down)
        return torch.clamp(new, self.lo, self.hi).unsqueeze(-1)


def export(policy_path: str | Path, out_path: str | Path) -> Path:
    """Write the TorchScript rate model for an agent file (a policy state_dict), atomically
    (`bpc train aurora --ship DIR` writes DIR/aurora-rate.pt with it)."""
    model = RateModel(load_policy(policy_path)).eval()
    scripted = torch.jit.script(model)
    out = Path(out_path)
    atomic_save(out, lambda tmp: scripted.save(str(tmp)))
    return out
