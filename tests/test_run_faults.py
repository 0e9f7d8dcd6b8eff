"""`bpc run` killed (SIGKILL) at 50 points, stopped while another run starts, out of file space: the folder
always resumes to the bytes of an uninterrupted run, and a second writer is refused.

The kills are deterministic: the test hook ``BPC_RUN_FAULT=kill:N`` (runtime/runfolder.py) makes the
process SIGKILL itself at its N-th write into the folder, halfway through that write, so every kind
of point is hit (inside a trace append, between the trace and the CSV row, between the row and its
manifest line, inside an atomic replace of summary.json, inside a resume's own repair).  Each run is a
forked child of the test process (the imports and numba's compiled loops are already there), so 50
kills take seconds, not minutes of interpreter start-ups.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import resource
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bpc.cli import main

PROG = """input event O(x: real 0..1)
output event A
output event B
scenario S { loop { o = wait O
  if o.x > 0.5 { request A } else { request B } } }
rule NoA { when O as o if o.x > 0.9 block A }
"""
EPISODES = 60
FILES = ("episodes.csv", "trace.jsonl", "summary.json", "manifest.jsonl")

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")


def argv(prog: Path, out: Path, *extra: str, episodes: int = EPISODES) -> list[str]:
    return ["run", str(prog), "--env", "random", "--env-opt", "steps=3", "--episodes", str(episodes), "--seed",
            "11", "--batch", "16", "--trace", "-q", "--out", str(out), *extra]


def snapshot(folder: Path) -> dict[str, bytes | None]:
    return {f: (folder / f).read_bytes() if (folder / f).exists() else None for f in FILES}


def _wait(pid: int, flags: int = 0) -> int:
    """waitpid with a hang guard (a child that never ends is a failure, not a stuck test run)."""
    deadline = time.monotonic() + 120
    while True:
        done, status = os.waitpid(pid, os.WNOHANG | flags)
        if done:
            return status
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            pytest.fail("a bpc run child hung")
        time.sleep(0.002)


def child(args: list[str], fault: str | None = None, fsize: int | None = None,
          stderr: Path | None = None) -> int:
    """Fork, run `bpc` with the hook, and return the child's pid (not waited for)."""
    pid = os.fork()
    if pid == 0:                                    # pragma: no cover (the child)
        code = 99
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (pytest's capture is not the child's)
            sys.stderr = open(stderr or os.devnull, "w")  # noqa: SIM115
            os.environ.pop("BPC_RUN_FAULT", None)
            if fault:
                os.environ["BPC_RUN_FAULT"] = fault
            if fsize is not None:
                resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
            code = main(args)
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(code)
    return pid


def outcome(status: int) -> tuple[str, int]:
    return ("signal", os.WTERMSIG(status)) if os.WIFSIGNALED(status) else ("exit", os.WEXITSTATUS(status))


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path, int]]:
    base = tmp_path_factory.mktemp("faults")
    prog = base / "p.bp"
    prog.write_text(PROG, encoding="utf-8")
    rc = main(argv(prog, base / "ref"))
    assert rc in (0, 1)
    yield prog, base / "ref", rc


def test_sigkill_at_50_points_then_resume_gives_the_bytes_of_an_uninterrupted_run(
        ref: tuple[Path, Path, int], tmp_path: Path) -> None:
    prog, ref_dir, rc = ref
    expected = snapshot(ref_dir)
    writes = 4 + 3 * EPISODES + EPISODES // 64 + 2      # manifest, header, trace, summary; 3 per episode; summaries
    rng = random.Random(15)
    points = [1, 2, 3, 4, 5, writes - 1, writes, writes + 1] + sorted(rng.sample(range(6, writes - 1), 42))
    for n, k in enumerate(points):
        out = tmp_path / f"kill{k}"
        got = outcome(_wait(child(argv(prog, out), f"kill:{k}")))
        assert got in (("signal", signal.SIGKILL), ("exit", rc)), (k, got)
        if n % 5 == 0:                               # and kill the resume too, in its repair or later
            outcome(_wait(child(argv(prog, out, "--resume"), f"kill:{rng.randint(1, 40)}")))
        resumed = main(argv(prog, out, "--resume"))
        if resumed == 2 and not (out / "manifest.jsonl").exists():
            # killed before the first manifest was in place: nothing was recorded, nothing to resume
            assert k == 1, k
            resumed = main(argv(prog, out))
        assert resumed == rc, k
        assert snapshot(out) == expected, k
        assert sorted(p.name for p in out.iterdir()) == [".lock", *sorted(FILES)], k   # no temp files left


def test_a_second_run_on_the_same_folder_is_refused_and_the_first_is_intact(
        ref: tuple[Path, Path, int], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Run A stops itself (SIGSTOP) holding the lock after 30 writes; run B, with and without --resume, is
    refused at once with A's pid; A then finishes with the bytes of an uninterrupted run."""
    prog, ref_dir, rc = ref
    out = tmp_path / "shared"
    a = child(argv(prog, out), "stop:30")
    try:
        status = _wait(a, os.WUNTRACED)
        assert os.WIFSTOPPED(status)
        for extra in ((), ("--resume",)):
            capsys.readouterr()
            assert main(argv(prog, out, *extra)) == 2
            assert f"{out} is being written by another bpc run (pid {a}); wait for it or choose another --out" \
                in capsys.readouterr().err
    finally:
        os.kill(a, signal.SIGCONT)
    assert outcome(_wait(a)) == ("exit", rc)
    assert snapshot(out) == snapshot(ref_dir)


def test_a_file_size_limit_mid_run_is_exit_2_and_the_folder_resumes(
        ref: tuple[Path, Path, int], tmp_path: Path) -> None:
    """RLIMIT_FSIZE (as `prlimit --fsize`): the write that crosses it fails with EFBIG."""
    prog, ref_dir, rc = ref
    out, err = tmp_path / "small", tmp_path / "stderr.txt"
    assert outcome(_wait(child(argv(prog, out), fsize=9000, stderr=err))) == ("exit", 2)
    text = err.read_text(encoding="utf-8")
    assert "File too large (EFBIG)" in text and f"continue with --resume --out {out}" in text, text
    assert "Traceback" not in text
    assert main(argv(prog, out, "--resume")) == rc
    assert snapshot(out) == snapshot(ref_dir)
    tiny, err2 = tmp_path / "tiny", tmp_path / "stderr2.txt"     # the manifest's first line does not fit
    assert outcome(_wait(child(argv(prog, tiny), fsize=300, stderr=err2))) == ("exit", 2)
    assert f"cannot write {tiny / 'manifest.jsonl'}: File too large (EFBIG); make room and run the command again" \
        in err2.read_text(encoding="utf-8")


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_an_absurd_episode_count_allocates_nothing_up_front(ref: tuple[Path, Path, int], tmp_path: Path) -> None:
    """--episodes 10**15 starts running at once: stopped at its 40th write, it is no bigger than this process."""
    prog = ref[0]
    pid = child(argv(prog, tmp_path / "huge", episodes=10**15), "stop:40")
    try:
        assert os.WIFSTOPPED(_wait(pid, os.WUNTRACED))
        assert _rss_kib(pid) < _rss_kib(os.getpid()) + 200 * 1024
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)


def test_ctrl_c_on_a_real_process_leaves_a_current_summary_and_resumes(
        ref: tuple[Path, Path, int], tmp_path: Path) -> None:
    """A `python -m bpc run` of its own (no fork): SIGINT once 40 rows are in, exit 130 with the advice, a
    summary that counts every recorded row, and --resume to more episodes gives an uninterrupted run's bytes."""
    import subprocess

    prog = ref[0]
    out = tmp_path / "int"
    # SIGINT as a terminal delivers it: a test run started in the background (`pytest &`, `nohup`) has
    # SIGINT ignored, the child would inherit that, and Python keeps an ignored SIGINT ignored
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "bpc", *argv(prog, out, episodes=10**6)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while (not (out / "episodes.csv").exists()
               or (out / "episodes.csv").read_bytes().count(b"\n") < 41) and proc.poll() is None:
            assert time.monotonic() < deadline, "no rows appeared"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:       # say where it hangs: faulthandler dumps every thread on SIGABRT
            proc.send_signal(signal.SIGABRT)
            _, err = proc.communicate(timeout=30)
            pytest.fail(f"bpc run did not end 120 s after SIGINT; its threads:\n{err[-6000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and f"continue with --resume --out {out}" in err, err
    done = json.loads((out / "summary.json").read_text(encoding="utf-8"))["episodes_done"]
    assert done >= 40 and done == len((out / "manifest.jsonl").read_bytes().splitlines()) - 1
    n = done + 20
    assert main(argv(prog, tmp_path / "whole", episodes=n)) == main(argv(prog, out, "--resume", episodes=n))
    assert snapshot(out) == snapshot(tmp_path / "whole")
