"""`bpc check` report goldens: tests/golden/check/NAME.bp next to NAME.out (the text report and exit code).

Timings are replaced by `<t>`; set BPC_UPDATE_GOLDENS=1 to rewrite after an intended change.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from bpc.cli import main

HERE = Path(__file__).resolve().parent
CASES = sorted((HERE / "golden" / "check").glob("*.bp"))
UPDATE = os.environ.get("BPC_UPDATE_GOLDENS") == "1"


def _normalize(text: str) -> str:
    text = re.sub(r"in \d+\.\d+ s", "in <t> s", text)
    return re.sub(r", [\d,]+ states/s", "", text)


@pytest.mark.parametrize("path", CASES, ids=lambda p: p.stem)
def test_check_report(path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(HERE / "golden" / "check")
    code = main(["check", path.name, "--quiet"])
    out = capsys.readouterr()
    got = f"exit {code}\n{_normalize(out.out)}{_normalize(out.err)}"
    expected = path.with_suffix(".out")
    if UPDATE or not expected.exists():
        expected.write_text(got, encoding="utf-8")
    assert got == expected.read_text(encoding="utf-8")
