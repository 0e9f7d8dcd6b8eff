"""Lowering goldens: each .bp under tests/golden/lower/ next to its expected automata (`.txt`).

Set BPC_UPDATE_GOLDENS=1 to rewrite the expectations after an intended change.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bpc.compiler.dump import dump_program
from bpc.compiler.frontend import load
from bpc.compiler.lower import lower

HERE = Path(__file__).resolve().parent
CASES = sorted((HERE / "golden" / "lower").glob("*.bp"))
UPDATE = os.environ.get("BPC_UPDATE_GOLDENS") == "1"


@pytest.mark.parametrize("path", CASES, ids=lambda p: p.stem)
def test_lowering_golden(path: Path) -> None:
    got = dump_program(lower(load(path)[1]))
    expected = path.with_suffix(".txt")
    if UPDATE or not expected.exists():
        expected.write_text(got, encoding="utf-8")
    assert got == expected.read_text(encoding="utf-8")


def test_state_counts() -> None:
    root = HERE.parent / "rules" / "examples"
    sizes = {a.name: len(a.states) for a in lower(load(root / "hot_cold.bp")[1]).automata}
    assert sizes == {"AddHot": 4, "AddCold": 4, "Control": 2}
    sizes = {a.name: len(a.states) for a in lower(load(root / "philosophers.bp")[1]).automata}
    assert all(sizes[f"Fork[{i}]"] == 3 and sizes[f"Phil[{i}]"] == 4 for i in range(3))


def test_rule_forms() -> None:
    p = lower(load(HERE / "golden" / "lower" / "rules.bp")[1])
    kinds = {a.name: (a.kind, len(a.states)) for a in p.automata + p.modifiers}
    assert kinds["ObstacleAhead"] == ("rule", 2)
    assert kinds["Conservative"] == ("modifier", 1)
    assert kinds["Policy"] == ("dnn", 2)
    assert kinds["environment"] == ("environment", 2)


def test_dot_golden(tmp_path: Path) -> None:
    from bpc.commands.graph import to_dot

    a = next(a for a in lower(load(HERE.parent / "rules/examples/hot_cold.bp")[1]).automata if a.name == "Control")
    expected = HERE / "golden" / "control.dot"
    got = to_dot(a)
    if UPDATE or not expected.exists():
        expected.write_text(got, encoding="utf-8")
    assert got == expected.read_text(encoding="utf-8")


def test_reduce_merges_identical_states() -> None:
    from bpc.compiler.frontend import check_source
    from bpc.compiler.reduce import reduce_program
    from bpc.verify.report import check_program

    src = "event A\nevent B\nscenario S {\n  var n: int 0..1 = 0\n  loop { wait A; n = 1 - n }\n}\n" \
          "scenario T { loop { request A; request B } }\n"
    p = lower(check_source(src, "t.bp"))
    before = {a.name: len(a.states) for a in p.automata}
    after = {a.name: len(a.states) for a in reduce_program(p).automata}
    assert before == {"S": 2, "T": 2} and after == {"S": 1, "T": 2}
    # a reduction never changes the verdicts, only counts
    root = HERE.parent / "rules" / "examples"
    plain = check_program(load(root / "hot_cold.bp")[1])
    reduced = check_program(load(root / "hot_cold.bp")[1], reduce=True)
    assert [v["kind"] for v in plain.violations] == [v["kind"] for v in reduced.violations]
    assert reduced.reduced and reduced.result.states <= plain.result.states
