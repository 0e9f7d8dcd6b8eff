"""verify/nn/bounds.py: interval and CROWN bounds contain every sampled output (ReLU and tanh)."""

from __future__ import annotations

import numpy as np
import pytest

from bpc.verify.nn.bounds import concretize, crown, interval_bounds, linear_bounds, relaxation
from bpc.verify.nn.network import from_layers

TOL = 1e-9


def _net(rng: np.random.Generator, widths: list[int], act: str) -> object:
    layers = [(rng.normal(size=(o, i)), rng.normal(size=o) * 0.5) for i, o in zip(widths, widths[1:], strict=False)]
    return from_layers(layers, act, "softmax", torch_model=False)


@pytest.mark.parametrize("act", ["relu", "tanh"])
@pytest.mark.parametrize("seed", range(6))
def test_bounds_contain_samples(act: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    net = _net(rng, [int(rng.integers(2, 5)), 8, 6, 3], act)
    lo = rng.uniform(-1, 0.5, size=net.n_in)
    hi = lo + rng.uniform(0.01, 1.5, size=net.n_in)
    x = lo + rng.random((4000, net.n_in)) * (hi - lo)
    x = np.vstack([x, lo, hi])
    z = net.logits(x)
    for lb in (interval_bounds(net, lo, hi), crown(net, lo, hi)):
        assert np.all(z >= lb.lo[-1] - TOL) and np.all(z <= lb.hi[-1] + TOL)
    cb = crown(net, lo, hi)
    c = rng.normal(size=(4, 3))
    al, cl, ah, ch = linear_bounds(net, cb, c)
    v = z @ c.T
    assert np.all(v >= x @ al.T + cl - TOL) and np.all(v <= x @ ah.T + ch + TOL)
    vlo, _ = concretize(al, cl, lo, hi)
    _, vhi = concretize(ah, ch, lo, hi)
    assert np.all(v >= vlo - TOL) and np.all(v <= vhi + TOL)


def test_crown_tighter_than_intervals_on_a_deep_net() -> None:
    rng = np.random.default_rng(7)
    net = _net(rng, [3, 16, 16, 16, 3], "relu")
    lo, hi = -np.ones(3), np.ones(3)
    ib, cb = interval_bounds(net, lo, hi), crown(net, lo, hi)
    assert np.sum(cb.hi[-1] - cb.lo[-1]) < np.sum(ib.hi[-1] - ib.lo[-1])


@pytest.mark.parametrize("act", ["relu", "tanh"])
def test_relaxations_are_sound(act: str) -> None:
    rng = np.random.default_rng(3)
    lo = rng.uniform(-4, 3, size=300)
    hi = lo + np.concatenate([rng.uniform(0, 5, size=290), np.zeros(10)])
    a_l, b_l, a_u, b_u = relaxation(act, lo, hi)
    for t in np.linspace(0, 1, 41):
        z = lo + t * (hi - lo)
        y = np.maximum(z, 0) if act == "relu" else np.tanh(z)
        assert np.all(a_l * z + b_l <= y + TOL) and np.all(y <= a_u * z + b_u + TOL)
