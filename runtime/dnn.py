"""DNN adapters: a model is any callable ``(B, n_in) float64 array -> (B, n_out) array``.

The engines hand every adapter float64 inputs and each casts them to what its network computes in: an
MLP state_dict and a plain numpy callable get float32 (the dtype torch models are trained in), a
TorchScript module gets float64 when it accepts float64 (one that casts its input itself, e.g. to keep
a carried rate in double precision) and float32 otherwise, decided once by the probe.

Files load two ways (never unpickling code):

* a torch ``state_dict`` (``torch.load(path, weights_only=True)``) of an MLP.  The architecture comes
  from the dnn's options (``layers 9, 32, 32, 3``, ``activation relu|tanh``, ``output
  softmax|tanh|linear``); without them it is read off the ``*.weight`` matrices in file order, with
  ReLU between layers and softmax on a classifier's output (linear on a regression's).
* a TorchScript archive (``torch.jit.load``), probed once with a zero input.

Shapes are checked when the model loads, against the program: the input event's fields flattened in
declaration order, and one score per enum value (classifiers) or the output event's real fields
(regressions).  Errors name the dnn, the event, the expected and the actual size.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .plan import DnnPlan
from .values import layout


class ModelError(Exception):
    """A model file that cannot serve a dnn binding (missing, unreadable, wrong shape)."""


@dataclass
class CallableModel:
    """Wrap a numpy function (tests, recorded scores, non-torch policies) as a model."""

    fn: Callable[[np.ndarray], Any]
    n_in: int | None = None
    n_out: int | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        return np.asarray(self.fn(x), dtype=np.float64).reshape(x.shape[0], -1)


class TorchMLP:
    """An MLP evaluated with the same torch ops as ``nn.Linear``/``nn.ReLU``/``torch.softmax``."""

    def __init__(self, layers: Sequence[tuple[Any, Any]], activation: str, output: str) -> None:
        import torch

        self.torch = torch
        self.layers = [(w.detach().float().contiguous(), None if b is None else b.detach().float().contiguous())
                       for w, b in layers]
        self.activation = activation
        self.output = output
        self.n_in = int(self.layers[0][0].shape[1])
        self.n_out = int(self.layers[-1][0].shape[0])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        torch = self.torch
        f = torch.nn.functional
        with torch.no_grad():
            h = torch.as_tensor(np.ascontiguousarray(x, dtype=np.float32))
            last = len(self.layers) - 1
            for i, (w, b) in enumerate(self.layers):
                h = f.linear(h, w, b)
                if i < last:
                    h = torch.relu(h) if self.activation == "relu" else torch.tanh(h)
            if self.output == "softmax":
                h = torch.softmax(h, dim=-1)
            elif self.output == "tanh":
                h = torch.tanh(h)
            return h.double().numpy()


class TorchScriptModel:
    """A scripted module, fed in ``dtype`` (float32 unless the probe finds it accepts float64)."""

    def __init__(self, module: Any) -> None:
        import torch

        self.torch = torch
        self.module = module
        self.n_in: int | None = None
        self.n_out: int | None = None
        self.dtype: type[np.floating[Any]] = np.float32

    def __call__(self, x: np.ndarray) -> np.ndarray:
        torch = self.torch
        with torch.no_grad():
            y = self.module(torch.as_tensor(np.ascontiguousarray(x, dtype=self.dtype)))
        if isinstance(y, tuple | list):
            y = y[0]
        return y.double().numpy().reshape(x.shape[0], -1)


def resolve_model_path(path: str, program_file: str | None = None) -> Path:
    """A model path as written: absolute, relative to the working folder, to the .bp file, or shipped."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    if program_file:
        q = Path(program_file).resolve().parent / p
        if q.exists():
            return q
        for parent in Path(program_file).resolve().parents:
            if (parent / p).exists():
                return parent / p
    parts = p.parts
    if parts and parts[0] == "models":
        try:
            shipped = resources.files("bpc.models").joinpath(*parts[1:])
            if shipped.is_file():
                return Path(str(shipped))
        except (ModuleNotFoundError, FileNotFoundError):
            pass
    return p


def _opt(options: Mapping[str, tuple[Any, ...]], name: str) -> tuple[Any, ...] | None:
    v = options.get(name)
    return tuple(v) if v is not None else None


def load_model(path: str | Path, dnn: DnnPlan) -> Any:
    """Load a model file for a dnn binding and check its shapes (raises :class:`ModelError`)."""
    p = Path(path)
    where = f"dnn `{dnn.name}`"
    if not p.exists():
        raise ModelError(f"{where}: no model file {p}")
    try:
        import torch
    except ImportError:
        raise ModelError(f"{where}: loading {p} needs torch (pip install 'bpc[torch]')") from None
    script = False
    try:
        with zipfile.ZipFile(p) as z:
            script = any(n.endswith("constants.pkl") or "/code/" in n for n in z.namelist())
    except zipfile.BadZipFile:
        script = False
    if script:
        try:
            module = torch.jit.load(str(p), map_location="cpu")
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"{where}: cannot load the TorchScript model {p}: {exc}") from None
        model = TorchScriptModel(module)
        _probe(model, dnn, p)
        return model
    try:
        sd = torch.load(str(p), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises many kinds here (pickle, zip, runtime)
        raise ModelError(f"{where}: cannot read {p} as a torch state_dict: {exc}") from None
    if isinstance(sd, Mapping) and "state_dict" in sd and isinstance(sd["state_dict"], Mapping):
        sd = sd["state_dict"]
    if not isinstance(sd, Mapping):
        raise ModelError(f"{where}: {p} holds a {type(sd).__name__}, not a state_dict")
    layers = _linear_layers(sd)
    if not layers:
        raise ModelError(f"{where}: {p} has no linear layers (no 2-D `*.weight` tensors)")
    widths = _opt(dnn.options, "layers")
    if widths is not None:
        want = [int(w) for w in widths]
        got = [int(layers[0][0].shape[1])] + [int(w.shape[0]) for w, _ in layers]
        if want != got:
            raise ModelError(f"{where}: `layers {', '.join(map(str, want))}` is declared, but {p} has layers "
                             f"{', '.join(map(str, got))}")
    act = (_opt(dnn.options, "activation") or ("relu",))[0]
    out = (_opt(dnn.options, "output") or ("softmax" if dnn.classifier is not None else "linear",))[0]
    if act not in ("relu", "tanh"):
        raise ModelError(f"{where}: `activation {act}` is not relu or tanh")
    if out not in ("softmax", "tanh", "linear"):
        raise ModelError(f"{where}: `output {out}` is not softmax, tanh or linear")
    model_mlp = TorchMLP(layers, str(act), str(out))
    check_shapes(dnn, model_mlp.n_in, model_mlp.n_out, str(p))
    return model_mlp


def _linear_layers(sd: Mapping[str, Any]) -> list[tuple[Any, Any]]:
    out = []
    for k, v in sd.items():
        if k.endswith(".weight") and hasattr(v, "dim") and v.dim() == 2:
            b = sd.get(k[: -len("weight")] + "bias")
            out.append((v, b))
    for (w0, _), (w1, _) in zip(out, out[1:], strict=False):
        if w0.shape[0] != w1.shape[1]:
            raise ModelError(f"the linear layers do not chain: {tuple(w0.shape)} then {tuple(w1.shape)}")
    return out


def check_shapes(dnn: DnnPlan, n_in: int | None, n_out: int | None, what: str) -> None:
    if n_in is not None and n_in != dnn.n_in:
        raise ModelError(f"dnn `{dnn.name}`: the model {what} takes {n_in} inputs, but its input event "
                         f"`{dnn.input.name}` has {dnn.n_in} ({_layout(dnn)})")
    if n_out is not None and n_out != dnn.n_out:
        out = dnn.outputs[0].name if dnn.outputs else "?"
        raise ModelError(f"dnn `{dnn.name}`: the model {what} gives {n_out} outputs, but `{out}` needs "
                         f"{dnn.n_out} ({dnn.out_layout})")


def _probe(model: TorchScriptModel, dnn: DnnPlan, p: Path) -> None:
    model.dtype = np.float64
    try:
        model(np.zeros((1, dnn.n_in)))
    except Exception:  # a float32 network rejects double input: feed it float32
        model.dtype = np.float32
    try:
        y = model(np.zeros((1, dnn.n_in)))
    except Exception as exc:  # whatever the scripted code raises on a wrong shape
        raise ModelError(f"dnn `{dnn.name}`: the TorchScript model {p} does not accept {dnn.n_in} inputs "
                         f"(`{dnn.input.name}`: {layout(dnn.input)}): {str(exc).splitlines()[0]}") from None
    model.n_in, model.n_out = dnn.n_in, int(y.shape[1])
    check_shapes(dnn, None, model.n_out, str(p))


def wrap_model(obj: Any, dnn: DnnPlan) -> Any:
    """Anything a user passes as a model: a path, a torch module, or a numpy callable."""
    if isinstance(obj, str | Path):
        return load_model(obj, dnn)
    try:
        import torch

        if isinstance(obj, torch.nn.Module):
            mod = obj.eval()

            def fn(x: np.ndarray) -> np.ndarray:
                with torch.no_grad():
                    return mod(torch.as_tensor(x, dtype=torch.float32)).double().numpy()

            m = CallableModel(fn)
            y = m(np.zeros((1, dnn.n_in)))
            check_shapes(dnn, None, y.shape[1], type(obj).__name__)
            return m
    except ImportError:
        pass
    if callable(obj):
        return obj if isinstance(obj, CallableModel | TorchMLP | TorchScriptModel) else CallableModel(obj)
    raise ModelError(f"dnn `{dnn.name}`: cannot use a {type(obj).__name__} as a model")


def _layout(dnn: DnnPlan) -> str:
    """The model input's layout: the fields it reads (the `inputs` option, default all) and their sizes."""
    names = dnn.input_fields or tuple(f.name for f in dnn.input.fields)
    return ", ".join(f"{f.name}: {f.size}" for n in names for f in [dnn.input.field(n)] if f is not None)
