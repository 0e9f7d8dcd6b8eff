"""The CLI layer (issue 14): every command's options in bpc/commands/, the bodies free of argparse, one
`compile_plan`, one registry of the case studies' environments."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bpc.cli import main
from bpc.commands import COMMANDS, command_module

ROOT = Path(__file__).resolve().parent.parent
HOT_COLD = ROOT / "rules" / "examples" / "hot_cold.bp"


def test_every_command_has_options_and_an_entry() -> None:
    for name in COMMANDS:
        mod = command_module(name)
        assert callable(mod.add_parser) and callable(mod.execute), name


def test_the_bodies_import_no_argparse() -> None:
    for top in ("compiler", "verify", "runtime", "casestudies"):
        for path in (ROOT / top).rglob("*.py"):
            assert "argparse" not in path.read_text(encoding="utf-8"), path


def test_compile_plan_and_compile_text_agree() -> None:
    from bpc.runtime import compile_plan, compile_text

    a = compile_plan(HOT_COLD)
    b = compile_text(HOT_COLD.read_text(encoding="utf-8"), str(HOT_COLD))
    assert [x.name for x in a.autos] == [x.name for x in b.autos] and a.inputs == b.inputs


def test_the_case_studies_environments_load_by_name_only() -> None:
    code = ("import sys; from bpc.runtime.env import get_env, known_envs\n"
            "assert {'aurora', 'random', 'turtlebot'} <= set(known_envs())\n"
            "assert not [m for m in sys.modules if m.startswith('bpc.casestudies.')], 'listed without import'\n"
            "assert get_env('turtlebot').vec is not None\n"
            "assert 'bpc.casestudies.turtlebot.runtime_env' in sys.modules\n"
            "assert 'bpc.casestudies.aurora.runtime_env' not in sys.modules\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def test_graph_reduce_merges_states(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "twice.bp"
    src.write_text("event A\nscenario S { loop {\n  request A\n  request A\n} }\n", encoding="utf-8")
    assert main(["graph", str(src), "--out", str(tmp_path / "full")]) == 0
    assert main(["graph", str(src), "--reduce", "--out", str(tmp_path / "reduced")]) == 0
    full = (tmp_path / "full" / "S.dot").read_text().count(" [label=")
    reduced = (tmp_path / "reduced" / "S.dot").read_text().count(" [label=")
    assert reduced < full


def test_train_refuses_the_other_case_studys_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "aurora", "--ladder", "x"]) == 2
    assert "--ladder is an option of `bpc train turtlebot`" in capsys.readouterr().err
    assert main(["train", "turtlebot", "--ppo", "lr=1"]) == 2
    assert main(["train", "aurora", "--ppo", "lr"]) == 2
