"""bpc's records as LSP types: a span as a range (1-based code-point columns -> 0-based columns in the
client's position encoding, UTF-16 unless it asked for another), a diagnostic with its labels as
related information and its notes and `help:` lines in the message, as the CLI prints them."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from lsprotocol import types as T
from pygls.uris import from_fs_path, to_fs_path
from pygls.workspace.position_codec import PositionCodec, ServerTextPosition, ServerTextRange

from ..compiler.diagnostics import Diagnostic, Span

SOURCE = "bpc"
_SEVERITY = {"error": T.DiagnosticSeverity.Error, "warning": T.DiagnosticSeverity.Warning,
             "note": T.DiagnosticSeverity.Information}

#: file name -> its lines (for the column conversion); the server gives the editor's buffers first
Lines = Callable[[str], Sequence[str]]


def uri_of(file: str) -> str:
    return from_fs_path(file) or file


def path_of(uri: str) -> str:
    return to_fs_path(uri) or uri


def lines_from(sources: Mapping[str, str]) -> Lines:
    def lines(file: str) -> Sequence[str]:
        return sources.get(file, "").split("\n")
    return lines


def to_range(span: Span, codec: PositionCodec, lines: Lines) -> T.Range:
    """A span (line 0: the whole file, shown at its start) as a range in the client's units."""
    if span.line <= 0:
        return T.Range(T.Position(0, 0), T.Position(0, 0))
    text = lines(span.file)
    rng = ServerTextRange(ServerTextPosition(span.line - 1, max(span.column - 1, 0)),
                          ServerTextPosition(span.end_line - 1, max(span.end_column - 1, 0)))
    return codec.range_to_client_units(text, rng)


def from_position(pos: T.Position, codec: PositionCodec, lines: Sequence[str]) -> tuple[int, int]:
    """An LSP position as the 1-based line and column spans use."""
    p = codec.position_from_client_units(lines, pos)
    return p.line + 1, p.character + 1


def location(span: Span, codec: PositionCodec, lines: Lines) -> T.Location:
    return T.Location(uri_of(span.file), to_range(span, codec, lines))


def message(d: Diagnostic) -> str:
    """The message with the primary label, the notes and the help lines, as the CLI prints them."""
    parts = [d.message]
    if d.primary_label:
        parts.append(d.primary_label)
    parts += [f"note: {n}" for n in d.notes] + [f"help: {h}" for h in d.help]
    return "\n".join(parts)


def diagnostic(d: Diagnostic, codec: PositionCodec, lines: Lines, *, here: str,
               anchors: Mapping[str, Span] | None = None) -> T.Diagnostic:
    """One diagnostic for the document ``here``: a span in another file is shown at the `import` of
    that file (``anchors``: file -> the span of its import here) or else at the file's start, with
    where it is in the message and as related information."""
    if d.span.file == here:
        rng = to_range(d.span, codec, lines)
    elif anchors and d.span.file in anchors:
        rng = to_range(anchors[d.span.file], codec, lines)
    else:
        rng = T.Range(T.Position(0, 0), T.Position(0, 0))
    text = message(d)
    info = []
    if d.span.file != here and d.span.line > 0:
        text = f"{d.span}: {text}"
        info.append(T.DiagnosticRelatedInformation(location(d.span, codec, lines), d.primary_label or d.message))
    info += [T.DiagnosticRelatedInformation(location(lb.span, codec, lines), lb.message)
            for lb in d.labels if lb.span.line > 0]
    tags = [T.DiagnosticTag.Unnecessary] if d.code in ("dead-rule", "dead-clause") else None
    return T.Diagnostic(range=rng, message=text, severity=_SEVERITY.get(d.severity),
                        code=d.code, source=SOURCE, related_information=info or None, tags=tags)
