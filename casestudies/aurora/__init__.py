"""Aurora (PCC-RL congestion control) case study: simulators, gymnasium env, agent, PPO, PCC-IXP.

* :mod:`.packet` - the packet-level, event-driven simulator (the fidelity one; rules, units, features).
* :mod:`.fluid` - the vectorized per-MI fluid model over N links used for training.
* :mod:`.env` - ``AuroraEnv`` (gymnasium) and ``AuroraVecEnv`` over either simulator.
* :mod:`.policy`, :mod:`.train` - the 30-32-16-1 agent, behaviour cloning, PPO, evaluation (need torch).
* :mod:`.pcc_ixp` - the hand-coded PCC-IXP sender, to share a link with an Aurora sender.

Importing this package does not import torch.
"""

from .packet import (
    EPISODE_MIS,
    FEATURE_NAMES,
    HISTORY_LEN,
    OBS_DIM,
    PAD_FEATURES,
    ActionController,
    ConstantRate,
    LinkParams,
    MonitorInterval,
    PacketNetwork,
    Sender,
    apply_action,
    draw_link,
)

__all__ = [
    "EPISODE_MIS",
    "FEATURE_NAMES",
    "HISTORY_LEN",
    "OBS_DIM",
    "PAD_FEATURES",
    "ActionController",
    "ConstantRate",
    "LinkParams",
    "MonitorInterval",
    "PacketNetwork",
    "Sender",
    "apply_action",
    "draw_link",
]
