"""ONNX models (``model "agent.onnx"``), evaluated with onnxruntime on the CPU.

An ONNX file is data: a protobuf graph of standard operators and their weights, with no code that runs
when it loads, so unlike TorchScript it needs no trust (no entry in ``models/manifest.json``, no
``--allow-torchscript``).  It is read like every model file (:func:`bpc.runtime.dnn.read_model_file`:
a regular file, not empty, bounded), parsed with onnx's protobuf classes, and handed to onnxruntime as
bytes.  A graph whose tensors live in external data files is refused before onnxruntime sees it: given
bytes, onnxruntime reads such files relative to the working folder (measured), files bpc never opened
or bounded (save the model with its weights inside).

* **Shapes**: the graph must have one input and gives its first output; the input's feature size
  (its last dimension, when the file declares it) and the output size (from a probe with a zero row)
  are checked against the program exactly as a torch file's (:func:`bpc.runtime.dnn.check_shapes`).
* **Batches**: one ``session.run`` per batch of rows, when the input's first dimension is dynamic (what
  ``torch.onnx.export(..., dynamic_axes=...)`` and tf2onnx write); a graph exported with a fixed batch
  of 1 runs row by row.
* **Precision**: rows are fed in the input's declared element type, float32 for almost every exported
  network (float64 when the graph declares ``tensor(double)``), and the scores come back as float64.
  ONNX Runtime's float32 kernels may differ from torch's in the last bits (another summation order),
  which can flip an argmax between two scores equal to ~1e-7.
* **Threads**: one intra-op and one inter-op thread, sequential execution (small MLPs run fastest on one
  thread, as for torch); ``BPC_TORCH_THREADS`` sets the intra-op count for both.
* **Time**: a graph may hold a ``Loop`` with a huge trip count, so with a time limit (``--model-timeout``)
  the load, the probe and every run are guarded as a TorchScript model's are.

onnx and onnxruntime are imported only when an ``.onnx`` model loads (``pip install 'bpc[onnx]'``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from .dnn import Guarded, ModelError, check_shapes
from .plan import DnnPlan
from .values import layout

ONNX_SUFFIX = ".onnx"


def is_onnx_path(path: str | os.PathLike[str]) -> bool:
    """Whether a model path names an ONNX file (told by its suffix: a protobuf has no magic number)."""
    return os.fspath(path).lower().endswith(ONNX_SUFFIX)


def _threads() -> int:
    try:
        return max(1, int(os.environ.get("BPC_TORCH_THREADS", "1")))
    except ValueError:
        return 1


class OnnxModel:
    """An onnxruntime session over one graph: ``(B, n_in) -> (B, n_out)`` float64 scores."""

    def __init__(self, session: Any, dtype: type[np.floating[Any]], batched: bool) -> None:
        self.session = session
        self.input = session.get_inputs()[0].name
        self.output = session.get_outputs()[0].name
        self.dtype = dtype
        self.batched = batched
        self.n_in: int | None = None
        self.n_out: int | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        rows = np.ascontiguousarray(x, dtype=self.dtype)
        if self.batched or rows.shape[0] == 1:
            y = self.session.run([self.output], {self.input: rows})[0]
        else:
            y = np.concatenate([np.asarray(self.session.run([self.output], {self.input: rows[i:i + 1]})[0])
                                .reshape(1, -1) for i in range(rows.shape[0])])
        return np.asarray(y, dtype=np.float64).reshape(x.shape[0], -1)


def _tensors(graph: Any) -> Iterator[Any]:
    """Every tensor a graph holds: initializers, sparse ones, constants in attributes, subgraphs'."""
    yield from graph.initializer
    for sparse in graph.sparse_initializer:
        yield from (sparse.values, sparse.indices)
    for node in graph.node:
        for attr in node.attribute:
            if attr.HasField("t"):
                yield attr.t
            yield from attr.tensors
            if attr.HasField("g"):
                yield from _tensors(attr.g)
            for sub in attr.graphs:
                yield from _tensors(sub)


def parse_onnx(data: bytes, where: str, shown: str) -> Any:
    """Refuse what is not an ONNX model, and a model whose weights lie in other files: onnxruntime
    would read those relative to the working folder (measured), a file bpc never opened or bounded."""
    import onnx
    from google.protobuf.message import DecodeError

    model = onnx.ModelProto()
    try:
        model.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"{where}: cannot load {shown} as an ONNX model ({len(data)} bytes): it is not an ONNX "
                         f"protobuf ({_reason(exc)})") from None
    if not model.HasField("graph"):
        raise ModelError(f"{where}: cannot load {shown} as an ONNX model ({len(data)} bytes): it holds no graph")
    for t in _tensors(model.graph):
        if t.data_location == onnx.TensorProto.EXTERNAL:
            raise ModelError(f"{where}: the ONNX model {shown} keeps the tensor `{t.name}` in an external data "
                             "file; bpc loads self-contained models only (onnx.save_model(model, path) without "
                             "save_as_external_data)")
    return model


def _reason(exc: BaseException) -> str:
    from bpc.compiler.safeio import printable

    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    text = lines[0] if lines else type(exc).__name__
    for prefix in ("[ONNXRuntimeError] : ",):
        if text.startswith(prefix):
            text = text[len(prefix):]
    return printable(text)[:300]


def open_onnx(data: bytes, where: str, shown: str, g: Guarded | None = None) -> OnnxModel:
    """A session over a file's bytes, its one float input checked (``n_in`` set when the file declares
    it); ``g`` guards the load when a time limit is set."""
    try:
        import onnx  # noqa: F401  (its protobuf classes read the file before onnxruntime does)
        import onnxruntime as ort
    except ImportError:
        raise ModelError(f"{where}: loading {shown} needs onnx and onnxruntime (pip install 'bpc[onnx]')") from None
    parse_onnx(data, where, shown)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = _threads()
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3                  # errors only: its warnings are not the user's business

    def session() -> Any:
        return ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])

    try:
        if g is not None:
            g.phase = "load"
            sess = g.call(session)
        else:
            sess = session()
    except Exception as exc:  # onnxruntime raises its own kinds for a file that is not a valid graph
        raise ModelError(f"{where}: cannot load {shown} as an ONNX model ({len(data)} bytes): "
                         f"{_reason(exc)}") from None
    inputs, outputs = sess.get_inputs(), sess.get_outputs()
    if len(inputs) != 1 or not outputs:
        raise ModelError(f"{where}: the ONNX model {shown} has {len(inputs)} inputs and {len(outputs)} outputs; "
                         "bpc feeds one input (the input event's fields) and reads the first output")
    kind = str(inputs[0].type)
    if kind not in ("tensor(float)", "tensor(double)"):
        raise ModelError(f"{where}: the ONNX model {shown} takes a {kind} input; bpc feeds tensor(float) "
                         "or tensor(double)")
    dims = list(inputs[0].shape or [])
    if len(dims) != 2:
        raise ModelError(f"{where}: the ONNX model {shown} takes an input of shape {dims}; bpc feeds "
                         "[batch, features]")
    model = OnnxModel(sess, np.float64 if kind == "tensor(double)" else np.float32,
                      batched=not isinstance(dims[0], int) or dims[0] <= 0)
    model.n_in = dims[1] if isinstance(dims[1], int) else None
    return model


def load_onnx(data: bytes, dnn: DnnPlan, shown: str, timeout: float | None) -> Any:
    """An ONNX model from a file's bytes, its shapes checked against ``dnn`` (raises :class:`ModelError`)."""
    where = f"dnn `{dnn.name}`"
    g = Guarded(None, f"{where} ({shown})", timeout) if timeout is not None and timeout > 0 else None
    model = open_onnx(data, where, shown, g)
    check_shapes(dnn, model.n_in, None, shown)
    call: Any = model
    if g is not None:
        g.model, g.phase = model, "first forward (the probe)"
        call = g
    try:
        y = call(np.zeros((1, dnn.n_in)))
    except Exception as exc:  # onnxruntime's error for an input it does not accept
        raise ModelError(f"{where}: the ONNX model {shown} does not accept {dnn.n_in} inputs "
                         f"(`{dnn.input.name}`: {layout(dnn.input)}): {_reason(exc)}") from None
    model.n_in, model.n_out = dnn.n_in, int(y.shape[1])
    check_shapes(dnn, None, model.n_out, shown)
    if g is None:
        return model
    g.phase = "forward"       # the SIGALRM backstop stays armed (~8 us a batch): bpc does not rely on
    return g                  # onnxruntime releasing the GIL for the watchdog
