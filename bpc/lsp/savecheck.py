"""The model check on save: `bpc check FILE --json` in a separate process, so typing never waits for it.

One check per document at a time: a newer save, or closing the document, cancels the running one (the
process is killed, its answer dropped).  It is bounded twice: `--timeout` makes bpc stop every phase
on its own and say so (exit 3, a report of what was decided), and a hard limit a little later kills
a process that does not stop in time (a start-up that hangs, a phase that does not poll the clock).

The answer becomes diagnostics through the CLI's own function (verify/report.py's
``violation_diagnostic``: the same codes, messages, labels and help), with the shortest trace as
related information, one entry per step, at the declaration of the step's event.  A check cut by
the bound is an information diagnostic saying which bound and what was decided.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..compiler.diagnostics import Diagnostic, Label, Span, error
from .index import Index

#: seconds past `--timeout` before the process is killed: its start-up and its report, on a loaded machine too
GRACE = 10.0
#: the result words of a finished check (`bpc check --json`'s `result`)
FINISHED = ("ok", "violation", "incomplete", "error")


@dataclass(frozen=True)
class CheckResult:
    """What one check on save said: the diagnostics to show (errors the front end already shows while
    typing are left out), and the one-line outcome (for the log and the tests)."""

    diagnostics: tuple[Diagnostic, ...]
    result: str
    exit_code: int | None


def command(file: str, sets: Sequence[str], timeout: float) -> list[str]:
    """The `bpc check` command line of one check: this interpreter's bpc, so the server and the check
    can never be two versions."""
    return [sys.executable, "-m", "bpc", "check", file, "--json", "-q", "--timeout", f"{timeout:g}", *sets]


async def run(file: str, sets: Sequence[str], timeout: float, index: Index | None, cwd: str | None = None,
              front_end: Sequence[Diagnostic] = ()) -> CheckResult:
    """Check ``file`` (as saved) in a child process; cancelling the task kills the process."""
    try:
        proc = await asyncio.create_subprocess_exec(
            *command(file, sets, timeout), stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE, cwd=cwd, env={**os.environ, "NO_COLOR": "1"})
    except OSError as exc:
        return CheckResult((_info(file, f"the check on save could not start `{sys.executable} -m bpc check`: "
                                  f"{exc.strerror or exc}"),), "failed", None)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout + GRACE)
    except TimeoutError:
        await _kill(proc)
        msg = (f"the check on save was stopped after {timeout + GRACE:g} s (its bound is {timeout:g} s): "
               "nothing was decided")
        return CheckResult((_info(file, msg, "raise the bound: `check_timeout` in bpc.toml or the "
                                  "`bpc.checkTimeout` setting; or run `bpc check` in a terminal"),),
                           "killed", None)
    except asyncio.CancelledError:
        await _kill(proc)
        raise
    return interpret(file, proc.returncode, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"),
                     index, front_end)


async def _kill(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        await proc.wait()


def _info(file: str, message: str, help: str = "") -> Diagnostic:
    return Diagnostic("check", "note", message, Span(file, 0, 0, 0, 0), help=(help,) if help else ())


def interpret(file: str, code: int | None, out: str, err: str, index: Index | None,
              front_end: Sequence[Diagnostic] = ()) -> CheckResult:
    """`bpc check --json`'s answer as diagnostics."""
    from ..verify.report import violation_diagnostic

    try:
        doc = json.loads(out)
    except ValueError:
        tail = err.strip().splitlines()[-3:]
        return CheckResult((_info(file, f"the check on save failed (exit {code}): " + " / ".join(tail)),),
                           "failed", code)
    result = str(doc.get("result"))
    if result == "error":        # the front end's errors: shown while typing already
        return CheckResult((), result, code)
    diags: list[Diagnostic] = []
    for v in doc.get("violations", []):
        d = violation_diagnostic(v, file)
        steps = _trace(v, index)
        if steps:
            d = Diagnostic(d.code, d.severity, d.message, d.span, d.labels + steps, d.notes, d.help, d.primary_label)
        diags.append(d)
    seen = {(d.code, d.span) for d in front_end}
    for w in doc.get("warnings", []):
        d = _from_json(w)
        if (d.code, d.span) not in seen:
            diags.append(d)
    bound = doc.get("bound")
    if result == "incomplete" or (isinstance(bound, Mapping) and not doc.get("complete")):
        bound = bound if isinstance(bound, Mapping) else {}
        stop = bound.get("message") or doc.get("stop_reason") or "a bound was hit"
        found = f"; {len(diags)} violation(s) found before it" if diags else "; no violation found before it"
        hint = ("raise `check_timeout` in bpc.toml (or the `bpc.checkTimeout` setting), or run `bpc check` in a "
                "terminal") if bound.get("reason") == "timeout" else str(bound.get("help") or "")
        diags.append(_info(file, f"the check on save is incomplete: {stop}{found}", hint))
        result = "incomplete"
    return CheckResult(tuple(diags), result, code)


def _trace(v: Mapping[str, Any], index: Index | None) -> tuple[Label, ...]:
    """The trace as labels: `step i: EVENT (payload)` at the step's event's declaration (a step whose
    event the index does not know sits at the violation)."""
    out: list[Label] = []
    steps = v.get("trace") or []
    for i, step in enumerate(steps, 1):
        sym = index.symbols.get(("event", str(step.get("name")))) if index else None
        span = sym.span if sym else _span(v.get("span"))
        if span is None:
            continue
        payload = step.get("payload")
        shown = ", ".join(f"{k}={_short(x)}" for k, x in payload.items()) if isinstance(payload, dict) else ""
        words = step.get("event", step.get("name", "?"))
        out.append(Label(span, f"trace step {i} of {len(steps)}: {words}" + (f" with {shown}" if shown else "")))
    return tuple(out)


def _short(x: Any) -> str:
    if isinstance(x, list):
        return "[" + ", ".join(_short(y) for y in x) + "]"
    return str(x)


def _span(d: Any) -> Span | None:
    if not isinstance(d, Mapping) or not d.get("line"):
        return None
    return Span(str(d["file"]), int(d["line"]), int(d["column"]), int(d.get("end_line", d["line"])),
                int(d.get("end_column", int(d["column"]) + 1)))


def _from_json(d: Mapping[str, Any]) -> Diagnostic:
    span = _span(d.get("span")) or Span(str((d.get("span") or {}).get("file", "")), 0, 0, 0, 0)
    labels = tuple(Label(s, str(lb.get("message", ""))) for lb in d.get("labels", [])
                   if (s := _span(lb.get("span"))) is not None)
    sev = d.get("severity", "warning")
    base = error(str(d.get("code", "check")), str(d.get("message", "")), span, label=str(d.get("label", "")),
                 labels=labels, notes=tuple(d.get("notes", [])), help=tuple(d.get("help", [])))
    return Diagnostic(base.code, sev if sev in ("error", "warning", "note") else "warning", base.message, base.span,
                      base.labels, base.notes, base.help, base.primary_label)
