"""`bpc lsp` end to end: a real pytest-lsp client process talking to the real server (`python -m bpc
lsp`) over stdio (docs/editors.md).  One server serves the module's tests; each test opens its own
documents (copies under tmp_path, so the settings file of one test cannot reach another) and closes
them.  Nothing here is timed: the latency is measured in bench/lsp_bench.py."""

from __future__ import annotations

import asyncio
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

pytest.importorskip("pygls")
pytest_lsp = pytest.importorskip("pytest_lsp")

from lsprotocol import types as T  # noqa: E402
from pytest_lsp import ClientServerConfig, LanguageClient  # noqa: E402

from bpc.compiler.diagnostics import CompileError  # noqa: E402
from bpc.compiler.fmt import format_source  # noqa: E402
from bpc.compiler.frontend import check_source  # noqa: E402
from bpc.lsp.convert import path_of, uri_of  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RULES = ROOT / "rules"
#: the check on save's bound for these tests: far beyond the 1-3 s a shipped program takes, so a loaded
#: machine cannot turn a violation into "incomplete" (the bound itself is tested with bpc.toml's)
CHECK_TIMEOUT = 120
#: a guard against a hang, not a timing
WAIT = CHECK_TIMEOUT + 60.0

pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_lsp.fixture(scope="module", config=ClientServerConfig(server_command=[sys.executable, "-m", "bpc", "lsp"]))
async def client(lsp_client: LanguageClient):
    await lsp_client.initialize_session(T.InitializeParams(capabilities=T.ClientCapabilities(),
                                                           initialization_options={"bpc": {
                                                               "debounce": 0.05, "checkTimeout": CHECK_TIMEOUT}}))
    yield
    await lsp_client.shutdown_session()


async def diagnostics(client: LanguageClient, uri: str, ok: Callable[[Sequence[T.Diagnostic]], bool],
                      ) -> Sequence[T.Diagnostic]:
    """The document's diagnostics once a publication satisfies ``ok``."""
    async def until() -> Sequence[T.Diagnostic]:
        while uri not in client.diagnostics or not ok(client.diagnostics[uri]):
            await client.wait_for_notification(T.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
        return list(client.diagnostics[uri])
    return await asyncio.wait_for(until(), WAIT)


async def logged(client: LanguageClient, text: str) -> str:
    """The first log message containing ``text`` (waiting for it)."""
    async def until() -> str:
        while not any(text in m.message for m in client.log_messages):
            await client.wait_for_notification(T.WINDOW_LOG_MESSAGE)
        return next(m.message for m in client.log_messages if text in m.message)
    return await asyncio.wait_for(until(), WAIT)


def open_doc(client: LanguageClient, path: Path, text: str | None = None) -> str:
    uri = uri_of(str(path))
    client.diagnostics.pop(uri, None)
    client.text_document_did_open(T.DidOpenTextDocumentParams(
        T.TextDocumentItem(uri, "bp", 1, path.read_text() if text is None else text)))
    return uri


def open_new(client: LanguageClient, path: Path, text: str) -> str:
    """Write ``text`` to ``path`` and open it."""
    path.write_text(text)
    return open_doc(client, path)


def close_doc(client: LanguageClient, uri: str) -> None:
    client.text_document_did_close(T.DidCloseTextDocumentParams(T.TextDocumentIdentifier(uri)))


def copy(tmp_path: Path, name: str) -> Path:
    dst = tmp_path / Path(name).name
    shutil.copy(RULES / name, dst)
    return dst


def position(text: str, needle: str, nth: int = 0, offset: int = 0) -> T.Position:
    """The position of the ``nth`` occurrence of ``needle`` (plus ``offset`` characters)."""
    at = -1
    for _ in range(nth + 1):
        at = text.index(needle, at + 1)
    at += offset
    line = text.count("\n", 0, at)
    return T.Position(line, at - (text.rfind("\n", 0, at) + 1))


# ---------------------------------------------------------------- diagnostics as you type

async def test_diagnostics_follow_edits_with_the_clis_codes_spans_and_help(client: LanguageClient,
                                                                          tmp_path: Path) -> None:
    path = tmp_path / "edit.bp"
    good = "event HOT\nevent COLD\nscenario AddHot { repeat 3 { request HOT } }\n"
    path.write_text(good)
    uri = open_doc(client, path)
    assert await diagnostics(client, uri, lambda ds: True) == []
    bad = good.replace("request HOT", "request HOTT")
    client.text_document_did_change(T.DidChangeTextDocumentParams(
        T.VersionedTextDocumentIdentifier(2, uri), [T.TextDocumentContentChangePartial(
            T.Range(position(good, "HOT }"), position(good, "HOT }", offset=3)), "HOTT")]))
    got = await diagnostics(client, uri, lambda ds: bool(ds))
    with pytest.raises(CompileError) as exc:
        check_source(bad, str(path))
    want = exc.value.diagnostics
    assert [(d.code, d.range.start.line + 1, d.range.start.character + 1) for d in got] == [
        (w.code, w.span.line, w.span.column) for w in want]
    assert got[0].message.startswith(want[0].message)
    assert all(f"help: {h}" in got[0].message for h in want[0].help)
    assert got[0].severity == T.DiagnosticSeverity.Error and got[0].source == "bpc"
    # back to the good text: the diagnostics are cleared
    client.text_document_did_change(T.DidChangeTextDocumentParams(
        T.VersionedTextDocumentIdentifier(3, uri), [T.TextDocumentContentChangeWholeDocument(good)]))
    assert await diagnostics(client, uri, lambda ds: not ds) == []
    close_doc(client, uri)


async def test_secondary_labels_are_related_information(client: LanguageClient, tmp_path: Path) -> None:
    path = tmp_path / "dup.bp"
    text = "event HOT\nevent HOT\nscenario S { request HOT }\n"
    uri = open_new(client, path, text)
    got = await diagnostics(client, uri, lambda ds: bool(ds))
    dup = next(d for d in got if d.code == "duplicate")
    assert dup.related_information, dup
    assert {(r.location.uri, r.location.range.start.line) for r in dup.related_information} == {(uri, 0)}
    close_doc(client, uri)


async def test_settings_error_in_bpc_toml_is_a_diagnostic(client: LanguageClient, tmp_path: Path) -> None:
    path = copy(tmp_path, "turtlebot/conflict.bp")
    (tmp_path / "bpc.toml").write_text("[set]\nFRONT = \"near\"\n")
    uri = open_doc(client, path)
    got = await diagnostics(client, uri, lambda ds: bool(ds))
    assert got[0].code == "settings" and "FRONT" in got[0].message and "help:" in got[0].message
    close_doc(client, uri)


# ---------------------------------------------------------------- hover, definition, references

async def test_hover_shows_declaration_type_and_the_const_override(client: LanguageClient, tmp_path: Path) -> None:
    path = copy(tmp_path, "turtlebot/conflict.bp")
    (tmp_path / "bpc.toml").write_text("[set]\nFRONT = 0.3\n")
    text = path.read_text()
    uri = open_doc(client, path)
    doc = T.TextDocumentIdentifier(uri)
    front = await client.text_document_hover_async(T.HoverParams(doc, position(text, "<= FRONT", offset=4)))
    assert front is not None
    body = front.contents.value  # type: ignore[union-attr]
    assert "`FRONT` = `0.3`" in body and "bpc.toml" in body and "the file says `0.22`" in body
    obs = await client.text_document_hover_async(T.HoverParams(doc, position(text, "Observe as o")))
    assert obs is not None
    assert "input event" in obs.contents.value and "`lidar: real[7] 0..1`" in obs.contents.value  # type: ignore[union-attr]
    lidar = await client.text_document_hover_async(T.HoverParams(doc, position(text, "o.lidar[0]", offset=3)))
    assert lidar is not None and "`Observe.lidar`: `real[7] 0..1`" in lidar.contents.value  # type: ignore[union-attr]
    rule = await client.text_document_hover_async(T.HoverParams(doc, position(text, "BothSidesNear")))
    assert rule is not None and "**rule** `BothSidesNear`" in rule.contents.value  # type: ignore[union-attr]
    member = await client.text_document_hover_async(T.HoverParams(doc, position(text, "Act(Forward)", offset=4)))
    assert member is not None and "`Action.Forward`" in member.contents.value  # type: ignore[union-attr]
    close_doc(client, uri)


async def test_definition_and_references_across_an_import(client: LanguageClient, tmp_path: Path) -> None:
    lib = tmp_path / "lib" / "temps.bp"
    lib.parent.mkdir()
    lib.write_text("const LIMIT = 50\nevent Tap(temp: real 0..100)\nscenario NoCold { block Tap as t if t.temp <= LIMIT }\n")
    main = tmp_path / "main.bp"
    text = 'import "lib/temps.bp"\nscenario Ask { request Tap }\nscenario Again { request Tap(temp=LIMIT) }\n'
    main.write_text(text)
    uri = open_doc(client, main)
    doc = T.TextDocumentIdentifier(uri)
    got = await client.text_document_definition_async(T.DefinitionParams(doc, position(text, "Tap }")))
    assert isinstance(got, T.Location)
    assert path_of(got.uri) == str(lib) and (got.range.start.line, got.range.start.character) == (1, 6)
    const = await client.text_document_definition_async(T.DefinitionParams(doc, position(text, "LIMIT)")))
    assert isinstance(const, T.Location) and path_of(const.uri) == str(lib) and const.range.start.line == 0
    refs = await client.text_document_references_async(T.ReferenceParams(
        text_document=doc, position=position(text, "Tap }"),
        context=T.ReferenceContext(include_declaration=True)))
    assert refs is not None
    where = sorted((Path(path_of(r.uri)).name, r.range.start.line, r.range.start.character) for r in refs)
    assert where == [("main.bp", 1, 23), ("main.bp", 2, 25), ("temps.bp", 1, 6), ("temps.bp", 2, 24)]
    field = await client.text_document_references_async(T.ReferenceParams(
        text_document=doc, position=position(text, "temp=", offset=1),
        context=T.ReferenceContext(include_declaration=False)))
    assert field is not None
    assert sorted((Path(path_of(r.uri)).name, r.range.start.line) for r in field) == [("main.bp", 2), ("temps.bp", 2)]
    close_doc(client, uri)


async def test_references_of_an_event_and_a_set(client: LanguageClient) -> None:
    path = RULES / "turtlebot" / "conflict.bp"
    text = path.read_text()
    uri = open_doc(client, path)
    doc = T.TextDocumentIdentifier(uri)
    refs = await client.text_document_references_async(T.ReferenceParams(
        text_document=doc, position=position(text, "Act(Left)"),
        context=T.ReferenceContext(include_declaration=True)))
    assert refs is not None
    # declaration, the dnn's output, Act(Forward), Act(Left), Act(Right)
    assert sorted(r.range.start.line + 1 for r in refs) == [8, 10, 16, 21, 21]
    close_doc(client, uri)


# ---------------------------------------------------------------- completion

async def complete_at(client: LanguageClient, path: Path, text: str, needle: str, insert: str) -> list[str]:
    """The completion labels after typing ``insert`` right after ``needle`` (the text as it was opened
    parsed; the half-typed one usually does not)."""
    at = text.index(needle) + len(needle)
    edited = text[:at] + insert + text[at:]
    uri = open_doc(client, path, text)
    client.text_document_did_change(T.DidChangeTextDocumentParams(
        T.VersionedTextDocumentIdentifier(2, uri), [T.TextDocumentContentChangeWholeDocument(edited)]))
    got = await client.text_document_completion_async(T.CompletionParams(
        T.TextDocumentIdentifier(uri), position(edited, needle + insert, offset=len(needle + insert))))
    close_doc(client, uri)
    assert isinstance(got, T.CompletionList)
    return [i.label for i in got.items]


async def test_completion_in_context(client: LanguageClient, tmp_path: Path) -> None:
    path = copy(tmp_path, "turtlebot/conflict.bp")
    text = path.read_text()
    bound = await complete_at(client, path, text, "o.lidar[0] < SIDE and ", "o.")
    assert bound == ["lidar", "heading", "distance"]
    members = await complete_at(client, path, text, "block Act(Left), ", "Act(Action.")
    assert members == ["Forward", "Left", "Right"]
    args = await complete_at(client, path, text, "block Act(Left), ", "Act(")
    assert args[:2] == ["action", "score"] and {"Forward", "Left", "Right"} <= set(args)
    named = await complete_at(client, path, text, "block Act(Left), ", "Act(score=0, action=")
    assert named == ["Forward", "Left", "Right"]
    events = await complete_at(client, path, text, "block Act(Left), Act(Right)", "\n  block ")
    assert {"Act", "Observe", "any"} <= set(events) and "FRONT" not in events
    anywhere = await complete_at(client, path, text, "o.lidar[0] < SIDE and ", "")
    assert {"FRONT", "SIDE", "o", "min", "when"} <= set(anywhere)


# ---------------------------------------------------------------- outline, formatting

async def test_document_symbols_are_the_outline(client: LanguageClient) -> None:
    path = RULES / "turtlebot" / "conflict.bp"
    uri = open_doc(client, path)
    got = await client.text_document_document_symbol_async(T.DocumentSymbolParams(T.TextDocumentIdentifier(uri)))
    assert got is not None
    names = [(s.name, s.kind) for s in got]
    assert names == [("FRONT", T.SymbolKind.Constant), ("SIDE", T.SymbolKind.Constant), ("Action", T.SymbolKind.Enum),
                     ("Observe", T.SymbolKind.Event), ("Act", T.SymbolKind.Event), ("Policy", T.SymbolKind.Object),
                     ("ObstacleAhead", T.SymbolKind.Function), ("BothSidesNear", T.SymbolKind.Function)]
    observe = got[3]
    assert [c.name for c in observe.children or []] == ["lidar", "heading", "distance"]  # type: ignore[union-attr]
    close_doc(client, uri)


async def test_formatting_is_bpc_fmt(client: LanguageClient, tmp_path: Path) -> None:
    path = tmp_path / "messy.bp"
    text = "event   HOT\nscenario   S {\nrequest HOT   # asks\n}\n"
    uri = open_new(client, path, text)
    edits = await client.text_document_formatting_async(T.DocumentFormattingParams(
        T.TextDocumentIdentifier(uri), T.FormattingOptions(tab_size=2, insert_spaces=True)))
    assert edits is not None and len(edits) == 1
    assert edits[0].new_text == format_source(text, str(path)) != text
    assert edits[0].range.start == T.Position(0, 0) and edits[0].range.end == T.Position(4, 0)
    close_doc(client, uri)


# ---------------------------------------------------------------- the check on save

def save(client: LanguageClient, uri: str) -> None:
    client.text_document_did_save(T.DidSaveTextDocumentParams(T.TextDocumentIdentifier(uri)))


async def test_check_on_save_reports_the_conflict_deadlock_with_its_trace(client: LanguageClient) -> None:
    uri = open_doc(client, RULES / "turtlebot" / "conflict.bp")
    await diagnostics(client, uri, lambda ds: True)
    save(client, uri)
    got = await diagnostics(client, uri, lambda ds: any(d.code == "deadlock" for d in ds))
    dead = next(d for d in got if d.code == "deadlock")
    assert (dead.range.start.line + 1, dead.range.start.character + 1) == (16, 9)
    assert dead.message.startswith("deadlock after 1 event: every requested event is blocked")
    related = [r.message for r in dead.related_information or []]
    assert "BothSidesNear blocks Act(Left), Act(Right)" in related
    steps = [m for m in related if m.startswith("trace step")]
    assert len(steps) == 1 and steps[0].startswith("trace step 1 of 1: Observe(")
    step = next(r for r in dead.related_information or [] if r.message.startswith("trace step"))
    assert step.location.range.start.line + 1 == 7      # at `input event Observe`
    close_doc(client, uri)


async def test_check_on_save_hot_cold_and_a_clean_program(client: LanguageClient) -> None:
    uri = open_doc(client, RULES / "examples" / "hot_cold.bp")
    save(client, uri)
    got = await diagnostics(client, uri, lambda ds: any(d.code == "deadlock" for d in ds))
    steps = [r.message for d in got for r in d.related_information or [] if r.message.startswith("trace step")]
    assert steps == ["trace step 1 of 4: COLD", "trace step 2 of 4: COLD", "trace step 3 of 4: COLD",
                     "trace step 4 of 4: HOT"]
    close_doc(client, uri)
    clean = RULES / "turtlebot" / "guarded.bp"
    uri = open_doc(client, clean)
    save(client, uri)
    assert "ok (0 diagnostics)" in await logged(client, f"bpc check {clean}:")
    assert list(client.diagnostics[uri]) == []
    close_doc(client, uri)


def save_big_philosophers(client: LanguageClient, tmp_path: Path, timeout: float) -> tuple[Path, str]:
    """Open and save dining philosophers with N = 14 (far more states than `timeout` seconds explore)
    and the check on save bounded by `timeout` in bpc.toml."""
    path = copy(tmp_path, "examples/philosophers.bp")
    (tmp_path / "bpc.toml").write_text(f"[set]\nN = 14\n[lsp]\ncheck_timeout = {timeout}\n")
    uri = open_doc(client, path)
    save(client, uri)
    return path, uri


async def test_check_cut_by_its_bound_says_so(client: LanguageClient, tmp_path: Path) -> None:
    _, uri = save_big_philosophers(client, tmp_path, 0.5)
    got = await diagnostics(client, uri, lambda ds: any(d.code == "check" for d in ds))
    info = next(d for d in got if d.code == "check")
    assert info.severity == T.DiagnosticSeverity.Information
    assert "incomplete" in info.message and "time limit of 0.5 s" in info.message and "check_timeout" in info.message
    close_doc(client, uri)


async def test_a_newer_save_or_closing_cancels_the_check(client: LanguageClient, tmp_path: Path) -> None:
    path, uri = save_big_philosophers(client, tmp_path, 60)
    save(client, uri)
    await logged(client, f"bpc check {path}: cancelled by a newer save")
    close_doc(client, uri)
    await logged(client, f"bpc check {path}: cancelled by closing the document")
    assert await diagnostics(client, uri, lambda ds: not ds) == []
    assert not any(m.message.startswith(f"bpc check {path}: incomplete") for m in client.log_messages)


async def test_an_error_in_an_imported_file_is_shown_at_its_import(client: LanguageClient, tmp_path: Path) -> None:
    lib = tmp_path / "lib.bp"
    lib.write_text("event Tap(temp: real 0..100)\nscenario NoCold { block Tap as t if t.tempp <= 50 }\n")
    main = tmp_path / "main.bp"
    main.write_text('event Other\nimport "lib.bp"\nscenario Ask { request Tap }\n')
    uri = open_doc(client, main)
    got = await diagnostics(client, uri, lambda ds: bool(ds))
    assert len(got) == 1 and got[0].range.start == T.Position(1, 7)       # at `"lib.bp"`
    assert got[0].message.startswith(f"{lib}:2:")
    assert any(path_of(r.location.uri) == str(lib) and r.location.range.start.line == 1
               for r in got[0].related_information or [])
    close_doc(client, uri)


async def test_definition_on_an_import_path_opens_the_file(client: LanguageClient, tmp_path: Path) -> None:
    (tmp_path / "lib.bp").write_text("event Tap\n")
    main = tmp_path / "main.bp"
    text = 'import "lib.bp"\nscenario Ask { request Tap }\n'
    main.write_text(text)
    uri = open_doc(client, main)
    got = await client.text_document_definition_async(T.DefinitionParams(
        T.TextDocumentIdentifier(uri), position(text, "lib.bp")))
    assert isinstance(got, T.Location) and path_of(got.uri) == str(tmp_path / "lib.bp")
    nothing = await client.text_document_definition_async(T.DefinitionParams(
        T.TextDocumentIdentifier(uri), position(text, "scenario")))
    assert nothing is None
    close_doc(client, uri)


async def test_rename_across_an_import_and_its_refusals(client: LanguageClient, tmp_path: Path) -> None:
    lib = tmp_path / "lib.bp"
    lib.write_text("event Tap(temp: real 0..100)\nscenario NoCold { block Tap as t if t.temp <= 50 }\n")
    main = tmp_path / "main.bp"
    text = 'import "lib.bp"\nscenario Ask { var  n: int 0..2 = 0\n  request Tap(temp=1)\n  n = n + 1 }\n'
    main.write_text(text)
    uri = open_doc(client, main)
    doc = T.TextDocumentIdentifier(uri)
    prep = await client.text_document_prepare_rename_async(T.PrepareRenameParams(doc, position(text, "Tap(")))
    assert prep == T.Range(position(text, "Tap("), position(text, "Tap(", offset=3))
    edit = await client.text_document_rename_async(T.RenameParams(doc, position(text, "Tap("), "Touch"))
    assert edit is not None and edit.changes is not None
    got = {Path(path_of(u)).name: sorted((e.range.start.line, e.range.start.character) for e in es)
           for u, es in edit.changes.items()}
    assert got == {"lib.bp": [(0, 6), (1, 24)], "main.bp": [(2, 10)]}
    assert all(e.new_text == "Touch" for es in edit.changes.values() for e in es)
    local = await client.text_document_rename_async(T.RenameParams(doc, position(text, "n = n", offset=4), "count"))
    assert local is not None and local.changes is not None
    assert sorted((e.range.start.line, e.range.start.character) for e in local.changes[uri]) == [
        (1, 20), (3, 2), (3, 6)]
    for new, words in (("NoCold", "already the name of scenario"), ("request", "keyword"), ("2x", "not a name")):
        with pytest.raises(Exception, match=words):
            await client.text_document_rename_async(T.RenameParams(doc, position(text, "Tap("), new))
    close_doc(client, uri)


async def test_check_on_save_marks_a_dead_rule(client: LanguageClient) -> None:
    path = ROOT / "tests" / "golden" / "check" / "dead_rule.bp"
    uri = open_doc(client, path)
    save(client, uri)
    got = await diagnostics(client, uri, lambda ds: any(d.code == "dead-rule" for d in ds))
    dead = next(d for d in got if d.code == "dead-rule")
    assert dead.message.startswith("rule `BothSidesNear` can never fire")
    assert list(dead.tags or []) == [T.DiagnosticTag.Unnecessary] and dead.range.start.line + 1 == 19
    close_doc(client, uri)


async def test_changed_settings_apply_to_open_documents(client: LanguageClient, tmp_path: Path) -> None:
    path = copy(tmp_path, "turtlebot/conflict.bp")
    text = path.read_text()
    uri = open_doc(client, path)
    at = T.HoverParams(T.TextDocumentIdentifier(uri), position(text, "<= FRONT", offset=4))
    base = {"debounce": 0.05, "checkTimeout": CHECK_TIMEOUT}
    try:
        client.workspace_did_change_configuration(T.DidChangeConfigurationParams(
            {"bpc": {**base, "set": {"FRONT": 0.4}}}))
        front = await client.text_document_hover_async(at)
        assert front is not None and "`FRONT` = `0.4` (set by the editor's settings" in front.contents.value  # type: ignore[union-attr]
        client.workspace_did_change_configuration(T.DidChangeConfigurationParams({"bpc": {**base, "set": {"FRONT": "x"}}}))
        got = await diagnostics(client, uri, lambda ds: any(d.code == "settings" for d in ds))
        assert "set FRONT" in next(d for d in got if d.code == "settings").message
    finally:
        client.workspace_did_change_configuration(T.DidChangeConfigurationParams({"bpc": base}))
    front = await client.text_document_hover_async(at)
    assert front is not None and "`FRONT` = `0.22`" in front.contents.value  # type: ignore[union-attr]
    close_doc(client, uri)
