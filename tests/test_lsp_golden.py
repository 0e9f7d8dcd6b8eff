"""Language-server goldens: for shipped programs, what the index resolves every name to (each
occurrence, line:col and the symbol), and what hover says on every declared symbol, in
tests/golden/lsp/NAME.out.  Set BPC_UPDATE_GOLDENS=1 to rewrite after an intended change."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bpc.lsp.analysis import analyze
from bpc.lsp.hover import describe
from bpc.lsp.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "lsp"
CASES = ["rules/turtlebot/conflict.bp", "rules/examples/philosophers.bp", "rules/turtlebot/conservative_modifier.bp",
         "rules/aurora/scavenger_modifier.bp"]
UPDATE = os.environ.get("BPC_UPDATE_GOLDENS") == "1"


def dump(rel: str) -> str:
    path = ROOT / rel
    a = analyze(path.read_text(encoding="utf-8"), str(path), Settings())
    assert a.index is not None and a.checked is not None, a.diagnostics
    ix = a.index
    out = [f"# {rel}: {len(ix.symbols)} symbols, {len(ix.occurrences)} occurrences", "", "## occurrences"]
    for o in ix.occurrences:
        out.append(f"{o.span.line}:{o.span.column}-{o.span.end_column} {'decl' if o.is_decl else 'ref '} "
                   + "/".join(o.key))
    out += ["", "## hover"]
    for key in sorted(ix.symbols):
        out += ["", f"### {'/'.join(key)}", describe(a, ix.symbols[key])]
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("rel", CASES, ids=lambda r: Path(r).stem)
def test_index_and_hover(rel: str) -> None:
    got = dump(rel)
    expected = GOLDEN / (Path(rel).stem + ".out")
    if UPDATE or not expected.exists():
        expected.write_text(got, encoding="utf-8")
    assert got == expected.read_text(encoding="utf-8")
