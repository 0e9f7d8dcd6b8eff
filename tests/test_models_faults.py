"""Models are inert and bounded; `--env module:factory` cannot shadow bpc's dependencies (issue 15).

Every crafted model is made here: a TorchScript archive whose ``__setstate__`` prints, one whose forward
never returns, a FIFO, ``/dev/zero``, an empty path, a directory, a 5,000-character path, a bias of the
wrong shape, a pickle naming a global that would print, a classifier whose scores are [5, -3, 7].
Each must end in exit 2 naming the dnn and the file (or, for outputs, in the episode outcome
``model-error`` in both engines), never a hang, a traceback or a side effect.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpc.runtime import CallableModel, RunOptions, get_env, run_episodes
from bpc.runtime.compile import compile_text
from bpc.runtime.dnn import ModelError, archive_kind, load_model, manifest_of, shipped_hashes
from bpc.runtime.runner import load_models

torch = pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parent.parent
BPC = [str(Path(sys.executable).parent / "bpc")]   # the console script: no working folder on sys.path

PROGRAM = """enum Action { Forward, Left, Right }
input  event Observe(x: real[2] 0..1, t: real 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { select argmax }
scenario Step { loop { wait Observe
  wait Act } }
"""
REGRESSION = """input  event Observe(x: real[2] 0..1, t: real 0..1)
output event Rate(r: real 0..10)
dnn Rater: Observe -> Rate { }
scenario Step { loop { wait Observe
  wait Rate } }
"""


def plan_of(text: str) -> Any:
    return compile_text(text, "m.bp")


def bpc(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*BPC, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture()
def prog(tmp_path: Path) -> Path:
    p = tmp_path / "m.bp"
    p.write_text(PROGRAM, encoding="utf-8")
    return p


class _Printing(torch.nn.Module):
    """A classifier whose __setstate__ prints (and so runs code) when the archive loads."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.ones(3, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(x @ self.w, -1)

    @torch.jit.export
    def __getstate__(self) -> tuple[torch.Tensor, bool]:
        return (self.w, self.training)

    @torch.jit.export
    def __setstate__(self, state: tuple[torch.Tensor, bool]) -> None:
        print("SETSTATE RAN")
        self.w = state[0]
        self.training = state[1]


class _Loop(torch.nn.Module):
    """A classifier that answers the probe (a zero input) and loops forever on anything else."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        i = 0
        while bool(x.abs().sum() > 0):
            i += 1
            if i < 0:
                break
        return torch.softmax(x[:, :3], -1)


def scripted(module: torch.nn.Module, path: Path) -> Path:
    torch.jit.script(module).save(str(path))
    return path


def mlp_state_dict(path: Path, sizes: tuple[int, ...] = (3, 8, 3), **patch: Any) -> Path:
    torch.manual_seed(0)
    layers: list[torch.nn.Module] = []
    for a, b in zip(sizes, sizes[1:], strict=False):
        layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
    sd = torch.nn.Sequential(*layers[:-1]).state_dict()
    sd.update(patch)
    torch.save(sd, path)
    return path


# ---------------------------------------------------------------- TorchScript is code


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_not_shipped_is_refused_without_running_it(tmp_path: Path, prog: Path) -> None:
    ts = scripted(_Printing(), tmp_path / "printing.pt")
    assert archive_kind(ts.read_bytes()) == "torchscript"
    r = bpc("run", str(prog), "--env", "random", "--episodes", "1", "--model", str(ts), "-q", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "SETSTATE RAN" not in r.stdout + r.stderr                        # nothing ran
    assert "dnn `Policy`" in r.stderr and "printing.pt" in r.stderr and "--allow-torchscript" in r.stderr
    ok = bpc("run", str(prog), "--env", "random", "--episodes", "1", "--model", str(ts), "-q",
             "--allow-torchscript", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "SETSTATE RAN" in ok.stdout                                       # the user opted in: it is code


def test_a_state_dict_needs_no_trust_and_is_told_apart_by_contents(tmp_path: Path) -> None:
    sd = mlp_state_dict(tmp_path / "sd.pt")
    assert zipfile.is_zipfile(sd) and archive_kind(sd.read_bytes()) == "zip"
    model = load_model(sd, plan_of(PROGRAM.replace("real[2]", "real[1]").replace("t: real 0..1", "t: real 0..1, "
                                                                                 "u: real 0..1")).dnns[0])
    assert model(np.zeros((1, 3))).shape == (1, 3)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_shipped_models_are_trusted_by_the_manifest() -> None:
    folder = ROOT / "models"
    want = manifest_of(folder)
    have = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    assert have == want, "models/manifest.json is stale: run `python -m bpc.models`"
    assert "aurora/aurora-rate.pt" in have["sha256"] and set(shipped_hashes().values()) == set(have["sha256"])
    plan = compile_text((ROOT / "rules/aurora/plain.bp").read_text(encoding="utf-8"),
                                         str(ROOT / "rules/aurora/plain.bp"))
    (m,) = load_models(plan)                                # TorchScript, shipped: no flag needed
    assert m(np.zeros((2, plan.dnns[0].n_in)) + 1.0).shape == (2, 1)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_copy_of_a_shipped_archive_that_was_edited_is_not_trusted(tmp_path: Path) -> None:
    data = bytearray((ROOT / "models/aurora/aurora-rate.pt").read_bytes())
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as z:
        names = z.namelist()
        blobs = {n: z.read(n) for n in names}
    edited = tmp_path / "aurora-rate.pt"
    with zipfile.ZipFile(edited, "w", zipfile.ZIP_STORED) as z:
        for n in names:
            z.writestr(n, blobs[n] + (b"\n" if n.endswith("code/__torch__.py") else b""))
    plan = compile_text((ROOT / "rules/aurora/plain.bp").read_text(encoding="utf-8"),
                                         str(ROOT / "rules/aurora/plain.bp"))
    with pytest.raises(ModelError, match=r"dnn `Aurora`: .*aurora-rate.pt is a TorchScript archive.*--allow-torchscript"):
        load_models(plan, {"Aurora": str(edited)})


# ---------------------------------------------------------------- bounded loading: exit 2, never a hang


def _fifo(tmp: Path) -> str:
    p = tmp / "fifo.pt"
    os.mkfifo(p)
    return str(p)


CASES = {
    "empty path": (lambda tmp: "", "the model path is empty"),
    "directory": (lambda tmp: str(tmp), "is a directory, not a regular file"),
    "fifo": (_fifo, "is a FIFO (named pipe), not a regular file"),
    "/dev/zero": (lambda tmp: "/dev/zero", "is a character device, not a regular file"),
    "5000-char path": (lambda tmp: str(tmp / ("x" * 5000)), "File name too long (ENAMETOOLONG)"),
    "missing": (lambda tmp: str(tmp / "nope.pt"), "No such file or directory (ENOENT)"),
    "empty file": (lambda tmp: (tmp / "e.pt").write_bytes(b"") or str(tmp / "e.pt"), "is empty (0 bytes)"),
    "blank path": (lambda tmp: "  ", "the model path is empty"),
    "corrupted zip": (lambda tmp: (tmp / "c.pt").write_bytes(mlp_state_dict(tmp / "c0.pt").read_bytes()[:300])
                      and str(tmp / "c.pt"), "corrupted zip"),
    "wrong bias shape": (lambda tmp: str(mlp_state_dict(tmp / "b.pt", **{"0.bias": torch.zeros(5)})),
                         r"the bias `0.bias` has shape \(5,\), but the weight `0.weight` \(8, 3\) needs a bias "
                         r"of shape \(8,\)"),
    "wrong input size": (lambda tmp: str(mlp_state_dict(tmp / "i.pt", (4, 8, 3))),
                         r"takes 4 inputs, but its input event `Observe` has 3 \(x: 2, t: 1\)"),
    "wrong output size": (lambda tmp: str(mlp_state_dict(tmp / "o.pt", (3, 8, 2))),
                          r"gives 2 outputs, but `Act` needs 3"),
    "integer weights": (lambda tmp: str(mlp_state_dict(tmp / "d.pt", **{"0.weight": torch.zeros(8, 3, dtype=torch.int64)})),
                        r"the entry `0.weight` has dtype torch.int64"),
    "extra keys": (lambda tmp: str(mlp_state_dict(tmp / "x.pt", **{"bn.running_mean": torch.zeros(8)})),
                   r"unexpected entries `bn.running_mean`"),
    "layers that do not chain": (lambda tmp: str(mlp_state_dict(tmp / "k.pt", **{"2.weight": torch.zeros(3, 5)})),
                                 r"do not chain: layer 1 gives 8 values \(8, 3\), layer 2 takes 5"),
    "not a state_dict": (lambda tmp: (torch.save(torch.zeros(3), tmp / "t.pt"), str(tmp / "t.pt"))[1],
                         r"holds a Tensor, not a state_dict"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_model_file_is_exit_2_naming_the_dnn_and_the_file(case: str, tmp_path: Path, prog: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.cli import main

    make, message = CASES[case]
    path = make(tmp_path)
    code = main(["run", str(prog), "--env", "random", "--episodes", "1", "-q", f"--model=Policy={path}"])
    err = capsys.readouterr().err
    assert code == 2, (case, code, err)
    assert "Traceback" not in err and "internal error" not in err
    assert "dnn `Policy`" in err and (message in err or re.search(message, err)), err


def test_a_pickle_naming_a_global_runs_nothing(tmp_path: Path, prog: Path) -> None:
    class Evil:
        def __reduce__(self) -> tuple[Any, ...]:
            return (print, ("PICKLE RAN",))

    bad = tmp_path / "evil.pt"
    bad.write_bytes(pickle.dumps({"0.weight": Evil()}))
    r = bpc("run", str(prog), "--env", "random", "--episodes", "1", "-q", "--model", str(bad), cwd=tmp_path)
    assert r.returncode == 2 and "PICKLE RAN" not in r.stdout + r.stderr
    assert "dnn `Policy`" in r.stderr and "evil.pt" in r.stderr and "weights only" in r.stderr
    assert "the pickle holds more than tensors" in r.stderr and "weights_only=False" not in r.stderr
    assert "Warning" not in r.stderr


def test_a_model_larger_than_the_bound_is_refused_before_it_is_read(tmp_path: Path, prog: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import bpc.runtime.dnn as dnn

    big = tmp_path / "big.pt"
    with open(big, "wb") as f:
        f.truncate(1 << 20)                     # sparse: 1 MiB of nothing
    monkeypatch.setattr(dnn, "MAX_MODEL_BYTES", 1 << 16)
    with pytest.raises(ModelError, match=r"dnn `Policy`: the model file .*big.pt has 1.0 MiB \(1048576 bytes\), "
                                         r"more than the model size bound \(65536 bytes\)"):
        load_model(big, plan_of(PROGRAM).dnns[0])


# ---------------------------------------------------------------- the time limit


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_forward_that_never_returns_stops_the_run_with_exit_2(tmp_path: Path, prog: Path) -> None:
    loop = scripted(_Loop(), tmp_path / "loop.pt")
    out = tmp_path / "out"
    r = bpc("run", str(prog), "--env", "random", "--episodes", "3", "-q", "--model", str(loop),
            "--allow-torchscript", "--model-timeout", "0.5", "--out", str(out), cwd=tmp_path, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "dnn `Policy`" in r.stderr and "loop.pt" in r.stderr and "time limit of 0.5 s" in r.stderr
    assert (out / "episodes.csv").exists()      # the folder is left as after the last finished episode


class _SpinLoad(torch.nn.Module):
    """An archive whose __setstate__ never returns: torch.jit.load runs it holding the GIL."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.eye(3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x @ self.w

    @torch.jit.export
    def __getstate__(self) -> tuple[torch.Tensor, bool]:
        return (self.w, self.training)

    @torch.jit.export
    def __setstate__(self, state: tuple[torch.Tensor, bool]) -> None:
        i = 0
        while bool(state[0].sum() > 0):
            i += 1
            if i < 0:
                break
        self.w = state[0]
        self.training = state[1]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_load_that_holds_the_gil_forever_is_ended_by_the_alarm_backstop(tmp_path: Path, prog: Path) -> None:
    spin = scripted(_SpinLoad(), tmp_path / "spinload.pt")
    r = bpc("run", str(prog), "--env", "random", "--episodes", "1", "-q", "--model", str(spin),
            "--allow-torchscript", "--model-timeout", "0.5", cwd=tmp_path, timeout=60)
    assert r.returncode == -14, r.stderr              # SIGALRM: the watchdog thread could not get the GIL
    assert "in _load_script" in r.stderr and "in load_model" in r.stderr   # faulthandler's stacks


def test_a_python_model_that_never_returns_is_stopped_too(tmp_path: Path) -> None:
    script = tmp_path / "spin.py"
    script.write_text(f"""
from bpc.runtime import RunOptions, get_env, run_episodes
from bpc.runtime.compile import compile_text
from bpc.runtime.runner import load_models
plan = compile_text({PROGRAM!r}, "m.bp")
def spin(x):
    while True:
        pass
models = load_models(plan, {{"Policy": spin}}, model_timeout=0.3)
run_episodes(plan, get_env("random"), models, RunOptions(episodes=1))
""", encoding="utf-8")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "dnn `Policy`" in r.stderr and "time limit of 0.3 s" in r.stderr, r.stderr


# ---------------------------------------------------------------- outputs enforced at run time


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_scores_outside_the_simplex_are_a_model_error_in_both_engines(engine: str) -> None:
    plan = plan_of(PROGRAM)
    bad = CallableModel(lambda x: np.tile([5.0, -3.0, 7.0], (x.shape[0], 1)))
    rs = run_episodes(plan, get_env("random"), [bad], RunOptions(episodes=2, batch=2, engine=engine))
    for r in rs:
        assert r.outcome == "model-error" and r.failed
        assert r.message.startswith("dnn `Policy` returned the scores [5, -3, 7]: a classifier's scores must lie "
                                    "in [0, 1] and sum to 1 (within 0.0001)")
        assert r.events == 1                   # ended at the first DNN step: nothing after it ran


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_a_regression_outside_its_declared_domain_is_a_model_error(engine: str) -> None:
    plan = plan_of(REGRESSION)
    bad = CallableModel(lambda x: np.full((x.shape[0], 1), 12.5))
    rs = run_episodes(plan, get_env("random"), [bad], RunOptions(episodes=2, batch=2, engine=engine))
    assert [r.outcome for r in rs] == ["model-error"] * 2
    assert rs[0].message == "dnn `Rater` returned r = 12.5, outside the declared 0..10 of `Rate.r`"
    fine = CallableModel(lambda x: np.full((x.shape[0], 1), 10.0))      # the bound itself is inside
    rs = run_episodes(plan, get_env("random"), [fine], RunOptions(episodes=1, engine=engine,
                                                                   env_options={"steps": "5"}))
    assert rs[0].outcome == "done"


# ---------------------------------------------------------------- --env module:factory


def test_env_factory_never_imports_a_shadowing_module_from_the_working_folder(tmp_path: Path, prog: Path) -> None:
    plain = tmp_path / "p.bp"
    plain.write_text("input event Obs(x: real 0..1)\nevent Tick\nscenario S { loop { wait Obs\n request Tick } }\n",
                     encoding="utf-8")
    for name in ("torch", "rich", "numpy"):
        (tmp_path / f"{name}.py").write_text(f"print('FAKE {name} RAN')\nraise SystemExit(99)\n", encoding="utf-8")
    (tmp_path / "myenv.py").write_text("import numpy, rich, torch\nfrom bpc.runtime.env import RandomEnv\n"
                                       "def make(program, options):\n    return RandomEnv(program, options)\n",
                                       encoding="utf-8")
    ok = subprocess.run([*BPC, "run", str(plain), "--env", "myenv:make",
                         "--episodes", "2", "--env-opt", "steps=3", "-q"], cwd=tmp_path, capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0 and "FAKE" not in ok.stdout + ok.stderr, ok.stdout + ok.stderr
    by_path = subprocess.run([*BPC, "run", str(plain), "--env",
                              "./myenv.py:make", "--episodes", "1", "--env-opt", "steps=3", "-q"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
    assert by_path.returncode == 0 and "FAKE" not in by_path.stdout + by_path.stderr
    shadow = subprocess.run([*BPC, "run", str(plain), "--env", "torch:make",
                             "--episodes", "1", "-q"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert shadow.returncode == 2 and "FAKE" not in shadow.stdout + shadow.stderr
    assert "the working folder holds a module `torch`, but `torch` is also" in shadow.stderr
    assert str(tmp_path) not in [p for p in sys.path]


# ---------------------------------------------------------------- large enums


def test_a_100000_member_enum_runs(tmp_path: Path) -> None:
    members = ", ".join(f"M{i}" for i in range(100_000))
    p = tmp_path / "big.bp"
    p.write_text(f"enum Big {{ {members} }}\ninput event Obs(k: Big)\nevent Tick\n"
                 "scenario S { loop { wait Obs\n  request Tick } }\n", encoding="utf-8")
    r = bpc("run", str(p), "--env", "random", "--episodes", "20", "--env-opt", "steps=50", "-q", cwd=tmp_path,
            timeout=300)
    assert r.returncode == 0, r.stderr
    q = tmp_path / "out.bp"
    members = ", ".join(f"M{i}" for i in range(20_000))
    q.write_text(f"enum Big {{ {members} }}\ninput event Obs(x: real 0..1)\noutput event Act(k: Big)\n"
                 "scenario S { loop { wait Obs\n  request Act } }\n", encoding="utf-8")
    r = bpc("run", str(q), "--env", "random", "--episodes", "4", "--env-opt", "steps=5", "-q", cwd=tmp_path,
            timeout=300)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("engine", ["scalar", "batch"])
def test_a_model_that_raises_ends_the_episode_as_a_model_error(engine: str) -> None:
    plan = plan_of(PROGRAM)

    def broken(x: np.ndarray) -> np.ndarray:
        raise ValueError("weights went missing\nsecond line")

    rs = run_episodes(plan, get_env("random"), [CallableModel(broken)], RunOptions(episodes=2, batch=2, engine=engine))
    assert [r.outcome for r in rs] == ["model-error"] * 2
    assert rs[0].message == "dnn `Policy`'s model raised ValueError: weights went missing"


def test_python_m_bpc_never_imports_a_shadowing_module_from_the_working_folder(tmp_path: Path) -> None:
    """`python -m` puts the working folder first on sys.path; bpc/__main__.py takes it out again."""
    for name in ("torch", "rich", "numpy", "z3"):
        (tmp_path / f"{name}.py").write_text('print("FAKE MODULE RAN")\nraise SystemExit(9)\n', encoding="utf-8")
    (tmp_path / "p.bp").write_text("input event Obs(x: int 0..3)\noutput event Act(y: int 0..3)\n"
                                   "scenario E { loop { o = wait Obs\n request Act(y = o.x) } }\n", encoding="utf-8")
    for args in (["run", "p.bp", "--env", "random", "--episodes", "1", "-q"], ["check", "-q", "p.bp"]):
        done = subprocess.run([sys.executable, "-m", "bpc", *args], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 0, done.stderr
        assert "FAKE" not in done.stdout + done.stderr
