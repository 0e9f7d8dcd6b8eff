"""Fuzzing the front end: mutated programs never crash it.

Seeds are the shipped rules and the golden AST cases; each example deletes, duplicates, swaps or
replaces a few tokens or characters, or inserts random ones.  Whatever comes out, `check_source`
either returns or raises `CompileError` (with diagnostics that render), and `bpc check
--front-end-only` exits 0 or 2, printing `file:line:col: error[...]` when it exits 2.
"""

from __future__ import annotations

import contextlib
import io
import re
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bpc.cli import main
from bpc.compiler.diagnostics import CompileError, Sources, render_all
from bpc.compiler.frontend import check_source

ROOT = Path(__file__).resolve().parent.parent
MARK = "# expect:"


def _program(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    return text.split(f"\n{MARK}\n", 1)[0] + "\n" if f"\n{MARK}\n" in text else text


SEEDS = sorted({_program(p) for p in [*(ROOT / "rules").rglob("*.bp"),
                                      *(ROOT / "tests" / "cases" / "ast").glob("*.bp"),
                                      *(ROOT / "tests" / "cases" / "language").glob("*.bp")]})
TOKEN = re.compile(r'"(?:[^"\\\n]|\\.)*"|#[^\n]*|[A-Za-z_][A-Za-z0-9_]*|\d+(?:\.\d+)?(?:[eE][+-]?\d+)?|'
                   r"\.\.|->|\*\*|[<>=!]=|\s+|.", re.S)
VOCAB = ["scenario", "rule", "event", "input", "output", "enum", "const", "set", "dnn", "modifier",
         "property", "state", "on", "do", "modify", "pick", "else", "as", "if", "then", "request", "wait",
         "block", "until", "var", "loop", "repeat", "break", "assert", "when", "except", "or", "and", "not",
         "is", "priority", "hot", "replay", "any", "bool", "int", "real", "true", "false", "strategy",
         "environment", "{", "}", "(", ")", "[", "]", ",", ":", ";", "=", "==", "->", "..", ".", "+", "-",
         "*", "/", "%", "**", "<", "<=", "\n", "_", "0", "1", "-1", "0.5", "1e-3", "99999", '"s"', "x",
         "Left", "Observe", "Act", "A", "# c\n", "1e999", "10 ** 10 ** 10", "exp(1000)"]
CHARS = st.characters(codec="utf-8", exclude_categories=("Cs",)) | st.sampled_from(
    list("{}()[],;:=<>!&|'\"`#\\\n\t .-+*/%_0123456789") + ["→", "≤", "“", "\x00", "\r", "\u00a0"])


@st.composite
def mutated(draw: st.DrawFn) -> str:
    text = draw(st.sampled_from(SEEDS))
    for _ in range(draw(st.integers(1, 4))):
        level = draw(st.sampled_from(["token", "token", "char", "char", "line"]))
        if level == "line":                          # whole lines: duplicated declarations, lost braces...
            lines = text.split("\n")
            i = draw(st.integers(0, max(len(lines) - 1, 0)))
            j = draw(st.integers(0, max(len(lines) - 1, 0)))
            op = draw(st.sampled_from(["delete", "duplicate", "move"]))
            if op == "delete":
                del lines[i]
            elif op == "duplicate":
                lines.insert(j, lines[i])
            else:
                lines.insert(j, lines.pop(i))
            text = "\n".join(lines)
        elif level == "token":
            toks = TOKEN.findall(text) or [""]
            i = draw(st.integers(0, len(toks) - 1))
            op = draw(st.sampled_from(["delete", "duplicate", "swap", "replace", "insert"]))
            if op == "delete":
                del toks[i]
            elif op == "duplicate":
                toks.insert(i, toks[i])
            elif op == "swap" and i + 1 < len(toks):
                toks[i], toks[i + 1] = toks[i + 1], toks[i]
            elif op == "replace":
                toks[i] = draw(st.sampled_from(VOCAB + toks))
            else:
                toks.insert(i, " " + draw(st.sampled_from(VOCAB)) + " ")
            text = "".join(toks)
        else:                                        # character level
            i = draw(st.integers(0, max(len(text) - 1, 0)))
            op = draw(st.sampled_from(["delete", "duplicate", "swap", "insert"]))
            if op == "delete":
                text = text[:i] + text[i + 1:]
            elif op == "duplicate":
                text = text[:i] + text[i:i + 1] * 2 + text[i + 1:]
            elif op == "swap":
                text = text[:i] + text[i + 1:i + 2] + text[i:i + 1] + text[i + 2:]
            else:
                text = text[:i] + draw(st.text(CHARS, min_size=1, max_size=3)) + text[i:]
    return text


FUZZ = settings(max_examples=300, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FUZZ
@given(mutated())
def test_check_source_never_crashes(text: str) -> None:
    try:
        check_source(text, "fuzz.bp")
    except CompileError as exc:
        assert exc.diagnostics, "a CompileError without diagnostics"
        assert any(d.severity == "error" for d in exc.diagnostics)
        lines = max(1, len(text.splitlines()) + 1)
        for d in exc.diagnostics:
            assert 1 <= d.span.line <= lines, (d, text)
            assert d.span.column >= 1, d
        rendered = render_all(exc.diagnostics, Sources({"fuzz.bp": text}), color=False)
        assert re.search(r"^fuzz\.bp:\d+:\d+: error\[[a-z-]+\]: ", rendered, re.M), rendered


@FUZZ
@given(mutated())
def test_cli_exit_codes(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.bp"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["check", str(path), "--front-end-only"])
        assert code in (0, 2), (code, err.getvalue(), text)
        if code == 2:
            assert re.search(rf"^{re.escape(str(path))}:\d+:\d+: error\[", err.getvalue(), re.M), err.getvalue()


def test_seeds_are_valid() -> None:
    assert len(SEEDS) > 20
    for text in SEEDS:
        check_source(text, "seed.bp")
