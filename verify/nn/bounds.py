"""Sound bounds on an MLP over an input box: interval arithmetic and CROWN-style linear bounds.

Why both: intervals are cheap and sometimes tighter on a neuron, CROWN (back-substitution of linear
relaxations, Zhang et al. 2018) is much tighter through several layers; each hidden neuron keeps the
intersection of the two.  The result of :func:`linear_bounds` is a pair of linear functions of the
input, ``A_lo x + c_lo <= C z(x) <= A_hi x + c_hi`` on the box, for the rows of ``C`` over the
logits ``z`` (e.g. ``z_i - z_j`` for argmax, the differences of a softmax threshold); they are
minimised over the box in closed form (:func:`concretize`), or over the box and linear input
constraints by the caller (an LP).

Relaxations (``l < 0 < u`` an unstable neuron; stable ones are exact):

* ReLU: upper ``u/(u-l) (z - l)``, lower ``alpha z`` with ``alpha = 1`` when ``u > -l`` else 0
  (the adaptive choice of CROWN).
* tanh on ``[l, u]``: slope ``k`` = the chord's, offsets the exact min and max of ``tanh(z) - k z``
  on ``[l, u]`` (at the ends and where ``sech^2 z = k``), widened by ``1e-12``.

Arithmetic is float64 over the float32 weights; the bounds are about the real-valued network with
those weights (the solvers' witnesses are replayed in torch, solve.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import Mlp

SLACK = 1e-12          # widening of every tanh offset (float rounding in tanh itself)


@dataclass(frozen=True)
class LayerBounds:
    """Pre-activation bounds of every hidden layer (``lo[i]``, ``hi[i]`` of layer ``i``'s affine
    output), and of the logits last."""

    lo: tuple[np.ndarray, ...]
    hi: tuple[np.ndarray, ...]

    @property
    def unstable(self) -> int:
        """Hidden neurons whose sign the bounds leave open (the binaries of an exact MILP)."""
        return int(sum(int(np.sum((lo < 0) & (hi > 0))) for lo, hi in zip(self.lo[:-1], self.hi[:-1], strict=True)))


def interval_bounds(net: Mlp, lo: np.ndarray, hi: np.ndarray) -> LayerBounds:
    """Interval arithmetic through every layer."""
    los: list[np.ndarray] = []
    his: list[np.ndarray] = []
    a_lo, a_hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        wp, wn = np.maximum(w, 0), np.minimum(w, 0)
        z_lo = wp @ a_lo + wn @ a_hi + b
        z_hi = wp @ a_hi + wn @ a_lo + b
        los.append(z_lo)
        his.append(z_hi)
        if i < len(net.weights) - 1:
            a_lo, a_hi = _act(net.activation, z_lo), _act(net.activation, z_hi)
    return LayerBounds(tuple(los), tuple(his))


def _act(name: str, z: np.ndarray) -> np.ndarray:
    return np.maximum(z, 0.0) if name == "relu" else np.tanh(z)


def relaxation(name: str, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per neuron ``(aL, bL, aU, bU)`` with ``aL z + bL <= act(z) <= aU z + bU`` on ``[l, u]``."""
    l, u = lo, hi  # noqa: E741
    if name == "relu":
        active, inactive = l >= 0, u <= 0
        unstable = ~active & ~inactive
        span = np.where(unstable, u - l, 1.0)
        a_u = np.where(active, 1.0, np.where(unstable, u / span, 0.0))
        b_u = np.where(unstable, -u * l / span, 0.0)
        a_l = np.where(active, 1.0, np.where(unstable, (u > -l).astype(np.float64), 0.0))
        return a_l, np.zeros_like(l), a_u, b_u
    return _tanh_relaxation(l, u)


def _tanh_relaxation(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    l, u = lo, hi  # noqa: E741
    width = u - l
    narrow = width < 1e-9
    k = np.where(narrow, 1.0 - np.tanh(l) ** 2, (np.tanh(u) - np.tanh(l)) / np.where(narrow, 1.0, width))
    k = np.clip(k, 0.0, 1.0)
    cands = [l, u]
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.where(k > 0, np.arccosh(1.0 / np.sqrt(np.where(k > 0, k, 1.0))), np.inf)
    for r in (root, -root):
        cands.append(np.where((r > l) & (r < u) & np.isfinite(r), r, l))
    g = np.stack([np.tanh(c) - k * c for c in cands])
    lo_off = g.min(axis=0) - SLACK
    hi_off = g.max(axis=0) + SLACK
    if narrow.any():   # a point interval: the tangent, widened by the slope times the width
        extra = width + SLACK
        lo_off = np.where(narrow, lo_off - extra, lo_off)
        hi_off = np.where(narrow, hi_off + extra, hi_off)
    return k, lo_off, k, hi_off


def crown(net: Mlp, lo: np.ndarray, hi: np.ndarray) -> LayerBounds:
    """Pre-activation bounds of every layer: CROWN back-substitution intersected with intervals."""
    los, his = crown_batch(net, np.atleast_2d(lo), np.atleast_2d(hi))
    return LayerBounds(tuple(v[0] for v in los), tuple(v[0] for v in his))


def crown_batch(net: Mlp, lo: np.ndarray, hi: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`crown` for a batch of boxes ``(B, n_in)`` at once: per layer ``(B, width)`` arrays.

    Why batched: branch and bound examines tens of thousands of small boxes, and numpy's per-call
    overhead, not the arithmetic, dominates one box of a 32-wide net."""
    w0, b0 = net.weights[0], net.biases[0]
    wp, wn = np.maximum(w0, 0), np.minimum(w0, 0)
    los: list[np.ndarray] = [lo @ wp.T + hi @ wn.T + b0]
    his: list[np.ndarray] = [hi @ wp.T + lo @ wn.T + b0]
    a_lo, a_hi = _act(net.activation, los[0]), _act(net.activation, his[0])
    last = len(net.weights) - 1
    for layer in range(1, last + 1):
        w, b = net.weights[layer], net.biases[layer]
        wp, wn = np.maximum(w, 0), np.minimum(w, 0)
        i_lo = a_lo @ wp.T + a_hi @ wn.T + b
        i_hi = a_hi @ wp.T + a_lo @ wn.T + b
        al, cl, ah, ch = back_batch(net, layer, np.eye(w.shape[0]), los, his)
        l1, _ = concretize_batch(al, cl, lo, hi)
        _, u1 = concretize_batch(ah, ch, lo, hi)
        los.append(np.maximum(l1, i_lo))
        his.append(np.minimum(u1, i_hi))
        if layer < last:
            a_lo, a_hi = _act(net.activation, los[-1]), _act(net.activation, his[-1])
    return los, his


def back_batch(net: Mlp, layer: int, c: np.ndarray, los: list[np.ndarray], his: list[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear lower and upper bounds of ``c @ z_layer`` as functions of the input, per box:
    ``(A_lo (B, R, n_in), c_lo (B, R), A_hi, c_hi)``."""
    nb = los[0].shape[0]
    rel = [relaxation(net.activation, los[k], his[k]) for k in range(layer)]
    out = []
    for sign in (1.0, -1.0):
        lam = np.broadcast_to(sign * c @ net.weights[layer], (nb,) + (c.shape[0], net.weights[layer].shape[1]))
        const = np.broadcast_to(sign * c @ net.biases[layer], (nb, c.shape[0])).copy()
        for k in range(layer - 1, -1, -1):
            a_l, b_l, a_u, b_u = rel[k]
            pos, neg = np.maximum(lam, 0), np.minimum(lam, 0)
            const += np.einsum("brn,bn->br", pos, b_l) + np.einsum("brn,bn->br", neg, b_u)
            lam = pos * a_l[:, None, :] + neg * a_u[:, None, :]
            const += lam @ net.biases[k]
            lam = lam @ net.weights[k]
        out.append((sign * lam, sign * const))
    (a_lo, c_lo), (a_hi, c_hi) = out
    return a_lo, c_lo, a_hi, c_hi


def linear_bounds(net: Mlp, lb: LayerBounds, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A_lo, c_lo, A_hi, c_hi)``: ``A_lo x + c_lo <= c @ logits(x) <= A_hi x + c_hi`` on the box
    ``lb`` was computed for (rows of ``c``: linear functions of the logits)."""
    al, cl, ah, ch = back_batch(net, len(net.weights) - 1, np.atleast_2d(c), [v[None] for v in lb.lo],
                                [v[None] for v in lb.hi])
    return al[0], cl[0], ah[0], ch[0]


def concretize_batch(a: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`concretize` per box: ``a (B, R, n)``, ``c (B, R)``, ``lo``/``hi`` ``(B, n)``."""
    pos, neg = np.maximum(a, 0), np.minimum(a, 0)
    lo3, hi3 = lo[:, :, None], hi[:, :, None]
    return ((pos @ lo3 + neg @ hi3)[..., 0] + c, (pos @ hi3 + neg @ lo3)[..., 0] + c)


def concretize(a: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The min and max of each row ``a x + c`` over the box ``[lo, hi]``."""
    pos, neg = np.maximum(a, 0), np.minimum(a, 0)
    return pos @ lo + neg @ hi + c, pos @ hi + neg @ lo + c
