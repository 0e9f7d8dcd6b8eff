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
from ..compiler.diagnostics import CompileError, Diagnostic, Label, Sources, Span, render, render_all, warning
from ..compiler.gcpause import without_gc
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
    reduced: bool = False

    @property
    def exit_code(self) -> int:
        if self.violations and all(v.get("possibly_spurious") for v in self.violations):
            return EXIT_INCOMPLETE  # z3 could not decide the classes these traces rest on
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
    if span is None:
        return None
    return {"file": span.file, "line": span.line, "column": span.column, "end_line": span.end_line,
            "end_column": span.end_column}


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
    n = len(steps)
    after = f" after {n} event{'s' if n != 1 else ''}" if n else " in the initial state"
    message = v.message.split(" [state:")[0]
    entry: dict[str, Any] = {"kind": v.kind, "message": message, "span": None,
                             "trace": _trace_json(ab, steps), "state": _state_dict(ab, res, v.state)}
    entry["possibly_spurious"] = any(ab.events[st.event].unknown for st in steps)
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
        entry["message"] = f"deadlock{after}: every requested event is blocked"
        if blocked and blocked[0]["blocked_by"]:
            entry["span"] = blocked[0]["blocked_by"][0]["span"]
    elif v.threads and v.threads[0] < len(threads):
        i = v.threads[0]
        st = ab.state_of[i][v.state[i]]
        entry["span"] = _span_json(st.span)
        entry["scenario"] = threads[i].name
        if v.kind == "assertion":
            entry["message"] = f"assertion failed in {threads[i].name}{after}: {st.error}"
        elif v.kind == "hot-termination":
            entry["message"] = f"the program ends{after} while {threads[i].name} is hot"
        elif v.kind == "hot-cycle":
            entry["message"] = f"{threads[i].name} can stay hot forever{after}"
            entry["cycle"] = [ab.events[c.event].label for c in v.cycle]
    elif v.kind == "blocked-modification" and v.event is not None and v.final_event is not None:
        entry["message"] = (f"a modifier turned {ab.events[v.event].label} into {ab.events[v.final_event].label}, "
                            f"which is blocked{after}")
        # point at the `modify` clause that can take the selected event (not at the modifier's header)
        name = ab.events[v.event].event
        rules = [r for m in ab.modifiers for s in m.states for r in s.modifies
                 if any(x.event in (None, name) for x in r.matches)]
        mods = [m for m in ab.modifiers]
        if rules:
            entry["span"] = _span_json(rules[0].span)
        elif mods:
            entry["span"] = _span_json(mods[0].span)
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


def _unreached_warnings(ab: Abstraction, res: ExploreResult) -> list[Diagnostic]:
    """States of written scenarios that no reachable product state visits (usually a bug)."""
    out: list[Diagnostic] = []
    seen: set[tuple[str, str]] = set()
    for i, a in enumerate(ab.automata):
        if a.kind not in ("scenario", "property"):
            continue
        reached = res.reached_thread_states[i]
        for s, st in enumerate(ab.state_of[i]):
            idle = not (st.requests or st.blocks or st.edges)  # the end of a scenario: never finishing is normal
            if not reached[s] and st.span is not None and st.error is None and not idle:
                key = (a.source, st.name)
                if key in seen:
                    continue
                seen.add(key)
                out.append(warning("unreached-state", f"`{a.name}` never reaches its state `{st.name}`", st.span,
                                   label="never reached", help="no reachable run gets here: check the events it waits "
                                   "for, or remove it"))
    return out


@without_gc
def check_program(checked: Checked, *, max_states: int | None = None, timeout: float | None = None,
                  collect_all: bool = False, progress: bool = False, reduce: bool = False,
                  dot_dir: str | None = None) -> Report:
    """Lower, abstract and explore one checked program."""
    t0 = time.perf_counter()
    program = lower(checked)
    if reduce:
        from ..compiler.reduce import reduce_program

        program = reduce_program(program)
    ab = abstract(program)
    tty = sys.stderr.isatty()

    def tick(info: dict[str, float]) -> None:
        line = (f"bpc: depth {int(info.get('depth', 0))}, {int(info.get('states', 0)):,} states, "
                f"{int(info.get('frontier', 0)):,} in frontier, {int(info.get('transitions', 0)):,} transitions, "
                f"{int(info.get('states_per_s', 0)):,} states/s")
        sys.stderr.write(("\r" + line + "\x1b[K") if tty else line + "\n")
        sys.stderr.flush()

    res = explore(ab.tables, max_states=max_states, timeout=timeout, collect_all=collect_all,
                  progress=tick if progress else None, store_edges=True if dot_dir else None)
    if progress and tty:
        sys.stderr.write("\r\x1b[K")
    violations = [_describe(ab, res, v) for v in res.violations]
    if res.complete:
        violations += _dead_rules(ab, res)
    warnings = [d for d in program.warnings if d.severity == "warning"]
    if res.complete:
        warnings += _unreached_warnings(ab, res)
    rep = Report(checked.module.file, ab, res, violations, warnings, time.perf_counter() - t0, reduce)
    if dot_dir:
        write_product_dot(rep, Path(dot_dir))
    return rep


DOT_CAP = 2000


def write_product_dot(rep: Report, out: Path) -> Path | None:
    """The product graph as DOT, when it has at most DOT_CAP states; the violating states are coloured."""
    r = rep.result
    if r.states > DOT_CAP or r.edges is None:
        sys.stderr.write(f"bpc: the product has {r.states:,} states; --dot draws at most {DOT_CAP:,}\n")
        return None
    out.mkdir(parents=True, exist_ok=True)
    ab = rep.abstraction
    bad = {v.code for v in r.violations}
    lines = ["digraph product {", "  node [shape=box, style=rounded, fontname=Helvetica, fontsize=10];",
             "  edge [fontname=Helvetica, fontsize=9];"]
    for k, code in enumerate(r.codes.tolist()):
        label = "\\n".join(f"{n}={s}" for n, s in _state_dict(ab, r, r.decode(code)).items())
        style = ", style=\"rounded,filled\", fillcolor=mistyrose" if code in bad else ""
        style += ", peripheries=2" if k == 0 else ""
        lines.append(f"  n{k} [label=\"{label}\"{style}];")
    src, dst, _, fin = r.edges
    for a, b, e in zip(src.tolist(), dst.tolist(), fin.tolist(), strict=True):  # state ids
        lines.append(f"  n{a} -> n{b} [label=\"{ab.events[e].label}\"];")
    lines.append("}")
    path = out / "product.dot"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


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


def _span_of(d: dict[str, object] | None, fallback: str) -> Span:
    if not d:
        return Span(fallback, 0, 0, 0, 0)
    line, col = int(d["line"]), int(d["column"])  # type: ignore[call-overload]
    end_line = int(d.get("end_line", line))  # type: ignore[call-overload]
    end_col = int(d.get("end_column", col + 1))  # type: ignore[call-overload]
    return Span(str(d["file"]), line, col, end_line, end_col)


def violation_diagnostic(v: dict[str, Any], file: str) -> Diagnostic:
    """A violation as a diagnostic: the primary span is the blocker (deadlock) or the scenario's state."""
    labels: list[Label] = []
    notes: list[str] = []
    label = ""
    if v["kind"] == "deadlock":
        requested: dict[tuple[str, Span], list[str]] = {}
        blocking: dict[tuple[str, Span], list[str]] = {}
        for b in v.get("blocked", []):
            for r in b["requested_by"]:
                if r["span"]:
                    requested.setdefault((r["scenario"], _span_of(r["span"], file)), []).append(b["event"])
            for x in b["blocked_by"]:
                if x["span"]:
                    blocking.setdefault((x["scenario"], _span_of(x["span"], file)), []).append(b["event"])
            blockers = ", ".join(x["scenario"] for x in b["blocked_by"])
            reqs = ", ".join(x["scenario"] for x in b["requested_by"])
            notes.append(f"{b['event']} is requested by {reqs} but blocked by {blockers}")
        primary = _span_of(v.get("span"), file)
        here = [f"{who} blocks {', '.join(evs)}" for (who, sp), evs in blocking.items() if sp == primary]
        label = "; ".join(here)
        for (who, sp), evs in blocking.items():
            if sp != primary:
                labels.append(Label(sp, f"{who} blocks {', '.join(evs)}"))
        for (who, sp), evs in requested.items():
            labels.append(Label(sp, f"{who} requests {', '.join(evs)}"))
        helps = ["relax one of the blocking scenarios in this state, or let another event be requested"]
    elif v["kind"] == "assertion":
        helps = ["the trace below reaches the failing `assert`"]
    elif v["kind"] in ("hot-cycle", "hot-termination"):
        helps = ["a `hot` sync point is a liveness obligation: some event it waits for must eventually happen"]
    elif v["kind"] == "blocked-modification":
        helps = ["a modifier's result must not be blocked: restrict the `modify` or the blocking rule"]
    elif v["kind"] == "dead-rule":
        helps = ["its condition is never met in any reachable state: check the thresholds and guards"]
    else:
        helps = []
    if v.get("possibly_spurious"):
        notes.append("this trace rests on a z3 `unknown` answer and may be spurious")
    return Diagnostic(v["kind"], "error", v["message"], _span_of(v.get("span"), file), tuple(labels), tuple(notes),
                      tuple(helps), label)


def to_text(rep: Report, sources: Sources) -> str:
    r = rep.result
    ab = rep.abstraction
    blocks: list[str] = []
    for d in rep.warnings:
        blocks.append(render(d, sources, color=False))
    for v in rep.violations:
        lines = [render(violation_diagnostic(v, rep.file), sources, color=False)]
        if v["trace"]:
            lines.append(f"  shortest trace ({len(v['trace'])} event{'s' if len(v['trace']) != 1 else ''}):")
            for k, st in enumerate(v["trace"], 1):
                payload = ", ".join(f"{a}={_fmt(b)}" for a, b in st["payload"].items())
                extra = f"   (a modifier turned {st['selected']} into this)" if "selected" in st else ""
                lines.append(f"    {k:>3}. {st['event']}" + (f"\n           witness: {payload}" if payload else "")
                             + extra)
        if v.get("cycle"):
            lines.append("  cycle: " + ", ".join(v["cycle"]) + " (repeats forever)")
        if v.get("state"):
            lines.append("  state: " + ", ".join(f"{k}={s}" for k, s in v["state"].items()))
        blocks.append("\n".join(lines))
    counts = ab.counts()
    data = {k: n for k, n in counts.items() if ab.per_event[k].cubes is not None}
    status = "complete" if r.complete else f"INCOMPLETE (stopped: {r.stop_reason})"
    rate = f", {r.states / r.seconds:,.0f} states/s" if r.seconds > 0 and r.states >= 10_000 else ""
    summary = [f"{rep.file}: {r.states:,} states, {r.transitions:,} transitions, {r.terminal_states} terminal, "
               f"{len(ab.events)} abstract events; {status} in {rep.seconds:.2f} s{rate}"]
    if data:
        summary.append("  abstract events per data-carrying event: " + ", ".join(f"{k} {n}" for k, n in data.items()))
    if ab.possibly_spurious:
        summary.append("  note: some z3 queries answered `unknown`; violations may be spurious")
    for msg in ab.imprecise[:5]:
        summary.append(f"  note: {msg}")
    if rep.reduced:
        summary.append("  note: counts are of the reduced automata (--reduce), not of the program as written")
    if not rep.violations:
        summary.append("  no violations found" if r.complete else "  no violations in the explored part")
    else:
        kinds: dict[str, int] = {}
        for v in rep.violations:
            kinds[v["kind"]] = kinds.get(v["kind"], 0) + 1
        summary.append("  violations: " + ", ".join(f"{k} {n}" for k, n in kinds.items()))
    blocks.append("\n".join(summary))
    return "\n\n".join(blocks)


def _fmt(v: object) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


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
                            progress=not getattr(args, "quiet", False), reduce=getattr(args, "reduce", False),
                            dot_dir=args.dot)
    except CompileError as exc:
        if args.json:
            json.dump({"version": 1, "file": checked.module.file, "complete": False, "result": "error",
                       "stop_reason": None, "possibly_spurious": False, "stats": {}, "violations": [],
                       "warnings": [], "imprecision": [], "diagnostics": [d.to_json() for d in exc.diagnostics]},
                      sys.stdout, indent=2)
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
