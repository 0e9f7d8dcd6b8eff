"""Gymnasium front ends of the Aurora simulators: one link (``AuroraEnv``) or N links (``AuroraVecEnv``).

An episode is one connection on one link: reset draws the link and start rate (docs/casestudies.md §A) from
the env's generator, runs the two warm-up MIs at the start rate, and returns the all-padding
observation; each step applies the action to the rate and runs one MI; the episode is truncated after
``EPISODE_MIS`` (400) steps (it never terminates).

Seeding: a reset with seed s draws, from ``default_rng(s)``, the link, the start rate and then a seed
for the packet simulator's loss process, so link i of an ``AuroraVecEnv`` reset with seed s replays an
``AuroraEnv`` reset with seed ``s + i``, and the fluid and packet simulators see the same links.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from .fluid import FluidNetwork, MIBatch
from .packet import (
    EPISODE_MIS,
    HISTORY_LEN,
    MAX_SEND_RATIO,
    LinkParams,
    MonitorInterval,
    PacketNetwork,
    Sender,
    apply_action_array,
    draw_link,
)

ENV_ID = "bpc/Aurora-v0"
SimName = Literal["packet", "fluid"]
_SEED_BOUND = 2**63


def observation_space() -> spaces.Box[np.float32]:
    """Per MI: latency inflation (any sign), latency ratio (>= 1), send ratio (in (0, 1000))."""
    low = np.tile(np.array([-1e6, 1.0, 0.0], dtype=np.float32), HISTORY_LEN)
    high = np.tile(np.array([1e6, 1e6, MAX_SEND_RATIO], dtype=np.float32), HISTORY_LEN)
    return spaces.Box(low=low, high=high, dtype=np.float32)


def action_space() -> spaces.Box[np.float32]:
    """Any real action is meaningful (delta = 0.025 a); the bounds just say so, as PCC-RL's do."""
    return spaces.Box(low=-1e12, high=1e12, shape=(1,), dtype=np.float32)


def draw_episode(rng: np.random.Generator) -> tuple[LinkParams, float, int]:
    """Link, start rate and packet-simulator seed of one episode, in that order from ``rng``."""
    link, start = draw_link(rng)
    return link, start, int(rng.integers(_SEED_BOUND))


class PacketBatch:
    """N single-sender packet simulations behind the :class:`.fluid.FluidNetwork` interface."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.nets: list[PacketNetwork | None] = [None] * n
        self.links: list[LinkParams | None] = [None] * n

    def reset(
        self,
        links: Sequence[LinkParams],
        start_rates: Sequence[float] | NDArray[np.float64],
        seeds: Sequence[int],
        idx: Sequence[int] | NDArray[np.int64] | None = None,
    ) -> tuple[NDArray[np.float64], MIBatch]:
        """New connections on ``idx`` (default all); runs the warm-up MIs like the fluid model."""
        ix = list(range(self.n)) if idx is None else [int(i) for i in idx]
        last: list[MonitorInterval] = []
        for j, i in enumerate(ix):
            net = PacketNetwork(links[j], [Sender(rate=float(start_rates[j]), keep_log=False)], seed=seeds[j])
            self.nets[i], self.links[i] = net, links[j]
            net.run_mi(0)
            last.append(net.run_mi(0))
        return self.observation(ix), _batch(last)

    @property
    def rate(self) -> NDArray[np.float64]:
        """Each sender's current rate (after clipping), like ``FluidNetwork.rate``."""
        return np.array([self._net(i).senders[0].rate for i in range(self.n)])

    def _net(self, i: int) -> PacketNetwork:
        net = self.nets[i]
        if net is None:
            raise RuntimeError("reset() first")
        return net

    def observation(self, idx: Sequence[int] | None = None) -> NDArray[np.float64]:
        ix = range(self.n) if idx is None else idx
        return np.stack([self._net(i).senders[0].observation() for i in ix])

    def step(self, rates: NDArray[np.float64]) -> MIBatch:
        mis = []
        for i in range(self.n):
            net = self._net(i)
            net.senders[0].rate = float(rates[i])
            mis.append(net.run_mi(0))
        return _batch(mis)


def _batch(mis: Sequence[MonitorInterval]) -> MIBatch:
    """Stack packet MI records into the fluid model's batch record."""

    def col(name: str) -> NDArray[np.float64]:
        return np.array([float(getattr(m, name)) for m in mis], dtype=np.float64)

    return MIBatch(
        duration=col("duration"),
        rate=col("rate"),
        sent=col("sent"),
        acked=col("acked"),
        lost=col("lost"),
        mean_rtt=col("mean_rtt"),
        rtt_sum=col("mean_rtt") * col("acked"),
        latency_inflation=col("latency_inflation"),
        latency_ratio=col("latency_ratio"),
        send_ratio=col("send_ratio"),
    )


def mi_info(mi: MIBatch, i: int, bandwidth: float) -> dict[str, Any]:
    """The per-step ``info`` of link i: what the MI measured, in the units the rules use."""
    return {
        "rate": float(mi.rate[i]),
        "send_rate": float(mi.send_rate[i]),
        "throughput": float(mi.throughput[i]),
        "utilisation": float(mi.throughput[i] / bandwidth),
        "mean_rtt": float(mi.mean_rtt[i]),
        "loss": float(mi.loss[i]),
        "mi_duration": float(mi.duration[i]),
        "features": mi.features[i].copy(),
    }


class AuroraEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """One Aurora connection: Box(30) observation, Box(1) action, reward per MI (docs/casestudies.md §A).

    ``sim="packet"`` (default) is the fidelity simulator; ``sim="fluid"`` the fast model used in training.
    ``reset(options={"link": LinkParams, "start_rate": float})`` pins the link instead of drawing it.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, sim: SimName = "packet", episode_len: int = EPISODE_MIS) -> None:
        if sim not in ("packet", "fluid"):
            raise ValueError(f"unknown simulator {sim!r}")
        self.sim_name: SimName = sim
        self.episode_len = episode_len
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.sim: FluidNetwork | PacketBatch = FluidNetwork(1) if sim == "fluid" else PacketBatch(1)
        self.link: LinkParams | None = None
        self.rate = 0.0
        self.steps = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """New connection; the link comes from ``self.np_random`` unless ``options`` pins it."""
        super().reset(seed=seed)
        link, start, sim_seed = draw_episode(self.np_random)
        if options:
            link = options.get("link", link)
            start = float(options.get("start_rate", start))
        self.link = link
        if isinstance(self.sim, FluidNetwork):
            obs, _ = self.sim.reset([link], [start])
        else:
            obs, _ = self.sim.reset([link], [start], [sim_seed])
        self.rate = float(self.sim.rate[0])
        self.steps = 0
        return obs[0].astype(np.float32), {"link": link, "rate": self.rate}

    def step(
        self, action: NDArray[np.floating] | float
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply the action to the rate, run one MI; ``info`` holds the MI's measurements."""
        if self.link is None:
            raise RuntimeError("reset() first")
        if self.steps >= self.episode_len:
            raise RuntimeError("episode is over: call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)[:1]
        self.rate = float(apply_action_array(np.array([self.rate]), a)[0])
        mi = self.sim.step(np.array([self.rate]))
        self.steps += 1
        obs = self.sim.observation()[0].astype(np.float32)
        info = mi_info(mi, 0, self.link.bandwidth)
        return obs, float(mi.reward[0]), False, self.steps >= self.episode_len, info


class AuroraVecEnv:
    """N connections stepped together with gymnasium-style ``reset``/``step`` over arrays.

    All links start together and episodes have a fixed length, so with ``auto_reset`` (training) every
    link starts its next episode in the same step: the returned observations are the new episodes' and
    ``info['final_obs']`` the last ones of the old episodes. Without it, stepping past the end raises.
    ``count_noise`` (fluid only) gives the fluid model packet-like integer counts (training).
    """

    def __init__(
        self,
        n: int,
        sim: SimName = "fluid",
        episode_len: int = EPISODE_MIS,
        auto_reset: bool = True,
        count_noise: bool = False,
    ) -> None:
        self.num_envs = n
        self.count_noise = count_noise
        self.sim_name = sim
        self.episode_len = episode_len
        self.auto_reset = auto_reset
        self.sim: FluidNetwork | PacketBatch = FluidNetwork(n) if sim == "fluid" else PacketBatch(n)
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.rngs: list[np.random.Generator] = []
        self.links: list[LinkParams] = []
        self.rate = np.zeros(n)
        self.steps = 0

    def reset(
        self, seed: int | None = None, links: Sequence[tuple[LinkParams, float]] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Link i seeded ``seed + i`` (fresh entropy without a seed); ``links`` pins (link, start rate)."""
        if seed is None:
            base = np.random.SeedSequence().generate_state(1)[0]
            seed = int(base)
        if self.count_noise and isinstance(self.sim, FluidNetwork):
            self.sim.count_rng = np.random.default_rng([seed, 7])
        self.rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        return self._new_episodes(links), {"links": list(self.links)}

    def _new_episodes(self, pinned: Sequence[tuple[LinkParams, float]] | None = None) -> NDArray[np.float32]:
        drawn = [draw_episode(rng) for rng in self.rngs]
        if pinned is not None:
            drawn = [(lk, st, d[2]) for (lk, st), d in zip(pinned, drawn, strict=True)]
        self.links = [d[0] for d in drawn]
        starts = np.array([d[1] for d in drawn])
        if isinstance(self.sim, FluidNetwork):
            obs, _ = self.sim.reset(self.links, starts)
        else:
            obs, _ = self.sim.reset(self.links, starts, [d[2] for d in drawn])
        self.rate = self.sim.rate.copy()
        self.steps = 0
        return obs.astype(np.float32)

    @property
    def bandwidth(self) -> NDArray[np.float64]:
        return np.array([lk.bandwidth for lk in self.links])

    def step(
        self, actions: NDArray[np.floating] | Sequence[float]
    ) -> tuple[
        NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        """Step every link; info holds the MI record ``mi``, ``final_obs`` and the links' bandwidths."""
        if self.steps >= self.episode_len:
            raise RuntimeError("episode is over: call reset()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)
        self.rate = apply_action_array(self.rate, a)
        mi = self.sim.step(self.rate)
        self.steps += 1
        obs = self.sim.observation().astype(np.float32)
        truncated = np.full(self.num_envs, self.steps >= self.episode_len)
        info: dict[str, Any] = {"mi": mi, "final_obs": obs, "bandwidth": self.bandwidth}
        if truncated[0] and self.auto_reset:
            obs = self._new_episodes()
        return obs, mi.reward, np.zeros(self.num_envs, dtype=bool), truncated, info


def register_envs() -> None:
    """Register ``bpc/Aurora-v0`` with gymnasium (idempotent); nothing registers at import time."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=f"{__name__}:AuroraEnv", max_episode_steps=None)
