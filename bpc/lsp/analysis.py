"""One document's front end, as the language server sees it: the diagnostics `bpc check
--front-end-only` would print (the same records: codes, spans, labels, help), the checked program
when there is one, and the symbol index.

The text is the editor's buffer, not the file on disk; its imports are read from disk, relative to
the document's path.  When the document does not parse, the index of its last good parse is kept by
the server (so completion still knows the names while a line is half typed); when it parses but does
not check, the index is built from the parsed module (imports resolved if they could be).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ..compiler import ast as A
from ..compiler.budget import Exhausted
from ..compiler.check import check
from ..compiler.diagnostics import CompileError, Diagnostic, Span, error
from ..compiler.errors import InputError
from ..compiler.frontend import resolve_imports
from ..compiler.parse import parse
from ..compiler.program import Checked
from .incremental import IncrementalParser
from .index import Index, build
from .settings import Settings, SettingsError, for_document


@dataclass(frozen=True)
class Analysis:
    """What the front end made of one version of a document."""

    file: str
    diagnostics: tuple[Diagnostic, ...]
    sources: Mapping[str, str]
    settings: Settings
    index: Index | None = None
    checked: Checked | None = None
    #: the module as parsed (imports resolved where they could be); None when the text does not parse
    module: A.Module | None = None
    files: tuple[str, ...] = field(default_factory=tuple)
    #: a file this one imports directly -> the span of its `import` path here (where that file's
    #: diagnostics are shown in this document)
    imports: Mapping[str, Span] = field(default_factory=dict)


def _whole(file: str, exc: BaseException) -> Diagnostic:
    """An error that has no span of its own (a bound, a domain too large) as a diagnostic on the file."""
    return error(getattr(exc, "code", "input"), str(exc), Span(file, 0, 0, 0, 0),
                 help=getattr(exc, "hint", None) or getattr(exc, "help", None) or ())


def analyze(text: str, file: str, client: Settings, parser: IncrementalParser | None = None) -> Analysis:
    """Parse, resolve the imports and check ``text`` as the file ``file`` (an absolute path), with the
    client's settings and the nearest `bpc.toml` over them; ``parser`` keeps the document's earlier
    parse, so an edit re-parses only the declarations it touched."""
    diags: list[Diagnostic] = []
    try:
        settings = for_document(Path(file), client)
    except SettingsError as exc:
        settings = client
        d = exc.diagnostic
        diags.append(error(d.code, d.message, Span(file, 0, 0, 0, 0), help=d.help))
    sources: dict[str, str] = {file: text}
    try:
        parsed = parser.parse(text, file) if parser is not None else parse(text, file)
    except CompileError as exc:
        sources.update(exc.sources)
        return Analysis(file, tuple(diags) + exc.diagnostics, sources, settings)
    try:
        module = resolve_imports(parsed, text, sources)
    except CompileError as exc:
        sources.update(exc.sources)
        diags.extend(exc.diagnostics)
        module = parsed
    index = build(module, sources)
    here = Path(file).parent
    imports = {str((here / d.path).resolve()): d.path_span for d in parsed.decls if isinstance(d, A.Import)}
    checked: Checked | None = None
    if not diags or all(d.code == "settings" for d in diags):
        try:
            checked = check(module, settings.sets)
        except CompileError as exc:
            diags.extend(exc.diagnostics)
        except (InputError, Exhausted) as exc:
            diags.append(_whole(file, exc))
        else:
            diags.extend(checked.warnings)
    files = module.files or (file,)
    return Analysis(file, tuple(diags), sources, settings, index, checked, module, tuple(files), imports)
