"""Answers kept per (model sha256, input class, output condition), in memory and optionally on disk.

Why: re-checking a program after editing one rule asks mostly the same queries again; keyed by the
model file's hash, a changed model never reuses an old answer, and a changed threshold is a new
condition.  Only ``sat`` and ``unsat`` are kept (an ``unknown`` depends on the budget, so a later run
with more time tries again).  The on-disk form is one JSON file, ``nn-cache.json``, inside a folder
the user names (nothing is written anywhere else), replaced atomically (compiler/safeio.py) on
:meth:`QueryCache.save`.

Why the digests: a cached ``unsat`` drops an output the network could produce if it is wrong, so a
corrupted or edited entry would be a false proof.  Every entry carries the sha256 of (the engine's
version, its key, which names the model's sha256, the class and the condition, and its answer), and
the file the sha256 of all its entries; both are verified on read.  An entry that does not verify is
dropped with a warning (:attr:`QueryCache.warnings`) and its query is solved again: never an error,
never trusted.  A ``sat`` entry is trusted only after its witness is replayed on the torch model
(``check`` of :meth:`QueryCache.get`; verify/dnnaware.py passes the solver's replay).  The digests
find corruption and hand edits; they are no signature: whoever can write the folder can write a
consistent file, so a cache folder is as trusted as its writers (docs/check.md).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bpc.compiler.safeio import atomic_write_text, make_dir

from .query import Condition, Region, model_key
from .solve import Answer

FILE = "nn-cache.json"
VERSION = 2
ENGINE = "bpc-nn-1"        # changes when the engine's answers may change meaning: old entries then drop


def _class_of(key: str) -> str:
    """The (model, input class) part of a key ``sha256|class|condition``."""
    return "|".join(key.split("|", 2)[:2])


def entry_digest(key: str, answer: dict[str, Any]) -> str:
    """The digest an entry must carry: sha256 of the engine, the key and the answer's canonical JSON."""
    text = json.dumps([ENGINE, key, answer], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def file_checksum(answers: dict[str, Any]) -> str:
    """The file's checksum: sha256 of every entry (key, answer, digest) in canonical JSON."""
    return hashlib.sha256(json.dumps(answers, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass
class QueryCache:
    """In-memory answers, loaded from and saved to ``folder/nn-cache.json`` when ``folder`` is given.

    ``warnings``: why entries or the whole file were not used (each entry dropped is solved again);
    the caller shows them (``shown`` counts those shown, so a cache shared by several checks shows
    each once)."""

    folder: Path | None = None
    entries: dict[str, Answer] = field(default_factory=dict)
    hits: int = 0
    misses: int = 0
    dropped: int = 0
    warnings: list[str] = field(default_factory=list)
    shown: int = 0                    # how many of ``warnings`` a caller has shown already
    _by_class: dict[str, list[str]] | None = field(default=None, repr=False)   # "sha|class" -> keys

    def __post_init__(self) -> None:
        if self.folder is None:
            return
        path = Path(self.folder) / FILE
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.warnings.append(f"{path}: not read ({exc}); every query is solved again")
            return
        if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("answers"), dict):
            self.warnings.append(f"{path}: not a bpc DNN query cache of version {VERSION}; every query is "
                                 "solved again")
            return
        answers: dict[str, Any] = data["answers"]
        if data.get("checksum") != file_checksum(answers):
            self.warnings.append(f"{path}: the file's checksum does not match its entries (changed or corrupted); "
                                 "each entry is checked on its own")
        bad = 0
        for k, v in answers.items():
            try:
                if not isinstance(v, dict) or v.get("digest") != entry_digest(str(k), v["answer"]):
                    raise ValueError("digest")
                self.entries[str(k)] = Answer.from_json(v["answer"])
            except (KeyError, TypeError, ValueError, AttributeError):
                bad += 1
        if bad:
            self.dropped += bad
            self.warnings.append(f"{path}: {bad} entr{'y' if bad == 1 else 'ies'} did not verify (digest of model, "
                                 "query and answer) and are solved again")

    def get(self, sha256: str, region: Region | Sequence[Region], cond: Condition,
            check: Callable[[Answer], Answer | None] | None = None) -> Answer | None:
        """The stored answer, or None.  With ``check``, a ``sat`` answer is returned as ``check`` gives it
        back (its witness replayed); when ``check`` returns None the entry is dropped with a warning."""
        key = model_key(sha256, region, cond)
        got = self.entries.get(key)
        if got is not None and got.verdict == "sat" and check is not None:
            replayed = check(got)
            if replayed is None:
                del self.entries[key]
                self.dropped += 1
                self.warnings.append(f"a cached witness of model {sha256[:12]} for `{cond}` did not replay on the "
                                     "torch model; the query is solved again")
            got = replayed
        if got is None:
            self.misses += 1
        else:
            self.hits += 1
        return got

    def put(self, sha256: str, region: Region | Sequence[Region], cond: Condition, answer: Answer) -> None:
        if answer.verdict in ("sat", "unsat"):
            key = model_key(sha256, region, cond)
            if key not in self.entries:
                self._index().setdefault(_class_of(key), []).append(key)
            self.entries[key] = answer

    def of_class(self, sha256: str, region: Region | Sequence[Region]) -> list[tuple[str, Answer]]:
        """Every answer kept for this model and input class: (its condition's text, the answer)."""
        prefix = _class_of(model_key(sha256, region, Condition(())))
        return [(k[len(prefix) + 1:], self.entries[k]) for k in self._index().get(prefix, ()) if k in self.entries]

    def _index(self) -> dict[str, list[str]]:
        if self._by_class is None:
            self._by_class = {}
            for k in self.entries:
                self._by_class.setdefault(_class_of(k), []).append(k)
        return self._by_class

    def save(self) -> None:
        """Write the file (atomically) when a folder was given; raises ``OutputError`` on failure."""
        if self.folder is None:
            return
        folder = make_dir(self.folder)
        answers: dict[str, Any] = {}
        for k, a in sorted(self.entries.items()):
            body = a.to_json()
            answers[k] = {"answer": body, "digest": entry_digest(k, body)}
        text = json.dumps({"version": VERSION, "engine": ENGINE, "checksum": file_checksum(answers),
                           "answers": answers}, indent=0, sort_keys=True)
        atomic_write_text(folder / FILE, text + "\n")
