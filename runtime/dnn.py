"""DNN adapters: a model is any callable ``(B, n_in) float64 array -> (B, n_out) array``.

The engines hand every adapter float64 inputs and each casts them to what its network computes in: an
MLP state_dict and a plain numpy callable get float32 (the dtype torch models are trained in), a
TorchScript module gets float64 when it accepts float64 (one that casts its input itself, e.g. to keep
a carried rate in double precision) and float32 otherwise, decided once by the probe.

Files load two ways:

* a torch ``state_dict`` (``torch.load(..., weights_only=True)``: tensors only, a pickle naming any
  other global is refused) of an MLP.  The architecture comes from the dnn's options (``layers 9, 32,
  32, 3``, ``activation relu|tanh``, ``output softmax|tanh|linear``); without them it is read off the
  ``*.weight`` matrices in file order, with ReLU between layers and softmax on a classifier's output
  (linear on a regression's).  Only ``*.weight`` matrices and their ``*.bias`` vectors may be in it.
* a TorchScript archive (``torch.jit.load``), probed once with a zero input.  **TorchScript is code**:
  its ``__setstate__`` runs when it loads and its ``forward`` may do anything TorchScript can (loop
  forever, burn CPU, print).  So bpc loads one only when it is trusted: its sha256 is in the manifest
  of the models bpc ships (``models/manifest.json``, read from bpc's own package, never from the
  working folder), or the user opted in (``allow_torchscript``, ``bpc run --allow-torchscript``).
  An archive is told from a state_dict by its contents (a zip holding ``code/`` or
  ``constants.pkl``), without running it.

Every file is read once, bounded: the path must name a regular file (opened ``O_NONBLOCK`` and checked
with ``fstat`` on the open descriptor, so a FIFO or ``/dev/zero`` cannot hang or fill memory), not
empty and at most :func:`size_bound` bytes; the bytes read are the bytes hashed and loaded (no second
open between the check and the load).  Every problem is a :class:`ModelError` naming the dnn, the file
and the sizes (``bpc run`` exits 2 with it).

Shapes are checked when the model loads, against the program: the input event's fields flattened in
declaration order, and one score per enum value (classifiers) or the output event's real fields
(regressions).  The outputs themselves are checked on every call by the engines (a classifier's scores
in [0, 1] summing to 1, a regression's inside the declared domain: outcome ``model-error``).

**Time limit per call** (``timeout``, ``bpc run --model-timeout``, default 60 s there, none in the
Python API): a model that is code (TorchScript, a Python callable) may never return.  A TorchScript
forward runs in C++ and cannot be interrupted from Python at all, so the only sure way to stop it is to
end the process.  Two layers, measured with ``python -m bench.model_guard_bench`` (per call, best of
runs, on a noisy 2-core machine; the shipped 9-32-32-3 policy takes ~47 µs a row, Aurora's ~110 µs):

* each guarded call stores its start time where one daemon watchdog thread looks every
  ``min(0.25 s, limit / 8)``: ~1 µs a call (+2% on the 9-32-32-3 policy, within the noise).  When a
  call has run past the limit the watchdog writes ``bpc: error: dnn `X` (FILE): the model's forward
  ran past the time limit of S s ...`` on stderr and ends the process with exit 2 (``os._exit``:
  finished episodes are already flushed to the run folder, a row per episode, so ``--resume`` goes
  on from them).  This needs the watchdog to get the GIL, which it does while the forward runs
  Python (the switch interval) or a loaded TorchScript archive (measured: its forward runs with the
  GIL released; a loaded archive cannot call back into Python).
* code that holds the GIL starves that thread: ``torch.jit.load`` runs an archive's ``__setstate__``
  holding it (measured), and a Python callable may call C that does.  For those — every load and
  probe, and every call of a Python callable — ``signal.setitimer(ITIMER_REAL)`` is armed around the
  call for the limit plus a grace, with ``faulthandler`` registered on SIGALRM: the kernel's alarm
  needs no Python, dumps every thread's stack (showing the model call) and ends the process by
  SIGALRM (exit 142 in a shell).  ~8 µs a call (two system calls), so TorchScript forwards do without
  it.  It is used only on the main thread and only while no one else handles SIGALRM.
* rejected: ``faulthandler.dump_traceback_later`` per call (~55 µs a call to re-arm, more than the
  whole forward of a small MLP); a child process per TorchScript model (a pipe round trip per step and
  the batch's tensors copied each way, for the one case the watchdog already covers).

ONNX files (``*.onnx``) are data and load with onnxruntime: see :mod:`bpc.runtime.onnx_model`.
Stable-Baselines3 zips (told by their ``data`` and ``policy.pth`` members) are data too, read without
SB3: see :mod:`bpc.runtime.sb3_model`.

MLPs loaded from a state_dict run bpc's own ``F.linear``/activation code, whose time is bounded by the
weights' size, so they are not guarded.
"""

from __future__ import annotations

import faulthandler
import hashlib
import io
import json
import os
import signal
import stat
import sys
import threading
import time
import warnings
import weakref
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from bpc.compiler.errors import InputError

from .plan import DnnPlan
from .values import layout

MAX_MODEL_BYTES = 2 << 30            # a model file bigger than this is refused before it is read
DEFAULT_MODEL_TIMEOUT = 60.0         # seconds per forward call (`bpc run --model-timeout`)
MANIFEST = "manifest.json"           # in the bpc.models package: sha256 of every shipped model file
TRUST_HINT = "--allow-torchscript"   # what the message tells the user to pass


class ModelError(InputError):
    """A model file that cannot serve a dnn binding (missing, unreadable, untrusted, wrong shape)."""


# ---------------------------------------------------------------- reading a file, bounded


def show_path(path: str | os.PathLike[str]) -> str:
    """A path for a message: control characters escaped, a very long one shortened."""
    from bpc.compiler.safeio import printable

    text = printable(str(path))
    return text if len(text) <= 200 else f"{text[:80]}...{text[-40:]} ({len(str(path))} characters)"


def size_bound() -> tuple[int, str]:
    """The largest model file read: 2 GiB, or a quarter of the memory bpc may use if that is less."""
    from bpc.compiler.budget import default_memory_limit, human_bytes

    mem, why = default_memory_limit()
    if mem // 4 < MAX_MODEL_BYTES:
        return mem // 4, f"a quarter of {why} ({human_bytes(mem)})"
    return MAX_MODEL_BYTES, "the model size bound"


def _kind_of(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_model_file(path: str | os.PathLike[str], where: str) -> bytes:
    """The bytes of a model file, or a :class:`ModelError`: never blocks on a FIFO, never reads a
    device or an unbounded file."""
    from bpc.compiler.budget import human_bytes
    from bpc.compiler.safeio import os_reason

    text = os.fspath(path)
    if not str(text).strip():
        raise ModelError(f"{where}: the model path is empty")
    shown = show_path(text)
    try:
        fd = os.open(text, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ModelError(f"{where}: cannot open the model file {shown}: {os_reason(exc)}") from None
    except ValueError as exc:          # an embedded NUL
        raise ModelError(f"{where}: the model path {shown} is not a valid path: {exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ModelError(f"{where}: the model {shown} is {_kind_of(st.st_mode)}, not a regular file")
        bound, why = size_bound()
        if st.st_size == 0:
            raise ModelError(f"{where}: the model file {shown} is empty (0 bytes)")
        if st.st_size > bound:
            raise ModelError(f"{where}: the model file {shown} has {human_bytes(st.st_size)} "
                             f"({st.st_size} bytes), more than {why} ({bound} bytes)")
        chunks: list[bytes] = []
        got = 0
        while True:                    # to EOF, but never past the bound (a file that grows as it is read)
            chunk = os.read(fd, min(1 << 24, bound + 1 - got))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
            if got > bound:
                raise ModelError(f"{where}: the model file {shown} grew past {why} ({bound} bytes) "
                                 "while it was read")
        return b"".join(chunks)
    except OSError as exc:
        raise ModelError(f"{where}: cannot read the model file {shown}: {os_reason(exc)}") from None
    finally:
        os.close(fd)


def archive_kind(data: bytes) -> str:
    """``"torchscript"`` (a zip with ``code/`` or ``constants.pkl`` under its root), ``"zip"`` (e.g.
    a state_dict from torch.save), ``"bad-zip"`` (looks like a zip, cannot be read as one) or
    ``"other"`` (e.g. a legacy pickle).  Reads the zip's directory only; runs nothing."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, NotImplementedError):
        return "bad-zip" if data[:2] == b"PK" else "other"
    for n in names:
        rest = n.split("/", 1)[1] if "/" in n else n
        if rest == "constants.pkl" or rest.startswith("code/"):
            return "torchscript"
    return "zip"


@lru_cache(maxsize=1)
def shipped_hashes() -> dict[str, str]:
    """sha256 -> shipped file (relative to models/), from bpc's own ``models/manifest.json``."""
    try:
        text = resources.files("bpc.models").joinpath(MANIFEST).read_text(encoding="utf-8")
        data = json.loads(text)
    except (ModuleNotFoundError, FileNotFoundError, OSError, ValueError):
        return {}
    files = data.get("sha256", {}) if isinstance(data, dict) else {}
    return {str(h): str(name) for name, h in files.items()} if isinstance(files, dict) else {}


def manifest_of(folder: Path) -> dict[str, Any]:
    """The manifest of the model files under ``folder`` (what ``python -m bpc.models`` writes)."""
    files = {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(folder.rglob("*.pt"))}
    return {"about": "sha256 of every model file bpc ships; a TorchScript archive whose hash is listed here "
                     "loads without --allow-torchscript (runtime/dnn.py)", "sha256": files}


# ---------------------------------------------------------------- the time limit


class _Watchdog:
    """One daemon thread that ends the process when a guarded call runs past its limit."""

    def __init__(self) -> None:
        self.guards: weakref.WeakSet[Guarded] = weakref.WeakSet()
        self.lock = threading.Lock()
        self.thread: threading.Thread | None = None
        self.poll = 0.25

    def add(self, g: Guarded) -> None:
        with self.lock:
            self.guards.add(g)
            self.poll = min(self.poll, max(0.005, g.limit / 8))
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._watch, name="bpc-model-watchdog", daemon=True)
                self.thread.start()

    def _watch(self) -> None:
        while True:
            time.sleep(self.poll)
            now = time.monotonic()
            with self.lock:
                guards = list(self.guards)
            for g in guards:
                t0 = g.started
                if t0 is not None and now - t0 > g.limit:
                    _expire(g, now - t0)


_WATCHDOG = _Watchdog()
_ALARM_READY: bool | None = None


def _alarm_ok() -> bool:
    """Whether the SIGALRM backstop may be used: the main thread, and no one else handles SIGALRM."""
    global _ALARM_READY
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        return False
    if _ALARM_READY is None:
        try:
            if signal.getsignal(signal.SIGALRM) not in (signal.SIG_DFL, None):
                _ALARM_READY = False
            else:
                faulthandler.register(signal.SIGALRM, file=sys.__stderr__ or sys.stderr, all_threads=True,
                                      chain=True)
                _ALARM_READY = True
        except (ValueError, OSError, RuntimeError, AttributeError):
            _ALARM_READY = False
    return _ALARM_READY


def _expire(g: Guarded, seconds: float) -> None:
    msg = (f"bpc: error: {g.where}: the model's {g.phase} ran past the time limit of {g.limit:g} s "
           f"(ran {seconds:.1f} s); stopped (--model-timeout S sets the limit, 0 for none). Finished "
           "episodes are kept in the --out folder: continue with --resume\n")
    try:
        os.write(2, msg.encode("utf-8", "replace"))
    finally:
        os._exit(2)


class Guarded:
    """A model whose every call has a time limit (see the module docstring)."""

    def __init__(self, model: Any, where: str, limit: float, backstop: bool = True) -> None:
        self.model = model
        self.where = where
        self.limit = float(limit)
        self.backstop = backstop      # arm SIGALRM around each call (for code that may hold the GIL)
        self.phase = "forward"
        self.started: float | None = None
        self.alarm = self.limit + max(2.0, self.limit)       # the backstop, after the watchdog's turn
        _WATCHDOG.add(self)

    def __getattr__(self, name: str) -> Any:            # n_in, n_out, dtype of the wrapped adapter
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        alarm = self.backstop and _alarm_ok()
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, self.alarm)
        self.started = time.monotonic()
        try:
            return fn(*args)
        finally:
            self.started = None
            if alarm:
                signal.setitimer(signal.ITIMER_REAL, 0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.call(self.model, x)


def guard(model: Any, where: str, limit: float | None) -> Any:
    """``model`` with a per-call time limit (``limit`` None or <= 0: as it is)."""
    if limit is None or limit <= 0 or isinstance(model, Guarded | TorchMLP):
        return model
    return Guarded(model, where, limit)


# ---------------------------------------------------------------- adapters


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
        if isinstance(y, tuple | list) and y:
            y = y[0]
        if not isinstance(y, torch.Tensor):
            raise TypeError(f"the forward returned a {type(y).__name__}, not a tensor")
        if y.is_complex():
            raise TypeError(f"the forward returned a {y.dtype} tensor")
        return y.double().numpy().reshape(x.shape[0], -1)


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except (OSError, ValueError):        # a name too long, an embedded NUL: read_model_file says which
        return False


def resolve_model_path(path: str, program_file: str | None = None) -> Path:
    """A model path as written: absolute, relative to the working folder, to the .bp file, or shipped."""
    p = Path(path)
    if not path.strip() or p.is_absolute() or _exists(p):
        return p
    if program_file:
        q = Path(program_file).resolve().parent / p
        if _exists(q):
            return q
        for parent in Path(program_file).resolve().parents:
            if _exists(parent / p):
                return parent / p
    parts = p.parts
    if parts and parts[0] == "models":
        try:
            shipped = resources.files("bpc.models").joinpath(*parts[1:])
            if shipped.is_file():
                return Path(str(shipped))
        except (ModuleNotFoundError, FileNotFoundError, OSError, ValueError):
            pass
    return p


def _opt(options: Mapping[str, tuple[Any, ...]], name: str) -> tuple[Any, ...] | None:
    v = options.get(name)
    return tuple(v) if v is not None else None


def _first_line(exc: BaseException) -> str:
    from bpc.compiler.safeio import printable

    text = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    if text and text[0].startswith("The following operation failed in the TorchScript interpreter"):
        text = text[-1:]        # the TorchScript stack first, the error itself last
    return printable(text[0].strip() if text else type(exc).__name__)[:300]


def load_model(path: str | Path, dnn: DnnPlan, *, allow_torchscript: bool = False,
               timeout: float | None = None) -> Any:
    """Load a model file for a dnn binding and check its shapes (raises :class:`ModelError`).

    A TorchScript archive loads only when bpc ships it (its sha256 is in the manifest) or with
    ``allow_torchscript``; ``timeout`` bounds its load and every forward call (module docstring)."""
    where = f"dnn `{dnn.name}`"
    if isinstance(path, str) and not path.strip():
        raise ModelError(f"{where}: the model path is empty")
    p = Path(path)
    shown = show_path(p)
    data = read_model_file(p, where)
    from .onnx_model import is_onnx_path, load_onnx

    if is_onnx_path(p):
        return load_onnx(data, dnn, shown, timeout)
    try:
        import torch
    except ImportError:
        raise ModelError(f"{where}: loading {shown} needs torch (pip install 'bpc[torch]')") from None
    kind = archive_kind(data)
    if kind == "bad-zip":
        raise ModelError(f"{where}: the model file {shown} ({len(data)} bytes) is a corrupted zip archive "
                         "(neither a torch state_dict nor a TorchScript archive can be read from it)")
    from .sb3_model import is_sb3_zip, load_sb3, not_a_model_zip

    if kind == "zip" and is_sb3_zip(data):
        return load_sb3(data, dnn, shown)
    if kind == "zip":
        not_a_model_zip(data, where, shown)
    if kind == "torchscript":
        digest = hashlib.sha256(data).hexdigest()
        if not allow_torchscript and digest not in shipped_hashes():
            raise ModelError(
                f"{where}: {shown} is a TorchScript archive, which is code: it runs when it loads and in "
                f"every forward. bpc loads only the TorchScript models it ships (models/{MANIFEST}) unless "
                f"you trust this one: pass {TRUST_HINT} (or save the weights as a state_dict: "
                "torch.save(model.state_dict(), path), which needs no trust)")
        return _load_script(data, dnn, shown, timeout)
    try:
        with warnings.catch_warnings():      # torch's notes on pickle protocols are not the user's business
            warnings.simplefilter("ignore")
            sd = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises many kinds here (pickle, zip, runtime)
        raise ModelError(f"{where}: cannot read {shown} as a torch state_dict (weights only): "
                         f"{_load_reason(exc)}") from None
    if isinstance(sd, Mapping) and "state_dict" in sd and isinstance(sd["state_dict"], Mapping):
        sd = sd["state_dict"]
    if not isinstance(sd, Mapping):
        raise ModelError(f"{where}: {shown} holds a {type(sd).__name__}, not a state_dict")
    layers = _linear_layers(sd, where, shown)
    widths = _opt(dnn.options, "layers")
    got = [int(layers[0][0].shape[1])] + [int(w.shape[0]) for w, _ in layers]
    if widths is not None:
        want = [int(w) for w in widths]
        if want != got:
            raise ModelError(f"{where}: `layers {', '.join(map(str, want))}` is declared, but {shown} has layers "
                             f"{', '.join(map(str, got))}")
    act = (_opt(dnn.options, "activation") or ("relu",))[0]
    out = (_opt(dnn.options, "output") or ("softmax" if dnn.classifier is not None else "linear",))[0]
    if act not in ("relu", "tanh"):
        raise ModelError(f"{where}: `activation {act}` is not relu or tanh")
    if out not in ("softmax", "tanh", "linear"):
        raise ModelError(f"{where}: `output {out}` is not softmax, tanh or linear")
    model_mlp = TorchMLP(layers, str(act), str(out))
    check_shapes(dnn, model_mlp.n_in, model_mlp.n_out, shown)
    return model_mlp


def _load_reason(exc: BaseException) -> str:
    """torch.load's reason, without its advice to retry with ``weights_only=False`` (that runs code)."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        rest = [ln.strip() for ln in text.split("WeightsUnpickler error:", 1)[1].splitlines() if ln.strip()]
        detail = rest[0].split(". ")[0] if rest else "not a pickle of tensors"
        from bpc.compiler.safeio import printable

        return (f"the pickle holds more than tensors ({printable(detail)[:200]}); bpc never unpickles "
                "anything else, as that could run code")
    return _first_line(exc)


def _load_script(data: bytes, dnn: DnnPlan, shown: str, timeout: float | None) -> Any:
    import torch

    where = f"dnn `{dnn.name}`"
    g = Guarded(None, f"{where} ({shown})", timeout) if timeout is not None and timeout > 0 else None
    try:
        if g is not None:
            g.phase = "load"
            module = g.call(torch.jit.load, io.BytesIO(data), "cpu")
        else:
            module = torch.jit.load(io.BytesIO(data), map_location="cpu")
    except Exception as exc:  # whatever a malformed archive or its __setstate__ raises
        raise ModelError(f"{where}: cannot load the TorchScript model {shown}: {_first_line(exc)}") from None
    model = TorchScriptModel(module)
    if g is None:
        _probe(model, model, dnn, shown)
        return model
    g.model, g.phase = model, "first forward (the probe)"
    _probe(g, model, dnn, shown)
    g.phase = "forward"
    g.backstop = False        # a loaded archive's forward runs with the GIL released: the watchdog suffices
    return g


def _linear_layers(sd: Mapping[str, Any], where: str, shown: str) -> list[tuple[Any, Any]]:
    """The (weight, bias) pairs of an MLP state_dict, in file order, every entry accounted for."""
    import torch

    out: list[tuple[Any, Any]] = []
    used: set[Any] = set()
    for k, v in sd.items():
        if not isinstance(v, torch.Tensor):
            raise ModelError(f"{where}: {shown}: the entry `{k}` is a {type(v).__name__}, not a tensor")
        if not v.is_floating_point():
            raise ModelError(f"{where}: {shown}: the entry `{k}` has dtype {v.dtype}; an MLP's weights and "
                             "biases must be floating point")
    for k, v in sd.items():
        if not (isinstance(k, str) and (k == "weight" or k.endswith(".weight")) and v.dim() == 2):
            continue
        bk = k[: -len("weight")] + "bias"
        b = sd.get(bk)
        if b is not None:
            if tuple(b.shape) != (int(v.shape[0]),):
                raise ModelError(f"{where}: {shown}: the bias `{bk}` has shape {tuple(b.shape)}, but the weight "
                                 f"`{k}` {tuple(v.shape)} needs a bias of shape ({int(v.shape[0])},)")
            used.add(bk)
        if 0 in tuple(v.shape):
            raise ModelError(f"{where}: {shown}: the weight `{k}` has shape {tuple(v.shape)} (an empty layer)")
        used.add(k)
        out.append((v, b))
    extra = [str(k) for k in sd if k not in used]
    if extra:
        more = f" and {len(extra) - 5} more" if len(extra) > 5 else ""
        raise ModelError(f"{where}: {shown}: unexpected entries {', '.join(f'`{e}`' for e in extra[:5])}{more} "
                         "(an MLP state_dict holds `*.weight` matrices and their `*.bias` vectors only)")
    if not out:
        raise ModelError(f"{where}: {shown} has no linear layers (no 2-D `*.weight` tensors)")
    for (k0, (w0, _)), (k1, (w1, _)) in zip(enumerate(out), enumerate(out[1:], 1), strict=False):
        if w0.shape[0] != w1.shape[1]:
            raise ModelError(f"{where}: {shown}: the linear layers do not chain: layer {k0 + 1} gives "
                             f"{int(w0.shape[0])} values {tuple(w0.shape)}, layer {k1 + 1} takes "
                             f"{int(w1.shape[1])} {tuple(w1.shape)}")
    for k, v in sd.items():
        if not bool(torch.isfinite(v).all()):
            raise ModelError(f"{where}: {shown}: the entry `{k}` holds NaN or infinite values")
    return out


def check_shapes(dnn: DnnPlan, n_in: int | None, n_out: int | None, what: str) -> None:
    if n_in is not None and n_in != dnn.n_in:
        raise ModelError(f"dnn `{dnn.name}`: the model {what} takes {n_in} inputs, but its input event "
                         f"`{dnn.input.name}` has {dnn.n_in} ({_layout(dnn)})")
    if n_out is not None and n_out != dnn.n_out:
        out = dnn.outputs[0].name if dnn.outputs else "?"
        raise ModelError(f"dnn `{dnn.name}`: the model {what} gives {n_out} outputs, but `{out}` needs "
                         f"{dnn.n_out} ({dnn.out_layout})")


def _probe(call: Any, model: TorchScriptModel, dnn: DnnPlan, shown: str) -> None:
    """Find the dtype a scripted model takes and check its output size (``call``: it, maybe guarded)."""
    model.dtype = np.float64
    try:
        call(np.zeros((1, dnn.n_in)))
    except Exception:  # a float32 network rejects double input: feed it float32
        model.dtype = np.float32
    try:
        y = call(np.zeros((1, dnn.n_in)))
    except Exception as exc:  # whatever the scripted code raises on a wrong shape
        raise ModelError(f"dnn `{dnn.name}`: the TorchScript model {shown} does not accept {dnn.n_in} inputs "
                         f"(`{dnn.input.name}`: {layout(dnn.input)}): {_first_line(exc)}") from None
    model.n_in, model.n_out = dnn.n_in, int(y.shape[1])
    check_shapes(dnn, None, model.n_out, shown)


def wrap_model(obj: Any, dnn: DnnPlan, *, allow_torchscript: bool = False, timeout: float | None = None) -> Any:
    """Anything a user passes as a model: a path, a torch module, or a numpy callable."""
    where = f"dnn `{dnn.name}`"
    if isinstance(obj, str | Path):
        return load_model(obj, dnn, allow_torchscript=allow_torchscript, timeout=timeout)
    try:
        import torch

        if isinstance(obj, torch.nn.Module):
            mod = obj.eval()

            def fn(x: np.ndarray) -> np.ndarray:
                with torch.no_grad():
                    return mod(torch.as_tensor(x, dtype=torch.float32)).double().numpy()

            m = guard(CallableModel(fn), where, timeout)
            try:
                y = m(np.zeros((1, dnn.n_in)))
            except Exception as exc:  # the module's own code, on the program's input size
                raise ModelError(f"{where}: the {type(obj).__name__} does not accept {dnn.n_in} inputs: "
                                 f"{_first_line(exc)}") from None
            check_shapes(dnn, None, y.shape[1], type(obj).__name__)
            return m
    except ImportError:
        pass
    if callable(obj):
        if isinstance(obj, TorchMLP | Guarded):
            return obj
        return guard(obj if isinstance(obj, CallableModel | TorchScriptModel) else CallableModel(obj), where,
                     timeout)
    raise ModelError(f"{where}: cannot use a {type(obj).__name__} as a model")


def _layout(dnn: DnnPlan) -> str:
    """The model input's layout: the fields it reads (the `inputs` option, default all) and their sizes."""
    names = dnn.input_fields or tuple(f.name for f in dnn.input.fields)
    return ", ".join(f"{f.name}: {f.size}" for n in names for f in [dnn.input.field(n)] if f is not None)
