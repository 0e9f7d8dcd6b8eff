"""compiler/safeio.py: a failed replace leaves the old file and no temp file behind."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from bpc.compiler import safeio


def test_replace_keeps_mode_and_leaves_no_temp(tmp_path: Path) -> None:
    p = tmp_path / "a.bp"
    p.write_text("old\n")
    os.chmod(p, 0o640)
    safeio.atomic_write_text(p, "new\n")
    assert p.read_text() == "new\n"
    assert p.stat().st_mode & 0o777 == 0o640
    assert [q.name for q in tmp_path.iterdir()] == ["a.bp"]


def test_failed_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "a.bp"
    p.write_text("old\n")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(safeio.os, "fsync", full)
    with pytest.raises(safeio.OutputError) as info:
        safeio.atomic_write_text(p, "new\n" * 1000)
    assert "No space left on device" in str(info.value) and str(p) in str(info.value)
    assert p.read_text() == "old\n"
    assert [q.name for q in tmp_path.iterdir()] == ["a.bp"]


def test_unwritable_folder_is_an_output_error(tmp_path: Path) -> None:
    with pytest.raises(safeio.OutputError):
        safeio.atomic_write_text(tmp_path / "missing" / "x.json", "{}")
    with pytest.raises(safeio.OutputError, match="directory"):
        safeio.atomic_write_text(tmp_path, "{}")


def test_printable_escapes_terminal_controls() -> None:
    s = safeio.printable("bad \x1b]0;owned\x07\x1b[2J tail\u202e\x9b")
    assert "\x1b" not in s and "\x07" not in s and "\u202e" not in s and "\x9b" not in s
    assert s == "bad \\x1b]0;owned\\x07\\x1b[2J tail\\u202e\\x9b"
    assert safeio.printable("a\nb", keep_newlines=True) == "a\nb"
    assert safeio.printable("a\nb") == "a\\nb"
