"""Event selection's randomness: the seeded uniform streams both engines draw from.

The choice rules that read them (the tiers and the index functions) are :mod:`.sync`'s.  Every
random choice consumes exactly one double ``u`` in [0, 1) from the episode's stream, at fixed
decision points, so the scalar and the batched engine make the same choices from the same seed:

* ``uniform`` (and ties under ``priority``): draw only when there are two or more candidates;
  candidate ``int(u * n)`` in slot order.
* DNN ``sample``: always one draw per decision (like the raw agent, which draws one uniform per step);
  inverse CDF over the enabled outputs' scores in slot order, ``u`` scaled by the enabled mass when
  some output is blocked (renormalization), unscaled when all are enabled (so a program with no rules
  replays the raw agent exactly).  All enabled scores zero: uniform.
* DNN ``argmax``: no draw; the first highest enabled score (the next-best when the best is blocked).
* ``pick`` of a modifier: draw when two or more candidates; weighted by ``score`` where the picked
  events have one, else uniform.

Streams read their generator in blocks; numpy's ``random(n)`` yields the same doubles as n single
calls, so the block size never changes a result.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

BLOCK = 256


class UniformStream:
    """One episode's uniforms, read from a numpy Generator in blocks."""

    __slots__ = ("gen", "buf", "pos")

    def __init__(self, gen: np.random.Generator) -> None:
        self.gen = gen
        self.buf: list[float] = []
        self.pos = 0

    def next(self) -> float:
        if self.pos >= len(self.buf):
            self.buf = self.gen.random(BLOCK).tolist()
            self.pos = 0
        u = self.buf[self.pos]
        self.pos += 1
        return u


def episode_generator(seed: int, episode: int) -> np.random.Generator:
    """The selection generator of episode ``episode`` of a run seeded ``seed`` (independent of batching)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(episode)]))


class UniformBuffers:
    """The batched twin of :class:`UniformStream`: one row of buffered uniforms per episode."""

    def __init__(self, gens: Sequence[np.random.Generator]) -> None:
        self.gens = list(gens)
        self.buf = np.stack([g.random(BLOCK) for g in self.gens]) if self.gens else np.zeros((0, BLOCK))
        self.pos = np.zeros(len(self.gens), dtype=np.int64)

    def refill(self, rows: np.ndarray) -> None:
        """New blocks for the rows of the mask ``rows`` that used up theirs (what :meth:`draw` does
        before a draw; the stream of uniforms is the same)."""
        for i in np.flatnonzero(rows & (self.pos >= BLOCK)).tolist():
            self.buf[i] = self.gens[i].random(BLOCK)
            self.pos[i] = 0

    def draw(self, rows: np.ndarray) -> np.ndarray:
        """One uniform for each row of the boolean mask ``rows`` (0 elsewhere)."""
        out = np.zeros(len(self.gens))
        idx = np.flatnonzero(rows)
        if idx.size == 0:
            return out
        pos = self.pos[idx]
        if pos.max() >= BLOCK:                       # rare: refill the rows that used up their block
            for i in idx[pos >= BLOCK]:
                self.buf[i] = self.gens[i].random(BLOCK)
                self.pos[i] = 0
            pos = self.pos[idx]
        out[idx] = self.buf[idx, pos]
        self.pos[idx] = pos + 1
        return out
