"""Issue 15: the outputs of `bpc check`, `bpc fmt`, `bpc graph` and the experiments under faults.

A full disk, a file-size limit or a read-only folder never loses a file (the old one stays byte for
byte, no temp file is left) and is exit 2 with the path and the OS's reason; `bpc check --json` prints
exactly one JSON document for every exit; `--sarif` never leaves a previous run's file; program text
never reaches a terminal with its control characters.
"""

from __future__ import annotations

import errno
import json
import os
import resource
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bpc.cli import main
from bpc.compiler import safeio
from bpc.compiler.diagnostics import check_envelope
from bpc.compiler.safeio import OutputError, atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
HOT_COLD = str(ROOT / "rules" / "examples" / "hot_cold.bp")
BPC = [sys.executable, "-m", "bpc"]
KEYS = {"version", "file", "complete", "result", "verdict", "exit_code", "stop_reason", "possibly_spurious",
        "stats", "violations", "warnings", "imprecision", "diagnostics"}
NASTY = "pwn \x1b]0;owned\x07\x1b[2J \u202e tail"
NASTY_BP = ('event A\nevent B\nscenario S {\n  wait A\n  assert false, "' + NASTY + '"\n}\n'
            "scenario G { loop { request A } }\n")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "BPC_DEBUG"}


def _messy(n: int) -> str:
    """A long program that `bpc fmt` rewrites (bad spacing in every scenario)."""
    return "event  A\nevent B\n" + "".join(f"scenario   S{i}{{request A  \n wait B}}\n" for i in range(n))


def _temps(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


class _FullDisk:
    """A file that takes `room` bytes and then fails like a full disk (ENOSPC)."""

    def __init__(self, fh: Any, room: int) -> None:
        self._fh, self._room = fh, room

    def write(self, data: bytes) -> int:
        if len(data) > self._room:
            self._fh.write(data[:self._room])
            self._room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return int(self._fh.write(data))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)


def _full_disk(monkeypatch: pytest.MonkeyPatch, room: int = 100) -> None:
    real = open

    def fake(path: Any, mode: str = "r", *a: Any, **kw: Any) -> Any:
        fh = real(path, mode, *a, **kw)
        return _FullDisk(fh, room) if "w" in mode else fh

    monkeypatch.setattr(safeio, "open", fake, raising=False)


def _json(capsys: pytest.CaptureFixture[str]) -> tuple[dict[str, Any], str]:
    out = capsys.readouterr()
    doc = json.loads(out.out)     # the whole of stdout is one document (json.loads refuses a second)
    return doc, out.err


def _assert_total(doc: dict[str, Any], code: int) -> None:
    assert KEYS <= set(doc), KEYS - set(doc)
    assert doc["exit_code"] == code
    assert not (doc["result"] in ("error", "internal-error") and code == 0)
    if code == 2:
        assert doc["result"] == "error" and doc["diagnostics"]
        for d in doc["diagnostics"]:
            assert d["message"] and (d["help"] or d["span"]["line"] > 0), d   # at a source line, or a help


# ------------------------------------------------------------------ 1. bpc fmt --write is atomic

def test_fmt_write_under_a_file_size_limit_keeps_the_source(tmp_path: Path) -> None:
    """A real RLIMIT_FSIZE in the child: the write fails with EFBIG (bpc ignores SIGXFSZ, so it is an
    error and not a kill), the source is byte-identical, no temp file is left, exit 2."""
    src = tmp_path / "big.bp"
    src.write_text(_messy(300))
    before = src.read_bytes()
    assert len(before) > 8192

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    res = subprocess.run([*BPC, "fmt", "--write", str(src)], capture_output=True, text=True, env=_env(),
                         preexec_fn=limit, timeout=60)
    assert res.returncode == 2, res.stderr
    assert src.read_bytes() == before
    assert _temps(tmp_path) == []
    assert f"bpc: error: cannot write {src}: File too large (EFBIG)" in res.stderr
    assert "help:" in res.stderr and "Traceback" not in res.stderr


def test_fmt_write_on_a_full_disk_keeps_the_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "a.bp"
    src.write_text(_messy(40))
    before = src.read_bytes()
    _full_disk(monkeypatch)
    assert main(["fmt", "--write", str(src)]) == 2
    err = capsys.readouterr().err
    assert src.read_bytes() == before and _temps(tmp_path) == []
    assert f"bpc: error: cannot write {src}: No space left on device (ENOSPC)" in err
    assert "  help: nothing was replaced" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
def test_fmt_write_in_a_read_only_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    src = folder / "a.bp"
    src.write_text(_messy(5))
    before = src.read_bytes()
    folder.chmod(0o555)
    try:
        assert main(["fmt", "--write", str(src)]) == 2
    finally:
        folder.chmod(0o755)
    assert src.read_bytes() == before and _temps(folder) == []
    assert "Permission denied" in capsys.readouterr().err


def test_fmt_write_keeps_permissions_and_writes_through_a_symlink(tmp_path: Path) -> None:
    src = tmp_path / "real.bp"
    src.write_text(_messy(3))
    src.chmod(0o640)
    link = tmp_path / "link.bp"
    link.symlink_to(src.name)
    assert main(["fmt", "--write", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == src.name     # still a link, to the same file
    assert src.read_text().startswith("event A\nevent B\nscenario S0 {\n  request A\n")
    assert src.stat().st_mode & 0o777 == 0o640
    assert _temps(tmp_path) == []
    assert main(["fmt", "--check", str(link)]) == 0


# ------------------------------------------------------------------ 2. every replaced output is atomic

@pytest.mark.parametrize("where", ["missing-folder", "directory"])
def test_unwritable_sarif_is_exit_2_before_the_work(where: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "nope" / "out.sarif" if where == "missing-folder" else tmp_path
    assert main(["check", HOT_COLD, "-q", "--sarif", str(target)]) == 2
    out = capsys.readouterr()
    assert out.out == ""                                  # no report was printed first
    assert "bpc: error:" in out.err and str(target) in out.err and "help:" in out.err
    assert main(["check", HOT_COLD, "-q", "--json", "--sarif", str(target)]) == 2
    doc, _ = _json(capsys)
    _assert_total(doc, 2)
    assert doc["violations"] == [] and str(target) in doc["diagnostics"][0]["message"]


@pytest.mark.parametrize("flag", ["--sarif", "--html"])
def test_a_device_or_pipe_is_never_replaced_by_a_report(flag: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """`--sarif /dev/full` replaced the device by a regular file (as root): now refused before the work,
    and the shared atomic writer refuses such a target too."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert main(["check", HOT_COLD, "-q", flag, str(fifo)]) == 2
    err = capsys.readouterr().err
    assert "not a regular file" in err and "help:" in err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    with pytest.raises(OutputError, match="not a regular file"):
        atomic_write_text(fifo, "x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and _temps(tmp_path) == []


def test_a_late_sarif_failure_is_exit_2_with_one_document(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    sarif = tmp_path / "out.sarif"
    sarif.write_text("previous\n")
    _full_disk(monkeypatch, room=10)
    assert main(["check", HOT_COLD, "-q", "--json", "--sarif", str(sarif)]) == 2
    doc, err = _json(capsys)
    _assert_total(doc, 2)
    assert doc["diagnostics"][0]["code"] == "output" and "ENOSPC" in doc["diagnostics"][0]["message"]
    assert sarif.read_text() == "previous\n" and _temps(tmp_path) == []
    assert "cannot write" in err


def test_dot_and_graph_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["check", HOT_COLD, "-q", "--dot", str(blocker)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert main(["graph", HOT_COLD, "--out", str(blocker)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    out = tmp_path / "g"
    assert main(["graph", HOT_COLD, "--out", str(out)]) == 0
    dots = sorted(out.glob("*.dot"))
    assert dots and all(p.read_text().startswith("digraph") for p in dots)
    before = {p: p.read_bytes() for p in out.iterdir()}
    _full_disk(monkeypatch, room=10)
    assert main(["graph", HOT_COLD, "--out", str(out)]) == 2
    assert {p: p.read_bytes() for p in out.iterdir()} == before       # nothing half-written, no temp
    assert "No space left on device" in capsys.readouterr().err


def test_experiment_outputs_are_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.casestudies.turtlebot.experiment import Row, write_csv

    rows = [Row("agent-00", 0.5, "off", 10, 5, 2, 3, 120.0, {"R": 1}, 1.0)]
    path = tmp_path / "results.csv"
    write_csv(path, rows)
    before = path.read_bytes()
    _full_disk(monkeypatch, room=10)
    with pytest.raises(safeio.OutputError) as exc:
        write_csv(path, rows * 50)
    assert "ENOSPC" in exc.value.reason and path.read_bytes() == before and _temps(tmp_path) == []
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for cmd in ("experiment", "train"):          # refused before minutes of work, not after them
        assert main([cmd, "turtlebot", "--out", str(blocker / "sub")]) == 2
        assert "cannot write" in capsys.readouterr().err


# ------------------------------------------------------------------ 3. --json is total for bpc check

def _bad(tmp_path: Path) -> str:
    p = tmp_path / "bad.bp"
    p.write_text("event A\nscenario S {\n  request B\n}\nscenario {\n")
    return str(p)


CASES: list[tuple[str, list[str], int, str]] = [
    ("max-states-0", [HOT_COLD, "--json", "--max-states", "0"], 2, "error"),
    ("timeout-negative", [HOT_COLD, "--json", "--timeout", "-1"], 2, "error"),
    ("set-no-value", [HOT_COLD, "--json", "--set", "NOPE"], 2, "error"),
    ("set-unknown", [HOT_COLD, "--json", "--set", "NOPE=1"], 2, "error"),
    ("unknown-option", [HOT_COLD, "--json", "--bogus"], 2, "error"),
    ("json-first", ["--json", HOT_COLD, "--bogus"], 2, "error"),
    ("json-prefix", [HOT_COLD, "--js", "--max-states"], 2, "error"),
    ("no-file", ["--json"], 2, "error"),
    ("missing-file", ["--json", "/no/such/file.bp"], 2, "error"),
    ("directory", ["--json", str(ROOT / "rules")], 2, "error"),
    ("syntax-error", ["--json", "BAD"], 2, "error"),
    ("front-end-only", ["--json", "--front-end-only", HOT_COLD], 0, "ok"),
    ("violation", ["--json", HOT_COLD], 1, "violation"),
    ("incomplete", ["--json", HOT_COLD, "--max-states", "2"], 3, "incomplete"),
    ("ok", ["--json", str(ROOT / "rules" / "examples" / "counters.bp")], 0, "ok"),
]


@pytest.mark.parametrize("name,argv,code,result", CASES, ids=[c[0] for c in CASES])
def test_json_is_one_document_for_every_exit(name: str, argv: list[str], code: int, result: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    argv = [_bad(tmp_path) if a == "BAD" else a for a in argv]
    got = main(["check", "-q", *argv])
    doc, _ = _json(capsys)
    assert (got, doc["result"]) == (code, result)
    _assert_total(doc, got)
    if name == "syntax-error":
        assert doc["diagnostics"][0]["span"]["line"] > 0
    if name in ("max-states-0", "unknown-option", "json-first"):
        assert doc["file"] == HOT_COLD and doc["diagnostics"][0]["code"] == "usage"


def test_usage_error_envelope_shape(capsys: pytest.CaptureFixture[str]) -> None:
    """The exact document of a usage error (the golden shape of the error envelope)."""
    assert main(["check", HOT_COLD, "--json", "--max-states", "0"]) == 2
    doc, _ = _json(capsys)
    assert doc == {
        "version": 1, "file": HOT_COLD, "complete": False, "result": "error", "verdict": "error", "exit_code": 2,
        "stop_reason": None, "possibly_spurious": False, "stats": {}, "violations": [], "warnings": [],
        "imprecision": [],
        "diagnostics": [{"code": "usage", "severity": "error", "message": "--max-states must be at least 1, got 0",
                         "span": {"file": "<command line>", "line": 0, "column": 0, "end_line": 0, "end_column": 0},
                         "label": "", "labels": [], "notes": [], "help": ["run `bpc check --help` for the options"]}],
        "error": "--max-states must be at least 1, got 0"}


def test_an_unknown_option_in_a_real_process_prints_json() -> None:
    res = subprocess.run([*BPC, "check", "--bogus", HOT_COLD, "--json"], capture_output=True, text=True,
                         env=_env(), timeout=60)
    doc = json.loads(res.stdout)
    assert res.returncode == 2
    _assert_total(doc, 2)
    assert "unrecognized arguments: --bogus" in doc["diagnostics"][0]["message"]


def test_internal_error_is_one_document(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import bpc.verify.report as report

    def broken(*a: object, **kw: object) -> object:
        raise RuntimeError("boom")

    monkeypatch.setattr(report, "abstract", broken)
    assert main(["check", HOT_COLD, "-q", "--json"]) == 70
    doc, err = _json(capsys)
    _assert_total(doc, 70)
    assert doc["result"] == "internal-error" and doc["error"] == "RuntimeError: boom"
    assert doc["diagnostics"][0]["code"] == "internal-error" and doc["diagnostics"][0]["help"]
    assert "internal error" in err


def test_the_envelope_refuses_error_with_exit_0() -> None:
    with pytest.raises(ValueError):
        check_envelope("x.bp", "error", 0)
    with pytest.raises(ValueError):
        check_envelope("x.bp", "ok", 2)


# ------------------------------------------------------------------ 4. --sarif on errors

def _sarif(path: Path) -> dict[str, Any]:
    run: dict[str, Any] = json.loads(path.read_text())["runs"][0]
    return run


def test_sarif_of_a_program_with_errors_holds_the_diagnostics(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    sarif = tmp_path / "out.sarif"
    assert main(["check", HOT_COLD, "-q", "--sarif", str(sarif)]) == 1
    assert _sarif(sarif)["results"][0]["ruleId"] == "deadlock"
    bad = _bad(tmp_path)
    assert main(["check", bad, "-q", "--sarif", str(sarif)]) == 2
    run = _sarif(sarif)
    assert run["invocations"] == [{"executionSuccessful": True, "exitCode": 2}]
    assert run["results"] and all(r["level"] == "error" for r in run["results"])
    loc = run["results"][0]["locations"][0]["physicalLocation"]
    assert loc["artifactLocation"]["uri"] == bad and loc["region"]["startLine"] >= 1
    assert "hot_cold" not in sarif.read_text()
    capsys.readouterr()


@pytest.mark.parametrize("argv", [["--max-states", "0"], ["--bogus"], ["--timeout"]], ids=str)
def test_a_failed_run_replaces_a_stale_sarif(argv: list[str], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    sarif = tmp_path / "out.sarif"
    assert main(["check", HOT_COLD, "-q", "--sarif", str(sarif)]) == 1
    assert main(["check", HOT_COLD, "-q", "--sarif", str(sarif), *argv]) == 2
    run = _sarif(sarif)
    assert run["results"] == []
    inv = run["invocations"][0]
    assert inv["executionSuccessful"] is False and inv["exitCode"] == 2
    assert inv["toolExecutionNotifications"][0]["message"]["text"]
    capsys.readouterr()


def test_internal_error_replaces_a_stale_sarif(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    import bpc.verify.report as report

    sarif = tmp_path / "out.sarif"
    assert main(["check", HOT_COLD, "-q", "--sarif", str(sarif)]) == 1
    monkeypatch.setattr(report, "explore", lambda *a, **k: 1 / 0)
    assert main(["check", HOT_COLD, "-q", "--sarif", str(sarif)]) == 70
    inv = _sarif(sarif)["invocations"][0]
    assert inv["executionSuccessful"] is False and inv["exitCode"] == 70
    assert "ZeroDivisionError" in inv["toolExecutionNotifications"][0]["message"]["text"]
    capsys.readouterr()


def test_sarif_is_never_written_over_a_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    keep = tmp_path / "keep.bp"
    keep.write_text("event A\n")
    assert main(["check", "--sarif", str(keep)]) == 2           # FILE.bp missing: --sarif took the source
    assert main(["check", HOT_COLD, "--sarif", str(keep)]) == 2
    assert main(["check", str(keep), "--sarif", str(keep)]) == 2
    assert keep.read_text() == "event A\n"
    assert "not written over" in capsys.readouterr().err


# ------------------------------------------------------------------ 5. clean terminals

def test_control_characters_never_reach_the_terminal(tmp_path: Path) -> None:
    src = tmp_path / "ctl.bp"
    src.write_text(NASTY_BP, encoding="utf-8")
    res = subprocess.run([*BPC, "check", str(src), "-q"], capture_output=True, text=True, env=_env(), timeout=60)
    assert res.returncode == 1
    for stream in (res.stdout, res.stderr):
        assert not any(c in stream for c in "\x1b\x07\u202e"), repr(stream)
    assert "pwn \\x1b]0;owned\\x07\\x1b[2J \\u202e tail" in res.stdout
    raw = subprocess.run([*BPC, "check", str(src), "-q", "--json"], capture_output=True, env=_env(),
                         timeout=60).stdout
    assert all(b < 0x80 for b in raw), "JSON is ASCII: control characters escaped"
    doc = json.loads(raw)
    assert NASTY in doc["violations"][0]["message"]                  # the raw text, JSON-escaped
    assert "\\u001b]0;owned\\u0007" in raw.decode()


def test_diagnostics_and_fmt_messages_are_clean(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.compiler.diagnostics import Label, Sources, Span, error, render

    sp = Span("f\x1b.bp", 1, 1, 1, 2)
    d = error("x", "bad \x1b[2J", sp, label="here \x07", labels=[Label(sp, "lab \u202e")], notes=["n \x1b"],
              help="h \x9b")
    text = render(d, Sources({"f\x1b.bp": "event A\n"}))
    assert not any(c in text for c in "\x1b\x07\u202e\x9b"), repr(text)
    assert "bad \\x1b[2J" in text and "lab \\u202e" in text
    weird = tmp_path / "w\x1b]0;x\x07.bp"
    weird.write_text("event  A\n")
    assert main(["fmt", "--check", str(weird)]) == 1
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\\x1b]0;x\\x07" in err


@pytest.mark.parametrize("raw,expected", [
    (["check", "--timeout", "-1", "--bogus", "f.bp"], ("f.bp", None)),
    (["check", "--set", "X=1", "--sa", "o.sarif", "f.bp", "--x"], ("f.bp", "o.sarif")),
    (["check", "--sarif=o.sarif", "--json"], (None, "o.sarif")),
    (["check", "--sarif", "--json", "f.bp"], ("f.bp", None)),       # --sarif lacks its value: nothing written
])
def test_the_command_line_scan_after_an_argparse_error(raw: list[str], expected: tuple[str | None, ...]) -> None:
    from bpc.cli import _scan_check, build_parser

    assert _scan_check(build_parser(), raw) == expected
