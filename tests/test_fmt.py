"""`bpc fmt`: idempotent, keeps every comment, never changes the program (its AST)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpc.cli import main
from bpc.compiler.astdump import dump
from bpc.compiler.fmt import format_source
from bpc.compiler.parse import parse

ROOT = Path(__file__).resolve().parent.parent
FILES = sorted(p for p in (ROOT / "rules").rglob("*.bp")) + sorted((ROOT / "tests").rglob("*.bp"))
GOOD = [p for p in FILES if "errors" not in p.parts]
# a corpus program written for a language addition of issue 13 that the parser does not have yet
PENDING: dict[Path, str] = {}


@pytest.mark.parametrize("path", [pytest.param(p, marks=[pytest.mark.xfail(strict=True, reason=PENDING[p])]
                                               if p in PENDING else []) for p in GOOD],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_round_trip(path: Path) -> None:
    src = path.read_text(encoding="utf-8")
    out = format_source(src, str(path))
    assert format_source(out, str(path)) == out, "not idempotent"
    assert dump(parse(out, str(path))) == dump(parse(src, str(path))), "the program changed"
    comments = [line.split("#", 1)[1].strip() for line in src.splitlines() if "#" in line and '"' not in line]
    for c in comments:
        assert c in out, f"comment lost: {c}"


def test_canonical_layout() -> None:
    messy = ("const N=3\nevent  A( x:int 0..N-1 )\nscenario   S(i:0..N-1){request A((i+1)%N)  # c\n\n\n"
             " wait any except A(0) if -1<2 and\n true\n  }\nenum E {\n A,\n B }\n")
    assert format_source(messy) == (
        "const N = 3\nevent A(x: int 0..N-1)\nscenario S(i: 0..N-1) {\n  request A((i + 1) % N)  # c\n\n"
        "  wait any except A(0) if -1 < 2 and\n      true\n}\nenum E {\n  A,\n  B\n}\n")


def test_cli_fmt(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "a.bp"
    f.write_text("event A\nscenario S{request A}\n")
    assert main(["fmt", str(f)]) == 0
    assert capsys.readouterr().out == "event A\nscenario S { request A }\n"
    assert main(["fmt", str(f), "--check"]) == 1
    assert main(["fmt", str(f), "--write"]) == 0
    assert main(["fmt", str(f), "--check"]) == 0
    bad = tmp_path / "bad.bp"
    bad.write_text("scenario {\n")
    assert main(["fmt", str(bad)]) == 2


def test_shipped_rules_are_canonical() -> None:
    """What we ship is what `bpc fmt` prints (users copy these files)."""
    from pathlib import Path

    from bpc.compiler.fmt import format_source

    root = Path(__file__).resolve().parent.parent
    for path in sorted(root.glob("rules/*/*.bp")):
        text = path.read_text()
        assert format_source(text, str(path)) == text, f"run `bpc fmt --write {path.relative_to(root)}`"
