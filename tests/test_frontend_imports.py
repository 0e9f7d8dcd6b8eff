"""Imports and hostile input to the front end (golden files under tests/cases/imports/).

- ``ok_*.bp``: the program (with its imports) must check; the expected text is the AST dump of the
  merged program.
- ``err_*.bp``: must fail; the expected text is the rendered diagnostics, quoted from every file read.
The tests run inside tests/cases/imports so file names in the goldens are short.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from test_frontend import _compare, split_case  # type: ignore[import-not-found]

from bpc.compiler.astdump import dump
from bpc.compiler.diagnostics import CompileError, Sources, render_all
from bpc.compiler.frontend import MAX_SOURCE_BYTES, check_source, load, read_source
from bpc.compiler.lower import lower

HERE = Path(__file__).resolve().parent / "cases" / "imports"


def _cases(prefix: str) -> list[Path]:
    return sorted(HERE.glob(prefix + "*.bp"))


@pytest.mark.parametrize("path", _cases("ok_"), ids=lambda p: p.stem)
def test_import_ok(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(HERE)
    program, expected = split_case(path)
    _, checked = load(path.name)
    assert set(checked.sources) == set(checked.module.files)
    _compare(path, program, expected, "files: " + ", ".join(checked.module.files) + "\n" + dump(checked.module))


@pytest.mark.parametrize("path", _cases("err_"), ids=lambda p: p.stem)
def test_import_errors(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(HERE)
    program, expected = split_case(path)
    with pytest.raises(CompileError) as info:
        load(path.name)
    exc = info.value
    diags = sorted(exc.diagnostics, key=lambda d: (d.span.file, d.span.line, d.span.column))
    for d in diags:           # every diagnostic is quoted from the file it is in
        assert d.span.line == 0 or d.span.file in exc.sources, d
    _compare(path, program, expected, render_all(diags, Sources(exc.sources), color=False))


def test_import_counts_once_and_lowers(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(HERE)
    _, checked = load("ok_diamond.bp")
    assert checked.module.files == ("ok_diamond.bp", "lib/events.bp", "lib/rules.bp")
    names = [a.name for a in lower(checked).automata]
    assert names == ["Guard", "Ask"]


def test_import_relative_to_importing_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "lib.bp").write_text("event E\n", encoding="utf-8")
    main = tmp_path / "main.bp"
    main.write_text('import "sub/lib.bp"\nscenario S { request E }\n', encoding="utf-8")
    _, checked = load(main)
    assert "E" in checked.events
    assert str(tmp_path / "sub" / "lib.bp") in checked.sources       # absolute main: absolute names


# ---------------------------------------------------------------- hostile input

def test_refuses_devices_and_fifos(tmp_path: Path) -> None:
    with pytest.raises(CompileError) as info:
        read_source("/dev/zero")
    assert info.value.diagnostics[0].code == "file"
    assert "not a regular file" in info.value.diagnostics[0].message
    fifo = tmp_path / "p.bp"
    os.mkfifo(fifo)
    with pytest.raises(CompileError) as info:      # would block forever if it were opened for reading
        read_source(fifo)
    assert "not a regular file" in info.value.diagnostics[0].message


def test_refuses_huge_files(tmp_path: Path) -> None:
    big = tmp_path / "big.bp"
    with open(big, "wb") as fh:                    # sparse: costs no disk
        fh.truncate(MAX_SOURCE_BYTES + 1)
    with pytest.raises(CompileError) as info:
        read_source(big)
    d = info.value.diagnostics[0]
    assert "too large" in d.message and d.help


@pytest.mark.parametrize("n", [100, 150, 5000])
def test_flat_chains_are_not_nesting(n: int) -> None:
    src = ("const A = " + "+".join(["1"] * n) + "\nconst B = " + " and ".join(["true"] * n)
           + "\nconst C = " + "-".join(str(i) for i in range(n)) + "\nconst D = " + " or ".join(["false"] * n)
           + "\nconst F = " + "*".join(["1"] * n) + "\nevent E\nscenario S { request E }\n")
    c = check_source(src)
    assert c.consts["A"] == n and c.consts["B"] is True and c.consts["D"] is False and c.consts["F"] == 1
    assert c.consts["C"] == -sum(range(1, n))


@pytest.mark.parametrize("text", [
    "const X = " + "-" * 3000 + "1",
    "const X = " + "(1+" * 3000 + "1" + ")" * 3000,
    "const X = " + "not " * 3000 + "true",
    "scenario S {" + "if true {" * 3000 + "request E" + "}" * 3000 + "}",
    "scenario S {" + "loop {" * 300 + "request E" + "}" * 300 + "}",
])
def test_deep_nesting_is_a_clear_error(text: str) -> None:
    with pytest.raises(CompileError) as info:        # never a RecursionError
        check_source("event E\n" + text + "\n")
    d = info.value.diagnostics[0]
    assert d.code == "too-deep" and d.help and d.span.line > 0


def test_long_guard_chain_lowers() -> None:
    guard = " or ".join(f"o.v[{i}] > 0.5" for i in range(50))
    src = (f"event O(v: real[50] 0..1)\nevent A\nscenario S {{ wait O as o if {guard}; request A }}\n")
    p = lower(check_source(src))
    assert len(p.automata[0].states) == 3


# ---------------------------------------------------------------- a small hostile fuzz of the front end

HOSTILE = [
    "event P(i: int 0..10**12)\nscenario S {{ p = wait P; if p.i > {k} {{ request P(1) }} }}\n",
    "event P(i: int 0..10**1000)\nscenario S {{ request P({k}) }}\n",
    "const N = {k}\nevent E(i: int 0..N*N*N*N*N*N)\nscenario S(j: 0..N) {{ request E(j) }}\n",
    "event E\nscenario S {{ repeat {k}000000 {{ request E }} }}\n",
    "event E\nscenario S {{ var h: int 0..{k} = 0\n loop {{ request E; h = h + {k} }} }}\n",
    "event T(x: real 0..1)\nscenario S {{ var n: int 0..3 = 0\n t = wait T\n n = if t.x > 0.5 then {k} else 1\n request T }}\n",
    "event T(x: real 0..1)\nscenario S {{ block T as t if " + " or ".join(f"t.x > 0.{i}" for i in range(1, 9)) + " }}\n",
    "const X = " + " + ".join(["1"] * 400) + "\nevent E\nscenario S {{ repeat X - 400 + {k} {{ request E }} }}\n",
    "event E\nscenario S {{ " + "loop {{ " * 120 + "request E" + " }}" * 120 + " }}\n",
    "event on\n", "event E\nscenario hot {{ request E }}\n", 'import "missing_{k}.bp"\n',
    "event E(x: int 0..3)\nscenario S {{ request E as e if e.x > {k} }}\n",
    "event E(x: real 0..1)\nscenario S {{ block E as e if e.x > 0.{k} until E if e.x < 0.1 }}\n",
    "const N = 1e{k}00\nevent E(i: int 0..N)\nscenario S {{ request E(0) }}\n",
    "event P(i: int 0..10**12)\nevent Go\nscenario S {{ var k: int 0..10**1000 = {k}\n p = wait P\n k = p.i\n"
    " request Go }}\n",
]


@pytest.mark.parametrize("k", [1, 3, 9])
@pytest.mark.parametrize("template", HOSTILE, ids=[f"h{i}" for i in range(len(HOSTILE))])
def test_hostile_programs_fail_cleanly(template: str, k: int, tmp_path: Path) -> None:
    """Each hostile program checks and lowers under a small budget, or fails with diagnostics (with a
    place and a help) or an honest Exhausted: never another exception, never unbounded work."""
    from bpc.compiler.budget import Budget, Exhausted

    path = tmp_path / "h.bp"
    path.write_text(template.format(k=k), encoding="utf-8")
    try:
        _, checked = load(path)
        lower(checked, budget=Budget(max_states=5_000, timeout=20))
    except CompileError as exc:
        for d in exc.diagnostics:
            if d.severity == "error":
                assert d.span.file and (d.help or d.labels or d.primary_label), d
    except Exhausted as exc:
        assert exc.reason in ("max_states", "timeout", "memory") and exc.hint
