"""The `bpc` commands shown in the guide exit with the code the guide shows, and print what it shows.

Conventions of the pages in ``DOCS`` (stated in docs/cli.md for readers):

* In a ```console block, a line ``$ bpc ...`` is a command and the lines after it are its output
  (stdout and stderr together). ``$ echo $?`` followed by a number gives the exit code of the
  command before it. Every ``bpc`` command must have one.
* In the output, a line ``...`` stands for lines that were cut, and a line ending in `` ...`` was cut
  short (it is matched as a prefix). Every other line must appear in the real output, up to trailing
  spaces, durations and rates (``0.02 s``, ``(6,092 events/s)``, ``"seconds": ...``) and whether
  graphviz made PNGs.
* A ```bp block whose paragraph just above says "Save this as `PATH`" is written to PATH before the
  commands that follow it run.

Each page runs in order in a fresh folder that links ``rules/`` and ``models/`` of the checkout, so
the commands see the tree a reader sees. Commands run in-process (``bpc.cli.main``), which keeps the
whole file to a few seconds. `bpc experiment` and `bpc train` are only checked for a documented exit
code: they take tens of seconds.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from bpc.cli import main

ROOT = Path(__file__).resolve().parent.parent
DOCS = ["index.md", "cli.md", "tutorial.md"]
SLOW = ("bpc experiment", "bpc train")

FENCE = re.compile(r"^```([\w-]*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
SAVE = re.compile(r"[Ss]ave (?:this|it) as `([^`]+)`")


@dataclass
class Command:
    line: int
    text: str
    expected: list[str] = field(default_factory=list)
    code: int | None = None


@dataclass
class SaveFile:
    line: int
    path: str
    text: str


def parse(md: str) -> list[Command | SaveFile]:
    """The page's `bpc` commands and saved files, in page order."""
    items: list[Command | SaveFile] = []
    end = 0
    for m in FENCE.finditer(md):
        lang, body = m.group(1), m.group(2)
        start_line = md.count("\n", 0, m.start()) + 1
        paragraph = re.split(r"\n\s*\n", md[end:m.start()].strip())[-1]   # the text just above the block
        end = m.end()
        if lang == "bp":
            saves = SAVE.findall(" ".join(paragraph.split()))
            if saves:
                items.append(SaveFile(start_line, saves[-1], body))
            continue
        if lang != "console":
            continue
        last: Command | None = None   # the command whose output is being read
        prev: Command | None = None   # the command before `echo $?`
        in_echo = False
        for k, raw in enumerate(body.splitlines(), start=start_line + 1):
            if raw.startswith("$ "):
                cmd = raw[2:].strip()
                in_echo = cmd == "echo $?"
                if in_echo:
                    prev, last = last, None
                elif cmd.startswith("bpc "):
                    last = Command(k, cmd)
                    items.append(last)
                else:
                    last = None
                continue
            if in_echo:
                if prev is not None and raw.strip():
                    prev.code = int(raw.strip())
                    prev = None
                continue
            if last is not None:
                last.expected.append(raw)
    return items


def norm(line: str) -> str:
    line = line.rstrip()
    line = re.sub(r"\d+(?:\.\d+)? s\b", "<t> s", line)
    line = re.sub(r"\([\d,]+ (events|states)/s\)", r"(<n> \1/s)", line)
    line = re.sub(r'"(seconds|explore_seconds|states_per_s)": [\d.e+-]+', r'"\1": <n>', line)
    line = line.replace(" with PNGs", "").replace(" (no PNGs: install graphviz for the `dot` command)", "")
    return line


def missing_lines(expected: list[str], actual: str) -> list[str]:
    got = [norm(ln) for ln in actual.splitlines()]
    gone = []
    for want in expected:
        if not want.strip() or want.strip() == "...":
            continue
        w = norm(want)
        if w.endswith(" ..."):
            if not any(g.startswith(w[:-4]) for g in got):
                gone.append(want)
        elif w not in got:
            gone.append(want)
    return gone


def run_in_process(command: str) -> tuple[int, str]:
    argv = shlex.split(command)[1:]
    out = io.StringIO()
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            code = main(argv)
    finally:
        torch = sys.modules.get("torch")
        if torch is not None and threads is not None:
            torch.set_num_threads(threads)  # `bpc run` sets one thread for the whole process
    return code, out.getvalue()


PAGES = {name: parse((ROOT / "docs" / name).read_text(encoding="utf-8")) for name in DOCS}


def test_pages_show_commands() -> None:
    for name, items in PAGES.items():
        assert any(isinstance(i, Command) and i.text.startswith("bpc check") for i in items), name


@pytest.mark.parametrize("name", DOCS)
def test_every_command_documents_its_exit_code(name: str) -> None:
    bare = [f"docs/{name}:{c.line}: {c.text}" for c in PAGES[name] if isinstance(c, Command) and c.code is None]
    assert not bare, "a `bpc` command without `$ echo $?` and its code:\n" + "\n".join(bare)


@pytest.mark.parametrize("name", DOCS)
def test_commands_behave_as_documented(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for d in ("rules", "models"):
        (tmp_path / d).symlink_to(ROOT / d, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "80")   # rich and argparse wrap at the width the docs were made with
    for var in ("BPC_DEBUG", "FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE"):
        monkeypatch.delenv(var, raising=False)   # rich would colour its tables
    failures = []
    t0 = time.perf_counter()
    for item in PAGES[name]:
        if isinstance(item, SaveFile):
            path = tmp_path / item.path
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(item.text, encoding="utf-8")
            continue
        if item.text.startswith(SLOW):
            continue
        code, output = run_in_process(item.text)
        where = f"docs/{name}:{item.line}: `{item.text}`"
        if code != item.code:
            failures.append(f"{where}: exit {code}, the docs say {item.code}\n{output}")
            continue
        gone = missing_lines(item.expected, output)
        if gone:
            failures.append(f"{where}: these documented lines are not in the output:\n  "
                            + "\n  ".join(gone) + "\n--- real output:\n" + output)
    assert not failures, "\n\n".join(failures)
    assert time.perf_counter() - t0 < 60, "the documented commands got slow: keep the examples small"
