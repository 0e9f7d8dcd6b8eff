"""Packet-level, event-driven network simulator for Aurora (docs/casestudies.md §A).

This is the fidelity simulator: tests, the experiments and the final evaluation run on it; training runs
on the vectorized fluid model of :mod:`.fluid`, which keeps the same feature definitions.

Model (units: packets, packets/s, seconds):

* A **link** is one number, the queue delay ``q`` in seconds, that drains at 1 s/s. A packet entering
  at time t sees ``q(t)``; it is first lost at random with probability ``loss``, else tail-dropped when
  ``q(t) + 1/bw > queue/bw``, else accepted and ``q`` grows by ``1/bw``. Its RTT is
  ``2 * delay + q(t)`` (the queue delay at entry, before its own ``1/bw``), and the sender learns its
  fate (ACK with that RTT, or loss) one RTT after sending.
* A **sender** paces packets at its rate, with no window and no retransmission: after a packet at time t
  the next leaves at ``t + 1/rate`` (the rate in force when the packet left).
* **Monitor intervals** (MIs) are per sender: the first lasts ``3 * delay``; each next one lasts half
  the mean RTT of the ACKs that arrived in the previous MI (the previous length when none arrived). An
  MI's statistics count the packets *sent* in it and the ACKs / losses *learned* in it. The first
  ``WARMUP_MIS`` (2) MIs of a sender - the environment's reset - do not enter its feature history.
* **Features** of an MI (``features``): latency inflation = (mean RTT of the second half of the MI's
  RTT samples - mean of the first half) / MI length (0 with fewer than 2 samples); latency ratio = MI mean
  RTT / the lowest MI mean RTT seen on the connection so far, this MI included (1 without samples);
  send ratio = send rate / receive rate (1 if nothing was received or the ratio is >= 1000).
* **Observation**: the features of the last ``HISTORY_LEN`` (10) MIs, oldest first, flattened to 30
  numbers, padded at the old end with ``PAD_FEATURES`` = (0, 1, 1).
* **Action** a: ``delta = 0.025 a``; ``rate *= 1 + delta`` if ``delta >= 0`` else ``rate /= 1 - delta``;
  the rate is clipped to [40, 1000] packets/s.
* **Reward** of an MI = 0.001 * (10 * throughput - 1000 * mean RTT - 2000 * loss fraction), throughput
  in packets/s (ACKs learned / MI length), mean RTT 0 without samples, loss fraction = losses /
  (losses + ACKs) learned in the MI.

Several senders may share one link: they share its queue and its loss process (one random stream), and
each has its own MI clock, statistics and controller. Events live in one heap ordered by (time, kind,
sequence number); at equal times an MI end comes first, so an event exactly at an MI boundary belongs
to the next MI. Everything is deterministic given the seed.
"""

from __future__ import annotations

import heapq
import math
import random
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

PACKET_BYTES = 1500
MIN_RATE = 40.0
MAX_RATE = 1000.0
DELTA_SCALE = 0.025
HISTORY_LEN = 10
N_FEATURES = 3
OBS_DIM = HISTORY_LEN * N_FEATURES
PAD_FEATURES = (0.0, 1.0, 1.0)
FEATURE_NAMES = ("latency_inflation", "latency_ratio", "send_ratio")
WARMUP_MIS = 2
EPISODE_MIS = 400
FIRST_MI_DELAYS = 3.0
MAX_SEND_RATIO = 1000.0
REWARD_SCALE = 0.001
REWARD_THROUGHPUT, REWARD_LATENCY, REWARD_LOSS = 10.0, 1000.0, 2000.0

# Per-episode link draws (docs/casestudies.md §A).
BW_RANGE = (100.0, 500.0)
DELAY_RANGE = (0.05, 0.5)
LOG_QUEUE_RANGE = (0.0, 8.0)
LOSS_RANGE = (0.0, 0.05)
START_RATE_RANGE = (0.3, 1.5)

# Event kinds; the value is the tie-break order at equal times.
_MI_END, _ARRIVE, _SEND = 0, 1, 2


# ------------------------------------------------------------------------------------- shared rules
@dataclass(frozen=True)
class LinkParams:
    """A bottleneck link: bandwidth [pkt/s], one-way delay [s], queue [packets], random loss probability."""

    bandwidth: float
    delay: float
    queue: int
    loss: float

    @property
    def max_queue_delay(self) -> float:
        """The queue holds ``queue`` packets, i.e. ``queue / bandwidth`` seconds of backlog."""
        return self.queue / self.bandwidth

    @property
    def base_rtt(self) -> float:
        """RTT on an empty queue."""
        return 2.0 * self.delay


def draw_link(rng: np.random.Generator) -> tuple[LinkParams, float]:
    """One episode's link and start rate, drawn in the documented order (bw, delay, queue, loss, rate)."""
    bw = float(rng.uniform(*BW_RANGE))
    delay = float(rng.uniform(*DELAY_RANGE))
    queue = 1 + int(math.exp(rng.uniform(*LOG_QUEUE_RANGE)))
    loss = float(rng.uniform(*LOSS_RANGE))
    start = float(rng.uniform(*START_RATE_RANGE)) * bw
    return LinkParams(bw, delay, queue, loss), start


def clip_rate(rate: float) -> float:
    """Rates live in [MIN_RATE, MAX_RATE] packets/s."""
    return min(max(rate, MIN_RATE), MAX_RATE)


def apply_action(rate: float, action: float) -> float:
    """Aurora's multiplicative rate update: symmetric in log space for +a and -a."""
    delta = DELTA_SCALE * float(action)
    new = rate * (1.0 + delta) if delta >= 0 else rate / (1.0 - delta)
    return clip_rate(new)


def apply_action_array(rate: NDArray[np.float64], action: NDArray[np.floating]) -> NDArray[np.float64]:
    """Vectorized :func:`apply_action` (same formula, for the fluid model and batched envs)."""
    delta = DELTA_SCALE * np.asarray(action, dtype=np.float64)
    new = np.where(delta >= 0, rate * (1.0 + np.abs(delta)), rate / (1.0 + np.abs(delta)))
    return np.clip(new, MIN_RATE, MAX_RATE)


def mi_reward(throughput: float, mean_rtt: float, loss: float) -> float:
    """PCC-RL's per-MI reward; throughput in packets/s, RTT in seconds, loss a fraction."""
    return REWARD_SCALE * (REWARD_THROUGHPUT * throughput - REWARD_LATENCY * mean_rtt - REWARD_LOSS * loss)


def send_ratio(send_rate: float, throughput: float) -> float:
    """Send rate / receive rate, 1 when undefined or absurd (>= 1000)."""
    if throughput > 0 and send_rate < MAX_SEND_RATIO * throughput:
        return send_rate / throughput
    return 1.0


def pad_history(rows: Sequence[Sequence[float]]) -> NDArray[np.float64]:
    """Flatten the last HISTORY_LEN feature rows, oldest first, padding the old end with PAD_FEATURES."""
    rows = list(rows)[-HISTORY_LEN:]
    pad = [PAD_FEATURES] * (HISTORY_LEN - len(rows))
    return np.asarray(pad + rows, dtype=np.float64).reshape(OBS_DIM)


# ----------------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class MonitorInterval:
    """Statistics of one finished MI of one sender (counts are packets, times seconds)."""

    index: int
    start: float
    end: float
    rate: float
    sent: int
    acked: int
    lost: int
    mean_rtt: float
    latency_inflation: float
    latency_ratio: float
    send_ratio: float
    warmup: bool

    @property
    def duration(self) -> float:
        return self.end - self.start

    @property
    def throughput(self) -> float:
        """ACKs learned per second, packets/s."""
        return self.acked / self.duration

    @property
    def send_rate(self) -> float:
        """Packets sent per second in this MI."""
        return self.sent / self.duration

    @property
    def loss(self) -> float:
        """Fraction of the packets whose fate was learned in this MI that were lost."""
        n = self.acked + self.lost
        return self.lost / n if n else 0.0

    @property
    def reward(self) -> float:
        return mi_reward(self.throughput, self.mean_rtt, self.loss)

    @property
    def features(self) -> tuple[float, float, float]:
        return (self.latency_inflation, self.latency_ratio, self.send_ratio)


class Controller(Protocol):
    """Chooses a sender's next rate at the end of each of its MIs after the first (none after MI 1)."""

    def on_monitor_interval(self, sender: Sender, mi: MonitorInterval) -> float: ...


@dataclass
class Sender:
    """A pacing sender with its own MI clock, statistics and feature history.

    ``controller=None`` holds the rate unless the caller changes ``rate`` between MIs, which is how the
    gymnasium env drives its sender through :meth:`PacketNetwork.run_mi`.
    """

    rate: float
    controller: Controller | None = None
    start_time: float = 0.0
    stop_time: float = math.inf
    name: str = ""
    keep_log: bool = True
    # state (set by PacketNetwork)
    mi_index: int = 0
    mi_start: float = 0.0
    mi_length: float = 0.0
    min_mean_rtt: float = math.inf
    history: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    log: list[MonitorInterval] = field(default_factory=list)
    last: MonitorInterval | None = None
    _sent: int = 0
    _acked: int = 0
    _lost: int = 0
    _rtts: list[float] = field(default_factory=list)

    def observation(self) -> NDArray[np.float64]:
        """The 30-number Aurora observation from this sender's history."""
        return pad_history(self.history)

    def _finish_mi(self, now: float) -> MonitorInterval:
        """Close the running MI, update history and the connection's lowest mean RTT, open the next one."""
        rtts = self._rtts
        n = len(rtts)
        if n:
            mean = math.fsum(rtts) / n
            self.min_mean_rtt = min(self.min_mean_rtt, mean)
            ratio = mean / self.min_mean_rtt
        else:
            mean, ratio = 0.0, 1.0
        duration = now - self.mi_start
        half = n // 2
        if half >= 1:
            inflation = (math.fsum(rtts[half:]) / (n - half) - math.fsum(rtts[:half]) / half) / duration
        else:
            inflation = 0.0
        sratio = send_ratio(self._sent / duration, self._acked / duration)
        self.mi_index += 1
        warm = self.mi_index <= WARMUP_MIS
        mi = MonitorInterval(
            index=self.mi_index,
            start=self.mi_start,
            end=now,
            rate=self.rate,
            sent=self._sent,
            acked=self._acked,
            lost=self._lost,
            mean_rtt=mean,
            latency_inflation=inflation,
            latency_ratio=ratio,
            send_ratio=sratio,
            warmup=warm,
        )
        if not warm:
            self.history.append(mi.features)
        if self.keep_log:
            self.log.append(mi)
        self.last = mi
        if n:
            self.mi_length = 0.5 * mean
        self.mi_start = now
        self._sent = self._acked = self._lost = 0
        self._rtts = []
        return mi


# ----------------------------------------------------------------------------------------- network
class PacketNetwork:
    """Senders sharing one link, simulated packet by packet with an event heap."""

    def __init__(
        self, link: LinkParams, senders: Sequence[Sender], seed: int = 0, trace: bool = False
    ) -> None:
        self.link = link
        self.senders = list(senders)
        self.rng = random.Random(seed)
        self.time = 0.0
        self.queue_delay = 0.0  # at time self._q_time
        self._q_time = 0.0
        self._heap: list[tuple[float, int, int, int, float, bool]] = []
        self._seq = 0
        self.events = 0
        # With ``trace``: one (sender, send time, RTT, accepted) row per packet, for tests and plots.
        self.trace: list[tuple[int, float, float, bool]] | None = [] if trace else None
        for i, s in enumerate(self.senders):  # a sender starts a fresh connection here
            s.rate = clip_rate(s.rate)
            s.mi_index, s.min_mean_rtt, s.last = 0, math.inf, None
            s.history.clear()
            s.log.clear()
            s._sent = s._acked = s._lost = 0
            s._rtts = []
            s.mi_start = s.start_time
            s.mi_length = FIRST_MI_DELAYS * link.delay
            self._push(s.start_time, _SEND, i)
            self._push(s.start_time + s.mi_length, _MI_END, i)

    def _push(self, t: float, kind: int, i: int, rtt: float = 0.0, ok: bool = True) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (t, kind, self._seq, i, rtt, ok))

    def queue_delay_at(self, t: float) -> float:
        """The link's queue delay at time t >= the last event (it drains at 1 s/s)."""
        return max(0.0, self.queue_delay - (t - self._q_time))

    def run_until(self, t_end: float) -> None:
        """Process every event before ``t_end``; senders without a controller hold their rate."""
        self._run(t_end, -1)
        self.time = max(self.time, t_end)

    def run_mi(self, i: int) -> MonitorInterval:
        """Run until sender i's current MI ends; return its record (the caller may then set its rate)."""
        mi = self._run(math.inf, i)
        assert mi is not None
        return mi

    def _run(self, t_end: float, stop_sender: int) -> MonitorInterval | None:
        heap = self._heap
        senders = self.senders
        rng_random = self.rng.random
        bw_inv = 1.0 / self.link.bandwidth
        q_max = self.link.max_queue_delay * (1.0 + 1e-9)
        base = self.link.base_rtt
        loss = self.link.loss
        push = heapq.heappush
        pop = heapq.heappop
        trace = self.trace
        n_events = 0
        try:
            while heap and heap[0][0] < t_end:
                t, kind, _, i, rtt, ok = pop(heap)
                n_events += 1
                s = senders[i]
                if kind == _SEND:
                    if t >= s.stop_time:
                        continue
                    q = self.queue_delay - (t - self._q_time)
                    if q < 0.0:
                        q = 0.0
                    self._q_time = t
                    accepted = rng_random() >= loss and q + bw_inv <= q_max
                    self.queue_delay = q + bw_inv if accepted else q
                    s._sent += 1
                    if trace is not None:
                        trace.append((i, t, base + q, accepted))
                    self._seq += 1
                    push(heap, (t + base + q, _ARRIVE, self._seq, i, base + q, accepted))
                    self._seq += 1
                    push(heap, (t + 1.0 / s.rate, _SEND, self._seq, i, 0.0, True))
                elif kind == _ARRIVE:
                    if ok:
                        s._acked += 1
                        s._rtts.append(rtt)
                    else:
                        s._lost += 1
                else:  # _MI_END
                    self.time = t
                    mi = s._finish_mi(t)
                    if t < s.stop_time:
                        self._push(t + s.mi_length, _MI_END, i)
                    if i == stop_sender:
                        return mi
                    if s.controller is not None and not (mi.index < WARMUP_MIS):
                        s.rate = clip_rate(float(s.controller.on_monitor_interval(s, mi)))
        finally:
            self.events += n_events
        if stop_sender >= 0:
            raise RuntimeError(f"sender {stop_sender} has no further monitor interval")
        return None


# ------------------------------------------------------------------------------------- controllers
class ConstantRate:
    """Holds whatever rate the sender has (the zero-action baseline)."""

    def on_monitor_interval(self, sender: Sender, mi: MonitorInterval) -> float:
        return sender.rate


class ActionController:
    """Aurora-style controller: an ``obs (30,) -> action`` function drives the rate via :func:`apply_action`.

    ``act`` sees the sender's observation after each MI (padding while the history is short), exactly what
    the gymnasium env hands an agent, so a trained policy runs unchanged next to other senders.
    """

    def __init__(self, act: Callable[[NDArray[np.float64]], Any]) -> None:
        self.act = act
        self.actions: list[float] = []

    def on_monitor_interval(self, sender: Sender, mi: MonitorInterval) -> float:
        a = float(np.asarray(self.act(sender.observation())).reshape(-1)[0])
        self.actions.append(a)
        return apply_action(sender.rate, a)


def single_sender_network(
    link: LinkParams, rate: float, seed: int = 0, controller: Controller | None = None
) -> PacketNetwork:
    """A link with one sender, the gymnasium env's situation."""
    return PacketNetwork(link, [Sender(rate=rate, controller=controller)], seed=seed)
