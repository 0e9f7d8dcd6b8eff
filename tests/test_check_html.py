"""`bpc check FILE.bp --html report.html` (issue 18): one self-contained page per check.

Without a browser: the page embeds the very `--json` document printed by the same run, needs no
network, survives hostile program text, falls back to text without graphviz, has a page for a clean
program, for dead rules and for a compile error, and is refused where it must not be written.

In headless Chromium (tests/browser_cdp.py; skipped without /usr/bin/chromium or websocket-client):
the pages of rules/turtlebot/conflict.bp (deadlock) and rules/examples/hot_cold.bp are stepped
through with the keyboard, and what is highlighted (source lines, automaton states, read back from the
page and from the screenshot's pixels) is compared with the JSON report.  With BPC_UPDATE_FIGURES=1
the test writes docs/figures/check-html-conflict.png and check-html-hot-cold.png, the screenshots
docs/check.md shows (each at the finding, the last step).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from bpc.cli import main

ROOT = Path(__file__).resolve().parent.parent
CONFLICT = ROOT / "rules" / "turtlebot" / "conflict.bp"
HOT_COLD = ROOT / "rules" / "examples" / "hot_cold.bp"
FIGURES = ROOT / "docs" / "figures"
CHROMIUM = "/usr/bin/chromium"


def check(tmp: Path, prog: Path, *extra: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any], str]:
    """Run `bpc check --json --html` once: the exit code, the stdout document, the page."""
    page = tmp / f"{prog.stem}.html"
    capsys.readouterr()
    code = main(["check", str(prog), "-q", "--json", "--html", str(page), *extra])
    doc = json.loads(capsys.readouterr().out)
    return code, doc, page.read_text(encoding="utf-8")


def embedded(page: str) -> dict[str, Any]:
    m = re.search(r'<script type="application/json" id="bpc-data">(.*?)</script>', page, re.S)
    assert m is not None
    data: dict[str, Any] = json.loads(m.group(1))
    return data


def test_the_page_embeds_the_json_document_of_the_same_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, page = check(tmp_path, HOT_COLD, capsys=capsys)
    data = embedded(page)
    assert code == 1 and data["report"] == doc            # the page and --json cannot disagree
    assert data["sources"] == {str(HOT_COLD): HOT_COLD.read_text(encoding="utf-8")}
    view = data["views"]["violations"][0]
    v = doc["violations"][0]
    assert len(view["positions"]) == len(v["trace"]) == 4
    assert view["final"]["state"] == v["state"]
    names = [p["requested_by"][0]["scenario"] for p in view["positions"]]
    assert names == ["AddCold", "AddCold", "AddCold", "AddHot"]
    svg = data["views"]["automata"]["2"]["svg"]
    assert svg.startswith("<svg") and 'id="a2s1"' in svg


def test_the_page_needs_no_network(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, _, page = check(tmp_path, CONFLICT, capsys=capsys)
    outside = re.findall(r"""(?:src|href)\s*=\s*["']?(?!#|data:)[^"'\s>]+|url\(\s*["']?(?!#|data:)[^)]+\)|@import""",
                         page, re.I)
    assert outside == []
    assert "http://" not in page.replace("http://www.w3.org/", "")      # SVG/XML namespaces are names, not fetches
    assert "https://" not in page


def test_program_text_cannot_end_the_data_block(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "evil.bp"
    prog.write_text("# </script><script>alert(1)</script> <!--\nevent A\nevent B\n"
                    "scenario S { request A block B }\nscenario T { request B block A }\n", encoding="utf-8")
    code, doc, page = check(tmp_path, prog, capsys=capsys)
    template = (ROOT / "verify" / "html_report.html").read_text(encoding="utf-8")
    assert code == 1 and doc["violations"][0]["kind"] == "deadlock"
    assert page.count("</script>") == template.count("</script>") and "alert(1)" not in page.replace(
        "\\u003c/script\\u003e\\u003cscript\\u003ealert(1)", "")
    assert embedded(page)["sources"][str(prog)].startswith("# </script><script>alert(1)")


def test_a_clean_program_gets_a_page_and_dead_rules_are_findings(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "dead.bp"
    prog.write_text("input event See(gap: real 0..10)\noutput event Go(fast: bool)\nconst SAFE = 2\n"
                    "scenario Drive { loop { wait See\n request Go(true), Go(false) } }\n"
                    "rule Slow {\n  when See as s if s.gap <= SAFE\n  block Go(true)\n}\n", encoding="utf-8")
    code, doc, page = check(tmp_path, prog, capsys=capsys)
    assert code == 0 and doc["result"] == "ok" and embedded(page)["report"] == doc
    code, doc, page = check(tmp_path, prog, "--set", "SAFE=-1", capsys=capsys)
    data = embedded(page)
    assert code == 1 and [v["kind"] for v in doc["violations"]] == ["dead-rule"]
    auto = data["views"]["violations"][0]["involved"]
    assert [data["views"]["automata"][str(i)]["name"] for i in auto] == ["Slow"]


def test_a_compile_error_gets_a_page_with_the_diagnostic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "bad.bp"
    prog.write_text("event A\nscenario S { request B }\n", encoding="utf-8")
    code, doc, page = check(tmp_path, prog, capsys=capsys)
    data = embedded(page)
    assert code == 2 and data["report"] == doc and data["views"] is None
    assert data["report"]["diagnostics"][0]["span"]["line"] == 2 and str(prog) in data["sources"]


def test_a_bound_hit_gets_a_page_saying_what_was_decided(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, doc, page = check(tmp_path, HOT_COLD, "--max-states", "2", capsys=capsys)
    data = embedded(page)
    assert code == 3 and data["report"] == doc and doc["bound"]["reason"] == "max_states"
    assert "<title>bpc check " in page and "incomplete</title>" in page


def test_without_graphviz_the_automata_are_listed(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import bpc.verify.html_report as hr

    monkeypatch.setattr(hr.shutil, "which", lambda name: None)
    _, _, page = check(tmp_path, HOT_COLD, capsys=capsys)
    autos = embedded(page)["views"]["automata"]
    assert all(a["svg"] is None and "not installed" in a["note"] for a in autos.values())
    assert [s["name"] for s in autos["2"]["states"]] == ["11:5", "12:5"] and "<svg" not in page


@pytest.mark.parametrize(("target", "message"), [
    ("folder", r"--html .*: it is a directory"),
    ("program", r"--html .*: it is the program being checked"),
    ("missing/r.html", r"its folder .*missing does not exist"),
])
def test_a_page_that_must_not_be_written_is_exit_2_before_the_check(target: str, message: str, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "p.bp"
    prog.write_text(HOT_COLD.read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "folder").mkdir()
    path = {"folder": tmp_path / "folder", "program": prog}.get(target, tmp_path / target)
    before = prog.read_text(encoding="utf-8")
    code = main(["check", str(prog), "-q", "--html", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and re.search(message, err) and "Traceback" not in err, err
    assert prog.read_text(encoding="utf-8") == before


def test_html_cannot_be_combined_with_models(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["check", str(CONFLICT), "--dnn", "--models", "models/turtlebot/agent-0*.pt", "--html", "x.html"])
    assert code == 2 and "--html cannot be combined with --models" in capsys.readouterr().err


# ---------------------------------------------------------------- in headless Chromium


@pytest.fixture(scope="module")
def browser() -> Any:
    if not Path(CHROMIUM).exists():
        pytest.skip("no /usr/bin/chromium (.ci/run installs it)")
    pytest.importorskip("websocket")
    from browser_cdp import Browser

    with Browser(CHROMIUM, width=1400, height=900) as b:
        yield b


def _lines(spans: list[dict[str, Any]]) -> list[str]:
    return sorted({f"{s['file']}:{n}" for s in spans if s for n in range(s["line"], s["end_line"] + 1)})


def _pixel_check(b: Any, shot: Path, selector: str, colour: tuple[int, int, int]) -> None:
    """The screenshot's pixels inside the first element matching ``selector`` are mostly ``colour``."""
    from PIL import Image

    box = b.evaluate(f"(() => {{ const r = document.querySelector({json.dumps(selector)}).getBoundingClientRect();"
                     " return [r.left, r.top, r.width, r.height]; })()")
    x, y, w, h = (int(v) for v in box)
    img = Image.open(shot).convert("RGB")
    pixels = [img.getpixel((px, py)) for px in range(x + 2, x + w - 2, 3) for py in range(y + 2, y + h - 2, 2)
              if 0 <= px < img.width and 0 <= py < img.height]
    near = sum(1 for p in pixels if all(abs(a - c) <= 12 for a, c in zip(p, colour, strict=True)))
    assert pixels and near / len(pixels) > 0.3, (selector, near, len(pixels))


def _current_texts(b: Any) -> dict[str, str]:
    """The text drawn in each visible automaton's marked node (read from the SVG, not from the data)."""
    value: dict[str, str] = b.evaluate("""Object.fromEntries([...document.querySelectorAll('.auto')]
        .filter(a => a.style.display !== 'none')
        .map(a => [a.dataset.name, [...a.querySelectorAll('.current text')].map(t => t.textContent).join(' ')]))""")
    return value


@pytest.mark.parametrize("prog", [CONFLICT, HOT_COLD], ids=["conflict", "hot_cold"])
def test_stepping_through_the_page_shows_what_the_json_says(prog: Path, browser: Any, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)                    # the page names the file as the user typed it: rules/...
    code, doc, _ = check(tmp_path, prog.relative_to(ROOT), capsys=capsys)
    v = doc["violations"][0]
    assert code == 1 and v["kind"] == "deadlock"
    browser.open(tmp_path / f"{prog.stem}.html")
    shown = browser.evaluate("bpcShown()")
    assert shown["steps"] == len(v["trace"]) + 1 and shown["step"] == 0
    source = prog.read_text(encoding="utf-8").splitlines()
    for k, step in enumerate(v["trace"]):      # each step: the requesting line requests (or declares) its event
        assert shown["step"] == k and shown["req"], shown
        for where in shown["req"]:
            line = source[int(where.rsplit(":", 1)[1]) - 1]
            assert re.search(rf"\b(request|event)\b.*\b{step['name']}\b", line), (k, line)
        browser.key("j" if k % 2 == 0 else "ArrowDown")
        shown = browser.evaluate("bpcShown()")
    assert shown["step"] == len(v["trace"])    # the finding itself, exactly as the JSON has it
    assert sorted(shown["req"]) == _lines([r["span"] for b in v["blocked"] for r in b["requested_by"]])
    assert sorted(shown["blk"]) == _lines([r["span"] for b in v["blocked"] for r in b["blocked_by"]])
    assert sorted(shown["at"]) == _lines([v["span"]])
    assert shown["states"] == {name: v["state"][name] for name in shown["states"]} and shown["states"]
    assert _current_texts(browser) == shown["states"]
    shot = tmp_path / f"{prog.stem}.png"
    browser.screenshot(shot)
    _pixel_check(browser, shot, ".line.blk", (0xFF, 0xEB, 0xEE))          # the blocking line's background
    _pixel_check(browser, shot, ".auto g.node.current polygon, .auto g.node.current path", (0xFF, 0xD5, 0x4F))
    browser.key("j")                           # past the end: stays on the finding
    assert browser.evaluate("bpcShown()")["step"] == len(v["trace"])
    for _ in range(len(v["trace"])):
        browser.key("k")
    back = browser.evaluate("bpcShown()")
    assert back["step"] == 0 and back["blk"] == [] and back["at"] == []      # before the first event: no block
    if os.environ.get("BPC_UPDATE_FIGURES") == "1":
        browser.key("End")
        browser.screenshot(FIGURES / f"check-html-{prog.stem.replace('_', '-')}.png")


def test_n_and_p_move_between_findings(browser: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog = tmp_path / "two.bp"
    prog.write_text("event A\nevent B\nevent C\nscenario S { request A\n request B }\n"
                    "scenario T { wait A\n wait C block B }\n"
                    "rule Never {\n  when C\n  block A\n}\n", encoding="utf-8")
    code, doc, _ = check(tmp_path, prog, capsys=capsys)
    kinds = [v["kind"] for v in doc["violations"]]
    assert code == 1 and len(kinds) >= 2, kinds
    browser.open(tmp_path / "two.html")
    seen = []
    for _ in kinds:
        browser.key("End")                     # the finding itself: its span, as the JSON has it
        shown = browser.evaluate("bpcShown()")
        seen.append(shown["finding"])
        assert sorted(shown["at"]) == _lines([doc["violations"][shown["finding"]]["span"]])
        browser.key("n")
    assert seen == list(range(len(kinds)))
    browser.key("p")
    assert browser.evaluate("bpcShown()")["finding"] == len(kinds) - 2


def test_the_dnn_page_names_the_input_class_in_words(browser: Any, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    check(tmp_path, CONFLICT, capsys=capsys)
    browser.open(tmp_path / "conflict.html")
    text = browser.evaluate("document.querySelector('#steps li').textContent")
    assert "input class of dnn Policy: min(lidar[2], lidar[3], lidar[4]) is at most 0.22, lidar[0] is below 0.3 " \
           "and lidar[6] is below 0.3" in text, text
    assert "witness: lidar=[0, 0, 0, 0, 0, 0, 0]" in text


def test_graphviz_is_installed_where_the_tests_run() -> None:
    """The screenshots assume drawn automata; .ci/run installs graphviz with chromium."""
    if not Path(CHROMIUM).exists():
        pytest.skip("no browser: the drawn page is not looked at")
    assert shutil.which("dot") is not None
