"""verify/nn/cache.py: answers per (model hash, class, condition), saved only inside the given folder."""

from __future__ import annotations

import json
from pathlib import Path

from bpc.verify.nn.cache import FILE, QueryCache
from bpc.verify.nn.query import Region, Threshold, argmax, conj
from bpc.verify.nn.solve import Answer

REGION = Region.box([0.0, 0.0], [1.0, 0.5])


def test_round_trip_and_keys(tmp_path: Path) -> None:
    folder = tmp_path / "cache"
    c = QueryCache(folder)
    sat = Answer("sat", (0.25, 0.5), (0.7, 0.2, 0.1), boxes=3, seconds=0.01, reason="sampling")
    c.put("aa", REGION, argmax(0, 3), sat)
    c.put("aa", REGION, conj(Threshold(1, "<", 0.2)), Answer("unsat", boxes=10))
    c.put("aa", REGION, argmax(1, 3), Answer("unknown"))          # never kept
    assert c.get("bb", REGION, argmax(0, 3)) is None               # another model
    assert c.get("aa", REGION, conj(Threshold(1, "<", 0.3))) is None   # another threshold
    c.save()
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["cache", FILE]
    again = QueryCache(folder)
    assert again.get("aa", REGION, argmax(0, 3)) == sat
    got = again.get("aa", REGION, conj(Threshold(1, "<", 0.2)))
    assert got is not None and got.verdict == "unsat"
    assert again.get("aa", REGION, argmax(1, 3)) is None
    assert (again.hits, again.misses) == (2, 1)
    union = [REGION, Region.box([0.0, 0.5], [1.0, 1.0])]
    again.put("aa", union, argmax(0, 3), sat)
    assert again.get("aa", union, argmax(0, 3)) == sat and again.get("aa", union[:1], argmax(0, 3)) == sat
    assert again.get("aa", union[1:], argmax(0, 3)) is None


def test_foreign_file_is_ignored(tmp_path: Path) -> None:
    (tmp_path / FILE).write_text(json.dumps({"version": 99}))
    c = QueryCache(tmp_path)
    assert not c.entries and "version" in c.warnings[0]


def test_an_entry_that_does_not_verify_is_dropped(tmp_path: Path) -> None:
    c = QueryCache(tmp_path)
    c.put("aa", REGION, argmax(0, 3), Answer("unsat", boxes=4))
    c.put("aa", REGION, argmax(1, 3), Answer("unsat", boxes=5))
    c.save()
    data = json.loads((tmp_path / FILE).read_text())
    key = next(iter(data["answers"]))
    data["answers"][key]["answer"]["boxes"] = 99                  # the digest no longer matches
    (tmp_path / FILE).write_text(json.dumps(data))
    again = QueryCache(tmp_path)
    assert len(again.entries) == 1 and key not in again.entries and again.dropped == 1
    assert any("checksum" in w for w in again.warnings) and any("did not verify" in w for w in again.warnings)


def test_a_sat_entry_counts_only_if_its_check_passes(tmp_path: Path) -> None:
    c = QueryCache()
    sat = Answer("sat", (0.25, 0.5), (0.7, 0.2, 0.1))
    c.put("aa", REGION, argmax(0, 3), sat)
    assert c.get("aa", REGION, argmax(0, 3), check=lambda a: None) is None
    assert c.dropped == 1 and "did not replay" in c.warnings[0]
    assert c.get("aa", REGION, argmax(0, 3), check=lambda a: a) is None      # gone: solved again


def test_memory_only_writes_nothing() -> None:
    c = QueryCache()
    c.put("aa", REGION, argmax(0, 3), Answer("unsat"))
    c.save()
    assert c.get("aa", REGION, argmax(0, 3)) is not None
