"""The language server: pygls over stdio, every feature answered from one :class:`~.analysis.Analysis`
per open document (docs/editors.md says what each does for a user).

Typing: each change restarts a short timer (the `debounce` setting); when it runs out the buffer goes
through the front end and its diagnostics are published.  A request (hover, completion, ...) that
comes in while the timer runs uses the buffer as it is now: the analysis is redone first, so no
answer is about an older text.  Saving starts the model check in a separate process
(:mod:`.savecheck`); its diagnostics stay until the next save's check replaces them or the document
is closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from lsprotocol import types as T
from pygls.exceptions import JsonRpcInvalidParams
from pygls.lsp.server import LanguageServer

from .. import __version__
from ..compiler.diagnostics import CompileError, Diagnostic, Span, error
from ..compiler.fmt import format_source
from . import convert, savecheck
from .analysis import Analysis, analyze
from .complete import complete
from .hover import describe
from .incremental import IncrementalParser
from .index import Index, Occurrence, Symbol, contains
from .rename import RenameError, places
from .settings import Settings, SettingsError, from_client

logger = logging.getLogger(__name__)


def internal_error(file: str, exc: Exception) -> Diagnostic:
    """A bug in bpc met while analysing a document, as a diagnostic at its start."""
    return error("internal", f"internal error in bpc's language server: {type(exc).__name__}: {exc}",
                 Span(file, 0, 0, 0, 0), help="this is a bug in bpc: please report it with the file (the "
                 "server's log has the traceback)")


_SYMBOL_KINDS = {"event": T.SymbolKind.Event, "field": T.SymbolKind.Field, "const": T.SymbolKind.Constant,
                 "enum": T.SymbolKind.Enum, "member": T.SymbolKind.EnumMember, "set": T.SymbolKind.Array,
                 "scenario": T.SymbolKind.Class, "rule": T.SymbolKind.Function, "dnn": T.SymbolKind.Object,
                 "state": T.SymbolKind.Key, "local": T.SymbolKind.Variable}
_COMPLETION_KINDS = {"event": T.CompletionItemKind.Event, "input event": T.CompletionItemKind.Event,
                     "output event": T.CompletionItemKind.Event, "field": T.CompletionItemKind.Field,
                     "const": T.CompletionItemKind.Constant, "enum": T.CompletionItemKind.Enum,
                     "enum member": T.CompletionItemKind.EnumMember, "set": T.CompletionItemKind.Variable,
                     "state": T.CompletionItemKind.Reference, "keyword": T.CompletionItemKind.Keyword,
                     "function": T.CompletionItemKind.Function, "type": T.CompletionItemKind.TypeParameter,
                     "local": T.CompletionItemKind.Variable, "template parameter": T.CompletionItemKind.Variable,
                     "bound event": T.CompletionItemKind.Variable}


@dataclass
class _Doc:
    """The server's state for one open document."""

    analysis: Analysis | None = None
    version: int | None = None
    #: the index of the last text that parsed (kept while the buffer does not)
    index: Index | None = None
    timer: asyncio.Task[None] | None = None
    check: asyncio.Task[None] | None = None
    typing: list[T.Diagnostic] = field(default_factory=list)
    checked: list[T.Diagnostic] = field(default_factory=list)
    parser: IncrementalParser = field(default_factory=IncrementalParser)


class BpcServer(LanguageServer):
    """pygls's server with the documents' state and the client's settings."""

    def __init__(self) -> None:
        super().__init__("bpc", __version__, text_document_sync_kind=T.TextDocumentSyncKind.Incremental)
        self.settings = Settings()
        self.settings_error: str | None = None
        self.docs: dict[str, _Doc] = {}

    # -- the analysis of a document

    def refresh(self, uri: str) -> Analysis:
        """Analyse the buffer as it is now (if not done for this version) and publish its diagnostics."""
        doc = self.docs.setdefault(uri, _Doc())
        td = self.workspace.get_text_document(uri)
        if doc.analysis is not None and doc.version == td.version:
            return doc.analysis
        if doc.timer is not None and doc.timer is not asyncio.current_task():
            doc.timer.cancel()
        doc.timer = None
        path = convert.path_of(uri)
        try:
            a = analyze(td.source, path, self.settings, doc.parser)
        except Exception as exc:            # a bug in bpc: said in the editor, the session goes on
            logger.exception("analysing %s", path)
            a = Analysis(path, (internal_error(path, exc),), {path: td.source}, self.settings)
        doc.analysis, doc.version = a, td.version
        if a.index is not None:
            doc.index = a.index
        lines = convert.lines_from(a.sources)
        codec = self.workspace.position_codec
        doc.typing = [convert.diagnostic(d, codec, lines, here=a.file, anchors=a.imports) for d in a.diagnostics]
        if self.settings_error:
            doc.typing.append(T.Diagnostic(T.Range(T.Position(0, 0), T.Position(0, 0)), self.settings_error,
                                           severity=T.DiagnosticSeverity.Error, code="settings",
                                           source=convert.SOURCE))
        self.publish(uri)
        return a

    def publish(self, uri: str) -> None:
        doc = self.docs.get(uri)
        diags = (doc.typing + doc.checked) if doc else []
        self.text_document_publish_diagnostics(T.PublishDiagnosticsParams(uri, diags, doc.version if doc else None))

    def schedule(self, uri: str) -> None:
        """Redo the analysis when typing has paused for the debounce time."""
        doc = self.docs.setdefault(uri, _Doc())
        if doc.timer is not None:
            doc.timer.cancel()
        delay = doc.analysis.settings.debounce if doc.analysis else self.settings.debounce

        async def later() -> None:
            await asyncio.sleep(delay)
            self.refresh(uri)

        doc.timer = asyncio.ensure_future(later())

    def index(self, uri: str) -> tuple[Analysis, Index | None]:
        a = self.refresh(uri)
        return a, a.index or self.docs[uri].index

    def symbol_at(self, uri: str, pos: T.Position) -> tuple[Analysis, Index, Occurrence, Symbol] | None:
        """The symbol named at a position, and that occurrence of it."""
        a, ix = self.index(uri)
        if ix is None:
            return None
        line, col = convert.from_position(pos, self.workspace.position_codec, a.sources[a.file].split("\n"))
        occ = ix.at(a.file, line, col)
        if occ is None or occ.key not in ix.symbols:
            return None
        return a, ix, occ, ix.symbols[occ.key]

    def imported_file(self, uri: str, pos: T.Position) -> T.Location | None:
        """On an `import`'s path: the start of the file it names."""
        a = self.refresh(uri)
        line, col = convert.from_position(pos, self.workspace.position_codec, a.sources[a.file].split("\n"))
        for target, span in a.imports.items():
            if contains(span, a.file, line, col) and os.path.isfile(target):
                return T.Location(convert.uri_of(target), T.Range(T.Position(0, 0), T.Position(0, 0)))
        return None

    # -- the check on save

    def start_check(self, uri: str) -> None:
        doc = self.docs.setdefault(uri, _Doc())
        self.cancel_check(uri, "a newer save")
        a = self.refresh(uri)
        if not a.settings.check_on_save or not uri.startswith("file:"):
            return
        root = self.workspace.root_path
        cwd = root if root and os.path.isdir(root) else os.path.dirname(a.file)

        async def body() -> None:
            try:
                result = await savecheck.run(a.file, a.settings.set_args(), a.settings.check_timeout, a.index,
                                             cwd=cwd, front_end=a.diagnostics)
            except Exception as exc:        # a bug in bpc: said in the editor, the session goes on
                logger.exception("checking %s", a.file)
                result = savecheck.CheckResult((internal_error(a.file, exc),), "failed", None)
            lines = convert.lines_from(a.sources)
            codec = self.workspace.position_codec
            doc.checked = [convert.diagnostic(d, codec, lines, here=a.file, anchors=a.imports)
                           for d in result.diagnostics]
            self.log(f"bpc check {a.file}: {result.result} ({len(result.diagnostics)} diagnostics)")
            self.publish(uri)

        doc.check = asyncio.ensure_future(body())

    def cancel_check(self, uri: str, why: str) -> None:
        doc = self.docs.get(uri)
        if doc is not None and doc.check is not None and not doc.check.done():
            doc.check.cancel()
            self.log(f"bpc check {convert.path_of(uri)}: cancelled by {why}")
        if doc is not None:
            doc.check = None

    def log(self, message: str) -> None:
        self.window_log_message(T.LogMessageParams(T.MessageType.Info, message))

    def configure(self, options: Any) -> None:
        try:
            self.settings = from_client(options, Settings())
            self.settings_error = None
        except SettingsError as exc:
            self.settings = Settings()
            d = exc.diagnostic
            self.settings_error = f"{d.message}" + "".join(f"\nhelp: {h}" for h in d.help)


R = TypeVar("R")
P = TypeVar("P", T.HoverParams, T.ReferenceParams, T.PrepareRenameParams, T.RenameParams)


def _on_symbol(fn: Callable[[BpcServer, P, Analysis, Index, Occurrence, Symbol], R],
               ) -> Callable[[BpcServer, P], R | None]:
    """A request about the symbol under the cursor: ``fn`` gets it (and its analysis, index and that
    occurrence); nothing named there is the answer None."""
    @functools.wraps(fn)
    def handler(ls: BpcServer, params: P) -> R | None:
        found = ls.symbol_at(params.text_document.uri, params.position)
        return None if found is None else fn(ls, params, *found)
    return handler


def _range(codec: Any, a: Analysis, span: Any) -> T.Range:
    return convert.to_range(span, codec, convert.lines_from(a.sources))


def _document_symbol(ix: Index, a: Analysis, sym: Symbol, codec: Any) -> T.DocumentSymbol:
    children = [_document_symbol(ix, a, ix.symbols[k], codec) for k in sym.children if k in ix.symbols]
    return T.DocumentSymbol(name=sym.name, kind=_SYMBOL_KINDS.get(sym.key[0], T.SymbolKind.Variable),
                            range=_range(codec, a, sym.decl), selection_range=_range(codec, a, sym.span),
                            detail=sym.type or sym.kind, children=children or None)


def build_server() -> BpcServer:
    """The server with every feature registered."""
    server = BpcServer()

    @server.feature(T.INITIALIZED)
    def initialized(ls: BpcServer, params: T.InitializedParams) -> None:
        return None

    @server.feature(T.INITIALIZE)
    def initialize(ls: BpcServer, params: T.InitializeParams) -> None:
        ls.configure(params.initialization_options)

    @server.feature(T.WORKSPACE_DID_CHANGE_CONFIGURATION)
    def did_change_configuration(ls: BpcServer, params: T.DidChangeConfigurationParams) -> None:
        ls.configure(params.settings)
        for uri, doc in ls.docs.items():
            doc.analysis = None
            ls.refresh(uri)

    @server.feature(T.TEXT_DOCUMENT_DID_OPEN)
    def did_open(ls: BpcServer, params: T.DidOpenTextDocumentParams) -> None:
        ls.docs[params.text_document.uri] = _Doc()
        ls.refresh(params.text_document.uri)

    @server.feature(T.TEXT_DOCUMENT_DID_CHANGE)
    def did_change(ls: BpcServer, params: T.DidChangeTextDocumentParams) -> None:
        ls.schedule(params.text_document.uri)

    @server.feature(T.TEXT_DOCUMENT_DID_SAVE)
    def did_save(ls: BpcServer, params: T.DidSaveTextDocumentParams) -> None:
        ls.start_check(params.text_document.uri)

    @server.feature(T.TEXT_DOCUMENT_DID_CLOSE)
    def did_close(ls: BpcServer, params: T.DidCloseTextDocumentParams) -> None:
        uri = params.text_document.uri
        ls.cancel_check(uri, "closing the document")
        doc = ls.docs.pop(uri, None)
        if doc is not None and doc.timer is not None:
            doc.timer.cancel()
        ls.text_document_publish_diagnostics(T.PublishDiagnosticsParams(uri, []))

    @server.feature(T.TEXT_DOCUMENT_HOVER)
    @_on_symbol
    def hover(ls: BpcServer, params: T.HoverParams, a: Analysis, ix: Index, occ: Occurrence,
              sym: Symbol) -> T.Hover:
        return T.Hover(T.MarkupContent(T.MarkupKind.Markdown, describe(a, sym)),
                       _range(ls.workspace.position_codec, a, occ.span))

    @server.feature(T.TEXT_DOCUMENT_DEFINITION)
    def definition(ls: BpcServer, params: T.DefinitionParams) -> T.Location | None:
        found = ls.symbol_at(params.text_document.uri, params.position)
        if found is None:
            return ls.imported_file(params.text_document.uri, params.position)
        a, _, _, sym = found
        return convert.location(sym.span, ls.workspace.position_codec, _lines(ls, a))

    @server.feature(T.TEXT_DOCUMENT_REFERENCES)
    @_on_symbol
    def references(ls: BpcServer, params: T.ReferenceParams, a: Analysis, ix: Index, occ: Occurrence,
                   sym: Symbol) -> list[T.Location]:
        spans = ix.references(sym.key, include_declaration=params.context.include_declaration)
        return [convert.location(s, ls.workspace.position_codec, _lines(ls, a)) for s in spans]

    @server.feature(T.TEXT_DOCUMENT_PREPARE_RENAME)
    @_on_symbol
    def prepare_rename(ls: BpcServer, params: T.PrepareRenameParams, a: Analysis, ix: Index, occ: Occurrence,
                       sym: Symbol) -> T.Range:
        return _range(ls.workspace.position_codec, a, occ.span)

    @server.feature(T.TEXT_DOCUMENT_RENAME)
    @_on_symbol
    def rename(ls: BpcServer, params: T.RenameParams, a: Analysis, ix: Index, occ: Occurrence,
               sym: Symbol) -> T.WorkspaceEdit:
        try:
            spans = places(ix, sym.key, params.new_name, a.sources)
        except RenameError as exc:
            raise JsonRpcInvalidParams(str(exc)) from None
        changes: dict[str, list[T.TextEdit]] = {}
        lines = _lines(ls, a)
        for sp in spans:
            changes.setdefault(convert.uri_of(sp.file), []).append(
                T.TextEdit(convert.to_range(sp, ls.workspace.position_codec, lines), params.new_name))
        return T.WorkspaceEdit(changes=changes)

    @server.feature(T.TEXT_DOCUMENT_COMPLETION, T.CompletionOptions(trigger_characters=[".", "(", ",", " "]))
    def completion(ls: BpcServer, params: T.CompletionParams) -> T.CompletionList | None:
        uri = params.text_document.uri
        td = ls.workspace.get_text_document(uri)
        a, ix = ls.index(uri)
        if ix is None:
            return None
        lines = td.source.split("\n")
        line, col = convert.from_position(params.position, ls.workspace.position_codec, lines)
        prefix = lines[line - 1][:col - 1] if line <= len(lines) else ""
        items = complete(ix, prefix, a.file, line, col)
        return T.CompletionList(is_incomplete=False, items=[
            T.CompletionItem(label=i.label, kind=_COMPLETION_KINDS.get(i.kind), detail=i.detail or i.kind,
                             insert_text=i.insert or None) for i in items])

    @server.feature(T.TEXT_DOCUMENT_DOCUMENT_SYMBOL)
    def document_symbol(ls: BpcServer, params: T.DocumentSymbolParams) -> list[T.DocumentSymbol]:
        a, ix = ls.index(params.text_document.uri)
        if ix is None:
            return []
        codec = ls.workspace.position_codec
        return [_document_symbol(ix, a, ix.symbols[k], codec) for k in ix.top if ix.symbols[k].span.file == a.file]

    @server.feature(T.TEXT_DOCUMENT_FORMATTING)
    def formatting(ls: BpcServer, params: T.DocumentFormattingParams) -> list[T.TextEdit] | None:
        td = ls.workspace.get_text_document(params.text_document.uri)
        try:
            out = format_source(td.source, convert.path_of(params.text_document.uri))
        except CompileError:
            return None            # the syntax error is among the diagnostics already
        if out == td.source:
            return []
        lines = td.source.split("\n")
        end = T.Position(len(lines) - 1, 0)
        end = ls.workspace.position_codec.position_to_client_units(lines, end)
        end = T.Position(end.line, ls.workspace.position_codec.client_num_units(lines[-1]))
        return [T.TextEdit(T.Range(T.Position(0, 0), end), out)]

    @server.feature(T.SHUTDOWN)
    def shutdown(ls: BpcServer, params: None) -> None:
        for uri in list(ls.docs):
            ls.cancel_check(uri, "the server shutting down")

    return server


def _lines(ls: BpcServer, a: Analysis) -> convert.Lines:
    """Lines of a file for the column conversion: an open editor buffer first, else what was read."""
    def lines(file: str) -> list[str]:
        with contextlib.suppress(Exception):
            uri = convert.uri_of(file)
            if uri in ls.workspace.text_documents:
                return ls.workspace.get_text_document(uri).source.split("\n")
        return a.sources.get(file, "").split("\n")
    return lines


def serve() -> None:
    """Run the server on stdin/stdout until the client exits."""
    build_server().start_io()
