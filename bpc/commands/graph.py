"""`bpc graph FILE.bp`: one DOT (and PNG when graphviz's `dot` is installed) per lowered automaton."""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ..compiler.errors import EXIT_INPUT, EXIT_OK, BpcError
from ..compiler.safeio import atomic_save, atomic_write_text, make_dir, printable
from .common import add_set_option, parse_sets

if TYPE_CHECKING:
    from ..compiler.ir import Automaton
    from ..compiler.types import Value

_COLORS = {"scenario": "black", "rule": "firebrick", "modifier": "darkorchid", "dnn": "steelblue",
           "property": "darkgreen", "environment": "gray40"}


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_dot(a: Automaton) -> str:
    """DOT text: states labelled with R/B, edges with their patterns; the initial state has an arrow in."""
    color = _COLORS.get(a.kind, "black")
    lines = [f"digraph {_q(a.name)} {{", f"  label={_q(f'{a.kind} {a.name}')}; labelloc=t;",
             f"  node [shape=box, style=rounded, color={color}, fontname=Helvetica];",
             "  edge [fontname=Helvetica, fontsize=10];", "  start [shape=point];", "  start -> s0;"]
    for i, s in enumerate(a.states):
        parts = [s.name]
        if s.requests:
            parts.append("R: " + ", ".join(map(str, s.requests)))
        if s.blocks:
            parts.append("B: " + ", ".join(map(str, s.blocks)))
        for m in s.modifies:
            parts.append("modify " + ", ".join(map(str, m.matches)) + f" -> {m.replacement}")
        if s.error:
            parts.append(f"assert fails: {s.error}")
        extra = ", peripheries=2" if s.hot else ""
        extra += ", style=\"rounded,filled\", fillcolor=mistyrose" if s.error else ""
        lines.append(f"  s{i} [label={_q(chr(10).join(parts))}{extra}];")
    for i, s in enumerate(a.states):
        for e in s.edges:
            for t in e.targets:
                lines.append(f"  s{i} -> s{t} [label={_q(str(e.match))}];")
    lines.append("}")
    return "\n".join(lines) + "\n"


def add_parser(sub: Any) -> None:
    g = sub.add_parser("graph", help="draw each scenario's automaton as DOT (and PNG when graphviz is installed)")
    g.add_argument("file", metavar="FILE.bp")
    g.add_argument("--out", metavar="DIR", default="graphs", help="output folder (default: graphs)")
    add_set_option(g, "override a `const` (repeatable)")
    g.add_argument("--reduce", action="store_true", help="merge states with identical behaviour first")


class GraphRequest(NamedTuple):
    """`bpc graph`'s command line: the program, its `--set` overrides and the output folder."""

    file: str
    sets: Mapping[str, Value]
    out: str = "graphs"
    reduce: bool = False


def execute(args: argparse.Namespace) -> int:
    return graph(GraphRequest(args.file, parse_sets(args.set), out=args.out, reduce=args.reduce))


def graph(req: GraphRequest) -> int:
    """The body of `bpc graph`; returns the exit code."""
    import shutil

    from ..compiler.diagnostics import CompileError, Sources, render_all
    from ..compiler.frontend import load
    from ..compiler.lower import lower

    sources = Sources()
    try:
        text, checked = load(req.file, req.sets)
        sources.add(req.file, text)
        program = lower(checked)
    except CompileError as exc:
        for name, src in exc.sources.items():     # every file the front end read; never re-read the program
            sources.add(name, src)
        sys.stderr.write(render_all(exc.diagnostics, sources) + "\n")
        return EXIT_INPUT
    if req.reduce:
        from ..compiler.reduce import reduce_program

        program = reduce_program(program)
    out = Path(req.out)
    make_dir(out)
    dot = shutil.which("dot")
    written = []
    failed = 0
    for a in program.automata + program.modifiers:
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", a.name).strip("_")
        path = out / f"{stem}.dot"
        atomic_write_text(path, to_dot(a))          # each file whole or not at all (an OutputError is exit 2)
        written.append(path)
        if dot:
            try:
                atomic_save(path.with_suffix(".png"), lambda tmp, src=path: _png(dot, src, tmp))
            except _DotFailed as exc:
                failed += 1
                sys.stderr.write(f"bpc: warning: no PNG for {printable(str(path))}: {printable(str(exc))}\n")
    print(f"wrote {len(written)} DOT file{'s' if len(written) != 1 else ''} to {printable(str(out))}/"
          + ((" with PNGs" if not failed else f" ({failed} PNG{'s' if failed != 1 else ''} failed)") if dot
             else " (no PNGs: install graphviz for the `dot` command)"))
    return EXIT_OK


class _DotFailed(BpcError):
    """graphviz could not draw one graph: a warning, the DOT file stands (not an OSError: not ours)."""


def _png(dot: str, src: Path, tmp: Path) -> None:
    """Let graphviz write the PNG to the temp name that `atomic_save` then renames over the old one."""
    import subprocess

    res = subprocess.run([dot, "-Tpng", str(src), "-o", str(tmp)], check=False, capture_output=True, text=True)
    if res.returncode != 0:
        raise _DotFailed(res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit {res.returncode}")
