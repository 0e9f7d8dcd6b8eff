"""Language-server latency: from a `textDocument/didChange` to the `publishDiagnostics` for that
version, on a generated 500-line program (target: 300 ms), over stdio with a real server process.

Each edit changes one number in the middle of the file, alternately breaking a type (a diagnostic
appears) and repairing it (it goes), and waits for the publication that carries the edit's version
before the next one, so every measurement is one whole round: the debounce timer, parse, imports,
check, index, the conversion and both pipes.  Two rows side by side in one run: the server's
default debounce (0.1 s of quiet before the analysis starts) and no debounce (the analysis alone);
and, for scale, the front end on the same text in this process (`analyze`, no server), parsing the
whole file and, as the server does, only the declaration an edit changed (bpc/lsp/incremental.py).

    python -m bench.lsp_bench [--lines 500] [--edits 40]

Timings on a shared machine are noisy; the median and the 95th percentile are reported.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from lsprotocol import types as T
from pygls.lsp.client import LanguageClient

from bpc.lsp.analysis import analyze
from bpc.lsp.convert import uri_of
from bpc.lsp.incremental import IncrementalParser
from bpc.lsp.settings import DEFAULT_DEBOUNCE, Settings

TARGET_MS = 300.0


def program(lines: int) -> str:
    """A well-typed program of about ``lines`` lines: consts, an enum, events, scenarios and rules."""
    out = ["const LIMIT = 3", "enum Mode { Idle, Busy, Done }", "input event Obs(x: real 0..1, m: Mode)",
           "output event Go(mode: Mode, score: real 0..1)", ""]
    i = 0
    block = 12
    while len(out) + block <= lines:
        out += [f"event E{i}(k: int 0..LIMIT)", f"scenario S{i} {{", "  loop {", f"    request E{i}(1)",
                f"    wait E{i} as e if e.k < LIMIT", "  }", "}", f"rule R{i} {{",
                f"  when Obs as o if o.x > 0.{i % 9 + 1} and o.m == Busy", "  block Go(Idle)", "}", ""]
        i += 1
    return "\n".join(out) + "\n"


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


async def latencies(path: Path, text: str, edits: int, debounce: float) -> list[float]:
    """Milliseconds from each didChange to the diagnostics of its version."""
    client = LanguageClient("lsp-bench", "1")
    published: dict[int, asyncio.Event] = {}
    counts: dict[int, int] = {}

    @client.feature(T.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
    def on_diagnostics(params: T.PublishDiagnosticsParams) -> None:
        if params.version is not None:
            counts[params.version] = len(params.diagnostics)
            published.setdefault(params.version, asyncio.Event()).set()

    await client.start_io(sys.executable, "-m", "bpc", "lsp")
    await client.initialize_async(T.InitializeParams(capabilities=T.ClientCapabilities(), process_id=None,
                                                     initialization_options={"bpc": {"debounce": debounce,
                                                                                     "checkOnSave": False}}))
    client.initialized(T.InitializedParams())
    uri = uri_of(str(path))
    client.text_document_did_open(T.DidOpenTextDocumentParams(T.TextDocumentItem(uri, "bp", 1, text)))
    await asyncio.wait_for(published.setdefault(1, asyncio.Event()).wait(), 60)
    lines = text.split("\n")
    row = next(i for i in range(len(lines) // 2, len(lines)) if "request E" in lines[i])
    col = lines[row].index("(") + 1
    out: list[float] = []
    for k in range(edits):
        version = k + 2
        new = "true" if k % 2 == 0 else "1"           # a bool where an int is expected, then repaired
        old_len = 1 if k % 2 == 0 else 4
        change = T.TextDocumentContentChangePartial(T.Range(T.Position(row, col), T.Position(row, col + old_len)), new)
        done = published.setdefault(version, asyncio.Event())
        t0 = time.perf_counter()
        client.text_document_did_change(T.DidChangeTextDocumentParams(
            T.VersionedTextDocumentIdentifier(version, uri), [change]))
        await asyncio.wait_for(done.wait(), 60)
        out.append((time.perf_counter() - t0) * 1000)
        want_errors = k % 2 == 0
        if (counts[version] > 0) != want_errors:
            raise SystemExit(f"edit {k}: expected {'a' if want_errors else 'no'} diagnostic, got {counts[version]}")
    await client.shutdown_async(None)
    client.exit(None)
    await client.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lines", type=int, default=500)
    ap.add_argument("--edits", type=int, default=40)
    args = ap.parse_args(argv)
    text = program(args.lines)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.bp"
        path.write_text(text)
        inproc, inproc_incremental = [], []
        parser = IncrementalParser()
        analyze(text, str(path), Settings(), parser)
        for k in range(10):
            t0 = time.perf_counter()
            analyze(text, str(path), Settings())
            inproc.append((time.perf_counter() - t0) * 1000)
            edited = text.replace("request E3(1)", f"request E3({k % 2})")
            t0 = time.perf_counter()
            analyze(edited, str(path), Settings(), parser)
            inproc_incremental.append((time.perf_counter() - t0) * 1000)
        rows = [(f"server, debounce {DEFAULT_DEBOUNCE:g} s (default)",
                 asyncio.run(latencies(path, text, args.edits, DEFAULT_DEBOUNCE))),
                ("server, no debounce", asyncio.run(latencies(path, text, args.edits, 0.0))),
                ("front end in process, whole parse", inproc),
                ("front end in process, incremental", inproc_incremental)]
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"didChange -> publishDiagnostics, {text.count(chr(10))}-line program, {args.edits} edits "
          f"(target {TARGET_MS:g} ms; {os.cpu_count()} cores, load average {load}: timings on a shared machine "
          "are noisy)")
    print(f"{'':36} {'median ms':>10} {'p95 ms':>8} {'max ms':>8}")
    for label, xs in rows:
        print(f"{label:36} {statistics.median(xs):10.1f} {percentile(xs, 0.95):8.1f} {max(xs):8.1f}")
    default = rows[0][1]
    verdict = "met" if percentile(default, 0.95) <= TARGET_MS else "missed"
    print(f"target {TARGET_MS:g} ms at p95 with the default debounce: {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
