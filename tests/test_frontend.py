"""Golden tests of the front end (Black-style: one file per case under tests/cases/).

A case file holds a `.bp` program, then a line `# expect:`, then the expected text, every line of
it commented out with `# ` so the case file itself stays a valid `.bp` file (run
`bpc check tests/cases/errors/NAME.bp --front-end-only` to see the same diagnostics).

- ``cases/ast/*.bp`` and ``cases/language/*.bp``: the program must parse *and* check; the expected
  text is :func:`bpc.compiler.astdump.dump` of its AST.
- ``cases/errors/*.bp``: the program must fail; the expected text is the rendered diagnostics,
  exactly as `bpc check` prints them (no colour).  A line `# set: NAME=VALUE` in the program passes
  `--set NAME=VALUE`.

Run with ``BPC_UPDATE_GOLDENS=1`` to rewrite every expectation from the current output (then review
the diff: that is the point).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from bpc.compiler.astdump import dump
from bpc.compiler.diagnostics import CompileError, Sources, render_all
from bpc.compiler.frontend import check_source
from bpc.compiler.parse import parse
from bpc.compiler.semantics import parse_override
from bpc.compiler.types import Value

CASES = Path(__file__).resolve().parent / "cases"
MARK = "# expect:"
UPDATE = os.environ.get("BPC_UPDATE_GOLDENS") == "1"
REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "reference.md"   # the normative language reference


def split_case(path: Path) -> tuple[str, str | None]:
    """(program, expected text or None when the file has no `# expect:` section yet)."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.rstrip("\r\n") == MARK:
            expected = []
            for exp in lines[i + 1:]:
                exp = exp.rstrip("\r\n")
                if not exp.startswith("#"):
                    raise ValueError(f"{path}: every line after `{MARK}` must start with `#`: {exp!r}")
                expected.append(exp[2:] if exp.startswith("# ") else exp[1:])
            return "".join(lines[:i]), "\n".join(expected).rstrip("\n")
    return text, None


def write_case(path: Path, program: str, actual: str) -> None:
    body = program if program.endswith("\n") else program + "\n"
    commented = "\n".join(f"# {line}" if line else "#" for line in actual.splitlines())
    path.write_text(f"{body}{MARK}\n{commented}\n", encoding="utf-8")


def overrides_of(program: str) -> dict[str, Value]:
    out: dict[str, Value] = {}
    for m in re.finditer(r"^# set: *(\w+)=(\S+)\s*$", program, re.M):
        out[m.group(1)] = parse_override(m.group(2))
    return out


def cases(kind: str) -> list[Path]:
    return sorted((CASES / kind).glob("*.bp"))


def _compare(path: Path, program: str, expected: str | None, actual: str) -> None:
    if UPDATE:
        if expected != actual:
            write_case(path, program, actual)
        return
    assert expected is not None, f"{path.name} has no `{MARK}` section; run with BPC_UPDATE_GOLDENS=1"
    assert actual == expected, f"{path.name}: output differs from the golden (BPC_UPDATE_GOLDENS=1 rewrites it)"


def render_errors(program: str, name: str) -> str:
    try:
        checked = check_source(program, name, overrides_of(program))
    except CompileError as exc:
        diags = sorted(exc.diagnostics, key=lambda d: (d.span.file, d.span.line, d.span.column))
        return render_all(diags, Sources({name: program}), color=False)
    raise AssertionError(f"{name} was expected to fail but checked fine "
                         f"({len(checked.events)} events, {len(checked.scenarios)} scenarios)")


# ---------------------------------------------------------------- goldens

@pytest.mark.parametrize("path", cases("ast") + cases("language"), ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_ast_golden(path: Path) -> None:
    program, expected = split_case(path)
    module = parse(program, path.name)
    check_source(program, path.name, overrides_of(program))  # must check too: a checked AST
    _compare(path, program, expected, dump(module))


@pytest.mark.parametrize("path", cases("errors"), ids=lambda p: p.stem)
def test_error_golden(path: Path) -> None:
    program, expected = split_case(path)
    actual = render_errors(program, path.name)
    _compare(path, program, expected, actual)


# ---------------------------------------------------------------- properties of the whole corpus

BAD_WORDS = re.compile(r"\b(?:NAME|NUMBER|STRING|LBRACE|RBRACE|LPAR|RPAR|LSQB|RSQB|COMMA|COLON|_NL|"
                       r"SEMICOLON|ARROW|DOTDOT|COMP_OP|\$END|__ANON\w*)\b|unexpected the\b|None|\bTree\(|Token\(")


@pytest.mark.parametrize("path", cases("errors"), ids=lambda p: p.stem)
def test_error_text_is_for_people(path: Path) -> None:
    """Every diagnostic: file:line:col header, a quoted line and caret, no token names, no doubled quotes."""
    program, _ = split_case(path)
    try:
        check_source(program, path.name, overrides_of(program))
    except CompileError as exc:
        diags = exc.diagnostics
    else:  # pragma: no cover - test_error_golden reports this
        pytest.fail(f"{path.name} checked fine")
    for d in diags:
        text = render_all([d], Sources({path.name: program}), color=False)
        header = text.splitlines()[0]
        where = r":\d+:\d+" if d.span.line > 0 else ""   # line 0: about the command line, not a place
        assert re.match(rf"{re.escape(path.name)}{where}: (error|warning)\[[a-z-]+\]: \S", header), header
        assert "``" not in text, f"{path.name}: doubled backticks in\n{text}"
        prose = re.sub(r"`[^`]*`", "", text)           # placeholders such as `state NAME` are fine in quotes
        assert not BAD_WORDS.search(prose), f"{path.name}: a token name in\n{text}"
        if d.span.line > 0:
            assert "^" in text, f"{path.name}: no caret under the source\n{text}"
            assert d.span.column >= 1
        for hint in d.help:
            assert hint.strip() and hint.strip() not in ("help", "fix it"), hint
        assert text.count("`") % 2 == 0, f"{path.name}: unbalanced backticks in\n{text}"


def test_enough_error_cases() -> None:
    paths = cases("errors")
    assert len(paths) >= 45
    codes: set[str] = set()
    for p in paths:
        program, _ = split_case(p)
        try:
            check_source(program, p.name, overrides_of(program))
        except CompileError as exc:
            codes.update(d.code for d in exc.diagnostics)
    assert len(codes) >= 30, sorted(codes)


def test_every_reference_example_is_a_case() -> None:
    """Each fenced code block of docs/reference.md appears, line by line, in some tests/cases/language file."""
    doc = REFERENCE
    corpus = "\n".join(split_case(p)[0] for p in cases("language"))
    have = {line.strip() for line in corpus.splitlines()}
    blocks = re.findall(r"```\n(.*?)```", doc.read_text(encoding="utf-8"), re.S)
    assert blocks
    missing = [line.strip() for b in blocks for line in b.splitlines()
               if line.strip() and line.strip() not in have]
    assert not missing, "docs/reference.md lines not covered by tests/cases/language: " + repr(missing)


def test_empty_and_comment_only_files_are_fine() -> None:
    for text in ("", "\n", "# only a comment\n", "   \n\n# a\n  # b", ";", "\n;\n"):
        assert check_source(text, "e.bp").module.decls == ()


def test_case_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "x.bp"
    write_case(path, "event A\n", "event A\n\n  indented")
    assert split_case(path) == ("event A\n", "event A\n\n  indented")
