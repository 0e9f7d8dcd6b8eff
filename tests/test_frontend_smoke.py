"""The shipped example programs pass the front end; basic CLI contract."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpc.cli import main
from bpc.compiler.diagnostics import CompileError
from bpc.compiler.frontend import check_source, load

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("path", sorted((ROOT / "rules").rglob("*.bp")), ids=lambda p: p.name)
def test_shipped_rules_check(path: Path) -> None:
    _, checked = load(path)
    assert checked.events


def test_unknown_event_has_hint() -> None:
    with pytest.raises(CompileError) as info:
        check_source("event Observe\nscenario S { wait Obsreve }\n", "t.bp")
    d = info.value.diagnostics[0]
    assert (d.code, d.span.line, d.span.column) == ("unknown-event", 2, 19)
    assert d.help == ("did you mean `Observe`?",)


def test_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.bp"
    good.write_text("event A\nscenario S { request A }\n")
    bad = tmp_path / "bad.bp"
    bad.write_text("scenario S { request }\n")
    assert main(["check", str(good), "--front-end-only"]) == 0
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:1:22: error[syntax]" in err
    assert main(["check", str(tmp_path / "missing.bp")]) == 2
