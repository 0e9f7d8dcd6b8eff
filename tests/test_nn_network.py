"""verify/nn/network.py: MLPs read the way runtime/dnn.py loads them; other shapes refused clearly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from bpc.compiler.errors import InputError
from bpc.compiler.frontend import load
from bpc.compiler.lower import lower
from bpc.runtime.plan import build_plan
from bpc.verify.nn.network import NetworkShapeError, from_layers, load_mlp

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")   # torch.jit.* in torch 2.13

ROOT = Path(__file__).resolve().parent.parent
AGENT = ROOT / "models" / "turtlebot" / "agent-10.pt"


def test_turtlebot_agent_matches_the_runtime_model() -> None:
    plan = build_plan(lower(load(ROOT / "rules" / "turtlebot" / "guarded.bp")[1]))
    net = load_mlp(AGENT, plan.dnns[0])
    assert net.widths == (9, 32, 32, 3) and net.activation == "relu" and net.output == "softmax"
    x = np.random.default_rng(0).uniform(0, 1, size=(64, 9))
    assert np.max(np.abs(net.outputs(x) - net.torch_outputs(x))) < 1e-6
    import hashlib

    assert net.sha256 == hashlib.sha256(AGENT.read_bytes()).hexdigest()


def test_state_dict_with_other_entries_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "bad.pt"
    torch.save({"0.weight": torch.zeros(3, 2), "0.bias": torch.zeros(3), "norm.running_mean": torch.zeros(3)}, p)
    with pytest.raises(InputError, match="unexpected entries"):
        load_mlp(p)


def test_untrusted_torchscript_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "s.pt"
    torch.jit.save(torch.jit.script(torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.ReLU(), torch.nn.Linear(3, 2))), p)
    with pytest.raises(InputError, match="TorchScript"):
        load_mlp(p)
    net = load_mlp(p, allow_torchscript=True)
    assert net.widths == (2, 3, 2) and net.output == "linear"
    x = np.random.default_rng(1).normal(size=(8, 2))
    assert np.allclose(net.outputs(x), net.torch_outputs(x), atol=1e-5)


def test_torchscript_of_another_shape_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "s.pt"
    torch.jit.save(torch.jit.script(torch.nn.Sequential(torch.nn.Linear(2, 3), torch.nn.Sigmoid(), torch.nn.Linear(3, 2))), p)
    with pytest.raises(NetworkShapeError, match="Sigmoid"):
        load_mlp(p, allow_torchscript=True)


def test_unknown_activation_is_refused() -> None:
    with pytest.raises(NetworkShapeError, match="relu or tanh"):
        from_layers([(np.eye(2), None)], "gelu", "linear")
