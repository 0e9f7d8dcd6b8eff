"""Every ```bp block in docs/ is a complete program that `bpc check` accepts (the docs cannot rot)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bpc.compiler.frontend import check_source
from bpc.compiler.lower import lower

DOCS = Path(__file__).resolve().parent.parent / "docs"
BLOCK = re.compile(r"```bp\n(.*?)```", re.S)


def _snippets() -> list[tuple[str, str]]:
    out = []
    for md in sorted(DOCS.rglob("*.md")):
        for k, m in enumerate(BLOCK.finditer(md.read_text(encoding="utf-8"))):
            out.append((f"{md.relative_to(DOCS)}#{k}", m.group(1)))
    return out


SNIPPETS = _snippets()


def test_docs_have_snippets() -> None:
    assert len(SNIPPETS) >= 8


@pytest.mark.parametrize("name,src", SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_snippet_checks(name: str, src: str) -> None:
    lower(check_source(src, name))
