"""Diagnostics: one structured record, rendered as rustc-style text, JSON or SARIF.

Every stage reports problems as :class:`Diagnostic` values; nothing prints on its own.  A stage
that cannot go on raises :class:`CompileError` holding everything it collected.
"""

from __future__ import annotations

import sys
import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from difflib import get_close_matches
from typing import Any, Literal

from .errors import InputError
from .safeio import printable

Severity = Literal["error", "warning", "note"]


@dataclass(frozen=True, slots=True)
class Span:
    """A region of a source file: 1-based line and column, end column exclusive."""

    file: str
    line: int
    column: int
    end_line: int
    end_column: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}"

    def to_json(self) -> dict[str, Any]:
        return {"file": self.file, "line": self.line, "column": self.column,
                "end_line": self.end_line, "end_column": self.end_column}


NO_SPAN = Span("<builtin>", 0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class Label:
    span: Span
    message: str


@dataclass(frozen=True, slots=True)
class Diagnostic:
    code: str
    severity: Severity
    message: str
    span: Span
    labels: tuple[Label, ...] = ()
    notes: tuple[str, ...] = ()
    help: tuple[str, ...] = ()
    primary_label: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "code": self.code, "severity": self.severity, "message": self.message,
            "span": self.span.to_json(), "label": self.primary_label,
            "labels": [{"span": lb.span.to_json(), "message": lb.message} for lb in self.labels],
            "notes": list(self.notes), "help": list(self.help),
        }


def error(code: str, message: str, span: Span, *, label: str = "", labels: Sequence[Label] = (),
          notes: Sequence[str] = (), help: Sequence[str] | str = ()) -> Diagnostic:
    helps = (help,) if isinstance(help, str) else tuple(help)
    return Diagnostic(code, "error", message, span, tuple(labels), tuple(notes), helps, label)


def warning(code: str, message: str, span: Span, *, label: str = "", labels: Sequence[Label] = (),
            notes: Sequence[str] = (), help: Sequence[str] | str = ()) -> Diagnostic:
    helps = (help,) if isinstance(help, str) else tuple(help)
    return Diagnostic(code, "warning", message, span, tuple(labels), tuple(notes), helps, label)


class CompileError(InputError):
    """Raised when a stage found errors; carries every diagnostic collected so far."""

    def __init__(self, diagnostics: Iterable[Diagnostic]):
        self.diagnostics = tuple(diagnostics)
        #: file name -> text of every file read before the error (the front end fills it): for quoting
        self.sources: dict[str, str] = {}
        first = self.diagnostics[0] if self.diagnostics else None
        super().__init__(f"{first.span}: {first.message}" if first else "compile error")


COMMAND_LINE = "<command line>"


def file_diagnostic(code: str, message: str, help: str | Sequence[str] = (), file: str | None = None) -> Diagnostic:
    """A problem that belongs to no source line (a bad option, an unwritable output, a bug in bpc):
    a span of line 0, which `render` shows as the file (or `<command line>`) alone."""
    return error(code, message, Span(file or COMMAND_LINE, 0, 0, 0, 0), help=help)


def check_envelope(file: str | None, result: str, exit_code: int, *, diagnostics: Iterable[Diagnostic] = (),
                   warnings: Iterable[Diagnostic] = (), stats: dict[str, Any] | None = None,
                   bound: dict[str, Any] | None = None, error: str | None = None) -> dict[str, Any]:
    """The one `bpc check --json` document of a run that produced no report: input or usage error
    (`result: error`, exit 2), a bound hit before a report existed (`incomplete`, 3), a front end
    without errors under `--front-end-only` (`ok`, 0), an internal error (`internal-error`, 70).

    It has every key a full report has, so a consumer never needs to ask which kind it got;
    `exit_code` is the process's exit code and `result: error` never comes with exit 0.
    """
    if (result in ("error", "internal-error") and exit_code == 0) or (result == "ok" and exit_code != 0):
        raise ValueError(f"result {result!r} cannot come with exit code {exit_code}")
    return check_document(file, result, exit_code, stop_reason=bound["reason"] if bound else None,
                          stats=stats or {}, warnings=warnings,
                          diagnostics=sorted(diagnostics, key=lambda d: (d.span.file, d.span.line, d.span.column)),
                          bound=bound, error=error)


def check_document(file: str | None, result: str, exit_code: int, *, verdict: str | None = None,
                   complete: bool = False, stop_reason: str | None = None, possibly_spurious: bool = False,
                   stats: dict[str, Any] | None = None, violations: Sequence[Any] = (),
                   warnings: Iterable[Diagnostic] = (), imprecision: Sequence[Any] = (),
                   diagnostics: Iterable[Diagnostic] = (), bound: dict[str, Any] | None = None,
                   error: str | None = None) -> dict[str, Any]:
    """Every `bpc check --json` document, a full report (verify/report.py's ``to_json``) or
    :func:`check_envelope`'s: its keys, in their order, in one place (``verdict`` defaults to
    ``result``; ``bound`` and ``error`` only when there is one)."""
    out: dict[str, Any] = {"version": 1, "file": file, "complete": complete, "result": result,
                           "verdict": result if verdict is None else verdict, "exit_code": exit_code,
                           "stop_reason": stop_reason, "possibly_spurious": possibly_spurious,
                           "stats": stats or {}, "violations": list(violations),
                           "warnings": [d.to_json() for d in warnings], "imprecision": list(imprecision),
                           "diagnostics": [d.to_json() for d in diagnostics]}
    if bound is not None:
        out["bound"] = bound
    if error is not None:
        out["error"] = error
    return out


def did_you_mean(name: str, candidates: Iterable[str]) -> list[str]:
    """A `help:` line suggesting the closest known names, or nothing."""
    close = get_close_matches(name, sorted(set(candidates)), n=3, cutoff=0.6)
    if not close:
        return []
    return ["did you mean " + " or ".join(f"`{c}`" for c in close) + "?"]


# ---------------------------------------------------------------- rendering

class Sources:
    """File name -> text, for quoting source lines under diagnostics."""

    def __init__(self, files: dict[str, str] | None = None):
        self.files: dict[str, str] = dict(files or {})

    def add(self, name: str, text: str) -> None:
        self.files[name] = text

    def line(self, name: str, lineno: int) -> str | None:
        """Line ``lineno`` (1-based) as written, tabs kept; lines end at `\n` only, as the lexer counts."""
        text = self.files.get(name)
        if text is None:
            return None
        lines = text.removeprefix("\ufeff").split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        if 1 <= lineno <= len(lines):
            return lines[lineno - 1].rstrip("\r")
        if lineno == len(lines) + 1:
            return ""
        return None


_COLORS = {"error": "\x1b[1;31m", "warning": "\x1b[1;33m", "note": "\x1b[1;36m",
           "help": "\x1b[1;36m", "bold": "\x1b[1m", "blue": "\x1b[1;34m", "reset": "\x1b[0m"}


TAB = 4
#: quoted source lines longer than this are shown as a window around the marks
MAX_LINE = 120


def _shown(text: str) -> str:
    """A source line as printed: tabs expanded, other control characters made visible."""
    text = text.expandtabs(TAB)
    return "".join(ch if ch.isprintable() else "\ufffd" for ch in text)


def _width(text: str) -> int:
    """Terminal columns of ``text``: East Asian wide characters take two, combining marks none."""
    return sum(0 if unicodedata.combining(ch) else 2 if unicodedata.east_asian_width(ch) in "WF" else 1
               for ch in text)


def _marker(span: Span, src: str) -> tuple[int, int]:
    """Start column (0-based, in terminal columns after tab expansion) and width of the marker under
    ``src`` for ``span``."""
    start = min(max(span.column - 1, 0), len(src))
    end = span.end_column - 1 if span.end_line == span.line else len(src)
    end = max(start + 1, min(end, max(len(src), start + 1)))
    vis_start = _width(_shown(src[:start]))
    vis_end = _width(_shown(src[:end])) if end <= len(src) else _width(_shown(src)) + end - len(src)
    return vis_start, max(1, vis_end - vis_start)


def render(diag: Diagnostic, sources: Sources, *, color: bool = False) -> str:
    """`file:line:col: error[code]: message`, the quoted lines with markers, then notes and help.

    The primary span is marked `^`, labels `-`; labels on the primary's line share its quote, other
    labels get their own `--> file:line:col` header.  A span with line 0 is the whole file (a command
    line or I/O problem): the header then names the file alone.
    """
    def c(key: str, text: str) -> str:
        return f"{_COLORS[key]}{text}{_COLORS['reset']}" if color else text

    where = printable(str(diag.span) if diag.span.line > 0 else diag.span.file)
    out = [f"{c('bold', where)}: {c(diag.severity, f'{diag.severity}[{diag.code}]')}: "
           f"{c('bold', printable(diag.message))}"]
    merged: dict[Span, list[str]] = {}
    for lb in diag.labels:  # several labels on one span read better as one line
        merged.setdefault(lb.span, []).append(printable(lb.message))
    quoted = [(diag.span, printable(diag.primary_label), True)] + [(sp, "; ".join(ms), False) for sp, ms in merged.items()]
    width = max((len(str(s.line)) for s, _, _ in quoted if s.line > 0), default=1)
    pad = " " * width
    # group the marks by source line, in order of first appearance (the primary's line first)
    groups: dict[tuple[str, int], list[tuple[Span, str, bool]]] = {}
    for span, text, primary in quoted:
        src = sources.line(span.file, span.line) if span.line > 0 else None
        if src is None:
            if not primary:
                out.append(f"{pad} = {c('note', 'note')}: {printable(str(span))}: {text}")
            continue
        groups.setdefault((span.file, span.line), []).append((span, text, primary))
    for (file, lineno), marks in groups.items():
        src = sources.line(file, lineno) or ""
        if not any(primary for _, _, primary in marks):
            out.append(f"{pad} {c('blue', '-->')} {printable(str(marks[0][0]))}")
        shown = _shown(src)
        left = 0                                    # a long line is cut to a window around the marks
        if len(shown) > MAX_LINE:
            first = min(_marker(span, src)[0] for span, _, _ in marks)
            left = max(0, min(first - 20, len(shown) - MAX_LINE))
            shown = ("..." if left else "") + shown[left:left + MAX_LINE] + (
                "..." if left + MAX_LINE < len(shown) else "")
            left -= 3 if left else 0
        out.append(f"{c('blue', f'{lineno:>{width}} |')} {shown}".rstrip())
        for span, text, primary in marks:
            start, length = _marker(span, src)
            start = max(0, start - left)
            length = max(1, min(length, _width(shown) - start))
            mark = ("^" if primary else "-") * length
            key = diag.severity if primary else "blue"
            out.append(f"{pad} {c('blue', '|')} {' ' * start}{c(key, mark)}" + (f" {c(key, text)}" if text else ""))
    for note in diag.notes:
        out.append(f"{pad} = {c('note', 'note')}: {printable(note)}")
    for hint in diag.help:
        out.append(f"{pad} = {c('help', 'help')}: {printable(hint)}")
    return "\n".join(out)


def render_all(diags: Iterable[Diagnostic], sources: Sources, *, color: bool | None = None) -> str:
    if color is None:
        color = sys.stderr.isatty()
    items = list(diags)
    parts = [render(d, sources, color=color) for d in items]
    errors = sum(d.severity == "error" for d in items)
    warnings = sum(d.severity == "warning" for d in items)
    if errors or warnings:
        summary = []
        if errors:
            summary.append(f"{errors} error{'s' if errors != 1 else ''}")
        if warnings:
            summary.append(f"{warnings} warning{'s' if warnings != 1 else ''}")
        parts.append(", ".join(summary) + " found")
    return "\n\n".join(parts[:-1]) + ("\n\n" if len(parts) > 1 else "") + parts[-1] if parts else ""
