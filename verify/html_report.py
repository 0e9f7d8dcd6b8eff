"""`bpc check FILE.bp --html report.html`: one self-contained page to step through each counterexample.

Why a page: a trace printed as text says which events happened; the page shows, at each step, the
source lines of the scenarios that request the chosen event and of those that block others, and every
involved automaton drawn with its current state marked, so a deadlock can be *seen* forming.

The page is built from the ``--json`` document itself (``Outcome.doc``: verdict, statistics, every
violation with its trace, witness payloads, spans, final state, ``--dnn`` notes) embedded verbatim,
plus *views* that only this module computes from the same exploration (:func:`page_views`): for each
violation, the product state before each step and who requests and blocks what in it, and the
automata as graphviz SVG.  The final position of every trace (the violating state) is drawn from the
document's own ``state``, ``blocked`` and ``span``, so the page and ``--json`` cannot disagree there;
the steps before it come from the same ``res.trace(v)`` the document's trace was made from.

Self-contained: inline CSS, JS and SVG, no network, no external file.  Program text reaches the page
only as JSON data (``<`` escaped, so no ``</script>`` can end the block) and is put into the page with
``textContent``, never as markup; the SVG comes from ``dot -Tsvg``, which escapes labels, and is
refused if it holds a script.  Without graphviz (``dot`` not on PATH, or failing) each automaton is a
list of its states and transitions, marked the same way.  The page is written atomically.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .tables import members

if TYPE_CHECKING:
    from ..compiler.diagnostics import Sources
    from .report import Report

DOT_TIMEOUT = 20.0          # seconds for one `dot -Tsvg` call
MAX_DRAWN_STATES = 120      # an automaton with more states is listed, not drawn
MAX_EDGE_LABELS = 3         # abstract events named on one drawn edge (then "+N more")
MAX_STEPPED = 200           # violations whose steps the page shows (the others: their JSON entry only)
TEMPLATE = "html_report.html"


def _span(sp: Any) -> dict[str, Any] | None:
    if sp is None:
        return None
    return {"file": sp.file, "line": sp.line, "column": sp.column, "end_line": sp.end_line,
            "end_column": sp.end_column}


def _position(rep: Report, state: tuple[int, ...], event: int | None) -> dict[str, Any]:
    """Who requests the chosen abstract ``event`` in ``state``, and who blocks which requested events."""
    from .report import _label, _state_dict

    ab = rep.abstraction
    threads = ab.tables.threads
    requested: set[int] = set()
    for i, t in enumerate(threads):
        requested.update(members(t.req[state[i]]))
    req, blk = [], []
    for i, t in enumerate(threads):
        st = ab.state_of[i][state[i]]
        if event is not None and event in members(t.req[state[i]]):
            sp = st.request_span or st.span
            if sp is None and t.kind == "environment":      # the environment's inputs: their declaration
                info = ab.program.events.get(ab.events[event].event)
                sp = info.span if info is not None else None
            req.append({"scenario": t.name, "automaton": i, "span": _span(sp)})
        stops = sorted(requested & set(members(t.blk[state[i]])))
        if stops:
            blk.append({"scenario": t.name, "automaton": i, "span": _span(st.block_span or st.span),
                        "events": [_label(ab, e) for e in stops]})
    out: dict[str, Any] = {"state": _state_dict(ab, rep.result, state), "states": list(state[:len(threads)]),
                           "requested_by": req, "blocked_by": blk}
    if event is not None:
        name = ab.events[event].event
        dnn = next((d.name for d in ab.program.dnns if d.input == name), None)
        if dnn is not None:
            out["dnn_input"] = dnn
    return out


def _involved(positions: list[dict[str, Any]], entry: dict[str, Any], names: list[str]) -> list[int]:
    """The automata a violation involves: requesters, blockers, those that move along the trace, and
    the one the violation names."""
    out: set[int] = set()
    for p in positions:
        out.update(x["automaton"] for x in p["requested_by"] + p["blocked_by"])
    for a, b in zip(positions, positions[1:], strict=False):
        out.update(i for i, (x, y) in enumerate(zip(a["states"], b["states"], strict=True)) if x != y)
    for b in entry.get("blocked", []):
        for who in b.get("requested_by", []) + b.get("blocked_by", []):
            if who.get("scenario") in names:
                out.add(names.index(who["scenario"]))
    if entry.get("scenario") in names:
        out.add(names.index(entry["scenario"]))
    return sorted(out)


def page_views(rep: Report) -> dict[str, Any]:
    """What the page shows beyond the JSON document: per violation (in the document's order) the
    position before each step, and the automata it involves, drawn."""
    ab = rep.abstraction
    res = rep.result
    names = [t.name for t in ab.tables.threads]
    views: list[dict[str, Any]] = []
    drawn: set[int] = set()
    initial = res.state_at(0) if res.states else tuple(0 for _ in names)
    for k, v in enumerate(res.violations):
        entry = rep.violations[k]
        if k >= MAX_STEPPED:                 # `--all` may find thousands: the page steps through the first
            views.append({"index": k, "positions": None, "final": None, "involved": []})
            continue
        steps = res.trace(v)
        states = [tuple(initial)] + [tuple(st.state) for st in steps]
        positions = [_position(rep, states[j], steps[j].selected) for j in range(len(steps))]
        final = _position(rep, tuple(v.state), None)
        involved = _involved(positions + [final], entry, names)
        drawn.update(involved)
        views.append({"index": k, "positions": positions, "final": final, "involved": involved})
    for k in range(len(res.violations), len(rep.violations)):      # dead rules: no trace, the rule's automaton
        rule = rep.violations[k].get("rule")
        auto = [i for i, a in enumerate(ab.automata) if a.source == rule]
        drawn.update(auto)
        views.append({"index": k, "positions": [], "final": None, "involved": auto})
    automata = {str(i): draw_automaton(rep, i) for i in sorted(drawn)}
    return {"violations": views, "automata": automata, "names": names}


def _dot_text(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def automaton_graph(rep: Report, i: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The states (name, hot, error) and transitions (source, target, abstract event labels) of thread
    ``i``'s table: what the drawing and the text fallback both show."""
    from .report import _label

    t = rep.abstraction.tables.threads[i]
    n_states, n_events = t.nxt.shape
    states = [{"id": s, "name": t.state_names[s], "hot": bool(t.hot[s]) if t.hot is not None else False,
               "error": bool(t.error is not None and int(t.error[s]) >= 0)} for s in range(n_states)]
    edges: dict[tuple[int, int], list[str]] = {}
    if n_states > MAX_DRAWN_STATES:          # listed, not drawn: the states alone
        return states, []
    for s in range(n_states):
        requested = set(members(t.req[s]))
        for e in range(n_events):
            d = int(t.nxt[s, e])
            targets = [d] if d >= 0 else list(t.alts[-d - 1])
            for x in targets:
                if x != s or e in requested:       # a self-loop only where the event is requested
                    edges.setdefault((s, x), []).append(_label(rep.abstraction, e))
    return states, [{"from": a, "to": b, "events": evs} for (a, b), evs in edges.items()]


def automaton_dot(name: str, states: list[dict[str, Any]], edges: list[dict[str, Any]], i: int) -> str:
    lines = [f'digraph "{_dot_text(name)}" {{', "  rankdir=LR;",
             '  node [shape=box, style="rounded,filled", fillcolor=white, fontname=Helvetica, fontsize=10];',
             "  edge [fontname=Helvetica, fontsize=9];"]
    for s in states:
        extra = ", peripheries=2" if s["id"] == 0 else ""
        extra += ", color=red" if s["hot"] else ""
        extra += ", fontcolor=firebrick" if s["error"] else ""
        lines.append(f'  s{s["id"]} [id="a{i}s{s["id"]}", label="{_dot_text(s["name"])}"{extra}];')
    for e in edges:
        evs = e["events"][:MAX_EDGE_LABELS]
        more = len(e["events"]) - len(evs)
        label = "\\n".join(_dot_text(x) for x in evs) + (f"\\n+{more} more" if more > 0 else "")
        lines.append(f'  s{e["from"]} -> s{e["to"]} [label="{label}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def draw_automaton(rep: Report, i: int) -> dict[str, Any]:
    """One automaton for the page: its states and transitions, and its SVG when graphviz can draw it."""
    name = rep.abstraction.tables.threads[i].name
    states, edges = automaton_graph(rep, i)
    svg = None
    why = None
    if len(states) > MAX_DRAWN_STATES:
        why = f"{len(states)} states: listed, not drawn (at most {MAX_DRAWN_STATES} are drawn)"
    else:
        svg, why = run_dot(automaton_dot(name, states, edges, i))
    return {"name": name, "kind": rep.abstraction.tables.threads[i].kind, "states": states, "edges": edges,
            "svg": svg, "note": why}


def run_dot(dot: str) -> tuple[str | None, str | None]:
    """``dot -Tsvg`` on a graph: (the <svg> element, None), or (None, why it is not drawn)."""
    exe = shutil.which("dot")
    if exe is None:
        return None, "graphviz's `dot` is not installed: the states are listed instead"
    try:
        r = subprocess.run([exe, "-Tsvg"], input=dot.encode("utf-8"), capture_output=True, timeout=DOT_TIMEOUT,
                           check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"graphviz failed ({type(exc).__name__}): the states are listed instead"
    text = r.stdout.decode("utf-8", "replace")
    start = text.find("<svg")
    if r.returncode != 0 or start < 0:
        return None, f"graphviz failed (exit {r.returncode}): the states are listed instead"
    svg = text[start:]
    if re.search(r"<script|javascript:|\son\w+\s*=", svg, re.IGNORECASE):
        return None, "graphviz's drawing held active content: the states are listed instead"
    return svg, None


def _sources(doc: dict[str, Any], sources: Sources | None) -> dict[str, str]:
    """The text of every file a span of the document names (the program and its imports)."""
    files: set[str] = {str(doc.get("file"))}

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            if "file" in x and "line" in x and isinstance(x["file"], str):
                files.add(x["file"])
            for y in x.values():
                walk(y)
        elif isinstance(x, list):
            for y in x:
                walk(y)

    walk(doc)
    out: dict[str, str] = {}
    for f in sorted(files):
        text = sources.files.get(f) if sources is not None else None
        if text is not None:
            out[f] = text
    return out


def _script_json(data: Any) -> str:
    """JSON safe inside <script>: every ``<``, ``>`` and ``&`` escaped, so program text cannot end the block."""
    text = json.dumps(data, ensure_ascii=True, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def render_page(doc: dict[str, Any], views: dict[str, Any] | None, sources: Sources | None) -> str:
    """The whole page: the template with the document, the views and the sources embedded as data."""
    import html

    template = resources.files("bpc.verify").joinpath(TEMPLATE).read_text(encoding="utf-8")
    data = {"report": doc, "views": views, "sources": _sources(doc, sources)}
    title = f"bpc check {doc.get('file', '')}: {doc.get('verdict', doc.get('result', ''))}"
    return template.replace("__BPC_TITLE__", html.escape(title)).replace("__BPC_DATA__", _script_json(data))


def write_page(path: str | Path, doc: dict[str, Any], views: dict[str, Any] | None, sources: Sources | None) -> None:
    from ..compiler.safeio import atomic_write_text

    atomic_write_text(path, render_page(doc, views, sources))
