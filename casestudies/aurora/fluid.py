"""Vectorized per-MI fluid model of N Aurora links (one sender each), for fast training.

Same link, MI and feature definitions as the packet simulator (:mod:`.packet`), with packets replaced
by flows and random loss by its expectation:

* Within an MI the rate r is constant, so the queue delay seen at entry, q(t), is piecewise linear with
  at most two pieces: slope ``r (1 - loss) / bw - 1`` until it hits the cap ``(queue - 1) / bw`` (the
  largest delay an accepted packet can see) or zero, then flat. On the cap the link accepts exactly
  ``bw`` packets/s and the rest are lost; elsewhere it accepts ``r (1 - loss)``.
* Each piece is kept as a *segment* (send-time interval, q at its start, slope, accepted and lost rates).
  A packet sent at t is learned at ``A(t) = t + 2 delay + q(t)``; ``A`` is strictly increasing
  (slope ``1 + dq/dt > 0``), so the packets learned in an MI [a, b) are those sent in
  ``[A^-1(a), A^-1(b))`` of each segment, and counts, RTT sums and the first/second-half split by count
  all have closed forms. The last ``n_segments`` segments (16 MIs) are kept, far more than the ACK lag
  (about two MIs, up to ~7 while a queue fills at the steepest possible slope); ``coverage_misses``
  counts any MI whose window reached past the kept segments (none in our runs).
* ``count_rng`` (training only) turns the counts into integers with binomial losses, see
  :meth:`FluidNetwork._integer_counts`; without it the model is deterministic.
* An MI "has RTT samples" when at least half a packet is learned in it (``MIN_SAMPLES``), and latency
  inflation needs two (as the packet simulator needs two samples).

Where the two simulators differ: packet counts are integers (each count is off by up to one packet, so
ratios of counts differ by about 1/(packets per MI)), random loss fluctuates binomially, the queue
sawtooth of single packets is smoothed (so the fluid RTT differs by a fraction of 1/bw), and a new rate
starts at the MI boundary instead of after the next scheduled packet. ``tests/test_aurora_sim.py`` pins
the resulting tolerance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .packet import (
    FIRST_MI_DELAYS,
    HISTORY_LEN,
    MAX_RATE,
    MAX_SEND_RATIO,
    MIN_RATE,
    OBS_DIM,
    PAD_FEATURES,
    REWARD_LATENCY,
    REWARD_LOSS,
    REWARD_SCALE,
    REWARD_THROUGHPUT,
    WARMUP_MIS,
    LinkParams,
)

MIN_SAMPLES = 0.5
MIN_INFLATION_SAMPLES = 2.0
DEFAULT_SEGMENTS = 32

Index = slice | NDArray[np.int64]
F64 = NDArray[np.float64]


@dataclass
class MIBatch:
    """One finished MI per link (arrays of shape (m,)); counts may be fractional in the fluid model."""

    duration: F64
    rate: F64
    sent: F64
    acked: F64
    lost: F64
    mean_rtt: F64
    rtt_sum: F64
    latency_inflation: F64
    latency_ratio: F64
    send_ratio: F64

    @property
    def throughput(self) -> F64:
        return self.acked / self.duration

    @property
    def send_rate(self) -> F64:
        return self.sent / self.duration

    @property
    def loss(self) -> F64:
        n = self.acked + self.lost
        return np.where(n > 0, self.lost / np.where(n > 0, n, 1.0), 0.0)

    @property
    def reward(self) -> F64:
        return REWARD_SCALE * (
            REWARD_THROUGHPUT * self.throughput - REWARD_LATENCY * self.mean_rtt - REWARD_LOSS * self.loss
        )

    @property
    def features(self) -> F64:
        """(m, 3): latency inflation, latency ratio, send ratio."""
        return np.stack([self.latency_inflation, self.latency_ratio, self.send_ratio], axis=1)


def links_to_arrays(links: Sequence[LinkParams]) -> tuple[F64, F64, F64, F64]:
    """Bandwidth, delay, queue and loss columns of a list of links."""
    return (
        np.array([lk.bandwidth for lk in links], dtype=np.float64),
        np.array([lk.delay for lk in links], dtype=np.float64),
        np.array([lk.queue for lk in links], dtype=np.float64),
        np.array([lk.loss for lk in links], dtype=np.float64),
    )


class FluidNetwork:
    """N independent single-sender links advanced one MI at a time, all in numpy."""

    def __init__(
        self, n: int, n_segments: int = DEFAULT_SEGMENTS, count_rng: np.random.Generator | None = None
    ) -> None:
        if n_segments < 2 or n_segments % 2:
            raise ValueError("n_segments must be an even number >= 2 (two segments per MI)")
        self.n = n
        self.n_segments = n_segments
        z = np.zeros(n)
        self.bw, self.delay, self.queue, self.loss = z.copy() + 1.0, z.copy(), z.copy() + 2.0, z.copy()
        self.rate, self.q, self.time, self.mi_length = z.copy() + MIN_RATE, z.copy(), z.copy(), z.copy()
        self.min_rtt = np.full(n, np.inf)
        self.mi_index = np.zeros(n, dtype=np.int64)
        shape = (n, n_segments)
        self.seg_t0, self.seg_t1 = np.zeros(shape), np.zeros(shape)
        self.seg_q0, self.seg_slope = np.zeros(shape), np.zeros(shape)
        self.seg_acc, self.seg_lost = np.zeros(shape), np.zeros(shape)
        self.history = np.tile(np.asarray(PAD_FEATURES), (n, HISTORY_LEN, 1))
        self.coverage_misses = 0
        self.count_rng = count_rng

    # ------------------------------------------------------------------------------------ set-up
    def reset(
        self,
        links: Sequence[LinkParams],
        start_rates: Sequence[float] | F64,
        idx: Sequence[int] | NDArray[np.int64] | None = None,
    ) -> tuple[F64, MIBatch]:
        """Start new connections on ``idx`` (default all), run the two warm-up MIs, return observations.

        Returns the observations (m, 30) - all padding, since warm-up MIs stay out of the history - and
        the second warm-up MI's statistics.
        """
        ix: Index = slice(None) if idx is None else np.asarray(idx, dtype=np.int64)
        bw, delay, queue, loss = links_to_arrays(links)
        self.bw[ix], self.delay[ix], self.queue[ix], self.loss[ix] = bw, delay, queue, loss
        self.rate[ix] = np.clip(np.asarray(start_rates, dtype=np.float64), MIN_RATE, MAX_RATE)
        self.q[ix], self.time[ix] = 0.0, 0.0
        self.mi_length[ix] = FIRST_MI_DELAYS * delay
        self.min_rtt[ix] = np.inf
        self.mi_index[ix] = 0
        for arr in (self.seg_t0, self.seg_t1, self.seg_q0, self.seg_slope, self.seg_acc, self.seg_lost):
            arr[ix] = 0.0
        self.history[ix] = np.asarray(PAD_FEATURES)
        mi = self._advance(ix)
        for _ in range(WARMUP_MIS - 1):
            mi = self._advance(ix)
        return self.observation(ix), mi

    def observation(self, idx: Index | None = None) -> F64:
        """(m, 30) observations, oldest MI first."""
        ix: Index = slice(None) if idx is None else idx
        return self.history[ix].reshape(-1, OBS_DIM).copy()

    def step(self, rates: F64 | Sequence[float], idx: Index | None = None) -> MIBatch:
        """Set each link's rate (clipped) and run one MI; the features enter the history."""
        ix: Index = slice(None) if idx is None else idx
        self.rate[ix] = np.clip(np.asarray(rates, dtype=np.float64), MIN_RATE, MAX_RATE)
        return self._advance(ix)

    # ---------------------------------------------------------------------------------- one MI
    def _advance(self, ix: Index) -> MIBatch:
        bw, delay, loss, r = self.bw[ix], self.delay[ix], self.loss[ix], self.rate[ix].copy()
        qcap = (self.queue[ix] - 1.0) / bw
        a = self.time[ix].copy()  # copies: with ix = slice(None) these would be views updated below
        dur = self.mi_length[ix].copy()
        b = a + dur
        q0 = np.minimum(self.q[ix], qcap)
        acc = r * (1.0 - loss)
        slope = acc / bw - 1.0
        up = slope > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(up, (qcap - q0) / slope, np.where(slope < 0, q0 / -slope, np.inf))
        broke = tau < dur
        tau = np.clip(tau, 0.0, dur)
        mid = a + tau
        q_flat = np.where(up, qcap, 0.0)
        q_end = np.where(broke, q_flat, q0 + slope * dur)
        acc2 = np.where(up, np.minimum(bw, acc), acc)

        segs = (self.seg_t0, self.seg_t1, self.seg_q0, self.seg_slope, self.seg_acc, self.seg_lost)
        t0s, t1s, q0s, sls, acs = (arr[ix] for arr in segs[:5])
        # The two oldest segments are about to be dropped: nothing of theirs may still be in flight.
        old_end = t1s[:, :2] + 2.0 * delay[:, None] + q0s[:, :2] + sls[:, :2] * (t1s[:, :2] - t0s[:, :2])
        live = (acs[:, :2] > 0) & (t1s[:, :2] > t0s[:, :2])
        self.coverage_misses += int(np.any(live & (old_end > a[:, None] + 1e-12), axis=1).sum())
        new = (
            (a, mid),
            (mid, b),
            (q0, q_flat),
            (slope, np.zeros_like(slope)),
            (acc, acc2),
            (r - acc, r - acc2),
        )
        for arr, (first, second) in zip(segs, new, strict=True):
            rows = arr[ix]
            rows[:, :-2] = rows[:, 2:]
            rows[:, -2] = first
            rows[:, -1] = second
            arr[ix] = rows

        mi = self._window(ix, a, b, dur, r)
        self.time[ix] = b
        self.q[ix] = q_end
        self.mi_index[ix] += 1
        warm = self.mi_index[ix] <= WARMUP_MIS
        hist = self.history[ix]
        shifted = np.concatenate([hist[:, 1:], mi.features[:, None, :]], axis=1)
        self.history[ix] = np.where(warm[:, None, None], hist, shifted)
        return mi

    def _window(self, ix: Index, a: F64, b: F64, dur: F64, r: F64) -> MIBatch:
        """Packets learned in [a, b) from the kept segments: counts, RTT sums, half split, features."""
        t0, t1 = self.seg_t0[ix], self.seg_t1[ix]
        q0, sl = self.seg_q0[ix], self.seg_slope[ix]
        acc, lost_rate = self.seg_acc[ix], self.seg_lost[ix]
        base = 2.0 * self.delay[ix][:, None]
        arr0 = t0 + base + q0  # arrival time of a packet sent at t0
        inv = 1.0 / (1.0 + sl)
        ua = np.clip(t0 + (a[:, None] - arr0) * inv, t0, t1)
        ub = np.clip(t0 + (b[:, None] - arr0) * inv, t0, t1)
        span = ub - ua
        cnt = acc * span
        lost = (lost_rate * span).sum(axis=1)
        rtt_a = base + q0 + sl * (ua - t0)
        rsum = cnt * (rtt_a + 0.5 * sl * span)
        total = cnt.sum(axis=1)
        rtt_sum = rsum.sum(axis=1)
        half = 0.5 * total
        before = np.cumsum(cnt, axis=1) - cnt
        c1 = np.clip(half[:, None] - before, 0.0, cnt)
        span1 = np.where(acc > 0, c1 / np.where(acc > 0, acc, 1.0), 0.0)
        rsum1 = (c1 * (rtt_a + 0.5 * sl * span1)).sum(axis=1)
        sent = r * dur
        if self.count_rng is not None:
            total, lost, sent, scale = self._integer_counts(total, lost, sent)
            rtt_sum, rsum1 = rtt_sum * scale, rsum1 * scale
            half = 0.5 * total

        has = total >= MIN_SAMPLES
        safe_total = np.where(has, total, 1.0)
        mean = np.where(has, rtt_sum / safe_total, 0.0)
        self.min_rtt[ix] = np.where(has, np.minimum(self.min_rtt[ix], mean), self.min_rtt[ix])
        ratio = np.where(has, mean / np.where(has, self.min_rtt[ix], 1.0), 1.0)
        two = total >= MIN_INFLATION_SAMPLES
        h = np.where(two, half, 1.0)
        inflation = np.where(two, ((rtt_sum - rsum1) / h - rsum1 / h) / dur, 0.0)
        thpt = total / dur
        send_rate = sent / dur
        ok = (thpt > 0) & (send_rate < MAX_SEND_RATIO * thpt)
        sratio = np.where(ok, send_rate / np.where(ok, thpt, 1.0), 1.0)
        self.mi_length[ix] = np.where(has, 0.5 * mean, dur)
        return MIBatch(
            duration=dur,
            rate=r.copy(),
            sent=sent,
            acked=total,
            lost=lost,
            mean_rtt=mean,
            rtt_sum=rtt_sum,
            latency_inflation=inflation,
            latency_ratio=ratio,
            send_ratio=sratio,
        )

    def _integer_counts(self, acked: F64, lost: F64, sent: F64) -> tuple[F64, F64, F64, F64]:
        """Packet-like counts: stochastic rounding of the sent and learned counts, binomial losses.

        The packet simulator's counts are integers and its random losses binomial; a policy trained on
        exact fluid ratios over-reacts to that noise, so training can ask for it (``count_rng``). Returns
        acked, lost, sent and the factor that rescales RTT sums to the new acked count (means kept).
        """
        rng = self.count_rng
        assert rng is not None
        learned = acked + lost
        n_learned = np.floor(learned + rng.random(len(learned)))
        frac_lost = np.where(learned > 0, lost / np.where(learned > 0, learned, 1.0), 0.0)
        new_lost = rng.binomial(n_learned.astype(np.int64), np.clip(frac_lost, 0.0, 1.0)).astype(np.float64)
        new_acked = n_learned - new_lost
        new_sent = np.floor(sent + rng.random(len(sent)))
        scale = np.where(acked > 0, new_acked / np.where(acked > 0, acked, 1.0), 0.0)
        return new_acked, new_lost, new_sent, scale
