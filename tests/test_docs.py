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


# ------------------------------------------------------------------ a clone is self-contained

ROOT = DOCS.parent
SKIP_DIRS = {".git", ".venv", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache", ".hypothesis",
             "build", "dist", "out", "models", "figures"}
TEXT_SUFFIXES = {".py", ".md", ".bp", ".lark", ".toml", ".json", ".txt", ".cfg", ".yml", ".yaml", ""}
# spelled in pieces so that this file does not match itself
OUTSIDE = re.compile("|".join([r"shared/" + "design", r"\.\./" + "shared", r"shared/" + "seeds",
                               r"\b(?:LANGUAGE|ARCHITECTURE|TECHNIQUES|CASESTUDIES)\." + "md"]))
DOC_REF = re.compile(r"docs/([a-z0-9_-]+\.md)(?: §(\d+|[A-C]))?")


def _texts() -> list[tuple[Path, str]]:
    out = []
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]) or not path.is_file():
            continue
        if path.suffix not in TEXT_SUFFIXES and path.parent.name != "editors" and "editors" not in rel.parts:
            continue
        try:
            out.append((rel, path.read_text(encoding="utf-8")))
        except (UnicodeDecodeError, OSError):
            continue
    return out


def test_no_reference_points_outside_the_repository() -> None:
    """Docstrings, comments, tests and docs cite docs/ in the repository, never the design documents
    beside it: a clone must be self-contained."""
    texts = _texts()
    assert any(rel == Path("tests/test_docs.py") for rel, _ in texts)      # the walk really saw the tree
    hits = [f"{rel}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}"
            for rel, text in texts for m in OUTSIDE.finditer(text)]
    assert not hits, "references to files outside the repository:\n" + "\n".join(hits)


def test_docs_references_exist() -> None:
    """Every `docs/NAME.md` cited exists, and a cited section (`docs/reference.md §12`) is a heading there."""
    bad = []
    for rel, text in _texts():
        for m in DOC_REF.finditer(text):
            page = DOCS / m.group(1)
            if not page.exists():
                bad.append(f"{rel}: {m.group(0)} (no such page)")
            elif m.group(2) and not re.search(rf"^## {re.escape(m.group(2))}\. ", page.read_text(encoding="utf-8"),
                                              re.M):
                bad.append(f"{rel}: {m.group(0)} (no such section)")
    assert not bad, "\n".join(bad)
