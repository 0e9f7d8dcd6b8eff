"""Editor support: the Pygments lexer (bpc/pygments_lexer.py) and the VS Code extension (editors/vscode).

Both are checked against the grammar: every reserved word of grammar/bp.lark must be highlighted as a
keyword by each of them, so neither can drift from the language.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import pytest

pygments = pytest.importorskip("pygments")

from pygments.lexers import find_plugin_lexers, get_lexer_by_name, get_lexer_for_filename  # noqa: E402
from pygments.token import Error, Keyword, Name, Number, Operator, String, Token, _TokenType  # noqa: E402

from bpc import pygments_lexer as pl  # noqa: E402
from bpc.pygments_lexer import BpLexer  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
VSCODE = ROOT / "editors" / "vscode"
TM_PATH = VSCODE / "syntaxes" / "bp.tmLanguage.json"

# valid sources: they must lex without a single Error token
VALID_FILES = sorted(
    [*ROOT.glob("rules/**/*.bp"), *ROOT.glob("tests/cases/ast/**/*.bp"), *ROOT.glob("tests/golden/**/*.bp"),
     *ROOT.glob("tests/cases/language/s12_*.bp"),
     *(p for p in ROOT.glob("tests/cases/imports/**/*.bp") if "errors" not in p.parts)]
)
# invalid on purpose: only the round trip is checked
ERROR_FILES = sorted(ROOT.glob("tests/cases/errors/**/*.bp"))


def _ids(paths: list[Path]) -> list[str]:
    return [str(p.relative_to(ROOT)) for p in paths]


def grammar_keywords() -> set[str]:
    """The reserved words of the grammar: its quoted string terminals that are words."""
    text = re.sub(r"//[^\n]*", "", (ROOT / "grammar" / "bp.lark").read_text())
    literals = re.findall(r'"((?:[^"\\]|\\.)*)"', text)
    return {lit for lit in literals if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", lit)}


def doc_programs() -> list[str]:
    """The ```bp code blocks of the user guide."""
    return re.findall(r"```bp\n(.*?)```", (ROOT / "docs" / "language.md").read_text(), re.DOTALL)


def lex(text: str) -> list[tuple[_TokenType, str]]:
    """Raw tokens of ``text`` (no newline stripping or adding)."""
    return [(t, v) for _, t, v in BpLexer().get_tokens_unprocessed(text)]


def types_of(text: str) -> dict[str, _TokenType]:
    """The token type of each non-blank token value (its first occurrence)."""
    out: dict[str, _TokenType] = {}
    for t, v in lex(text):
        if v.strip():
            out.setdefault(v, t)
    return out


# ---------------------------------------------------------------- Pygments: registration


def test_entry_point_registers_the_lexer() -> None:
    eps = [ep for ep in entry_points(group="pygments.lexers") if ep.name == "bp"]
    assert eps, "run `pip install -e .` so the pygments.lexers entry point is registered"
    assert eps[0].load() is BpLexer
    assert BpLexer in list(find_plugin_lexers())
    assert BpLexer.aliases == ["bp", "bpc"] and BpLexer.filenames == ["*.bp"]


def test_lexer_found_by_alias_and_filename() -> None:
    assert isinstance(get_lexer_by_name("bpc"), BpLexer)
    assert isinstance(get_lexer_for_filename("rules/turtlebot/plain.bp"), BpLexer)
    # Pygments looks at its own lexers before plugins; recent releases give `bp` to Android's
    # Soong (Android.bp) lexer, so `-l bp` reaches ours only where that one is absent.
    by_bp = get_lexer_by_name("bp")
    assert isinstance(by_bp, BpLexer) or type(by_bp).__name__ == "SoongLexer"


def _pygmentize() -> str:
    exe = Path(sys.executable).with_name("pygmentize")
    found = str(exe) if exe.exists() else shutil.which("pygmentize")
    if not found:
        pytest.skip("pygmentize is not installed")
    return found


@pytest.mark.parametrize("args", [["-l", "bpc"], []], ids=["by-alias", "by-filename"])
def test_pygmentize_command(args: list[str]) -> None:
    src = ROOT / "rules" / "turtlebot" / "obstacle_ahead.bp"
    out = subprocess.run([_pygmentize(), *args, "-f", "raw", str(src)],
                         capture_output=True, text=True, check=True, timeout=60).stdout
    assert "Token.Keyword.Declaration\t'rule'" in out
    assert "Token.Name.Builtin\t'min'" in out
    assert "Token.Error" not in out
    html = subprocess.run([_pygmentize(), *args, "-f", "html", str(src)],
                          capture_output=True, text=True, check=True, timeout=60).stdout
    assert '<span class="kd">rule</span>' in html


def test_pygmentize_names_the_lexer() -> None:
    out = subprocess.run([_pygmentize(), "-N", "x.bp"], capture_output=True, text=True, check=True,
                         timeout=60).stdout
    assert out.strip() == "bp"


# ---------------------------------------------------------------- Pygments: the repository's sources


@pytest.mark.parametrize("path", VALID_FILES, ids=_ids(VALID_FILES))
def test_valid_sources_lex_cleanly(path: Path) -> None:
    text = path.read_text()
    tokens = lex(text)
    assert "".join(v for _, v in tokens) == text
    errors = [v for t, v in tokens if t in Error]
    assert not errors, f"Error tokens {errors!r}"
    assert all(v for _, v in tokens), "no empty tokens"


@pytest.mark.parametrize("path", ERROR_FILES, ids=_ids(ERROR_FILES))
def test_invalid_sources_round_trip(path: Path) -> None:
    text = path.read_text()
    assert "".join(v for _, v in lex(text)) == text


def test_guide_programs_lex_cleanly() -> None:
    programs = doc_programs()
    assert len(programs) >= 5
    for text in programs:
        tokens = lex(text)
        assert "".join(v for _, v in tokens) == text
        assert not [v for t, v in tokens if t in Error]


def test_get_tokens_round_trips_with_default_options() -> None:
    text = (ROOT / "rules" / "examples" / "philosophers.bp").read_text()
    lexer = get_lexer_by_name("bpc", stripnl=False, ensurenl=False)
    assert "".join(v for _, v in lexer.get_tokens(text)) == text


# ---------------------------------------------------------------- Pygments: token types


def test_basic_token_types() -> None:
    src = ('const FRONT = 0.22  # x\n'
           'const EPS = 1e-3\n'
           'scenario Main { assert min(1, 2) < 3 and not false, "a" }\n')
    toks = lex(src)
    assert (Keyword.Declaration, "scenario") in toks
    assert (Name.Class, "Main") in toks
    assert (Token.Comment.Single, "# x") in toks
    assert (Number.Float, "0.22") in toks and (Number.Float, "1e-3") in toks
    assert (Number.Integer, "3") in toks
    assert (Name.Builtin, "min") in toks
    assert (Name.Constant, "FRONT") in toks
    assert (Operator.Word, "and") in toks and (Operator.Word, "not") in toks
    assert (Keyword.Constant, "false") in toks
    assert (Keyword, "assert") in toks
    strings = "".join(v for t, v in toks if t in String)
    assert strings == '"a"'


def test_string_escapes_and_hashes() -> None:
    toks = lex(r'dnn P: O -> A { model "a#b \"q\" \\ p.pt" }' + "\n")
    assert (String.Escape, r"\"") in toks and (String.Escape, "\\\\") in toks
    assert not [v for t, v in toks if t in Token.Comment]
    assert "".join(v for t, v in toks if t in String) == r'"a#b \"q\" \\ p.pt"'


@pytest.mark.parametrize("src, value, expected", [
    ("scenario S {}", "S", Name.Class),
    ("property P {}", "P", Name.Class),
    ("modifier M {}", "M", Name.Class),
    ("rule R { block A }", "R", Name.Class),
    ("event Tick", "Tick", Name.Class),
    ("input event Obs(x: real)", "Obs", Name.Class),
    ("enum Side { Left, Right }", "Side", Name.Class),
    ("enum Side { Left, Right }", "Left", Name.Constant),
    ("set Moves = A, B", "Moves", Name.Class),
    ("dnn Policy: O -> A", "Policy", Name.Function),
    ("dnn Policy: O -> A { select argmax }", "select", Name.Attribute),
    ("dnn Policy: O -> A {\n  layers 3, 32,\n    2\n  output linear\n}", "output", Name.Attribute),
    ("const N = 3", "N", Name.Constant),
    ("environment turtlebot", "turtlebot", Name.Namespace),
    ("scenario S { var n: int 0..2 = 0 }", "n", Name.Variable),
    ("scenario S { state idle { on T -> go } }", "idle", Name.Label),
    ("scenario S { state idle { on T -> go } }", "go", Name.Label),
    ("scenario S { state a { on T as t if t.x > 1\n      and t.y < 2 do n = 1 -> b } }", "b", Name.Label),
    ("scenario S { state a { on T\n request X\n } }", "request", Keyword),
    ("rule R { when O as o if o.lidar[3] > 0.5 block A }", "o", Name.Variable),
    ("rule R { when O as o if o.lidar[3] > 0.5 block A }", "lidar", Name.Attribute),
    ("const X = max(1, 2)", "max", Name.Builtin),
    ("const X = len", "len", Name),
    ("event E(x: int 0..N-1)", "..", Operator),
    ("modifier M { state s { modify A as a -> pick A as b if b.score >= 1 else a } }", "->", Operator),
    ("scenario S { request A priority 1 hot }", "hot", Keyword),
])
def test_declared_names_and_context(src: str, value: str, expected: _TokenType) -> None:
    got = types_of(src)
    assert got[value] is expected, f"{value!r}: {got[value]} in {src!r}"


def test_ranges_are_not_floats() -> None:
    toks = [(t, v) for t, v in lex("event E(x: int 0..3, y: real -1..1.5)") if v.strip()]
    assert (Number.Integer, "0") in toks and (Number.Integer, "3") in toks
    assert (Number.Float, "1.5") in toks
    assert [v for t, v in toks if t is Operator and v == ".."] == ["..", ".."]


def test_non_ascii_outside_comments_is_an_error() -> None:
    assert (Error, "“") in lex("const X = “a”")
    assert not [v for t, v in lex("# ⟨P, Q, α⟩\n") if t in Error]


def test_every_grammar_keyword_is_a_lexer_keyword() -> None:
    kws = grammar_keywords()
    assert {"scenario", "rule", "request", "and", "is", "true", "real"} <= kws  # the extraction works
    assert kws <= pl.KEYWORDS, f"missing from the lexer: {sorted(kws - pl.KEYWORDS)}"
    assert pl.KEYWORDS <= kws, f"not keywords of the grammar: {sorted(pl.KEYWORDS - kws)}"
    groups = [pl.DECLARATION_KEYWORDS, pl.STATEMENT_KEYWORDS, pl.OPERATOR_WORDS, pl.TYPE_KEYWORDS,
              pl.CONSTANT_KEYWORDS]
    assert sum(len(g) for g in groups) == len(pl.KEYWORDS), "a keyword is in two groups"
    for kw in sorted(kws):
        toks = lex(kw)
        assert len(toks) == 1 and (toks[0][0] in Keyword or toks[0][0] in Operator.Word), (kw, toks)
        assert toks[0][0] is _pygments_group(kw)


def test_reserved_words_in_the_guide_are_the_grammar_keywords() -> None:
    """docs/language.md lists the reserved words; the list cannot drift from the grammar."""
    text = (ROOT / "docs" / "language.md").read_text()
    m = re.search(r"<!-- reserved-words -->(.*?)<!-- /reserved-words -->", text, re.S)
    assert m, "docs/language.md has no reserved-words list"
    listed = re.findall(r"`([a-z]+)`", m.group(1))
    assert listed == sorted(listed), "keep the list sorted"
    assert set(listed) == grammar_keywords()


@pytest.mark.parametrize("src", [
    'import "lib/rules.bp"',
    "scenario S { block Tap as t if t.temp <= 50 }",
    "scenario S { request Tap as t if t.temp > 60 and t.temp < 90 }",
    "scenario S { block Set as s if s.level < 3 until Done if true }",
])
def test_import_and_guarded_sync_forms_lex_cleanly(src: str) -> None:
    toks = lex(src + "\n")
    assert not [v for t, v in toks if t in Error], toks
    first = src.split()[0]
    assert toks[0][0] is _pygments_group(first)
    tokens, open_ = TmTokenizer(tm_grammar()).tokenize(src + "\n")
    assert not open_
    for kw in ("import", "block", "request", "until", "if", "as"):
        if kw in src.split():
            assert any(has_scope(sc, w) for v, sc in tokens if v == kw for ws in _TM_GROUP.values() for w in ws), kw


def _pygments_group(kw: str) -> _TokenType:
    if kw in pl.DECLARATION_KEYWORDS:
        return Keyword.Declaration
    if kw in pl.STATEMENT_KEYWORDS:
        return Keyword
    if kw in pl.OPERATOR_WORDS:
        return Operator.Word
    if kw in pl.TYPE_KEYWORDS:
        return Keyword.Type
    return Keyword.Constant


def test_builtins_match_the_guide() -> None:
    guide = (ROOT / "docs" / "language.md").read_text()
    line = next(ln for ln in guide.splitlines() if "`min max abs" in ln)
    named = set(re.findall(r"\b(min|max|abs|exp|log|clip|len)\b", line))
    assert named == set(pl.BUILTIN_FUNCTIONS)


# ---------------------------------------------------------------- TextMate grammar


def tm_grammar() -> dict[str, Any]:
    data = json.loads(TM_PATH.read_text())
    assert isinstance(data, dict)
    return data


def _walk(node: Any) -> Iterator[dict[str, Any]]:
    if isinstance(node, dict):
        yield node
        for value in node.values():
            yield from _walk(value)
    elif isinstance(node, list):
        for value in node:
            yield from _walk(value)


def _py_regex(src: str) -> re.Pattern[str]:
    """Compile an Oniguruma regex of the grammar with Python's `re` (the grammar keeps to the common subset)."""
    flags = 0
    if src.startswith("(?x)"):
        src, flags = src[4:], re.VERBOSE
    return re.compile(src, flags)


def test_tm_grammar_shape_and_regexes() -> None:
    g = tm_grammar()
    assert g["scopeName"] == "source.bp"
    assert g["patterns"]
    count = 0
    for node in _walk(g):
        for key in ("match", "begin", "end", "while"):
            if key in node and isinstance(node[key], str):
                _py_regex(node[key])
                count += 1
        if "include" in node:
            ref = node["include"]
            assert ref == "$self" or (ref.startswith("#") and ref[1:] in g["repository"]), ref
        for key in ("name", "contentName"):
            if isinstance(node.get(key), str) and "." in node[key]:
                assert node[key].endswith(".bp"), node[key]
    assert count > 20


class TmTokenizer:
    """A small TextMate tokenizer (match, begin/end, captures, includes) to test the grammar in Python."""

    def __init__(self, grammar: dict[str, Any]) -> None:
        self.g = grammar
        self._cache: dict[str, re.Pattern[str]] = {}

    def rx(self, src: str) -> re.Pattern[str]:
        if src not in self._cache:
            self._cache[src] = _py_regex(src)
        return self._cache[src]

    def flat(self, patterns: list[dict[str, Any]]) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        for p in patterns:
            if "include" in p:
                ref = p["include"]
                target = {"patterns": self.g["patterns"]} if ref == "$self" else self.g["repository"][ref[1:]]
                out.extend(self.flat([target]) if "match" in target or "begin" in target
                           else self.flat(target["patterns"]))
            elif "match" in p or "begin" in p:
                out.append(p)
            else:
                out.extend(self.flat(p.get("patterns", [])))
        return out

    def tokenize(self, text: str) -> tuple[list[tuple[str, tuple[str, ...]]], list[str]]:
        """Tokens ``(value, scopes)`` of ``text`` and the scopes of the regions still open at its end."""
        stack: list[tuple[dict[str, Any], re.Pattern[str]]] = []
        tokens: list[tuple[str, tuple[str, ...]]] = []

        def scopes() -> tuple[str, ...]:
            return tuple(r["name"] for r, _ in stack if "name" in r)

        def emit(value: str, scoped: tuple[str, ...] | None = None) -> None:
            if value:
                tokens.append((value, scopes() if scoped is None else scoped))

        def emit_match(m: re.Match[str], base: tuple[str, ...], caps: dict[str, Any]) -> None:
            pos = m.start()
            groups = sorted((m.start(int(k)), m.end(int(k)), v["name"]) for k, v in caps.items()
                            if k != "0" and m.start(int(k)) >= 0)
            whole = base + ((caps["0"]["name"],) if "0" in caps else ())
            for start, end, name in groups:
                emit(m.string[pos:start], whole)
                emit(m.string[start:end], whole + (name,))
                pos = end
            emit(m.string[pos:m.end()], whole)

        for line in text.splitlines(keepends=True):
            if not line.endswith("\n"):
                line += "\n"
            pos, guard = 0, 0
            while pos < len(line):
                guard += 1
                assert guard < 10 * len(line) + 100, f"no progress on {line!r}"
                patterns = self.flat(stack[-1][0].get("patterns", []) if stack else self.g["patterns"])
                best: tuple[int, int, dict[str, Any] | None, re.Match[str]] | None = None
                if stack:
                    m = stack[-1][1].search(line, pos)
                    if m:
                        best = (m.start(), 0, None, m)
                for i, p in enumerate(patterns, start=1):
                    m = self.rx(p.get("match") or p["begin"]).search(line, pos)
                    if m and (best is None or m.start() < best[0]):
                        best = (m.start(), i, p, m)
                if best is None:
                    emit(line[pos:])
                    break
                start, _, rule, m = best
                emit(line[pos:start])
                if rule is None:  # the end of the innermost region
                    region = stack[-1][0]
                    emit_match(m, scopes(), region.get("endCaptures", region.get("captures", {})))
                    stack.pop()
                elif "match" in rule:
                    name = (rule["name"],) if "name" in rule else ()
                    emit_match(m, scopes() + name, rule.get("captures", {}))
                    if m.end() == m.start():
                        emit(line[m.end():m.end() + 1])
                        pos = m.end() + 1
                        continue
                else:
                    name = (rule["name"],) if "name" in rule else ()
                    emit_match(m, scopes() + name, rule.get("beginCaptures", rule.get("captures", {})))
                    stack.append((rule, self.rx(rule["end"])))
                pos = m.end()
        return tokens, list(scopes())


def tm_scopes(text: str, value: str) -> tuple[str, ...]:
    """The scopes of the last token of ``text`` equal to ``value``."""
    tokens, _ = TmTokenizer(tm_grammar()).tokenize(text)
    found = [s for v, s in tokens if v == value]
    assert found, f"{value!r} is not a token of {text!r}: {tokens}"
    return found[-1]


def has_scope(scopes: tuple[str, ...], prefix: str) -> bool:
    return any(s == prefix or s.startswith(prefix + ".") for s in scopes)


_TM_GROUP = {
    Keyword.Declaration: ("storage.type", "storage.modifier"),
    Keyword: ("keyword.control",),
    Operator.Word: ("keyword.operator",),
    Keyword.Type: ("support.type.primitive",),
    Keyword.Constant: ("constant.language",),
}


def test_every_grammar_keyword_is_a_tm_keyword() -> None:
    text = TM_PATH.read_text()
    for kw in sorted(grammar_keywords()):
        assert re.search(rf"[(|]{kw}[|)]", text), f"{kw!r} is in no keyword alternation"
        scopes = tm_scopes(kw, kw)
        want = _TM_GROUP[_pygments_group(kw)]
        assert any(has_scope(scopes, w) for w in want), (kw, scopes, want)


@pytest.mark.parametrize("src, value, prefix", [
    ("# hi", " hi", "comment.line.number-sign"),
    ("# hi", "#", "punctuation.definition.comment"),
    ('assert x, "a \\" b"', '\\"', "constant.character.escape"),
    ('assert x, "a # b"', "a # b", "string.quoted.double"),
    ("scenario Main {", "Main", "entity.name.type"),
    ("rule R {", "R", "entity.name.type"),
    ("event Tick", "Tick", "entity.name.type"),
    ("enum Side { Left, Right }", "Right", "variable.other.enummember"),
    ("dnn Policy: O -> A {", "Policy", "entity.name.function"),
    ("dnn Policy: O -> A { select argmax }", "select", "entity.other.attribute-name"),
    ("dnn Policy: O -> A {\n  model \"m.pt\"\n  layers 3, 4\n}", "layers", "entity.other.attribute-name"),
    ("const FRONT = 0.22", "FRONT", "variable.other.constant"),
    ("const FRONT = 0.22", "0.22", "constant.numeric.float"),
    ("const E = 1e-3", "1e-3", "constant.numeric.float"),
    ("event E(x: int 0..3)", "0", "constant.numeric.integer"),
    ("event E(x: int 0..3)", "..", "keyword.operator.range"),
    ("state idle {", "idle", "entity.name.label"),
    ("  on Observe as o if o.lidar[3] > 0.5 -> go", "go", "entity.name.label"),
    ("  on Observe as o if o.lidar[3] > 0.5 -> go", "o", "variable.parameter"),
    ("  on Observe as o if o.lidar[3] > 0.5 -> go", "lidar", "variable.other.property"),
    ("  on T if a\n     and b -> done", "done", "entity.name.label"),
    ("  modify A as a -> pick A", "->", "keyword.operator.arrow"),
    ("  when O as o if min(o.x, 1) <= F", "min", "support.function.builtin"),
    ("  when O as o if min(o.x, 1) <= F", "<=", "keyword.operator.comparison"),
    ("  x = y ** 2", "**", "keyword.operator.arithmetic"),
    ("  x = y", "=", "keyword.operator.assignment"),
])
def test_tm_scopes(src: str, value: str, prefix: str) -> None:
    scopes = tm_scopes(src, value)
    assert has_scope(scopes, prefix), (value, scopes)


def test_tm_on_clause_without_target_closes() -> None:
    tokens, open_ = TmTokenizer(tm_grammar()).tokenize("state a {\n  on T\n  request X\n}\n")
    assert not open_
    assert has_scope(next(s for v, s in tokens if v == "request"), "keyword.control")
    assert not has_scope(next(s for v, s in tokens if v == "request"), "meta.on-clause")


@pytest.mark.parametrize("path", VALID_FILES, ids=_ids(VALID_FILES))
def test_tm_tokenizes_sources_and_closes_every_region(path: Path) -> None:
    text = path.read_text()
    tokens, open_ = TmTokenizer(tm_grammar()).tokenize(text)
    assert not open_, f"regions left open: {open_}"
    assert "".join(v for v, _ in tokens) == (text if text.endswith("\n") else text + "\n")
    # every keyword token of the Pygments lexer is a keyword for the TextMate grammar too
    pyg = [v for t, v in lex(text) if t in Keyword or t in Operator.Word]
    tm = [v for v, s in tokens if any(has_scope(s, w) for ws in _TM_GROUP.values() for w in ws)]
    assert pyg == [v for v in tm if v in pl.KEYWORDS]


# ---------------------------------------------------------------- the VS Code extension


def test_vscode_package_wires_language_and_grammar() -> None:
    pkg = json.loads((VSCODE / "package.json").read_text())
    (lang,) = pkg["contributes"]["languages"]
    (gram,) = pkg["contributes"]["grammars"]
    assert lang["id"] == gram["language"] == "bp"
    assert ".bp" in lang["extensions"]
    assert gram["scopeName"] == "source.bp"
    assert (VSCODE / gram["path"]).resolve() == TM_PATH.resolve()
    assert (VSCODE / lang["configuration"]).is_file()
    assert "vscode" in pkg["engines"]
    assert (VSCODE / "README.md").is_file()


def test_vscode_language_configuration() -> None:
    conf = json.loads((VSCODE / "language-configuration.json").read_text())
    assert conf["comments"]["lineComment"] == "#"
    assert {tuple(b) for b in conf["brackets"]} == {("{", "}"), ("[", "]"), ("(", ")")}
    pairs = {(p["open"], p["close"]) for p in conf["autoClosingPairs"]}
    assert {("{", "}"), ("[", "]"), ("(", ")"), ('"', '"')} <= pairs
    start = re.compile(conf["folding"]["markers"]["start"])
    end = re.compile(conf["folding"]["markers"]["end"])
    assert start.search("scenario Main {") and start.search("  loop {   # forever")
    assert not start.search("scenario Main { request A }") and not start.search("# see {")
    assert end.search("  }") and not end.search("  } else {")
    for key in ("increaseIndentPattern", "decreaseIndentPattern"):
        re.compile(conf["indentationRules"][key])
    re.compile(conf["wordPattern"])
