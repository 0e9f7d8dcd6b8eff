"""Fuzzing: mutated programs never crash the front end, and hostile ones never crash the checker.

Front end: seeds are the shipped rules and the golden AST cases; each example deletes, duplicates,
swaps or replaces a few tokens or characters, or inserts random ones.  Whatever comes out,
`check_source` either returns or raises `CompileError` (with diagnostics that render), and `bpc check
--front-end-only` exits 0 or 2, printing `file:line:col: error[...]` when it exits 2.

Whole checker (issue 13): hostile programs from tests/fuzz_offline.py (wide int domains, hundreds of
instances, non-linear guards, long flat and deep chains, huge `repeat`s, missing imports, extreme
`--set` values), run by `bpc check` under small bounds in a forked child with an address-space limit:
the exit is 0, 1, 2 or 3, never 70, no traceback, no kill, and the run ends within its `--timeout`
plus a slack.  A fixed list covers each hostile kind once; a few random ones follow.  The offline run
of 10,000 is `python -m tests.fuzz_offline --n 10000`.
"""

from __future__ import annotations

import contextlib
import io
import random
import re
import tempfile
from pathlib import Path

import pytest
from fuzz_offline import Bounds, Case, Run, hostile_case, run_case, supports, warm_up
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from bpc.cli import main
from bpc.compiler.diagnostics import CompileError, Sources, render_all
from bpc.compiler.frontend import check_source

ROOT = Path(__file__).resolve().parent.parent
MARK = "# expect:"


def _program(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    return text.split(f"\n{MARK}\n", 1)[0] + "\n" if f"\n{MARK}\n" in text else text


CORPUS = [p for p in (ROOT / "tests" / "corpus").glob("*.bp") if "\n# xfail:" not in p.read_text(encoding="utf-8")]
SEEDS = sorted({_program(p) for p in [*(ROOT / "rules").rglob("*.bp"),
                                      *(ROOT / "tests" / "cases" / "ast").glob("*.bp"),
                                      *(ROOT / "tests" / "cases" / "language").glob("*.bp"),
                                      *CORPUS]})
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


# -- the whole checker on hostile programs -------------------------------------------------------------

IN_SUITE = Bounds(timeout=1.0, max_states=1000, max_memory="512M", address_space=512 << 20, slack=6.0)


HOSTILE: dict[str, Case] = {
    "pick-1e9": Case("event Pick(i: int 0..1000000000)\nscenario R { request Pick(3) }\n"
                     "scenario W { wait Pick(7) }\n"),
    "int-10e12": Case("event Pick(i: int 0..10**12)\nscenario R { request Pick(3) }\n"),
    "int-10e1000": Case("event Pick(i: int 0..10**1000)\nscenario R { request Pick(3) }\n"),
    "var-10e9": Case("event A\nscenario C { var x: int 0..10**9 = 0\n  loop { wait A; x = x + 1 } }\n"
                     "scenario R { loop { request A } }\n"),
    "watchers-31": Case("const N = 31\nevent Go\nevent E(i: int 0..N-1)\n"
                        "scenario W(i: 0..N-1) { wait Go; wait Go; request E(i) }\nscenario G { request Go }\n"),
    "watchers-300": Case("const N = 300\nevent E(i: int 0..N-1)\nscenario W(i: 0..N-1) { request E(i) }\n"),
    "counters-30": Case("const N = 30\nevent E(i: int 0..N-1)\nscenario C(i: 0..N-1) { repeat 2 { request E(i) } }\n"),
    "counters-18": Case("const N = 18\nevent E(i: int 0..N-1)\nscenario C(i: 0..N-1) { repeat 2 { request E(i) } }\n"),
    "square-nonlinear": Case("enum A { L, R }\ninput event Obs(x: real 0..1)\noutput event Act(a: A, score: real 0..1)\n"
                             "dnn P: Obs -> Act\nrule R1 { when Obs as o if o.x ** 2 > 4 block Act }\n"),
    "exp-log": Case("enum A { L, R }\ninput event Obs(x: real 0..1, y: real 0..1)\n"
                    "output event Act(a: A, score: real 0..1)\ndnn P: Obs -> Act\n"
                    "rule R1 { when Obs as o if exp(o.x) > 100 block Act(L) }\n"
                    "rule R2 { when Obs as o if log(o.y + 1) * o.x < 0.2 block Act(R) }\n"),
    "or-50": Case("enum A { L, R }\ninput event Obs(v: real[50] 0..1)\noutput event Act(a: A, score: real 0..1)\n"
                  "dnn P: Obs -> Act\nrule W { when Obs as o if "
                  + " or ".join(f"o.v[{i}] > 0.5" for i in range(50)) + " block Act(L) }\n"),
    "independent-20": Case("enum A { L, R }\ninput event Obs(v: real[20] 0..1)\n"
                           "output event Act(a: A, score: real 0..1)\ndnn P: Obs -> Act\n"
                           + "".join(f"rule P{i} {{ when Obs as o if o.v[{i}] > 0.5 block Act(L) }}\n"
                                     for i in range(20))),
    "flat-sum-100": Case("const C = " + "+".join(["1"] * 100) + "\nevent A(i: int 0..3)\n"
                         "scenario S { request A(C % 4) }\n"),
    "flat-and-150": Case("const C = " + " and ".join(["true"] * 150) + "\nevent A\nscenario S { if C { request A } }\n"),
    "deep-parens-1000": Case("const C = " + "(" * 1000 + "1" + ")" * 1000 + "\nevent A\nscenario S { request A }\n"),
    "repeat-1e6": Case("event A\nscenario R { repeat 1000000 { request A } }\n"),
    "repeat-1e12": Case("event A\nscenario R { repeat 10**12 { request A } }\n"),
    "set-1e400": Case("const N = 3\nevent A\nscenario R { repeat N { request A } }\n", args=("--set", "N=1e400")),
    "import-missing": Case('import "missing.bp"\nevent A\nscenario S { request A }\n'),
    "import-cycle": Case('import "a.bp"\nevent A\nscenario S { request A }\n',
                         files=(("a.bp", 'import "b.bp"\nevent FromA\n'), ("b.bp", 'import "a.bp"\nevent FromB\n'))),
    "dev-zero": Case("", path="/dev/zero"),
    "real-local": Case("input event S(temp: real 0..100)\nevent Alarm\n"
                       "scenario T { var total: real = 0\n  loop { s = wait S; total = total + s.temp\n"
                       "    if total > 100 { assert false } } }\n"),
}
FAILS_TODAY: dict[str, str] = {}   # hostile programs that still fail (none since issue 13 landed)


@pytest.fixture(scope="module")
def max_memory() -> bool:
    """Warm this process up before forking, and say whether `--max-memory` exists yet."""
    warm_up()
    return supports("--max-memory")


@pytest.fixture(scope="module")
def hostile_runs(max_memory: bool) -> dict[str, Run]:
    """Every fixed hostile program started at once: those that overrun their bound then cost the suite
    one slack, not one each."""
    return {name: Run(case, IN_SUITE, max_memory) for name, case in HOSTILE.items()}


def _hostile(name: str) -> object:
    reason = FAILS_TODAY.get(name)
    return pytest.param(name, id=name, marks=[pytest.mark.xfail(strict=True, reason=reason)] if reason else [])


@pytest.mark.parametrize("name", [_hostile(n) for n in HOSTILE])
def test_hostile_program_stays_in_bounds(name: str, hostile_runs: dict[str, Run]) -> None:
    outcome = hostile_runs[name].finish()
    assert not outcome.problems, (outcome.problems, outcome.stderr[-3000:])


@settings(max_examples=20, derandomize=True, deadline=None, database=None, phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.randoms(use_true_random=False))
def test_hostile_mutants_stay_in_bounds(max_memory: bool, rng: random.Random) -> None:
    case = hostile_case(rng)
    outcome = run_case(case, IN_SUITE, max_memory)
    assert not outcome.problems, (case, outcome.problems, outcome.stderr[-3000:])
