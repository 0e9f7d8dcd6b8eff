"""The packet-level Aurora link as a `bpc run` environment (``--env aurora``).

One episode is one connection on one link drawn per docs/casestudies.md §A from ``default_rng(seed)``, in
the order of :func:`.env.draw_episode` (link, start rate, simulator seed), so ``rules/aurora/plain.bp``
sees the very links and loss processes of :class:`.env.AuroraEnv` and replays the raw agent.  The
Aurora sender runs the two warm-up MIs, then at the end of each of its MIs the environment delivers

    MonitorInterval(history: real[30], rate, throughput, loss)

(the 10-MI feature history oldest first, the rate actuated during the MI, ACKs learned per second and
the MI's loss fraction), and any output event with a ``rate`` field sets the rate for the next MI, so
``UpdateSendingRate`` and the proxy outputs ``UpdateSendingRateReduce``/``UpdateSendingRateRestore``
all actuate.  The episode ends after ``mis`` Aurora MIs (400).

Options (``--env-opt KEY=VALUE``):

* ``mis=N`` - Aurora MIs per episode (400).
* ``competitor=pcc-ixp`` - add PCC-IXP senders on the same link (``none`` by default);
  ``competitors=K`` of them (1), starting ``competitor_start=S`` seconds after the Aurora sender (0)
  and stopping at ``competitor_stop=S`` (never); their start rate is drawn U(0.3, 1.5) x bandwidth
  after the episode's own draws, so the Aurora sender's link is the same with or without them.
* ``input=NAME`` - the input event's name (``MonitorInterval``).

Each MI is also recorded (``AuroraRuntimeEnv.series``: time, actuated rate, every sender's throughput
over the same window, loss), which is what :mod:`.experiment` plots; ``info`` of every step carries
the MI's row too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from bpc.compiler.ir import Program
from bpc.runtime.env import EnvEntry

from .env import draw_episode
from .packet import EPISODE_MIS, START_RATE_RANGE, MonitorInterval, PacketNetwork, Sender
from .pcc_ixp import PccIxp

COMPETITORS = ("none", "pcc-ixp")


@dataclass
class MIRow:
    """One Aurora MI as the experiment plots it: the window, the rate in force, each sender's throughput."""

    index: int
    start: float
    end: float
    rate: float
    throughput: float
    loss: float
    competitors: tuple[float, ...] = ()   # each competitor's ACKs/s over [start, end)
    competitor_rates: tuple[float, ...] = ()


@dataclass
class _Acks:
    """Running ACK count of one sender (logged MIs plus the open one), read at every Aurora MI end."""

    sender: Sender
    seen: int = 0
    total: int = 0
    last: int = 0

    def read(self) -> int:
        log = self.sender.log
        while self.seen < len(log):
            self.total += log[self.seen].acked
            self.seen += 1
        return self.total + self.sender._acked

    def window(self) -> int:
        now = self.read()
        n, self.last = now - self.last, now
        return n


class AuroraRuntimeEnv:
    """One Aurora connection (the Environment protocol of :mod:`bpc.runtime.env`)."""

    def __init__(self, program: Program | None = None, options: Mapping[str, str] | None = None) -> None:
        options = options or {}
        self.mis = int(options.get("mis", EPISODE_MIS))
        self.competitor = str(options.get("competitor", "none"))
        if self.competitor not in COMPETITORS:
            raise ValueError(f"competitor must be one of {', '.join(COMPETITORS)}, not {self.competitor!r}")
        self.n_competitors = int(options.get("competitors", 1)) if self.competitor != "none" else 0
        self.competitor_start = float(options.get("competitor_start", 0.0))
        self.competitor_stop = float(options.get("competitor_stop", math.inf))
        self.input = str(options.get("input", "MonitorInterval"))
        if self.mis < 1:
            raise ValueError("mis must be at least 1")
        if program is not None and self.input not in program.events:
            raise ValueError(f"the aurora environment delivers `{self.input}`, which the program does not declare")
        self.net: PacketNetwork | None = None
        self.steps = 0
        self.series: list[MIRow] = []
        self._acks: list[_Acks] = []

    # ------------------------------------------------------------------ protocol
    def reset(self, seed: int | None) -> dict[str, dict[str, Any]]:
        """Draw the link (and competitors), run the two warm-up MIs, deliver the first MonitorInterval."""
        rng = np.random.default_rng(0 if seed is None else seed)
        link, start, sim_seed = draw_episode(rng)
        self.link = link
        senders = [Sender(rate=start, name="aurora")]
        for k in range(self.n_competitors):
            r0 = float(rng.uniform(*START_RATE_RANGE)) * link.bandwidth
            senders.append(Sender(rate=r0, controller=PccIxp(), start_time=self.competitor_start,
                                  stop_time=self.competitor_stop, name=f"{self.competitor}-{k}"))
        for s in senders[1:]:
            s.keep_log = True
        senders[0].keep_log = False
        self.net = PacketNetwork(link, senders, seed=sim_seed)
        self._acks = [_Acks(s) for s in senders[1:]]
        self.net.run_mi(0)
        mi = self.net.run_mi(0)
        self.series = []
        self.steps = 0
        self._row(mi)
        return self._obs(mi)

    def step(self, output: Any) -> tuple[dict[str, dict[str, Any]], bool, dict[str, Any]]:
        """Actuate the output's rate (none: hold it), run one Aurora MI, deliver its MonitorInterval."""
        net = self._net()
        aurora = net.senders[0]
        if output is not None and "rate" in output.p:
            aurora.rate = float(output.p["rate"])
        mi = net.run_mi(0)
        self.steps += 1
        row = self._row(mi)
        done = self.steps >= self.mis
        info: dict[str, Any] = {"reward": mi.reward, "mi": row}
        if done:
            info["outcome"] = "done"
        return self._obs(mi), done, info

    # ------------------------------------------------------------------ helpers
    def _net(self) -> PacketNetwork:
        if self.net is None:
            raise RuntimeError("reset() first")
        return self.net

    def _obs(self, mi: MonitorInterval) -> dict[str, dict[str, Any]]:
        s = self._net().senders[0]
        hist = tuple(float(x) for x in s.observation())
        return {self.input: {"history": hist, "rate": float(s.rate), "throughput": float(mi.throughput),
                             "loss": float(mi.loss)}}

    def _row(self, mi: MonitorInterval) -> MIRow:
        """Record the MI; competitors' throughput is their ACKs over the same window (0 before they start)."""
        counts = [a.window() for a in self._acks]
        dur = mi.duration if mi.duration > 0 else 1.0
        comp = tuple(c / dur for c in counts)
        rates = tuple(float(s.rate) for s in self._net().senders[1:])
        row = MIRow(len(self.series), mi.start, mi.end, float(mi.rate), float(mi.throughput), float(mi.loss),
                    comp, rates)
        self.series.append(row)
        return row


#: `--env aurora` (listed in bpc.casestudies.ENVIRONMENTS)
ENVIRONMENT = EnvEntry("aurora", single=lambda program, options: AuroraRuntimeEnv(program, options), vec=None,
                       description="packet-level Aurora link (MonitorInterval -> any output with a `rate`); "
                       "options mis=N (400), competitor=pcc-ixp, competitors=K, competitor_start=S, "
                       "competitor_stop=S",
                       options=("mis", "competitor", "competitors", "competitor_start", "competitor_stop", "input"))
