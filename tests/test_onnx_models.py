"""ONNX models (issue 18): `model "agent.onnx"` runs like the equivalent torch state_dict.

Two MLPs: one exported from torch (``torch.onnx.export``, Gemm/Relu/Softmax) and one built with onnx's
helper API from the same kind of torch weights (MatMul+Add/Tanh/Softmax).  Each runs under a small
program in both engines and must give the same episodes.csv bytes and the same events and actions in
trace.jsonl as the state_dict it came from, on the same seed (scores within 1e-6: float32's last bits).  Wrong shapes and bad files are exit 2 naming the dnn and the file.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpc.runtime.compile import compile_text
from bpc.runtime.dnn import ModelError, load_model

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from onnx import TensorProto, helper, numpy_helper  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PROGRAM = """enum Action { Forward, Left, Right }
input  event Observe(x: real[2] 0..1, t: real 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { select argmax%s }
scenario Step { loop { wait Observe
  wait Act } }
rule NoForwardWhenHigh {
  when Observe as o if o.t > 0.6
  block Act(Forward)
}
rule NoLeftWhenLow {
  when Observe as o if o.t < 0.4
  block Act(Left)
}
"""


def mlp(sizes: tuple[int, ...], act: Any, seed: int = 0) -> Any:
    torch.manual_seed(seed)
    layers: list[Any] = []
    for a, b in zip(sizes, sizes[1:], strict=False):
        layers += [torch.nn.Linear(a, b), act()]
    return torch.nn.Sequential(*layers[:-1]).eval()


def exported(net: Any, n_in: int, path: Path, *, softmax: bool = True, dynamic: bool = True) -> Path:
    """``net`` (+ softmax) written by torch's exporter (the TorchScript-based one: no onnxscript needed)."""
    full = torch.nn.Sequential(net, torch.nn.Softmax(-1)) if softmax else net
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(full, (torch.zeros(1, n_in),), buf, dynamo=False, input_names=["obs"],
                          output_names=["scores"],
                          dynamic_axes={"obs": {0: "batch"}, "scores": {0: "batch"}} if dynamic else None)
    path.write_bytes(buf.getvalue())
    return path


def built(net: Any, path: Path, *, batch: int | str = "batch") -> Path:
    """The tanh MLP ``net`` + softmax, as MatMul+Add/Tanh nodes made with onnx.helper."""
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    nodes, inits, h = [], [], "obs"
    for i, lin in enumerate(linears):
        w = numpy_helper.from_array(lin.weight.detach().numpy().T.copy(), f"w{i}")
        b = numpy_helper.from_array(lin.bias.detach().numpy().copy(), f"b{i}")
        inits += [w, b]
        nodes += [helper.make_node("MatMul", [h, f"w{i}"], [f"m{i}"]),
                  helper.make_node("Add", [f"m{i}", f"b{i}"], [f"a{i}"])]
        h = f"a{i}"
        if i < len(linears) - 1:
            nodes.append(helper.make_node("Tanh", [h], [f"t{i}"]))
            h = f"t{i}"
    nodes.append(helper.make_node("Softmax", [h], ["scores"], axis=-1))
    n_in, n_out = linears[0].in_features, linears[-1].out_features
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [batch, n_in])],
                              [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [batch, n_out])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


def run(prog: Path, model: Path, out: Path, engine: str) -> int:
    from bpc.cli import main

    return main(["run", str(prog), "--env", "random", "--env-opt", "steps=6", "--episodes", "12", "--seed", "3",
                 "--batch", "4", "--engine", engine, "--trace", "-q", "--model", str(model), "--out", str(out)])


def same_run(tmp_path: Path, options: str, pt: Path, onnx_file: Path, engine: str) -> None:
    prog = tmp_path / "p.bp"
    prog.write_text(PROGRAM % options, encoding="utf-8")
    rc_pt = run(prog, pt, tmp_path / "pt", engine)
    rc_onnx = run(prog, onnx_file, tmp_path / "onnx", engine)
    assert rc_pt == rc_onnx and rc_pt in (0, 1)
    assert (tmp_path / "onnx" / "episodes.csv").read_bytes() == (tmp_path / "pt" / "episodes.csv").read_bytes()
    pt_steps, onnx_steps = (trace(tmp_path / k / "trace.jsonl") for k in ("pt", "onnx"))
    assert [s[:2] for s in onnx_steps] == [s[:2] for s in pt_steps]     # every event and chosen action
    assert len({s[1] for s in pt_steps if s[1]}) > 1          # the rules overrode the network's choice
    np.testing.assert_allclose([s[2] for s in onnx_steps], [s[2] for s in pt_steps], rtol=0, atol=1e-6)


def trace(path: Path) -> list[tuple[str, str, float]]:
    """(event, chosen action, score) per trace line: scores differ from torch's in float32's last bits."""
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        row = json.loads(line)
        payload = row.get("payload", {})
        out.append((str(row.get("event")), str(payload.get("action", "")), float(payload.get("score", 0.0))))
    return out


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_a_torch_exported_mlp_runs_as_its_state_dict(engine: str, tmp_path: Path) -> None:
    net = mlp((3, 16, 16, 3), torch.nn.ReLU)
    torch.save(net.state_dict(), tmp_path / "a.pt")
    same_run(tmp_path, "", tmp_path / "a.pt", exported(net, 3, tmp_path / "a.onnx"), engine)


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_an_mlp_built_with_the_helper_api_runs_as_its_state_dict(engine: str, tmp_path: Path) -> None:
    net = mlp((3, 12, 3), torch.nn.Tanh, seed=5)
    torch.save(net.state_dict(), tmp_path / "b.pt")
    same_run(tmp_path, "; activation tanh", tmp_path / "b.pt", built(net, tmp_path / "b.onnx"), engine)


def test_a_batch_is_one_run_and_a_fixed_batch_of_one_runs_row_by_row(tmp_path: Path) -> None:
    plan = compile_text(PROGRAM % "", "m.bp")
    net = mlp((3, 8, 3), torch.nn.Tanh)
    dyn = load_model(built(net, tmp_path / "d.onnx"), plan.dnns[0])
    one = load_model(built(net, tmp_path / "f.onnx", batch=1), plan.dnns[0])
    assert dyn.batched and not one.batched and dyn.n_in == 3 and dyn.n_out == 3
    calls: list[int] = []
    real = dyn.session.run

    def counting(outputs: Any, feed: dict[str, np.ndarray]) -> Any:
        calls.append(len(feed["obs"]))
        return real(outputs, feed)

    dyn.session.run = counting
    x = np.random.default_rng(0).random((7, 3))
    y = dyn(x)
    assert calls == [7] and y.dtype == np.float64 and y.shape == (7, 3)
    np.testing.assert_allclose(one(x), y, rtol=0, atol=1e-7)
    with torch.no_grad():
        want = torch.softmax(net(torch.as_tensor(x, dtype=torch.float32)), -1).double().numpy()
    np.testing.assert_allclose(y, want, rtol=0, atol=1e-6)


def test_a_time_limit_guards_an_onnx_model(tmp_path: Path) -> None:
    plan = compile_text(PROGRAM % "", "m.bp")
    m = load_model(exported(mlp((3, 4, 3), torch.nn.ReLU), 3, tmp_path / "g.onnx"), plan.dnns[0], timeout=5)
    assert m.limit == 5 and m.phase == "forward" and m(np.zeros((2, 3))).shape == (2, 3)


def _net_file(tmp: Path, sizes: tuple[int, ...], name: str) -> str:
    return str(exported(mlp(sizes, torch.nn.ReLU), sizes[0], tmp / name))


def _truncated(tmp: Path) -> str:
    data = Path(_net_file(tmp, (3, 64, 3), "full.onnx")).read_bytes()
    (tmp / "cut.onnx").write_bytes(data[: len(data) // 2])
    return str(tmp / "cut.onnx")


def _write(tmp: Path, name: str, data: bytes) -> str:
    (tmp / name).write_bytes(data)
    return str(tmp / name)


CASES = {
    "wrong input size": (lambda tmp: _net_file(tmp, (4, 8, 3), "i.onnx"),
                         r"i.onnx takes 4 inputs, but its input event `Observe` has 3 \(x: 2, t: 1\)"),
    "wrong output size": (lambda tmp: _net_file(tmp, (3, 8, 2), "o.onnx"), r"o.onnx gives 2 outputs, but `Act` needs 3"),
    "not onnx": (lambda tmp: _write(tmp, "t.onnx", b"hello, I am text\n"), r"cannot load .*t.onnx as an ONNX model"),
    "a state_dict named .onnx": (lambda tmp: (torch.save(mlp((3, 3), torch.nn.ReLU).state_dict(), tmp / "s.onnx"),
                                              str(tmp / "s.onnx"))[1], r"cannot load .*s.onnx as an ONNX model"),
    "empty": (lambda tmp: _write(tmp, "e.onnx", b""), r"e.onnx is empty \(0 bytes\)"),
    "directory": (lambda tmp: (tmp / "d.onnx").mkdir() or str(tmp / "d.onnx"), r"is a directory, not a regular file"),
    "truncated": (_truncated, r"cannot load .*cut.onnx as an ONNX model"),
    "missing": (lambda tmp: str(tmp / "nope.onnx"), r"No such file or directory"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_onnx_file_is_exit_2_naming_the_dnn_and_the_file(case: str, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    import re

    from bpc.cli import main

    prog = tmp_path / "p.bp"
    prog.write_text(PROGRAM % "", encoding="utf-8")
    make, message = CASES[case]
    path = make(tmp_path)
    code = main(["run", str(prog), "--env", "random", "--episodes", "1", "-q", f"--model=Policy={path}"])
    err = capsys.readouterr().err
    assert code == 2, (case, code, err)
    assert "Traceback" not in err and "internal error" not in err
    assert "dnn `Policy`" in err and re.search(message, err), err


def test_load_model_raises_a_model_error_for_a_graph_with_two_inputs(tmp_path: Path) -> None:
    graph = helper.make_graph([helper.make_node("Add", ["a", "b"], ["c"])], "two",
                              [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["n", 3]) for n in "ab"],
                              [helper.make_tensor_value_info("c", TensorProto.FLOAT, ["n", 3])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    (tmp_path / "two.onnx").write_bytes(model.SerializeToString())
    plan = compile_text(PROGRAM % "", "m.bp")
    with pytest.raises(ModelError, match=r"has 2 inputs and 1 outputs"):
        load_model(tmp_path / "two.onnx", plan.dnns[0])


def test_weights_in_an_external_file_are_refused_before_onnxruntime_reads_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    w = numpy_helper.from_array(np.full((3, 3), 1 / 3, np.float32), "w")
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "ext",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 3])], [w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save_model(model, str(tmp_path / "e.onnx"), save_as_external_data=True, location="e.data",
                    size_threshold=0)
    monkeypatch.chdir(tmp_path)           # where onnxruntime would find e.data, given the bytes
    plan = compile_text(PROGRAM % "", "m.bp")
    with pytest.raises(ModelError, match=r"keeps the tensor `w` in an external data file"):
        load_model(tmp_path / "e.onnx", plan.dnns[0])


def shipped_agent_as_onnx(name: str, path: Path) -> Path:
    """A shipped Turtlebot agent's state_dict (``net.0``, ``net.2``, ``net.4``), exported to ONNX."""
    sd = torch.load(ROOT / "models" / "turtlebot" / name, weights_only=True)
    net = mlp((9, 32, 32, 3), torch.nn.ReLU)
    net.load_state_dict({k.removeprefix("net."): v for k, v in sd.items()})
    return exported(net, 9, path)


@pytest.mark.parametrize(("agent", "engine"), [("agent-10.pt", "batch"), ("agent-03.pt", "scalar")])
def test_a_shipped_turtlebot_agent_as_onnx_runs_its_20_episodes_as_the_state_dict(
        agent: str, engine: str, tmp_path: Path) -> None:
    from bpc.cli import main

    onnx_file = shipped_agent_as_onnx(agent, tmp_path / "agent.onnx")
    prog = ROOT / "rules" / "turtlebot" / "guarded.bp"
    for name, model in (("pt", ROOT / "models" / "turtlebot" / agent), ("onnx", onnx_file)):
        assert main(["run", str(prog), "--episodes", "20", "--seed", "1", "--engine", engine, "--trace", "-q",
                     "--model", str(model), "--out", str(tmp_path / name)]) in (0, 1)
    assert (tmp_path / "onnx" / "episodes.csv").read_bytes() == (tmp_path / "pt" / "episodes.csv").read_bytes()
    pt_steps, onnx_steps = (trace(tmp_path / k / "trace.jsonl") for k in ("pt", "onnx"))
    assert [s[:2] for s in onnx_steps] == [s[:2] for s in pt_steps]
    np.testing.assert_allclose([s[2] for s in onnx_steps], [s[2] for s in pt_steps], rtol=0, atol=1e-6)


# ---------------------------------------------------------------- bpc check --dnn reads the same file


def test_the_dnn_aware_checker_reads_the_same_layers_from_onnx(tmp_path: Path) -> None:
    from bpc.verify.nn.network import NetworkShapeError, load_mlp

    agent = ROOT / "models" / "turtlebot" / "agent-10.pt"
    pt = load_mlp(agent)
    for onnx_file in (shipped_agent_as_onnx("agent-10.pt", tmp_path / "a.onnx"),):
        net = load_mlp(onnx_file)
        assert (net.activation, net.output, net.widths) == (pt.activation, pt.output, pt.widths)
        for a, b in zip(net.weights + net.biases, pt.weights + pt.biases, strict=True):
            assert np.array_equal(a, b)
    tanh = mlp((3, 6, 6, 3), torch.nn.Tanh, seed=2)
    net = load_mlp(built(tanh, tmp_path / "t.onnx"))            # MatMul + Add, Tanh, Softmax
    assert (net.activation, net.output, net.widths) == ("tanh", "softmax", (3, 6, 6, 3))
    x = np.random.default_rng(0).random((5, 3))
    np.testing.assert_allclose(net.torch_outputs(x), net.outputs(x), atol=1e-6)
    graph = helper.make_graph([helper.make_node("Sigmoid", ["x"], ["y"])], "sig",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 3])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    (tmp_path / "s.onnx").write_bytes(model.SerializeToString())
    with pytest.raises(NetworkShapeError, match=r"node 1 \(`Sigmoid`\) is not part of an MLP's chain"):
        load_mlp(tmp_path / "s.onnx")


def test_check_dnn_proves_obstacle_ahead_with_the_onnx_agent(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from test_check_dnn import HEADER, NEVER_FORWARD, OBSTACLE_AHEAD

    from bpc.cli import main

    onnx_file = shipped_agent_as_onnx("agent-10.pt", tmp_path / "agent.onnx")
    prog = tmp_path / "prog.bp"
    prog.write_text(HEADER.format(model=onnx_file.as_posix()) + OBSTACLE_AHEAD + NEVER_FORWARD, encoding="utf-8")
    capsys.readouterr()
    code = main(["check", str(prog), "-q", "--json", "--dnn"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["result"] == "ok" and doc["dnn"]["dnns"][0]["used"]
    prog.write_text(HEADER.format(model=onnx_file.as_posix()) + NEVER_FORWARD, encoding="utf-8")
    code = main(["check", str(prog), "-q", "--json", "--dnn"])
    doc = json.loads(capsys.readouterr().out)
    v = doc["violations"][0]                # replayed by onnxruntime, the model bpc run would use
    assert code == 1 and v["replay"]["reproduced"] and not v["possibly_spurious"]


def test_a_regression_reads_its_real_fields_and_a_wrong_count_is_a_model_error(tmp_path: Path) -> None:
    plan = compile_text("""input  event Observe(x: real[2] 0..1, t: real 0..1)
output event Move(v: real -1..1, w: real -1..1)
dnn Pilot: Observe -> Move { }
scenario Step { loop { wait Observe
  wait Move } }
""", "r.bp")
    net = mlp((3, 8, 2), torch.nn.ReLU)
    m = load_model(exported(torch.nn.Sequential(net, torch.nn.Tanh()), 3, tmp_path / "r.onnx", softmax=False),
                   plan.dnns[0])
    x = np.random.default_rng(1).random((4, 3))
    with torch.no_grad():
        want = torch.tanh(net(torch.as_tensor(x, dtype=torch.float32))).double().numpy()
    np.testing.assert_allclose(m(x), want, rtol=0, atol=1e-6)
    with pytest.raises(ModelError, match=r"w.onnx gives 3 outputs, but `Move` needs 2"):
        load_model(exported(mlp((3, 8, 3), torch.nn.ReLU), 3, tmp_path / "w.onnx", softmax=False), plan.dnns[0])


def test_a_graph_that_loops_for_ever_is_stopped_by_the_model_timeout(tmp_path: Path) -> None:
    import subprocess
    import sys

    vec = [helper.make_tensor_value_info("v_in", TensorProto.FLOAT, ["n", 3])]
    body = helper.make_graph(
        [helper.make_node("Identity", ["c_in"], ["c_out"]), helper.make_node("Identity", ["v_in"], ["v_out"])], "body",
        [helper.make_tensor_value_info("i", TensorProto.INT64, []),
         helper.make_tensor_value_info("c_in", TensorProto.BOOL, []), *vec],
        [helper.make_tensor_value_info("c_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_out", TensorProto.FLOAT, ["n", 3])])
    nodes = [helper.make_node("Constant", [], ["m"], value=helper.make_tensor("m", TensorProto.INT64, [], [10**15])),
             helper.make_node("Constant", [], ["c"], value=helper.make_tensor("c", TensorProto.BOOL, [], [True])),
             helper.make_node("Loop", ["m", "c", "obs"], ["v"], body=body),
             helper.make_node("Softmax", ["v"], ["scores"], axis=-1)]
    graph = helper.make_graph(nodes, "forever", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", 3])],
                              [helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["n", 3])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    (tmp_path / "loop.onnx").write_bytes(model.SerializeToString())
    prog = tmp_path / "p.bp"
    prog.write_text(PROGRAM % "", encoding="utf-8")
    r = subprocess.run([str(Path(sys.executable).parent / "bpc"), "run", str(prog), "--env", "random", "--episodes",
                        "1", "-q", "--model", str(tmp_path / "loop.onnx"), "--model-timeout", "0.5"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "dnn `Policy`" in r.stderr and "time limit of 0.5 s" in r.stderr, r.stderr
