"""`bpc check`: lower, abstract, explore, and report (text, JSON, SARIF) with the CLI's exit codes."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from ..compiler.check import Checked
from ..compiler.diagnostics import CompileError, Diagnostic, Sources, Span, render_all
from ..compiler.lower import lower
from .abstraction import Abstraction, abstract
from .explore import ExploreResult, Violation, explore
from .tables import members

EXIT_OK, EXIT_VIOLATION, EXIT_INPUT, EXIT_INCOMPLETE = 0, 1, 2, 3


@dataclass
class Report:
    file: str
    abstraction: Abstraction
    result: ExploreResult
    violations: list[dict[str, Any]]
    warnings: list[Diagnostic]
    seconds: float

    @property
    def exit_code(self) -> int:
        if self.violations:
            return EXIT_VIOLATION
        if not self.result.complete:
            return EXIT_INCOMPLETE
        return EXIT_OK


def _json_value(v: object) -> object:
    if isinstance(v, Fraction):
        return int(v) if v.denominator == 1 else float(v)
    if isinstance(v, bool | int | float | str) or v is None:
        return v
    if isinstance(v, list | tuple):
        return [_json_value(x) for x in v]
    return str(v)


def _span_json(span: Span | None) -> dict[str, object] | None:
    return None if span is None else {"file": span.file, "line": span.line, "column": span.column}


def _state_dict(ab: Abstraction, res: ExploreResult, state: tuple[int, ...]) -> dict[str, str]:
    names = [t.name for t in ab.tables.threads] + [m.name for m in ab.tables.modifiers]
    labels = [t.state_names for t in ab.tables.threads] + [m.state_names for m in ab.tables.modifiers]
    return {n: lab[s] for n, lab, s in zip(names, labels, state, strict=True)}


def _trace_json(ab: Abstraction, steps: list[Any]) -> list[dict[str, object]]:
    out = []
    for st in steps:
        ev = ab.events[st.event]
        payload = {k: _json_value(v) for k, v in ev.witness.items()} if ev.cube >= 0 else {}
        item: dict[str, object] = {"event": ev.label, "name": ev.event, "payload": payload}
        if st.selected != st.event:
            item["selected"] = ab.events[st.selected].label
        out.append(item)
    return out


def _describe(ab: Abstraction, res: ExploreResult, v: Violation) -> dict[str, Any]:
    threads = ab.tables.threads
    steps = res.trace(v)
    entry: dict[str, Any] = {"kind": v.kind, "message": v.message, "span": None,
                             "trace": _trace_json(ab, steps), "state": _state_dict(ab, res, v.state)}
    if v.kind == "deadlock":
        blocked: list[dict[str, Any]] = []
        for b in v.blocked:
            req = [(threads[i].name, ab.state_of[i][v.state[i]].request_span or ab.state_of[i][v.state[i]].span)
                   for i in b.requesters]
            blk = [(threads[i].name, ab.state_of[i][v.state[i]].block_span or ab.state_of[i][v.state[i]].span)
                   for i in b.blockers]
            blocked.append({"event": ab.events[b.event].label,
                            "requested_by": [{"scenario": n, "span": _span_json(s)} for n, s in req],
                            "blocked_by": [{"scenario": n, "span": _span_json(s)} for n, s in blk]})
        entry["blocked"] = blocked
        entry["message"] = "deadlock: events are requested but every one of them is blocked"
        if blocked and blocked[0]["blocked_by"]:
            entry["span"] = blocked[0]["blocked_by"][0]["span"]
    elif v.threads:
        i = v.threads[0]
        if i < len(threads):
            entry["span"] = _span_json(ab.state_of[i][v.state[i]].span)
            entry["scenario"] = threads[i].name
    return entry


def _dead_rules(ab: Abstraction, res: ExploreResult) -> list[dict[str, Any]]:
    """Rules whose arming transition (or modification) never happens in any reachable state."""
    out = []
    for i, a in enumerate(ab.automata):
        if a.kind == "rule" and len(a.states) > 1 and not res.reached_thread_states[i][1:].any():
            out.append({"kind": "dead-rule", "message": f"rule `{a.source}` can never fire",
                        "span": _span_json(a.span), "trace": [], "state": {}, "rule": a.source})
    for j, m in enumerate(ab.modifiers):
        if not res.applied_modifications[j].any() and any(s.modifies for s in m.states):
            out.append({"kind": "dead-rule", "message": f"`{m.source}` never modifies an event",
                        "span": _span_json(m.span), "trace": [], "state": {}, "rule": m.source})
    return out


def check_program(checked: Checked, *, max_states: int | None = None, timeout: float | None = None,
                  collect_all: bool = False, progress: bool = False) -> Report:
    t0 = time.perf_counter()
    program = lower(checked)
    ab = abstract(program)

    def tick(info: dict[str, float]) -> None:
        sys.stderr.write(f"  depth {int(info.get('depth', 0))}, {int(info.get('states', 0)):,} states, "
                         f"{int(info.get('states_per_s', info.get('states/s', 0))):,} states/s\n")

    res = explore(ab.tables, max_states=max_states, timeout=timeout, collect_all=collect_all,
                  progress=tick if progress else None)
    violations = [_describe(ab, res, v) for v in res.violations]
    if res.complete:
        violations += _dead_rules(ab, res)
    warnings = list(d for d in program.warnings if d.severity == "warning")
    return Report(checked.module.file, ab, res, violations, warnings, time.perf_counter() - t0)


def to_json(rep: Report) -> dict[str, Any]:
    r = rep.result
    return {
        "version": 1,
        "file": rep.file,
        "complete": r.complete,
        "result": "violation" if rep.violations else ("ok" if r.complete else "incomplete"),
        "stop_reason": r.stop_reason,
        "possibly_spurious": rep.abstraction.possibly_spurious,
        "stats": {"states": r.states, "transitions": r.transitions, "terminal_states": r.terminal_states,
                  "deadlock_states": r.deadlock_states, "depth": r.depth, "seconds": round(rep.seconds, 4),
                  "explore_seconds": round(r.seconds, 4),
                  "states_per_s": round(r.states / r.seconds) if r.seconds > 0 else None,
                  "engine": r.engine, "abstract_events": rep.abstraction.counts(),
                  "automata": {t.name: t.n_states for t in rep.abstraction.tables.threads}},
        "violations": rep.violations,
        "warnings": [d.to_json() for d in rep.warnings],
        "imprecision": rep.abstraction.imprecise,
        "diagnostics": [],
    }


def to_text(rep: Report, sources: Sources) -> str:
    r = rep.result
    ab = rep.abstraction
    lines = []
    if rep.warnings:
        lines.append(render_all(rep.warnings, sources))
    for v in rep.violations:
        where = v.get("span")
        loc = f"{where['file']}:{where['line']}:{where['column']}: " if where else f"{rep.file}: "
        lines.append(f"{loc}error[{v['kind']}]: {v['message']}")
        if v["trace"]:
            lines.append("  shortest trace:")
            for k, st in enumerate(v["trace"], 1):
                payload = ", ".join(f"{a}={b}" for a, b in st["payload"].items())
                extra = f"   (selected {st['selected']}, changed by a modifier)" if "selected" in st else ""
                lines.append(f"    {k:>3}. {st['event']}" + (f"   witness: {payload}" if payload else "") + extra)
        for b in v.get("blocked", []):
            req = ", ".join(f"{x['scenario']} ({_loc(x['span'])})" for x in b["requested_by"])
            blk = ", ".join(f"{x['scenario']} ({_loc(x['span'])})" for x in b["blocked_by"])
            lines.append(f"  {b['event']} requested by {req} but blocked by {blk}")
        if v.get("state"):
            lines.append("  state: " + ", ".join(f"{k}={s}" for k, s in v["state"].items()))
    counts = ab.counts()
    data = {k: n for k, n in counts.items() if ab.per_event[k].cubes is not None}
    status = "complete" if r.complete else f"INCOMPLETE ({r.stop_reason})"
    rate = f", {r.states / r.seconds:,.0f} states/s" if r.seconds > 0 else ""
    lines.append(f"{rep.file}: {r.states:,} states, {r.transitions:,} transitions, {r.terminal_states} terminal, "
                 f"{len(ab.events)} abstract events; {status} in {rep.seconds:.2f} s{rate} ({r.engine})")
    if data:
        lines.append("  abstract events per data-carrying event: " + ", ".join(f"{k} {n}" for k, n in data.items()))
    if ab.possibly_spurious:
        lines.append("  note: some z3 queries answered `unknown`; violations may be spurious")
    for msg in ab.imprecise[:5]:
        lines.append(f"  note: {msg}")
    if not rep.violations:
        lines.append("  no violations found" if r.complete else "  no violations in the explored part")
    else:
        kinds: dict[str, int] = {}
        for v in rep.violations:
            kinds[v["kind"]] = kinds.get(v["kind"], 0) + 1
        lines.append("  violations: " + ", ".join(f"{k} {n}" for k, n in kinds.items()))
    return "\n".join(lines)


def _loc(span: dict[str, object] | None) -> str:
    return f"{span['file']}:{span['line']}:{span['column']}" if span else "?"


def to_sarif(rep: Report) -> dict[str, Any]:
    results = []
    for v in rep.violations:
        sp = v.get("span") or {"file": rep.file, "line": 1, "column": 1}
        loc = {"physicalLocation": {"artifactLocation": {"uri": sp["file"]},
                                    "region": {"startLine": max(1, int(sp["line"])),
                                               "startColumn": max(1, int(sp["column"]))}}}
        res: dict[str, Any] = {"ruleId": v["kind"], "level": "error", "message": {"text": v["message"]},
                               "locations": [loc]}
        if v["trace"]:
            res["codeFlows"] = [{"threadFlows": [{"locations": [
                {"location": {**loc, "message": {"text": f"step {k}: {st['event']}"}}}
                for k, st in enumerate(v["trace"], 1)]}]}]
        results.append(res)
    kinds = sorted({v["kind"] for v in rep.violations})
    return {"$schema": "https://json.schemastore.org/sarif-2.1.0.json", "version": "2.1.0",
            "runs": [{"tool": {"driver": {"name": "bpc", "rules": [{"id": k} for k in kinds]}},
                      "results": results}]}


def run_check(args: Any, checked: Checked, sources: Sources) -> int:
    """The body of `bpc check` after the front end succeeded."""
    try:
        rep = check_program(checked, max_states=args.max_states, timeout=args.timeout, collect_all=args.all,
                            progress=sys.stderr.isatty())
    except CompileError as exc:
        if args.json:
            json.dump({"file": checked.module.file, "complete": False, "stats": {}, "violations": [],
                       "warnings": [], "diagnostics": [d.to_json() for d in exc.diagnostics]}, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            sys.stderr.write(render_all(exc.diagnostics, sources) + "\n")
        return EXIT_INPUT
    if args.json:
        json.dump(to_json(rep), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(to_text(rep, sources))
    if args.sarif:
        Path(args.sarif).write_text(json.dumps(to_sarif(rep), indent=2) + "\n", encoding="utf-8")
    return rep.exit_code


__all__ = ["check_program", "run_check", "to_json", "to_text", "to_sarif", "members"]
