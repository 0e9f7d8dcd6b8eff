"""The language server's incremental parse (bpc/lsp/incremental.py) gives the whole file's parse:
the same AST (every span included) on every `.bp` file of the repository, the same diagnostics where
the file has errors, and it re-parses only the declaration an edit touched."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpc.compiler.diagnostics import CompileError
from bpc.compiler.parse import parse
from bpc.lsp.incremental import IncrementalParser

ROOT = Path(__file__).resolve().parent.parent
FILES = sorted(p for d in ("rules", "tests", "bench", "casestudies") for p in (ROOT / d).rglob("*.bp"))


def whole(text: str, file: str) -> object:
    try:
        return parse(text, file)
    except CompileError as exc:
        return [d.to_json() for d in exc.diagnostics]


def pieces(text: str, file: str) -> object:
    try:
        return IncrementalParser().parse(text, file)
    except CompileError as exc:
        return [d.to_json() for d in exc.diagnostics]


def test_the_repository_has_programs_to_compare() -> None:
    assert len(FILES) > 100


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_pieces_parse_as_the_whole_file(path: Path) -> None:
    text = path.read_text(encoding="utf-8", errors="replace")
    assert pieces(text, "f.bp") == whole(text, "f.bp")
    crlf = text.replace("\n", "\r\n")
    assert pieces(crlf, "f.bp") == whole(crlf, "f.bp")


def test_an_edit_reparses_only_its_declaration() -> None:
    text = (ROOT / "rules" / "turtlebot" / "conflict.bp").read_text()
    p = IncrementalParser()
    first = p.parse(text, "c.bp")
    assert (p.parsed, p.reused) == (10, 0)
    edited = text.replace("o.lidar[0] < SIDE", "o.lidar[1] < SIDE")
    second = p.parse(edited, "c.bp")
    assert (p.parsed, p.reused) == (1, 9) and second == parse(edited, "c.bp") != first
    shifted = "\n" + edited        # every declaration moves down a line: all parsed again, spans right
    assert p.parse(shifted, "c.bp") == parse(shifted, "c.bp") and p.parsed == 10


def test_a_broken_piece_gives_the_whole_files_diagnostics() -> None:
    text = (ROOT / "rules" / "turtlebot" / "conflict.bp").read_text()
    p = IncrementalParser()
    p.parse(text, "c.bp")
    broken = text.replace("block Act(Forward)", "block Act(Forward").replace("o.lidar[6] < SIDE", "o.lidar[6] <")
    assert pieces(broken, "c.bp") == whole(broken, "c.bp")
    with pytest.raises(CompileError) as exc:
        p.parse(broken, "c.bp")
    assert len(exc.value.diagnostics) == 2
