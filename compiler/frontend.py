"""The front end in one call: read a file, parse, check.  Used by the CLI, the API and the tests."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from .check import Checked, check
from .diagnostics import CompileError, Span, error
from .parse import parse
from .types import Value


def read_source(path: str | Path) -> str:
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise CompileError([error("file", f"no such file: {p}", Span(str(p), 0, 0, 0, 0),
                                  help="check the path; `.bp` files live under rules/")]) from None
    except IsADirectoryError:
        raise CompileError([error("file", f"{p} is a directory, not a `.bp` file", Span(str(p), 0, 0, 0, 0))]) from None
    except OSError as exc:
        raise CompileError([error("file", f"cannot read {p}: {exc.strerror}", Span(str(p), 0, 0, 0, 0))]) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise CompileError([error("encoding", "the file is not valid UTF-8", Span(str(p), line, col, line, col + 1),
                                  help="save the file as UTF-8")]) from None


def check_source(text: str, file: str = "<input>", overrides: Mapping[str, Value] | None = None) -> Checked:
    """Parse and check source text (raises CompileError)."""
    return check(parse(text, file), overrides)


def load(path: str | Path, overrides: Mapping[str, Value] | None = None) -> tuple[str, Checked]:
    """Read, parse and check a file; returns the text (for rendering diagnostics) and the program."""
    text = read_source(path)
    return text, check_source(text, str(path), overrides)
