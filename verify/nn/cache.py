"""Answers kept per (model sha256, input class, output condition), in memory and optionally on disk.

Why: re-checking a program after editing one rule asks mostly the same queries again; keyed by the
model file's hash, a changed model never reuses an old answer, and a changed threshold is a new
condition.  Only ``sat`` and ``unsat`` are kept (an ``unknown`` depends on the budget, so a later run
with more time tries again).  The on-disk form is one JSON file, ``nn-cache.json``, inside a folder
the user names (nothing is written anywhere else), replaced atomically (compiler/safeio.py) on
:meth:`QueryCache.save`.  A cached ``sat`` is re-checked on load by the caller only if it asks
(:meth:`QueryCache.get` returns what was stored); a file that is not a cache of this version is ignored
with the reason in :attr:`QueryCache.note`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bpc.compiler.safeio import atomic_write_text, make_dir

from .query import Condition, Region, model_key
from .solve import Answer

FILE = "nn-cache.json"
VERSION = 1


@dataclass
class QueryCache:
    """In-memory answers, loaded from and saved to ``folder/nn-cache.json`` when ``folder`` is given."""

    folder: Path | None = None
    entries: dict[str, Answer] = field(default_factory=dict)
    hits: int = 0
    misses: int = 0
    note: str = ""

    def __post_init__(self) -> None:
        if self.folder is None:
            return
        path = Path(self.folder) / FILE
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.note = f"{path}: not read ({exc}); starting empty"
            return
        if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("answers"), dict):
            self.note = f"{path}: not a bpc DNN query cache of version {VERSION}; starting empty"
            return
        for k, v in data["answers"].items():
            try:
                self.entries[str(k)] = Answer.from_json(v)
            except (KeyError, TypeError, ValueError):
                continue

    def get(self, sha256: str, region: Region | Sequence[Region], cond: Condition) -> Answer | None:
        got = self.entries.get(model_key(sha256, region, cond))
        if got is None:
            self.misses += 1
        else:
            self.hits += 1
        return got

    def put(self, sha256: str, region: Region | Sequence[Region], cond: Condition, answer: Answer) -> None:
        if answer.verdict in ("sat", "unsat"):
            self.entries[model_key(sha256, region, cond)] = answer

    def save(self) -> None:
        """Write the file (atomically) when a folder was given; raises ``OutputError`` on failure."""
        if self.folder is None:
            return
        folder = make_dir(self.folder)
        text = json.dumps({"version": VERSION, "answers": {k: a.to_json() for k, a in sorted(self.entries.items())}},
                          indent=0, sort_keys=True)
        atomic_write_text(folder / FILE, text + "\n")
