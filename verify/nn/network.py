"""An MLP as exact float64 matrices, read from a model file the way ``bpc run`` loads it.

Why a separate form: the bound propagation and the MILP encoding need the weights as plain arrays,
and every SAT witness must be re-evaluated by the very torch model the runtime would run.  So a
:class:`Mlp` holds both: the float64 layers (for the solvers) and the loaded runtime adapter (for the
replay).  Files are read with runtime/dnn.py's own functions (bounded read, weights-only unpickling,
its ``_linear_layers`` checks, the TorchScript trust rule of models/manifest.json), once: the bytes
hashed are the bytes loaded.

Accepted shapes: Linear layers with ReLU or tanh between them, the output softmax, tanh or linear --
a state_dict (architecture from the dnn's options, as runtime/dnn.py reads them), or a TorchScript
``nn.Sequential`` of ``Linear``/``ReLU``/``Tanh`` (and a final ``Softmax``/``Tanh``) whose extracted
weights reproduce the scripted forward, or an ONNX graph (``*.onnx``) that is a chain of ``Gemm`` (or
``MatMul`` + ``Add``) nodes with ``Relu``/``Tanh`` between them and an optional final ``Softmax``/``Tanh``,
whose extracted weights reproduce onnxruntime's outputs (its replay model is the onnxruntime session
``bpc run`` uses), or a Stable-Baselines3 zip with a Discrete action space (its actor, read by
runtime/sb3_model.py: the ``data`` JSON's readable keys and ``policy.pth``, weights only).  Anything else is refused with an :class:`InputError`.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bpc.compiler.errors import InputError
from bpc.runtime import dnn as rdnn
from bpc.runtime.onnx_model import is_onnx_path, open_onnx, parse_onnx
from bpc.runtime.sb3_model import check_spaces, is_sb3_zip, read_sb3

ACTIVATIONS = ("relu", "tanh")
OUTPUTS = ("softmax", "tanh", "linear")


class NetworkShapeError(InputError):
    """A model that is not an MLP of Linear + ReLU/tanh layers (DNN-aware checking cannot read it)."""


@dataclass(frozen=True, eq=False)
class Mlp:
    """Affine layers ``z_{i+1} = W_i a_i + b_i`` with ``activation`` between them and ``output`` last.

    ``weights``/``biases`` are float64 copies of the float32 tensors (float32 -> float64 is exact, so
    the solvers reason about the very numbers torch multiplies).  ``model`` is the runtime adapter
    (``TorchMLP`` or ``TorchScriptModel``): :meth:`torch_outputs` calls it, the way ``bpc run`` does.
    ``sha256`` is the model file's hash (the cache key and what the report names)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    output: str
    sha256: str
    model: Any = None

    @property
    def n_in(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def n_out(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def widths(self) -> tuple[int, ...]:
        return (self.n_in,) + tuple(int(w.shape[0]) for w in self.weights)

    def logits(self, x: np.ndarray) -> np.ndarray:
        """The last affine layer's values (before ``output``), in float64, for a (B, n_in) batch."""
        h = np.atleast_2d(np.asarray(x, dtype=np.float64))
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.T + b
            if i < last:
                h = np.maximum(h, 0.0) if self.activation == "relu" else np.tanh(h)
        return h

    def outputs(self, x: np.ndarray) -> np.ndarray:
        """The network's outputs in float64 (softmax/tanh applied)."""
        return apply_output(self.output, self.logits(x))

    def torch_outputs(self, x: np.ndarray) -> np.ndarray:
        """The outputs as the runtime computes them (the real torch model, float32 or as probed)."""
        if self.model is None:
            return self.outputs(x)
        return np.asarray(self.model(np.atleast_2d(np.asarray(x, dtype=np.float64))), dtype=np.float64)


def apply_output(output: str, z: np.ndarray) -> np.ndarray:
    """Softmax (stable), tanh or identity on a (B, n) array of logits."""
    if output == "softmax":
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)
    if output == "tanh":
        return np.tanh(z)
    return z


def from_layers(layers: Sequence[tuple[np.ndarray, np.ndarray | None]], activation: str = "relu",
                output: str = "softmax", *, torch_model: bool = True) -> Mlp:
    """An :class:`Mlp` from (weight, bias) arrays (tests, generated nets); its replay model is the
    runtime's ``TorchMLP`` of the same float32 weights unless ``torch_model`` is False."""
    ws = tuple(np.asarray(w, dtype=np.float32).astype(np.float64) for w, _ in layers)
    bs = tuple(np.zeros(w.shape[0]) if b is None else np.asarray(b, dtype=np.float32).astype(np.float64)
               for (_, b), w in zip(layers, ws, strict=True))
    _check(ws, bs, activation, output, "the layers")
    h = hashlib.sha256()
    for w, b in zip(ws, bs, strict=True):
        h.update(w.tobytes())
        h.update(b.tobytes())
    h.update(f"{activation}/{output}".encode())
    model = None
    if torch_model:
        import torch

        model = rdnn.TorchMLP([(torch.tensor(w, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
                               for w, b in zip(ws, bs, strict=True)], activation, output)
    return Mlp(ws, bs, activation, output, h.hexdigest(), model)


def _check(ws: Sequence[np.ndarray], bs: Sequence[np.ndarray], activation: str, output: str, what: str) -> None:
    if activation not in ACTIVATIONS:
        raise NetworkShapeError(f"{what}: activation `{activation}` is not relu or tanh\n"
                                "help: DNN-aware checking reads MLPs of Linear layers with ReLU or tanh between them")
    if output not in OUTPUTS:
        raise NetworkShapeError(f"{what}: output `{output}` is not softmax, tanh or linear")
    if not ws:
        raise NetworkShapeError(f"{what}: no linear layers")
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise NetworkShapeError(f"{what}: layer {i + 1} has weight {w.shape} and bias {b.shape}")
        if i and ws[i - 1].shape[0] != w.shape[1]:
            raise NetworkShapeError(f"{what}: layers {i} and {i + 1} do not chain")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise NetworkShapeError(f"{what}: layer {i + 1} holds NaN or infinite values")


def load_mlp(path: str | Path, dnn: Any = None, *, activation: str | None = None, output: str | None = None,
             allow_torchscript: bool = False) -> Mlp:
    """Read ``path`` as runtime/dnn.py would for the dnn binding ``dnn`` (a ``runtime.plan.DnnPlan``,
    whose ``layers``/``activation``/``output`` options and shapes are honoured; None: the defaults,
    or ``activation``/``output`` given here) and extract its MLP.  Raises :class:`InputError`
    (``ModelError`` for the file, :class:`NetworkShapeError` for a network of another shape)."""
    name = getattr(dnn, "name", None)
    where = f"dnn `{name}`" if name else "the model"
    shown = rdnn.show_path(path)
    data = rdnn.read_model_file(path, where)
    digest = hashlib.sha256(data).hexdigest()
    options: Mapping[str, tuple[Any, ...]] = getattr(dnn, "options", {}) or {}
    act = str((options.get("activation") or (activation or "relu",))[0])
    if is_onnx_path(path):
        mlp = _from_onnx(data, digest, where, shown)
        if dnn is not None:
            rdnn.check_shapes(dnn, mlp.n_in, mlp.n_out, shown)
        return mlp
    try:
        import torch
    except ImportError:
        raise rdnn.ModelError(f"{where}: DNN-aware checking of {shown} needs torch (pip install 'bpc[torch]')") \
            from None
    classifier = getattr(dnn, "classifier", None) is not None if dnn is not None else True
    out = str((options.get("output") or (output or ("softmax" if classifier else "linear"),))[0])
    kind = rdnn.archive_kind(data)
    if kind == "bad-zip":
        raise rdnn.ModelError(f"{where}: the model file {shown} is a corrupted zip archive")
    if kind == "zip" and is_sb3_zip(data):
        return _from_sb3(data, digest, dnn, where, shown)
    if kind == "torchscript":
        if not allow_torchscript and digest not in rdnn.shipped_hashes():
            raise rdnn.ModelError(f"{where}: {shown} is a TorchScript archive, which is code; bpc loads only the "
                                  f"TorchScript models it ships unless you trust this one: pass {rdnn.TRUST_HINT}")
        try:
            module = torch.jit.load(io.BytesIO(data), map_location="cpu")
        except Exception as exc:  # whatever a malformed archive raises
            raise rdnn.ModelError(f"{where}: cannot load the TorchScript model {shown}: {exc}") from None
        mlp = _from_script(module, digest, f"{where} ({shown})")
    else:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sd = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
        except Exception as exc:  # torch raises many kinds here
            raise rdnn.ModelError(f"{where}: cannot read {shown} as a torch state_dict (weights only): "
                                  f"{rdnn._load_reason(exc)}") from None
        if isinstance(sd, Mapping) and isinstance(sd.get("state_dict"), Mapping):
            sd = sd["state_dict"]
        if not isinstance(sd, Mapping):
            raise rdnn.ModelError(f"{where}: {shown} holds a {type(sd).__name__}, not a state_dict")
        layers = rdnn._linear_layers(sd, where, shown)
        ws = tuple(w.detach().float().double().numpy() for w, _ in layers)
        bs = tuple(np.zeros(w.shape[0]) if b is None else b.detach().float().double().numpy()
                   for (_, b), w in zip(layers, ws, strict=True))
        _check(ws, bs, act, out, f"{where} ({shown})")
        mlp = Mlp(ws, bs, act, out, digest, rdnn.TorchMLP(layers, act, out))
    if dnn is not None:
        rdnn.check_shapes(dnn, mlp.n_in, mlp.n_out, shown)
    return mlp


def _from_script(module: Any, digest: str, what: str) -> Mlp:
    """The MLP inside a scripted ``nn.Sequential``, checked against the scripted forward itself."""
    if getattr(module, "original_name", "") != "Sequential":
        raise NetworkShapeError(f"{what}: the TorchScript module is a `{getattr(module, 'original_name', '?')}`, "
                                "not an nn.Sequential\nhelp: DNN-aware checking reads a Sequential of Linear and "
                                "ReLU/Tanh layers, or a state_dict (torch.save(model.state_dict(), path))")
    kinds = [(str(getattr(c, "original_name", "?")), c) for _, c in module.named_children()]
    ws: list[np.ndarray] = []
    bs: list[np.ndarray] = []
    acts: set[str] = set()
    out = "linear"
    for i, (k, c) in enumerate(kinds):
        if k == "Linear":
            w = c.weight.detach().float().double().numpy()
            ws.append(w)
            b = getattr(c, "bias", None)
            bs.append(np.zeros(w.shape[0]) if b is None else b.detach().float().double().numpy())
        elif k in ("ReLU", "Tanh") and i < len(kinds) - 1:
            acts.add(k.lower())
        elif k in ("Softmax", "Tanh") and i == len(kinds) - 1:
            out = k.lower()
        else:
            raise NetworkShapeError(f"{what}: layer {i + 1} is a `{k}`; DNN-aware checking reads Linear, ReLU "
                                    "and Tanh layers (a final Softmax or Tanh)")
    if len(acts) > 1:
        raise NetworkShapeError(f"{what}: mixes ReLU and Tanh layers")
    act = acts.pop() if acts else "relu"
    _check(ws, bs, act, out, what)
    model = rdnn.TorchScriptModel(module)
    mlp = Mlp(tuple(ws), tuple(bs), act, out, digest, model)
    probe = np.random.default_rng(0).uniform(-1, 1, size=(16, mlp.n_in))
    try:
        got = mlp.torch_outputs(probe)
    except Exception as exc:  # the scripted code, on the extracted input size
        raise NetworkShapeError(f"{what}: its forward does not take {mlp.n_in} inputs: {exc}") from None
    if got.shape != (16, mlp.n_out) or not np.allclose(got, mlp.outputs(probe), atol=1e-4, rtol=1e-4):
        raise NetworkShapeError(f"{what}: its forward is not the Sequential of its layers")
    return mlp


def _onnx_layers(graph: Any, what: str) -> tuple[list[np.ndarray], list[np.ndarray], list[str], str]:
    """The affine layers, the activations between them and the output of a chain-of-nodes ONNX MLP."""
    from onnx import numpy_helper

    init = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    feeds = [i.name for i in graph.input if i.name not in init]
    if len(feeds) != 1 or not graph.output:
        raise NetworkShapeError(f"{what}: the graph has {len(feeds)} inputs; DNN-aware checking reads one")
    h = feeds[0]
    ws: list[np.ndarray] = []
    bs: list[np.ndarray | None] = []
    acts: list[str] = []
    out = "linear"
    help_ = ("help: DNN-aware checking reads Gemm (or MatMul + Add) nodes with Relu or Tanh between them "
             "and a final Softmax or Tanh")
    for i, node in enumerate(graph.node):
        attrs = {a.name: a for a in node.attribute}
        ins = list(node.input)
        op = node.op_type
        if out != "linear":
            raise NetworkShapeError(f"{what}: node {i + 1} (`{op}`) comes after the output's {out}\n{help_}")
        if op == "Gemm" and ins[0] == h and len(ins) >= 2 and ins[1] in init:
            if any(attrs[k].f != 1.0 for k in ("alpha", "beta") if k in attrs) or \
                    ("transA" in attrs and attrs["transA"].i):
                raise NetworkShapeError(f"{what}: node {i + 1} is a Gemm with alpha, beta or transA\n{help_}")
            b_mat = np.asarray(init[ins[1]], dtype=np.float64)
            ws.append(b_mat if "transB" in attrs and attrs["transB"].i else b_mat.T)
            bs.append(np.asarray(init[ins[2]], dtype=np.float64).reshape(-1) if len(ins) > 2 and ins[2] else None)
        elif op == "MatMul" and ins[0] == h and ins[1] in init:
            ws.append(np.asarray(init[ins[1]], dtype=np.float64).T)
            bs.append(None)
        elif op == "Add" and h in ins and bs and bs[-1] is None and len(acts) == len(ws) - 1 \
                and (set(ins) - {h}) <= set(init):
            bs[-1] = np.asarray(init[next(n for n in ins if n != h)], dtype=np.float64).reshape(-1)
        elif op in ("Relu", "Tanh") and ins[0] == h and ws and len(acts) == len(ws) - 1:
            acts.append(op.lower())
        elif op == "Softmax" and ins[0] == h and ws and len(acts) == len(ws) - 1 \
                and ("axis" not in attrs or attrs["axis"].i in (-1, 1)):
            out = "softmax"
        else:
            raise NetworkShapeError(f"{what}: node {i + 1} (`{op}`) is not part of an MLP's chain\n{help_}")
        h = node.output[0]
    if out == "linear" and acts and len(acts) == len(ws) and acts[-1] == "tanh":
        acts, out = acts[:-1], "tanh"           # a Tanh after the last layer is the output's
    if h != graph.output[0].name or len(acts) != max(len(ws) - 1, 0):
        raise NetworkShapeError(f"{what}: the graph's output is not the end of an MLP's chain\n{help_}")
    if len(set(acts)) > 1:
        raise NetworkShapeError(f"{what}: mixes Relu and Tanh layers")
    return ws, [np.zeros(w.shape[0]) if b is None else b for b, w in zip(bs, ws, strict=True)], acts, out


def _from_onnx(data: bytes, digest: str, where: str, shown: str) -> Mlp:
    """The MLP in an ONNX graph, checked against onnxruntime's outputs (the replay model)."""
    what = f"{where} ({shown})"
    graph = parse_onnx(data, where, shown).graph
    ws, bs, acts, out = _onnx_layers(graph, what)
    ws = [np.asarray(w, dtype=np.float32).astype(np.float64) for w in ws]
    bs = [np.asarray(b, dtype=np.float32).astype(np.float64) for b in bs]
    act = acts[0] if acts else "relu"
    _check(ws, bs, act, out, what)
    model = open_onnx(data, where, shown)
    mlp = Mlp(tuple(ws), tuple(bs), act, out, digest, model)
    probe = np.random.default_rng(0).uniform(-1, 1, size=(16, mlp.n_in))
    try:
        got = mlp.torch_outputs(probe)
    except Exception as exc:  # onnxruntime, on the extracted input size
        raise NetworkShapeError(f"{what}: the graph does not take {mlp.n_in} inputs: {exc}") from None
    if got.shape != (16, mlp.n_out) or not np.allclose(got, mlp.outputs(probe), atol=1e-4, rtol=1e-4):
        raise NetworkShapeError(f"{what}: onnxruntime's outputs are not those of the extracted layers")
    model.n_in, model.n_out = mlp.n_in, mlp.n_out
    return mlp


def _from_sb3(data: bytes, digest: str, dnn: Any, where: str, shown: str) -> Mlp:
    """The actor of a Stable-Baselines3 zip (PPO/A2C logits or DQN Q-values, then softmax), read as
    ``bpc run`` reads it, so its replay model is the runtime's own ``TorchMLP``."""
    actor = read_sb3(data, where, shown)
    if actor.action != "discrete":
        raise NetworkShapeError(f"{where} ({shown}): the policy acts in {actor.space}; DNN-aware checking "
                                "reads classifiers (a Discrete action space)")
    if dnn is not None:
        check_spaces(actor, dnn, shown)
    ws = tuple(w.detach().float().double().numpy() for w, _ in actor.layers)
    bs = tuple(np.zeros(w.shape[0]) if b is None else b.detach().float().double().numpy()
               for (_, b), w in zip(actor.layers, ws, strict=True))
    _check(ws, bs, actor.activation, "softmax", f"{where} ({shown})")
    return Mlp(ws, bs, actor.activation, "softmax", digest, rdnn.TorchMLP(actor.layers, actor.activation, "softmax"))
