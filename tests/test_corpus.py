"""The corpus: programs ported from BPjs's and BPpy's examples and tests, checked against the peers' answers.

Each tests/corpus/NAME.bp starts with comment lines saying where it comes from, what the peer answers
and how that answer was obtained (a BPjs/BPpy test assertion, or a BPpy run:
tests/corpus/bppy_answers.py), and one machine-readable line::

    # expect: exit=1 states=19 transitions=21 kinds=deadlock trace=COLD,COLD,COLD,HOT

Keys (all optional but ``exit``): ``args`` (extra `bpc check` options, comma separated), ``exit``,
``states``, ``transitions``, ``terminal``, ``deadlock_states`` (the `stats` fields), ``kinds`` (the
violation kinds reported, exactly that set; ``kind*N``: exactly N violations of that kind, meaningful
with ``args=--all``; empty: no violation), and for the first reported violation of the first kind
listed: ``trace`` (its events, ``A*3`` repeats), ``tracelen``, ``cycle`` (a hot cycle's events),
``message`` (a substring of its message) and ``scenario``.

Counting conventions (the same as BPjs's scanned states/edges and BPpy's visited nodes): every reachable
product state once, the initial one included; one transition per state and selectable event.
BPjs/BPpy peculiarities each program had to be adapted for are in its header.

A line ``# xfail: REASON`` marks a program whose answer needs a feature of issue 13 that is built on
another branch (or a bug): its test is a strict xfail, so it turns red when the feature lands and
the line must go.  Each program runs in a forked child with a time and address-space limit, so a
program that hangs or blows up fails its own test only.
"""

from __future__ import annotations

import contextlib
import io
import json
import multiprocessing
import resource
import shlex
import time
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import pytest

from bpc.cli import main  # imported here, so that each forked child starts warm
from bpc.verify import report as _report  # noqa: F401  (`bpc check` imports it lazily: warm it here too)

HERE = Path(__file__).resolve().parent
CORPUS = sorted((HERE / "corpus").glob("*.bp"))
TIMEOUT_S = 60           # wall clock per program (the slowest passing one takes about a second)
XFAIL_TIMEOUT_S = 10     # programs marked xfail fail fast: several of them loop in lowering today
MEMORY_BYTES = 3 << 30   # address space of the child


def parse_header(path: Path) -> tuple[dict[str, str], str | None]:
    """The ``# expect:`` fields and the ``# xfail:`` reason of a corpus program."""
    expect: dict[str, str] | None = None
    xfail = None
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        body = line[1:].strip()
        if body.startswith("expect:"):
            expect = {}
            for item in shlex.split(body[len("expect:"):]):
                key, _, value = item.partition("=")
                expect[key] = value
        elif body.startswith("xfail:"):
            xfail = body[len("xfail:"):].strip()
    assert expect is not None and "exit" in expect, f"{path.name}: no `# expect: exit=...` line in the header"
    return expect, xfail


def _child(conn: Connection, argv: list[str]) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except BaseException:  # noqa: BLE001 (reported to the parent, which fails the test)
        code, err = -1, io.StringIO(err.getvalue() + traceback.format_exc())
    conn.send((code, out.getvalue(), err.getvalue()))
    conn.close()


class Check:
    """`bpc check --json` running in a forked child, started now, collected with ``result``."""

    def __init__(self, path: Path, args: list[str]) -> None:
        ctx = multiprocessing.get_context("fork")
        self.conn, child = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_child, args=(child, ["check", str(path), "--json", "-q", *args]))
        self.proc.start()
        self.started = time.monotonic()
        child.close()

    def result(self, timeout: float) -> tuple[int, str, str]:
        """(exit code, stdout, stderr); exit -2 when it ran ``timeout`` s from its start, -3 when it died."""
        try:
            if not self.conn.poll(max(0.0, self.started + timeout - time.monotonic())):
                return -2, "", f"timed out after {timeout} s"
            code, out, err = self.conn.recv()
            return code, out, err
        except EOFError:
            return -3, "", f"the child died (exit {self.proc.exitcode}; memory limit {MEMORY_BYTES >> 20} MiB?)"
        finally:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join()
            self.conn.close()


def _args(expect: dict[str, str]) -> list[str]:
    return [a for a in expect.get("args", "").split(",") if a] + ["--timeout", str(TIMEOUT_S // 2)]


def _expand(items: str) -> list[str]:
    out: list[str] = []
    for item in filter(None, items.split(",")):
        name, _, times = item.partition("*")
        out += [name] * (int(times) if times else 1)
    return out


def compare(expect: dict[str, str], code: int, report: dict[str, Any]) -> list[str]:
    """Every difference between the expected answer and the report, as readable lines."""
    errors: list[str] = []
    if code != int(expect["exit"]):
        errors.append(f"exit {code}, expected {expect['exit']}")
    stats = report.get("stats", {})
    for key, stat in (("states", "states"), ("transitions", "transitions"), ("terminal", "terminal_states"),
                      ("deadlock_states", "deadlock_states")):
        if key in expect and stats.get(stat) != int(expect[key]):
            errors.append(f"{stat} {stats.get(stat)}, expected {expect[key]}")
    violations = report.get("violations", [])
    got: dict[str, int] = {}
    for v in violations:
        got[v["kind"]] = got.get(v["kind"], 0) + 1
    if "kinds" in expect:
        want = [k for k in expect["kinds"].split(",") if k]
        if {k.partition("*")[0] for k in want} != set(got):
            errors.append(f"violation kinds {sorted(got)}, expected {sorted(k.partition('*')[0] for k in want)}")
        for k in want:
            name, _, times = k.partition("*")
            if times and got.get(name) != int(times):
                errors.append(f"{got.get(name, 0)} violations of kind {name}, expected {times}")
    first_kind = next((k.partition("*")[0] for k in expect.get("kinds", "").split(",") if k), None)
    first = next((v for v in violations if v["kind"] == first_kind), None)
    if first is None:
        if any(k in expect for k in ("trace", "tracelen", "cycle", "message", "scenario")):
            errors.append(f"no {first_kind} violation to compare its trace with")
        return errors
    steps = first.get("trace", [])
    events = [step["event"] for step in steps]
    if "trace" in expect:
        want = _expand(expect["trace"])
        # a step matches by its abstract event's label, or by the event's name for a data event
        same = len(want) == len(steps) and all(w in (st["event"], st.get("name")) for w, st in zip(want, steps, strict=False))
        if not same:
            errors.append(f"trace {events}, expected {want}")
    if "tracelen" in expect and len(events) != int(expect["tracelen"]):
        errors.append(f"trace of {len(events)} events, expected {expect['tracelen']}: {events}")
    if "cycle" in expect and first.get("cycle") != _expand(expect["cycle"]):
        errors.append(f"cycle {first.get('cycle')}, expected {_expand(expect['cycle'])}")
    if "message" in expect and expect["message"] not in first.get("message", ""):
        errors.append(f"message {first.get('message')!r} lacks {expect['message']!r}")
    if "scenario" in expect and first.get("scenario") != expect["scenario"]:
        errors.append(f"scenario {first.get('scenario')!r}, expected {expect['scenario']!r}")
    return errors


@pytest.fixture(scope="module")
def xfail_checks() -> dict[Path, Check]:
    """One check in this process first (the lazy imports, z3 and the kernels, then cost the children
    nothing); then the xfail programs all start at once, since several of them run into their time limit."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(["check", str(HERE / "corpus" / "bpjs_double_path.bp"), "--json", "-q"])
    started = {}
    for path in CORPUS:
        expect, xfail = parse_header(path)
        if xfail:
            started[path] = Check(path, _args(expect))
    return started


def _param(path: Path) -> Any:
    _, xfail = parse_header(path)
    marks = [pytest.mark.xfail(strict=True, reason=xfail)] if xfail else []
    return pytest.param(path, id=path.stem, marks=marks)


@pytest.mark.parametrize("path", [_param(p) for p in CORPUS])
def test_corpus_program(path: Path, xfail_checks: dict[Path, Check]) -> None:
    expect, xfail = parse_header(path)
    check = xfail_checks.get(path) or Check(path, _args(expect))
    code, out, err = check.result(XFAIL_TIMEOUT_S if xfail else TIMEOUT_S)
    assert code not in (-1, -2, -3), err
    assert "Traceback" not in err, err
    try:
        report = json.loads(out)
    except json.JSONDecodeError:
        pytest.fail(f"no JSON report (exit {code}): {err[-2000:]}")
    errors = compare(expect, code, report)
    assert not errors, "\n".join(errors)


def test_corpus_size_and_sources() -> None:
    """At least 25 programs, each saying where it comes from and how its answer was obtained."""
    assert len(CORPUS) >= 25
    for path in CORPUS:
        head = path.read_text(encoding="utf-8").split("\n\n", 1)[0]
        assert "# source:" in head and "# from:" in head and "# answer:" in head, path.name
        assert "BPjs" in head or "BPpy" in head, path.name


def test_compare_reports_differences() -> None:
    """The comparison itself: a report that differs in each field is caught field by field."""
    report = {"stats": {"states": 5, "transitions": 4, "terminal_states": 1, "deadlock_states": 0},
              "violations": [{"kind": "assertion", "message": "B happened", "scenario": "S",
                              "trace": [{"event": "A"}, {"event": "B"}]}]}
    good = {"exit": "1", "states": "5", "transitions": "4", "terminal": "1", "kinds": "assertion",
            "trace": "A,B", "tracelen": "2", "message": "B happened", "scenario": "S"}
    assert compare(good, 1, report) == []
    bad = {"exit": "0", "states": "6", "transitions": "3", "terminal": "0", "kinds": "deadlock*2",
           "trace": "A*2"}
    assert len(compare(bad, 1, report)) == 7      # six fields, and no deadlock whose trace to compare
    assert compare({"exit": "1", "kinds": "assertion*2"}, 1, report) == [
        "1 violations of kind assertion, expected 2"]
