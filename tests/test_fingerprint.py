"""`bpc check --fingerprint` (docs/check.md, "Fingerprint mode"): the same reports as the exact mode on
every shipped and golden program, the fingerprint table against a Python set, the spill folder's life,
the bounds, and what a collision does."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpc.cli import main
from bpc.verify import search, spill, visited
from bpc.verify.explore import explore
from bpc.verify.visited import FP_BITS, FingerprintSet, miss_probability

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.models import counters, hot_cold, philosophers, random_model  # noqa: E402

MODELS = (sorted((ROOT / "bench" / "programs").glob("*.bp")) + sorted((ROOT / "rules").glob("**/*.bp"))
          + sorted((ROOT / "tests" / "golden" / "check").glob("*.bp")))
# what may differ between the modes: timings, the visited set's name and size, fingerprint mode's own record
MODE_FIELDS = ("seconds", "explore_seconds", "states_per_s", "engine", "bytes_per_state", "fingerprint")


def _check(path: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, dict[str, Any]]:
    code = main(["check", path.name, "--json", "-q", *extra])
    return code, json.loads(capsys.readouterr().out)


def _without_mode(doc: dict[str, Any]) -> dict[str, Any]:
    out = dict(doc)
    out["stats"] = {k: v for k, v in doc.get("stats", {}).items() if k not in MODE_FIELDS}
    return out


def _kinds(doc: dict[str, Any]) -> list[tuple[str, int]]:
    return sorted((v["kind"], len(v.get("trace") or [])) for v in doc["violations"])


@pytest.mark.parametrize("path", MODELS, ids=lambda p: str(p.relative_to(ROOT)))
def test_same_report_as_the_exact_mode(path: Path, capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(path.parent)
    code, exact = _check(path, capsys)
    fp_code, fp = _check(path, capsys, "--fingerprint", "--spill-dir", str(tmp_path))
    assert fp_code == code
    if exact["stats"]["engine"] == "bits":        # the same BFS order: the whole report is the same
        assert _without_mode(fp) == _without_mode(exact)
    else:    # another order within a level: the same counts and verdict, violations of the same kinds and depths
        assert _without_mode(fp)["stats"] == _without_mode(exact)["stats"]
        assert (fp["result"], fp["verdict"]) == (exact["result"], exact["verdict"])
        assert _kinds(fp) == _kinds(exact)
    assert fp["stats"]["engine"] == "fingerprint"
    info = fp["stats"]["fingerprint"]
    assert info["bits"] == FP_BITS and info["disk_bytes"] >= 24 * fp["stats"]["states"]
    assert info["miss_probability"] == miss_probability(fp["stats"]["states"], info["exact"])
    assert exact["stats"]["bytes_per_state"] > 0 and fp["stats"]["bytes_per_state"] > 0
    assert list(tmp_path.iterdir()) == []          # the spill folder is gone


@pytest.mark.parametrize("tables", [hot_cold(), philosophers(5), counters(4, 6), random_model(6, seed=2)],
                         ids=["hot_cold", "philosophers5", "counters", "random6"])
@pytest.mark.parametrize("engine", ["auto", "wide"])
def test_same_tree_as_the_exact_mode(tables: Any, engine: str) -> None:
    """Same counts and violations; on the bits set's programs the same BFS tree, id for id."""
    a = explore(tables, engine=engine, collect_all=True)
    b = explore(tables, engine=engine, collect_all=True, fingerprint=True)
    for f in ("states", "transitions", "terminal_states", "deadlock_states", "depth", "violation_counts"):
        assert getattr(a, f) == getattr(b, f), f
    assert b.fingerprint is not None and b.fingerprint.exact == (engine != "wide")
    if a.engine == "wide":    # another order within a level: shortest traces to the first violating states there
        assert [(v.kind, v.depth) for v in a.violations] == [(v.kind, v.depth) for v in b.violations]
        return
    assert [(v.kind, v.code, v.trace) for v in a.violations] == [(v.kind, v.code, v.trace) for v in b.violations]
    if a.engine == "bits":
        for f in ("packed", "parents", "selected_events", "final_events", "level_offsets"):
            assert np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))), f


def test_table_against_a_python_set() -> None:
    rng = np.random.default_rng(7)
    fs = FingerprintSet(wide=False)
    seen: set[int] = set()
    for _ in range(150):
        keys = rng.integers(0, 200_000, size=int(rng.integers(1, 6000))).astype(np.int64)
        expected = []
        for i, k in enumerate(keys.tolist()):
            if k not in seen:
                seen.add(k)
                expected.append(i)
        assert fs.insert(keys).tolist() == expected
    assert fs.count == len(seen)
    assert 0.5 <= fs.count / fs.table.size <= 0.75          # 10.7 to 16 bytes a state
    assert np.count_nonzero(fs.table) == fs.count


def test_the_zero_fingerprint_is_a_state_too() -> None:
    fs = FingerprintSet(wide=False)
    assert fs.insert_fingerprints(np.array([0, 0, 5, 0, 5], dtype=np.uint64)).tolist() == [0, 2]
    assert fs.insert_fingerprints(np.array([0, 7], dtype=np.uint64)).tolist() == [1]
    assert fs.count == 3


def test_miss_probability() -> None:
    assert miss_probability(10**9, exact=True) == 0.0
    assert miss_probability(1, exact=False) == 0.0
    assert miss_probability(2**32, exact=False) == pytest.approx(0.5, rel=1e-6)     # n(n-1)/2 / 2^64
    assert miss_probability(10**6, exact=False) == pytest.approx(10**12 / 2**65, rel=1e-5)
    assert miss_probability(2**40, exact=False) == 1.0


def test_a_collision_loses_states_and_the_report_says_it_can(monkeypatch: pytest.MonkeyPatch) -> None:
    """Wide states have lossy fingerprints; with 4-bit ones, states collide and are lost, as documented."""
    tables = random_model(6, seed=2)
    exact = explore(tables, engine="wide")
    monkeypatch.setattr(visited, "fingerprints", lambda keys: visited._row_hash(keys) & np.uint64(15))
    lossy = explore(tables, engine="wide", fingerprint=True)
    assert lossy.states < exact.states
    assert lossy.fingerprint is not None and not lossy.fingerprint.exact
    assert lossy.fingerprint.miss_probability > 0


def test_the_spill_folder_holds_the_tree_while_the_search_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    monkeypatch.setattr(spill, "KEEP_NAMES", True)
    seen: list[set[str]] = []
    explore(counters(5, 7), fingerprint=True, spill_dir=str(tmp_path), progress_every=0.0,
            progress=lambda info: seen.append({p.name for d in tmp_path.iterdir() for p in d.iterdir()}))
    assert seen and seen[-1] == {"codes.bin", "parent.bin", "e0.bin", "fin.bin"}
    assert list(tmp_path.iterdir()) == []


def test_the_spill_folder_is_removed_on_an_interrupt(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(spill, "KEEP_NAMES", True)

    def interrupt(self: search.Search) -> None:
        assert list(tmp_path.iterdir())
        raise KeyboardInterrupt

    monkeypatch.setattr(search.Search, "levels", interrupt)
    with pytest.raises(KeyboardInterrupt):
        explore(counters(3, 3), fingerprint=True, spill_dir=str(tmp_path))
    assert list(tmp_path.iterdir()) == []


def test_nothing_is_left_on_disk_even_after_a_kill(tmp_path: Path) -> None:
    """The files are unlinked once open: a SIGKILL in the middle of a search leaves no folder behind."""
    code = ("import sys, os, signal; sys.path.insert(0, sys.argv[2]); from bench.models import counters; "
            "from bpc.verify.explore import explore; "
            "explore(counters(6, 9), fingerprint=True, spill_dir=sys.argv[1], progress_every=0.0, "
            "progress=lambda info: info['states'] > 50000 and os.kill(os.getpid(), signal.SIGKILL))")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(ROOT)], capture_output=True, timeout=300)
    assert done.returncode == -9
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_stops_the_search_with_what_was_decided(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = os.pwrite
    calls = {"n": 0}

    def pwrite(fd: int, data: Any, at: int) -> int:
        calls["n"] += 1
        if calls["n"] > 40:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data, at)

    monkeypatch.setattr(spill.os, "pwrite", pwrite)
    monkeypatch.setattr(search, "SPILL_ROWS", 64)
    r = explore(counters(5, 7), fingerprint=True, spill_dir=str(tmp_path))
    assert not r.complete and r.stop_reason == "disk"
    assert r.stop_message is not None and "No space left on device" in r.stop_message
    assert 1 < r.states < 8**5 and r.states == int(r.level_offsets[-1])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("bound", [["--max-states", "1000"], ["--timeout", "0.0001"]])
def test_bounds_hold_with_exit_3(bound: list[str], capsys: pytest.CaptureFixture[str],
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    path = ROOT / "rules" / "examples" / "philosophers.bp"
    monkeypatch.chdir(path.parent)
    code, doc = _check(path, capsys, "--set", "N=9", "--fingerprint", *bound)
    assert code == 3 and doc["complete"] is False
    if bound[0] == "--max-states":
        assert doc["stats"]["states"] == 1000 and doc["bound"]["reason"] == "max_states"
        exact_code, exact = _check(path, capsys, "--set", "N=9", *bound)
        assert (exact_code, _without_mode(exact)) == (code, _without_mode(doc))


def test_the_memory_bound_holds() -> None:
    from bpc.compiler.budget import rss_bytes

    explore(counters(3, 3), fingerprint=True)       # the compiled loops are loaded before the bound is set
    r = explore(counters(8, 9), fingerprint=True, max_memory=rss_bytes() + (64 << 20))
    assert not r.complete and r.stop_reason == "memory"
    assert 1 < r.states < 10**8


def test_spill_dir_needs_fingerprint_and_a_folder(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    path = ROOT / "rules" / "examples" / "hot_cold.bp"
    monkeypatch.chdir(path.parent)
    assert main(["check", path.name, "-q", "--spill-dir", str(tmp_path)]) == 2
    assert "--spill-dir needs --fingerprint" in capsys.readouterr().err
    assert main(["check", path.name, "-q", "--fingerprint", "--spill-dir", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "no such folder" in err and "help:" in err and "Traceback" not in err


def test_fingerprint_with_workers_is_refused(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """The distributed search keeps exact visited sets: the pair is a usage error, before any work."""
    path = ROOT / "rules" / "examples" / "hot_cold.bp"
    monkeypatch.chdir(path.parent)
    assert main(["check", path.name, "-q", "--fingerprint", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "--fingerprint cannot be combined with --workers" in err and "help:" in err


def test_text_report_states_the_trade(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    path = ROOT / "rules" / "examples" / "philosophers.bp"
    monkeypatch.chdir(path.parent)
    assert main(["check", path.name, "-q", "--set", "N=8", "--fingerprint"]) == 1
    out = capsys.readouterr().out
    assert "bytes/state" in out
    assert "fingerprint mode: 6,560 states kept as 64-bit fingerprints" in out
    assert "no state can have been missed" in out


def test_the_time_bound_holds_inside_the_search() -> None:
    r = explore(counters(7, 9), fingerprint=True, timeout=0.5)
    assert not r.complete and r.stop_reason == "timeout"
    assert 1 < r.states < 10**7 and r.states == int(r.level_offsets[-1])
    assert r.trace(r.states - 1)      # the tree on disk still gives the deepest state's trace
