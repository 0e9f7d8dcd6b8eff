"""PCC-IXP, the paper's hand-coded competitor, as a controller for the packet simulator (docs/casestudies.md §A).

Per MI the utility is ``U = throughput / exp(RTT[us] / 30000 + 5 * loss)`` (throughput in bits/s, RTT
the MI's mean RTT). The sender holds each rate for ``hold_mis`` (20) MIs; the mean utility of those MIs
makes one *rate sample*. Only the last two samples are kept; the gradient is the mean over consecutive
samples of ``(U_next - U_cur) / (r_next - r_cur)`` where ``|r_next - r_cur| >= 4096`` b/s, else 0. A
gradient >= 0 multiplies the rate by ``1 + s``, a negative one divides it by ``1 + s``; the step ``s``
starts at 0.08, grows by 0.01 while the direction repeats, halves when it reverses, and stays in
[0.01, 0.08].

One choice the facts leave open: the first ``skip_mis`` (2) MIs after a rate change are left out of the
sample's mean, because the ACKs learned in them belong to packets sent at the previous rate (the ACK
lag is about two MIs). ``skip_mis=0`` averages all held MIs.
"""

from __future__ import annotations

import math
from collections import deque

from .packet import PACKET_BYTES, MonitorInterval, Sender

RTT_SCALE_US = 30_000.0
LOSS_WEIGHT = 5.0
HOLD_MIS = 20
MIN_RATE_DELTA_BPS = 4096.0
STEP_INIT, STEP_INC, STEP_MIN, STEP_MAX = 0.08, 0.01, 0.01, 0.08
MAX_EXPONENT = 700.0  # exp() overflows past ~709; the utility is then ~0 anyway

BITS_PER_PACKET = 8 * PACKET_BYTES


def ixp_utility(mi: MonitorInterval) -> float:
    """PCC-IXP's utility of one MI: throughput [b/s] discounted by RTT [us] and loss."""
    thpt_bps = mi.throughput * BITS_PER_PACKET
    exponent = min(mi.mean_rtt * 1e6 / RTT_SCALE_US + LOSS_WEIGHT * mi.loss, MAX_EXPONENT)
    return thpt_bps / math.exp(exponent)


class PccIxp:
    """The PCC-IXP rate controller; plug it into a :class:`.packet.Sender` (see :func:`pcc_ixp_sender`)."""

    def __init__(self, hold_mis: int = HOLD_MIS, skip_mis: int = 2) -> None:
        if not 0 <= skip_mis < hold_mis:
            raise ValueError("need 0 <= skip_mis < hold_mis")
        self.hold_mis = hold_mis
        self.skip_mis = skip_mis
        self.step = STEP_INIT
        self.direction = 0  # +1 up, -1 down, 0 before the first move
        self.samples: deque[tuple[float, float]] = deque(maxlen=2)  # (rate b/s, mean utility)
        self._held = 0
        self._utilities: list[float] = []
        self.decisions: list[tuple[float, float, float]] = []  # (gradient, step, new rate b/s)

    def gradient(self) -> float:
        """Mean utility slope over consecutive kept samples far enough apart; 0 without such a pair."""
        pts = list(self.samples)
        slopes = [
            (u2 - u1) / (r2 - r1)
            for (r1, u1), (r2, u2) in zip(pts, pts[1:], strict=False)
            if abs(r2 - r1) >= MIN_RATE_DELTA_BPS
        ]
        return sum(slopes) / len(slopes) if slopes else 0.0

    def on_monitor_interval(self, sender: Sender, mi: MonitorInterval) -> float:
        """Accumulate the MI's utility; after ``hold_mis`` MIs at one rate, move the rate (packets/s)."""
        self._held += 1
        if self._held > self.skip_mis:
            self._utilities.append(ixp_utility(mi))
        if self._held < self.hold_mis:
            return sender.rate
        rate_bps = sender.rate * BITS_PER_PACKET
        self.samples.append((rate_bps, sum(self._utilities) / len(self._utilities)))
        self._held = 0
        self._utilities = []
        grad = self.gradient()
        direction = 1 if grad >= 0 else -1
        if self.direction == direction:
            self.step = min(self.step + STEP_INC, STEP_MAX)
        elif self.direction != 0:
            self.step = max(self.step / 2.0, STEP_MIN)
        self.direction = direction
        new_bps = rate_bps * (1.0 + self.step) if direction > 0 else rate_bps / (1.0 + self.step)
        self.decisions.append((grad, self.step, new_bps))
        return new_bps / BITS_PER_PACKET


def pcc_ixp_sender(rate: float, start_time: float = 0.0, name: str = "pcc-ixp", **kwargs: int) -> Sender:
    """A packet-simulator sender driven by PCC-IXP, starting at ``rate`` packets/s."""
    return Sender(rate=rate, controller=PccIxp(**kwargs), start_time=start_time, name=name)
