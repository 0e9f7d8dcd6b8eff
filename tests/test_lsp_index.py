"""The language server's pieces without an editor: the symbol index (names resolved as the checker
resolves them), completion in context, the settings (`bpc.toml` over the client's), the check on
save's answer read as diagnostics, and `bpc lsp` without pygls (exit 2).  End to end over stdio:
tests/test_lsp.py."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bpc.lsp.analysis import analyze
from bpc.lsp.complete import complete, keywords
from bpc.lsp.index import Index
from bpc.lsp.savecheck import interpret
from bpc.lsp.settings import Settings, SettingsError, for_document, from_client

ROOT = Path(__file__).resolve().parent.parent

TWO_ENUMS = """\
const N = 2
enum Side { Left, Right }
enum Action { Left, Right, Stop }
event Take(phil: int 0..N-1, side: Side)
output event Act(a: Action)
set Takes = Take(0, Left), Take(phil=1)
scenario Phil(i: 0..N-1) {
  var c: int 0..3 = 0
  loop {
    e = wait Takes
    request Act(Left) as x if x.a == Right
    request Take(i, Side.Left)
  }
}
"""


def index_of(text: str, tmp_path: Path, name: str = "p.bp") -> tuple[str, Index]:
    path = tmp_path / name
    path.write_text(text)
    a = analyze(text, str(path), Settings())
    assert a.index is not None
    return str(path), a.index


def keys_at_line(ix: Index, line: int) -> list[tuple[int, tuple[str, ...]]]:
    return [(o.span.column, o.key) for o in ix.occurrences if o.span.line == line and not o.is_decl]


def test_enum_members_resolve_by_the_fields_type(tmp_path: Path) -> None:
    _, ix = index_of(TWO_ENUMS, tmp_path)
    assert keys_at_line(ix, 6) == [(13, ("event", "Take")), (21, ("member", "Side", "Left")),
                                   (28, ("event", "Take")), (33, ("field", "Take", "phil"))]
    assert keys_at_line(ix, 11) == [(13, ("event", "Act")), (17, ("member", "Action", "Left")),
                                    (33, ("field", "Act", "a")), (38, ("member", "Action", "Right"))]
    assert keys_at_line(ix, 12) == [(13, ("event", "Take")), (18, ("local", "Phil", "i")),
                                    (21, ("enum", "Side")), (26, ("member", "Side", "Left"))]


def test_binders_sets_and_references(tmp_path: Path) -> None:
    file, ix = index_of(TWO_ENUMS, tmp_path)
    assert [(b.name, b.event) for b in ix.binders[("scenario", "Phil")]] == [("e", "Take"), ("x", "Act")]
    assert [(s.line, s.column) for s in ix.references(("event", "Take"))] == [(4, 7), (6, 13), (6, 28), (12, 13)]
    assert [(s.line, s.column) for s in ix.references(("const", "N"), include_declaration=False)] == [(4, 25), (7, 21)]
    occ = ix.at(file, 10, 16)
    assert occ is not None and occ.key == ("set", "Takes")
    assert ix.symbols[("local", "Phil", "c")].type == "int 0..3"


def test_state_targets_and_dnn_events(tmp_path: Path) -> None:
    text = (ROOT / "rules" / "turtlebot" / "conflict.bp").read_text() + (
        "scenario Go {\n  state idle {\n    on Observe as o if o.distance > FRONT -> busy\n  }\n"
        "  state busy {\n    request Act(Forward)\n    on Act -> idle\n  }\n}\n")
    _, ix = index_of(text, tmp_path)
    assert [s.line for s in ix.references(("state", "Go", "idle"))] == [24, 29]
    assert [s.line for s in ix.references(("event", "Observe"))] == [7, 10, 15, 20, 25]
    assert ix.references(("field", "Observe", "distance"), include_declaration=False)[0].line == 25


COMPLETE = (ROOT / "rules" / "turtlebot" / "conflict.bp").read_text()


@pytest.mark.parametrize(("line", "prefix", "want"), [
    (16, "  block Act(", ["action", "score", "Forward", "Left", "Right", "_"]),
    (16, "  block Act(score=0.5, ", ["action", "Forward", "Left", "Right", "_"]),
    (16, "  block Act(action=", ["Forward", "Left", "Right"]),
    (16, "  block Act(Action.", ["Forward", "Left", "Right"]),
    (15, "  when Observe as o if o.", ["lidar", "heading", "distance"]),
    (15, "  when Observe as o if Observe.", ["lidar", "heading", "distance"]),
    (16, "  block Act(Left), ", ["Observe", "Act", "any"]),
    (10, "dnn Policy: ", ["Observe", "Act"]),
    (8, "output event Act(action: ", ["bool", "int", "real", "Action"]),
])
def test_completion_contexts(tmp_path: Path, line: int, prefix: str, want: list[str]) -> None:
    file, ix = index_of(COMPLETE, tmp_path)
    assert [i.label for i in complete(ix, prefix, file, line, len(prefix) + 1)] == want


def test_completion_elsewhere_offers_names_functions_and_keywords(tmp_path: Path) -> None:
    file, ix = index_of(COMPLETE, tmp_path)
    got = [i.label for i in complete(ix, "  when Observe as o if ", file, 15, 24)]
    assert {"o", "FRONT", "SIDE", "Forward", "min", "clip"} <= set(got)
    assert set(keywords()) <= set(got) and {"request", "block", "scenario"} <= set(keywords())


def test_bpc_toml_wins_over_the_client_key_by_key(tmp_path: Path) -> None:
    (tmp_path / "bpc.toml").write_text("[set]\nFRONT = 0.3\n[lsp]\ncheck_timeout = 2\n")
    (tmp_path / "sub").mkdir()
    client = from_client({"bpc": {"set": {"FRONT": 0.1, "SIDE": "0.5"}, "checkTimeout": 9, "debounce": 0.2}})
    s = for_document(tmp_path / "sub" / "x.bp", client)
    assert {k: str(v) for k, v in s.sets.items()} == {"FRONT": "3/10", "SIDE": "1/2"}
    assert (s.check_timeout, s.debounce) == (2.0, 0.2)
    assert s.origin["FRONT"] == str(tmp_path / "bpc.toml") and s.origin["SIDE"] == "the editor's settings"
    assert s.set_args() == ["--set", "FRONT=0.3", "--set", "SIDE=0.5"]
    assert from_client({"set": ["FRONT=true"]}).sets == {"FRONT": True}


@pytest.mark.parametrize(("toml", "words"), [
    ("[set]\nFRONT = [1]\n", "is not a number"),
    ("[set]\nFRONT = \"near\"\n", "`near` is not a number"),
    ("[lsp]\ncheck_timeout = -1\n", "check_timeout must be a number of seconds"),
    ("[lsp]\ncheck_on_save = 1\n", "check_on_save must be true or false"),
    ("[lsp]\ntimeout = 1\n", "unknown setting `lsp.timeout`"),
    ("[set\n", ":1:5: "),
])
def test_bad_settings_are_errors_with_help(tmp_path: Path, toml: str, words: str) -> None:
    (tmp_path / "bpc.toml").write_text(toml)
    with pytest.raises(SettingsError) as exc:
        for_document(tmp_path / "x.bp", Settings())
    assert words in exc.value.diagnostic.message and exc.value.diagnostic.help


def test_analysis_applies_the_overrides_and_reports_their_errors(tmp_path: Path) -> None:
    text = (ROOT / "rules" / "turtlebot" / "conflict.bp").read_text()
    (tmp_path / "bpc.toml").write_text("[set]\nFRONT = 0.3\n")
    a = analyze(text, str(tmp_path / "c.bp"), Settings())
    assert a.checked is not None and str(a.checked.consts["FRONT"]) == "3/10" and a.diagnostics == ()
    (tmp_path / "bpc.toml").write_text("[set]\nFRONTT = 0.3\n")
    a = analyze(text, str(tmp_path / "c.bp"), Settings())
    assert [d.code for d in a.diagnostics] == ["unknown-const"] and a.index is not None


def test_a_check_that_printed_no_json_is_an_information_diagnostic() -> None:
    got = interpret("/x.bp", 70, "", "Traceback ...\nKeyError: 'x'\n", None)
    assert got.result == "failed" and got.diagnostics[0].severity == "note"
    assert "exit 70" in got.diagnostics[0].message and "KeyError" in got.diagnostics[0].message
    errors = interpret("/x.bp", 2, json.dumps({"result": "error", "diagnostics": [{"code": "x"}]}), "", None)
    assert errors.diagnostics == ()        # the front end's errors: already shown while typing


def test_without_pygls_bpc_lsp_is_exit_2_with_help() -> None:
    child = ("import sys; sys.modules['pygls'] = None\n"
             "from bpc.cli import main\nsys.argv = ['bpc', 'lsp']\nsys.exit(main())\n")
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "needs pygls" in proc.stderr and "help: install bpc[lsp]" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_columns_are_converted_to_the_clients_units() -> None:
    pytest.importorskip("pygls")
    from pygls.workspace.position_codec import PositionCodec

    from bpc.compiler.diagnostics import Span
    from bpc.lsp.convert import from_position, lines_from, to_range

    text = 'scenario S { assert true, "\U0001f642 é" request X }\n'
    codec = PositionCodec()           # UTF-16, the protocol's default
    col = text.index("request") + 1   # 1-based, in code points, as spans count
    rng = to_range(Span("f", 1, col, 1, col + 7), codec, lines_from({"f": text}))
    assert (rng.start.character, rng.end.character) == (col, col + 7)     # the emoji is 2 UTF-16 units
    assert from_position(rng.start, codec, text.split("\n")) == (1, col)


def _children() -> set[int]:
    """This process's child processes (Linux /proc)."""
    out = set()
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                stat = Path(f"/proc/{name}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == os.getpid():
                out.add(int(name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_cancelled_check_kills_its_process_and_a_stuck_one_is_killed_at_the_hard_limit(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from bpc.lsp import savecheck

    file = str(ROOT / "rules" / "examples" / "philosophers.bp")

    async def cancelled() -> set[int]:
        task = asyncio.ensure_future(savecheck.run(file, ["--set", "N=14"], 60, None))
        while not _children():
            await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return _children()

    before = _children()
    assert asyncio.run(cancelled()) <= before
    monkeypatch.setattr(savecheck, "GRACE", 0.0)   # the hard limit = the bound: start-up alone passes it
    got = asyncio.run(savecheck.run(file, ["--set", "N=14"], 0.3, None))
    assert got.result == "killed" and "stopped after 0.3 s" in got.diagnostics[0].message
    assert _children() <= before


def test_bpc_help_and_lsp_help_load_no_pygls() -> None:
    for argv in (["--version"], ["lsp", "--help"]):
        child = ("import sys\nfrom bpc.cli import main\n"
                 f"sys.argv = ['bpc', *{argv!r}]\ntry:\n    main()\nexcept SystemExit:\n    pass\n"
                 "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pygls', 'lsprotocol', 'cattrs')))\n")
        proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip().splitlines()[-1] == "[]", argv


def test_a_do_assignment_names_its_local(tmp_path: Path) -> None:
    text = ("event Tick\nscenario Count {\n  var n: int 0..3 = 0\n  state counting {\n    request Tick\n"
            "    on Tick if n < 2 do n = n + 1 -> counting\n  }\n}\n")
    _, ix = index_of(text, tmp_path)
    assert [(s.line, s.column) for s in ix.references(("local", "Count", "n"))] == [(3, 7), (6, 16), (6, 25), (6, 29)]
