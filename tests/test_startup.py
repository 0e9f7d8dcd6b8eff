"""Start-up: what each command imports, and the pieces that keep it small.

Each command runs in a fresh interpreter (``bpc.cli.main`` with the command line in ``sys.argv``, as
the console script runs it); afterwards the child writes the names in ``sys.modules`` to a file.
`bpc --version` and `bpc --help` load none of the heavy dependencies, `bpc check` loads no runtime
and no torch, and no z3 unless the program has payloads to abstract (checked both ways, so the probe
is seen to work), `bpc run` of a program without a `dnn` loads no torch and no numba.  Timings are
in bench/startup_bench.py, not here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
HOT_COLD = ROOT / "rules" / "examples" / "hot_cold.bp"
PAYLOADS = ROOT / "rules" / "turtlebot" / "guarded.bp"      # real-valued observations: z3 cubes

HEAVY = ("numba", "torch", "z3", "networkx", "matplotlib", "gymnasium", "rich", "numpy", "scipy")

CHILD = """
import json, sys
from bpc.cli import main
out = sys.argv[1]
sys.argv = ["bpc", *sys.argv[2:]]
code = main()
with open(out, "w") as fh:
    json.dump({"code": code, "modules": sorted(sys.modules)}, fh)
"""


def loaded(tmp_path: Path, *argv: str) -> tuple[int, set[str]]:
    """(exit code, modules in sys.modules) after `bpc ARGV` in a new interpreter."""
    out = tmp_path / "modules.json"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out), *argv], capture_output=True, text=True,
                          env=env, timeout=300, cwd=tmp_path)
    assert out.exists(), proc.stderr
    doc = json.loads(out.read_text())
    return doc["code"], set(doc["modules"])


def top(modules: set[str]) -> set[str]:
    return {m.partition(".")[0] for m in modules}


@pytest.mark.parametrize("argv", [["--version"], ["--help"]])
def test_version_and_help_import_nothing_heavy(tmp_path: Path, argv: list[str]) -> None:
    code, mods = loaded(tmp_path, *argv)
    assert code == 0
    assert not top(mods) & set(HEAVY), sorted(top(mods) & set(HEAVY))
    assert "lark" not in mods
    # the parsers of every command (bpc/commands/), and nothing of the compiler, the checker or the
    # runtime (safeio's `printable` and the exception root are plain Python)
    assert {m for m in mods if m.startswith(("bpc.compiler.", "bpc.verify", "bpc.casestudies"))} <= {
        "bpc.compiler.safeio", "bpc.compiler.errors"}
    assert not {m for m in mods if m.startswith("bpc.runtime.")}


def test_check_without_payloads_imports_no_runtime_torch_or_z3(tmp_path: Path) -> None:
    code, mods = loaded(tmp_path, "check", "-q", str(HOT_COLD))
    assert code == 1                                  # hot/cold deadlocks
    assert not top(mods) & {"torch", "z3", "numba", "networkx", "matplotlib", "gymnasium", "rich"}
    assert not {m for m in mods if m.startswith("bpc.runtime.")}     # the parsers live in bpc/commands/
    assert "bpc.verify.explore" in mods and "numpy" in mods    # it did check


def test_check_with_payloads_imports_z3(tmp_path: Path) -> None:
    code, mods = loaded(tmp_path, "check", "-q", str(PAYLOADS))
    assert code == 0
    assert "z3" in mods                               # the probe sees a lazy import once it happens
    assert not top(mods) & {"torch", "numba", "networkx"}
    assert not {m for m in mods if m.startswith("bpc.runtime.")}


def test_run_without_dnn_imports_no_torch(tmp_path: Path) -> None:
    src = tmp_path / "loop.bp"
    src.write_text("event HOT\nevent COLD\nscenario AddHot { loop { request HOT } }\n"
                   "scenario AddCold { loop { request COLD } }\n"
                   "scenario Control { loop {\n  wait HOT\n  wait any block HOT\n} }\n", encoding="utf-8")
    code, mods = loaded(tmp_path, "run", "-q", str(src), "--max-events", "1000")
    assert code == 0
    assert not top(mods) & {"torch", "z3", "numba", "networkx", "matplotlib", "gymnasium"}
    assert "bpc.runtime.executor" in mods and "bpc.runtime.batch" not in mods


def test_run_with_the_random_environment_imports_no_torch(tmp_path: Path) -> None:
    """Input events fed by the built-in `random` environment (numpy only): no torch either."""
    src = tmp_path / "inputs.bp"
    src.write_text("input event Tick\nevent A\nscenario S { loop { wait Tick\n request A } }\n", encoding="utf-8")
    code, mods = loaded(tmp_path, "run", "-q", str(src), "--env", "random", "--env-opt", "steps=3",
                        "--episodes", "5", "--engine", "scalar")
    assert code == 0
    assert "torch" not in top(mods)


# ---------------------------------------------------------------- the lazy pieces, in this process


def test_runtime_names_load_on_first_use() -> None:
    import bpc.runtime as rt
    from bpc.runtime import batch, executor, runfolder  # submodules still import as before

    assert rt.BatchExecutor is batch.BatchExecutor and rt.Executor is executor.Executor
    assert runfolder.__name__ == "bpc.runtime.runfolder"
    assert set(rt.__all__) <= set(dir(rt))
    assert all(getattr(rt, name) is not None for name in rt.__all__)
    with pytest.raises(AttributeError):
        rt.NoSuchName  # noqa: B018


def test_lazy_module_imports_on_first_attribute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from bpc.compiler.lazy import LazyTable, lazy_module, when_loaded

    (tmp_path / "bpc_lazy_probe.py").write_text("LOG = []\nVALUE = 42\ndef note(x):\n    LOG.append(x)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = lazy_module("bpc_lazy_probe")
    assert lazy_module("bpc_lazy_probe") is mod            # one proxy per name, shared
    assert "bpc_lazy_probe" not in sys.modules
    when_loaded(mod, "k", lambda m: m.note("first"))
    when_loaded(mod, "k", lambda m: m.note("second"))       # same key: replaces the pending one
    table = LazyTable(lambda: {mod.VALUE: "answer"})
    assert "bpc_lazy_probe" not in sys.modules              # building the table waits for a look-up
    assert table[42] == "answer" and 42 in table and table.get(1) is None and len(table) == 1
    assert "bpc_lazy_probe" in sys.modules
    assert mod.LOG == ["second"]                            # pending set-up ran at the import
    when_loaded(mod, "k", lambda m: m.note("now"))          # loaded: runs at once
    assert mod.LOG == ["second", "now"]
    monkeypatch.delitem(sys.modules, "bpc_lazy_probe")


# ---------------------------------------------------------------- the parser tables' disk cache


def _parser_module() -> Any:
    import bpc.grammar  # noqa: F401  (the package re-exports the function `parser`, shadowing the module)

    return sys.modules["bpc.grammar.parser"]


def test_parser_cache_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    P = _parser_module()
    monkeypatch.setenv("BPC_CACHE_DIR", str(tmp_path / "bpc"))
    text = HOT_COLD.read_text(encoding="utf-8")
    try:
        P.parser.cache_clear()
        built = P.parser()
        files = list((tmp_path / "bpc").glob("parser-bp-*.lark"))
        assert len(files) == 1 and oct((tmp_path / "bpc").stat().st_mode & 0o777) == "0o700"
        P.parser.cache_clear()
        cached = P.parser()
        assert cached is not built
        assert cached.parse(text) == built.parse(text)
        files[0].write_bytes(files[0].read_bytes()[:500])      # damaged: rebuilt and replaced
        P.parser.cache_clear()
        again = P.parser()
        assert again.parse(text) == built.parse(text)
        assert files[0].stat().st_size > 500
    finally:
        P.parser.cache_clear()


def test_parser_cache_needs_a_private_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    P = _parser_module()
    shared = tmp_path / "bpc"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)                                      # others may write: never read a pickle from it
    monkeypatch.setenv("BPC_CACHE_DIR", str(shared))
    assert P._cache_dir() is None
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("BPC_CACHE_DIR", str(tmp_path / "file"))   # a file in the way: no cache, no error
    assert P._cache_dir() is None
    monkeypatch.setenv("BPC_CACHE_DIR", str(tmp_path / "fresh" / "bpc"))
    assert P._cache_dir() == tmp_path / "fresh" / "bpc"
    monkeypatch.delenv("BPC_CACHE_DIR")                      # by default: next to bpc's byte code
    default = P._cache_dir()
    assert default is None or default == Path(P.__file__).resolve().parent / "__pycache__"
