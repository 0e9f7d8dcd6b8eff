"""`bpc run --out DIR`: what a run folder is, and that `--resume` verifies it instead of trusting it.

Every tampering of a finished folder is either repaired to the bytes of an uninterrupted run or
refused with exit 2 naming what does not match (and a refused resume changes nothing in the
folder).  Also: folders that cannot be used (a file, under a file, locked, a full disk), the
`--batch` bound and terminal-safe output.  Runs are in-process (`bpc.cli.main`), so the file takes
seconds; tests/test_run_faults.py kills real processes.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from bpc.cli import main
from bpc.runtime import runfolder
from bpc.runtime.runfolder import FolderLock

PROG = """input event O(x: real 0..1)
output event A
output event B
const LIMIT = 0.9
scenario S { loop { o = wait O
  if o.x > 0.5 { request A } else { request B } } }
rule NoA { when O as o if o.x > LIMIT block A }
"""
FILES = ("episodes.csv", "trace.jsonl", "summary.json", "manifest.jsonl")


def run(prog: Path, out: Path, *extra: str, episodes: int = 30) -> int:
    return main(["run", str(prog), "--env", "random", "--env-opt", "steps=3", "--episodes", str(episodes),
                 "--seed", "4", "--batch", "8", "--trace", "-q", "--out", str(out), *extra])


def snapshot(folder: Path) -> dict[str, bytes | None]:
    return {f: (folder / f).read_bytes() if (folder / f).exists() else None for f in FILES}


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    """An uninterrupted run of 30 episodes: (program, folder, exit code)."""
    base = tmp_path_factory.mktemp("ref")
    prog = base / "p.bp"
    prog.write_text(PROG, encoding="utf-8")
    rc = run(prog, base / "ref")
    assert rc in (0, 1)
    return prog, base / "ref", rc


def copy_of(ref: tuple[Path, Path, int], tmp_path: Path) -> Path:
    folder = tmp_path / "out"
    shutil.copytree(ref[1], folder)
    return folder


def test_the_folder_holds_the_files_and_the_same_seed_gives_the_same_bytes(
        ref: tuple[Path, Path, int], tmp_path: Path) -> None:
    prog, folder, rc = ref
    assert sorted(p.name for p in folder.iterdir()) == [".lock", *sorted(FILES)]
    assert run(prog, tmp_path / "again") == rc
    assert snapshot(tmp_path / "again") == snapshot(folder)
    lines = (folder / "manifest.jsonl").read_bytes().splitlines()
    header = json.loads(lines[0])
    assert header["format"] == "bpc-run/1" and header["config"]["seed"] == 4 and header["config"]["trace"]
    assert list(header["sources"]) == [str(prog)] and header["columns"][:3] == ["episode", "seed", "outcome"]
    assert len(lines) == 31 and json.loads(lines[1])["episode"] == 0
    rows = (folder / "episodes.csv").read_bytes().splitlines(keepends=True)
    first = json.loads(lines[1])
    assert first["csv"] == [len(rows[1]), runfolder.digest(rows[1])]


def test_resume_continues_to_more_episodes_and_says_when_complete(
        ref: tuple[Path, Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog, _, _ = ref
    whole = tmp_path / "whole"
    rc = run(prog, whole, episodes=50)
    folder = copy_of(ref, tmp_path)
    assert run(prog, folder, "--resume", episodes=50) == rc
    assert snapshot(folder) == snapshot(whole)
    before = snapshot(folder)
    assert main(["run", str(prog), "--env", "random", "--env-opt", "steps=3", "--episodes", "50", "--seed", "4",
                 "--batch", "8", "--trace", "--out", str(folder), "--resume"]) == rc
    assert "all 50 episodes are already in" in capsys.readouterr().err
    assert snapshot(folder) == before


def _edit_csv(line: int, old: str, new: str) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        p = folder / "episodes.csv"
        lines = p.read_text(encoding="utf-8").splitlines(keepends=True)
        assert old in lines[line], (lines[line], old)
        lines[line] = lines[line].replace(old, new, 1)
        p.write_text("".join(lines), encoding="utf-8")
    return edit


def _edit_lines(name: str, fn: Callable[[list[bytes]], list[bytes]]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        p = folder / name
        p.write_bytes(b"".join(fn(p.read_bytes().splitlines(keepends=True))))
    return edit


def _append(name: str, data: bytes) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        with open(folder / name, "ab") as fh:
            fh.write(data)
    return edit


def _drop_last_episodes(k: int) -> Callable[[Path], None]:
    """The folder as it was k episodes earlier (rows, trace lines and manifest lines removed together)."""
    def edit(folder: Path) -> None:
        man = (folder / "manifest.jsonl").read_bytes().splitlines(keepends=True)
        keep = len(man) - 1 - k
        tbytes = sum(json.loads(line)["trace"][0] for line in man[1:keep + 1])
        (folder / "manifest.jsonl").write_bytes(b"".join(man[:keep + 1]))
        rows = (folder / "episodes.csv").read_bytes().splitlines(keepends=True)
        (folder / "episodes.csv").write_bytes(b"".join(rows[:keep + 1]))
        (folder / "trace.jsonl").write_bytes((folder / "trace.jsonl").read_bytes()[:tbytes])
    return edit


def _unlink(name: str) -> Callable[[Path], None]:
    return lambda folder: (folder / name).unlink()


def _cut_last_manifest_line(folder: Path) -> None:
    p = folder / "manifest.jsonl"
    data = p.read_bytes()
    p.write_bytes(data[:-20])


def _overwrite(path: Path, data: bytes) -> None:
    path.write_bytes(data)


def _stale_temp(folder: Path) -> None:
    (folder / ".summary.json.99999.deadbeef.tmp").write_text("{", encoding="utf-8")


def _bad_trace_line(folder: Path) -> None:
    p = folder / "trace.jsonl"
    lines = p.read_bytes().splitlines(keepends=True)
    lines[40] = b'{"episode": 7, "i": 0, "ev\n'
    p.write_bytes(b"".join(lines))


REPAIRED: dict[str, Callable[[Path], None]] = {
    "a cut row after the last episode": _append("episodes.csv", b"30,34,do"),
    "a whole row after the last episode": _append("episodes.csv", b"30,34,done,6,3,0.0,0,0,0,,\n"),
    "garbage after the last row": _append("episodes.csv", b"zzz\n\x1b[2J"),
    "a cut trace line": _append("trace.jsonl", b'{"episode": 30, "i": 0, "eve'),
    "trace lines of an unrecorded episode": _append("trace.jsonl", b'{"episode": 30, "i": 0}\n'),
    "a cut manifest line": _cut_last_manifest_line,
    "the last 5 episodes removed everywhere": _drop_last_episodes(5),
    "every episode removed everywhere": _drop_last_episodes(30),
    "summary.json deleted": _unlink("summary.json"),
    "summary.json edited": lambda folder: _overwrite(folder / "summary.json", b'{"episodes_done": 99}'),
    "a stale temp file of a killed run": _stale_temp,
}

REFUSED: dict[str, tuple[Callable[[Path], None], str]] = {
    "an outcome edited": (_edit_csv(5, ",deadlock,", ",done,"), "episodes.csv line 6 (episode 4) is not the row"),
    "a negative count": (_edit_csv(3, ",6,3,", ",-6,3,"), "episodes.csv line 4 (episode 2) is not the row"),
    "a count `five`": (_edit_csv(3, ",6,3,", ",five,3,"), "(episode 2) is not the row this run wrote: `2,6,done,five"),
    "a short row": (_edit_lines("episodes.csv", lambda ls: [*ls[:3], ls[3].rsplit(b",", 2)[0] + b"\n", *ls[4:]]),
                    "(episode 2) is not the row"),
    "a row removed in the middle": (_edit_lines("episodes.csv", lambda ls: ls[:10] + ls[11:]), "(episode 9)"),
    "a row duplicated": (_edit_lines("episodes.csv", lambda ls: ls[:10] + ls[9:]), "(episode 9)"),
    "the last recorded row cut": (_edit_lines("episodes.csv", lambda ls: [*ls[:-1], ls[-1][:5]]),
                                  "ends in the middle of the row of episode 29"),
    "rows removed at the end": (_edit_lines("episodes.csv", lambda ls: ls[:20]),
                                "episodes.csv ends after episode 18, but the manifest records 30"),
    "episodes.csv deleted": (_unlink("episodes.csv"), "episodes.csv is missing"),
    "episodes.csv header edited": (_edit_csv(0, "outcome", "result"), "does not start with this run's columns"),
    "trace.jsonl deleted": (_unlink("trace.jsonl"), "trace.jsonl is missing, but the run has --trace"),
    "a trace line corrupted in the middle": (_bad_trace_line, "is not a JSON object (`{\"episode\": 7"),
    "a trace line deleted": (_edit_lines("trace.jsonl", lambda ls: ls[:30] + ls[31:]), "trace.jsonl line"),
    "trace.jsonl truncated": (_edit_lines("trace.jsonl", lambda ls: ls[:10]), "the file ends before them"),
    "manifest.jsonl deleted": (_unlink("manifest.jsonl"), "has episodes.csv but no manifest.jsonl"),
    "the manifest's settings edited": (_edit_lines("manifest.jsonl", lambda ls: [ls[0].replace(b'"seed":4',
                                                                                               b'"seed":5'), *ls[1:]]),
                                       "manifest.jsonl line 1 is damaged or was edited"),
    "a manifest line edited": (_edit_lines("manifest.jsonl", lambda ls: [*ls[:5], ls[5].replace(b'"csv":[',
                                                                                               b'"csv":[1'), *ls[6:]]),
                               "manifest.jsonl line 6 (episode 4) is damaged or was edited"),
    "a manifest line removed": (_edit_lines("manifest.jsonl", lambda ls: ls[:5] + ls[6:]),
                                "manifest.jsonl line 6 (episode 4) is damaged"),
    "manifest.jsonl emptied": (_edit_lines("manifest.jsonl", lambda ls: []), "line 1 is damaged"),
}


@pytest.mark.parametrize("name", sorted(REPAIRED))
def test_resume_repairs_what_an_interruption_can_leave(name: str, ref: tuple[Path, Path, int],
                                                       tmp_path: Path) -> None:
    prog, _, rc = ref
    folder = copy_of(ref, tmp_path)
    REPAIRED[name](folder)
    assert run(prog, folder, "--resume") == rc
    assert snapshot(folder) == snapshot(ref[1])
    assert sorted(p.name for p in folder.iterdir()) == [".lock", *sorted(FILES)]


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_resume_refuses_a_folder_that_does_not_verify(name: str, ref: tuple[Path, Path, int], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    prog, _, _ = ref
    folder = copy_of(ref, tmp_path)
    tamper, expected = REFUSED[name]
    tamper(folder)
    before = snapshot(folder)
    capsys.readouterr()
    assert run(prog, folder, "--resume") == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert "run without --resume to start over" in err and "Traceback" not in err and "\x1b" not in err
    assert snapshot(folder) == before                     # a refused resume changes nothing


@pytest.mark.parametrize("change, expected", [
    (("--seed", "5"), "seed: the run has 4, now 5"),
    (("--set", "LIMIT=0.8"), 'sets: the run has {}, now {"LIMIT": "4/5"}'),
    (("--env-opt", "steps=4"), 'env_options: the run has {"steps": "3"}, now {"steps": "4"}'),
    (("--max-events", "50"), "max_events: the run has 1000000, now 50"),
    (("--batch", "4"), "batch: the run has 8, now 4"),
])
def test_resume_refuses_other_settings(change: tuple[str, ...], expected: str, ref: tuple[Path, Path, int],
                                       tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog, _, _ = ref
    folder = copy_of(ref, tmp_path)
    args = ["run", str(prog), "--env", "random", "--env-opt", "steps=3", "--episodes", "30", "--seed", "4",
            "--batch", "8", "--trace", "-q", "--out", str(folder), "--resume"]
    for flag, value in zip(change[::2], change[1::2], strict=True):
        i = args.index(flag) if flag in args and flag != "--env-opt" else -1
        if i >= 0:
            args[i + 1] = value
        elif flag == "--env-opt":
            args[args.index("steps=3")] = value
        else:
            args += [flag, value]
    capsys.readouterr()
    assert main(args) == 2
    assert expected in capsys.readouterr().err


def test_resume_refuses_a_changed_program_import_model_or_fewer_episodes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "lib.bp").write_text("output event B\n", encoding="utf-8")
    prog = tmp_path / "p.bp"
    prog.write_text('import "lib.bp"\nenum Action { L, R }\ninput event Observe(x: real[2] 0..1)\n'
                    "output event Act(action: Action, score: real 0..1)\n"
                    "dnn Policy: Observe -> Act { select argmax }\n", encoding="utf-8")
    model = tmp_path / "m.pt"
    torch.manual_seed(0)
    torch.save(torch.nn.Sequential(torch.nn.Linear(2, 2)).state_dict(), model)
    out = tmp_path / "out"

    def go(*extra: str, episodes: int = 6) -> int:
        return main(["run", str(prog), "--env", "random", "--env-opt", "steps=2", "--model", str(model), "-q",
                     "--episodes", str(episodes), "--out", str(out), *extra])

    assert go() == 0
    capsys.readouterr()
    assert go("--resume", episodes=4) == 2
    assert "--resume --episodes 4: the run in" in (err := capsys.readouterr().err) and \
        "already has 6 finished episodes; give --episodes 6 or more" in err
    prog.write_text(prog.read_text() + "# a comment\n", encoding="utf-8")
    assert go("--resume") == 2
    assert f"source {prog} changed" in capsys.readouterr().err
    prog.write_text(prog.read_text().replace("# a comment\n", ""), encoding="utf-8")
    (tmp_path / "lib.bp").write_text("output event B\n# edited\n", encoding="utf-8")
    assert go("--resume") == 2
    assert "lib.bp changed" in capsys.readouterr().err
    (tmp_path / "lib.bp").write_text("output event B\n", encoding="utf-8")
    torch.manual_seed(1)
    torch.save(torch.nn.Sequential(torch.nn.Linear(2, 2)).state_dict(), model)
    assert go("--resume") == 2
    assert "the model file of dnn `Policy` changed" in capsys.readouterr().err


def test_a_second_writer_is_refused_and_a_dead_lock_does_not_block(
        ref: tuple[Path, Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The lock is a flock: held by a live owner it refuses (with its pid), released it never blocks."""
    prog, _, rc = ref
    folder = copy_of(ref, tmp_path)
    holder = FolderLock(folder)                    # another open file description: the same as another process
    try:
        for extra in ((), ("--resume",)):
            capsys.readouterr()
            assert run(prog, folder, *extra) == 2
            assert f"{folder} is being written by another bpc run (pid {os.getpid()}); wait for it or choose " \
                   "another --out" in capsys.readouterr().err
        assert snapshot(folder) == snapshot(ref[1])
    finally:
        holder.release()
    (folder / ".lock").write_text("12345\n")        # a lock file left by a killed run: not a lock
    assert run(prog, folder, "--resume") == rc


def test_unusable_out_folders_are_input_errors(ref: tuple[Path, Path, int], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    prog = ref[0]
    a_file = tmp_path / "results"
    a_file.write_text("mine\n")
    assert run(prog, a_file) == 2
    assert f"--out {a_file} is a file, not a folder" in capsys.readouterr().err
    assert a_file.read_text() == "mine\n"
    assert run(prog, a_file / "sub") == 2
    assert f"cannot make the --out folder {a_file / 'sub'}: Not a directory (ENOTDIR)" in capsys.readouterr().err
    assert run(prog, tmp_path / "new", "--resume") == 2
    assert "has no run to continue" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_an_unwritable_folder_is_an_input_error(ref: tuple[Path, Path, int], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        assert run(ref[0], folder) == 2
        assert "Permission denied" in capsys.readouterr().err
    finally:
        folder.chmod(0o755)


def test_a_full_disk_mid_run_is_exit_2_and_the_folder_resumes(
        ref: tuple[Path, Path, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """ENOSPC on the 40th append (a patched os.write that writes half, as a full disk does): exit 2 with the
    path and the reason, and --resume then gives the bytes of an uninterrupted run."""
    prog, _, rc = ref
    folder = tmp_path / "full"
    real_write, calls = os.write, [0]

    def full(fd: int, data: bytes | memoryview) -> int:
        calls[0] += 1
        if calls[0] >= 40:
            if calls[0] == 40 and len(data) > 1:
                real_write(fd, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(runfolder.os, "write", full)
    capsys.readouterr()
    assert run(prog, folder) == 2
    err = capsys.readouterr().err
    assert "cannot write " in err and "No space left on device (ENOSPC)" in err and \
        f"continue with --resume --out {folder}" in err and "Traceback" not in err
    monkeypatch.setattr(runfolder.os, "write", real_write)
    assert run(prog, folder, "--resume") == rc
    assert snapshot(folder) == snapshot(ref[1])


def test_batch_is_bounded_and_huge_episode_counts_are_not_allocated(
        ref: tuple[Path, Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prog = ref[0]
    assert main(["run", str(prog), "--env", "random", "--batch", "100000000", "-q"]) == 2
    assert "--batch 100000000 is too large: at most 65,536 episodes" in capsys.readouterr().err
    assert main(["run", str(prog), "--env", "random", "--batch", "0", "-q"]) == 2


class _Hostile:
    """An environment whose outcome and message carry terminal control sequences."""

    def __init__(self, program: object, options: object) -> None:
        self.seed = 0

    def reset(self, seed: int | None) -> dict[str, dict[str, float]]:
        self.seed = seed or 0
        return {"O": {"x": 0.2}}

    def step(self, output: object) -> tuple[dict[str, dict[str, float]], bool, dict[str, str]]:
        outcome = "deadlock" if self.seed % 2 else "\x1b]0;owned\x07"
        return {"O": {"x": 0.2}}, True, {"outcome": outcome, "message": "\x1b[2Jcleared; \x9b31m"}


def test_program_and_environment_text_reaches_the_terminal_escaped(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bpc.runtime.env import register_env

    register_env("test-hostile", single=lambda program, options: _Hostile(program, options))
    prog = tmp_path / "p\x1b[2J.bp"
    prog.write_text(PROG, encoding="utf-8")
    assert main(["run", str(prog), "--env", "test-hostile", "--episodes", "3", "--out", str(tmp_path / "o")]) == 1
    captured = capsys.readouterr()
    shown = captured.out + captured.err
    assert not any(c in shown for c in "\x1b\x07\x9b"), shown
    assert "\\x1b]0;owned\\x07" in shown and "\\x1b[2Jcleared" in shown and "p\\x1b[2J.bp: 3 episodes" in shown
    assert "\x1b]0;owned" in (tmp_path / "o" / "episodes.csv").read_text(encoding="utf-8")   # the data as it is
    prog2 = tmp_path / "events.bp"
    prog2.write_text("event Go\nscenario S { request Go }\n", encoding="utf-8")
    assert main(["run", str(prog2)]) == 0                                          # the event listing
    assert "     1  Go\nterminated after 1 events" in capsys.readouterr().out


def test_random_damage_is_repaired_or_refused_never_trusted(ref: tuple[Path, Path, int], tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """40 seeded random damages (a byte changed, bytes removed or inserted, a file cut) anywhere in the folder:
    each resume gives the uninterrupted bytes or exit 2 with the folder unchanged; never another exit."""
    import random

    prog, ref_dir, rc = ref
    rng = random.Random(7)
    outcomes = {"repaired": 0, "refused": 0}
    for k in range(40):
        folder = tmp_path / f"d{k}"
        shutil.copytree(ref_dir, folder)
        target = folder / rng.choice(FILES)
        data = bytearray(target.read_bytes())
        at = rng.randrange(len(data))
        kind = rng.choice(("flip", "remove", "insert", "cut"))
        if kind == "flip":
            data[at] = (data[at] + rng.randrange(1, 256)) % 256
        elif kind == "remove":
            del data[at:at + rng.randint(1, 40)]
        elif kind == "insert":
            data[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
        else:
            del data[at:]
        target.write_bytes(bytes(data))
        before = snapshot(folder)
        got = run(prog, folder, "--resume")
        where = f"{kind} at byte {at} of {target.name}"
        if got == 2:
            outcomes["refused"] += 1
            assert snapshot(folder) == before, where
            assert "run without --resume to start over" in capsys.readouterr().err, where
        else:
            outcomes["repaired"] += 1
            assert got == rc and snapshot(folder) == snapshot(ref_dir), where
    assert outcomes["repaired"] and outcomes["refused"]         # both kinds were drawn
