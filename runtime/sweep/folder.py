"""A sweep's `--out` folder: one owner, what the sweep is, and a `bpc run` folder per run.

::

    OUT/.lock            held while a sweep writes the folder (runtime/runfolder.py's FolderLock)
    OUT/sweep.json       what the results depend on: the program's sources, the grid, the models and
                         their sha256, episodes, seed, the run options; a ``check`` digest of itself
    OUT/checks.json      each configuration's `bpc check` verdict, by program digest
    OUT/runs/C/M/        one `bpc run --out` folder per configuration C and model M: episodes.csv,
                         summary.json, manifest.jsonl, written and verified by runtime/runfolder.py
    OUT/sweep.csv        the table (and sweep.parquet), OUT/figures/*.png: made from the verified runs

``--resume`` compares sweep.json with the command line (any difference is refused, naming it),
reads back checks.json (a damaged one is refused), and verifies every run folder exactly as
`bpc run --resume` does (each row against its manifest digest); a finished run is kept, an unfinished
one (the kill came in its middle) runs again from its start.  The table and the figures are derived:
they are made again from the verified runs at the end of every sweep.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from bpc.compiler.safeio import OutputError, atomic_write_text, os_reason, printable

from ..runfolder import MANIFEST, FolderError, Identity, RunFolder, digest

FORMAT = "bpc-sweep/1"
SWEEP_JSON, CHECKS_JSON, RUNS = "sweep.json", "checks.json", "runs"
_START_OVER = "run without --resume to start over (that replaces the folder's results)"


def _canon(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()


def _sealed(body: Mapping[str, Any]) -> dict[str, Any]:
    return {**body, "check": digest(_canon(dict(body)))}


def _read_sealed(path: Path, what: str) -> dict[str, Any]:
    """A JSON file written by :func:`_sealed`; missing, damaged or edited is a FolderError."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FolderError(f"--resume: {printable(str(path.parent))} has no {what} ({path.name} is missing); "
                          f"{_START_OVER}") from None
    except (OSError, ValueError, UnicodeDecodeError):
        doc = None
    if not isinstance(doc, dict) or doc.get("check") != digest(_canon({k: v for k, v in doc.items() if k != "check"})):
        raise FolderError(f"--resume: {printable(str(path))} is damaged or was edited; {_START_OVER}")
    if doc.get("format") != FORMAT:
        raise FolderError(f"--resume: {printable(str(path))} is format {printable(str(doc.get('format')))}, this bpc "
                          f"writes {FORMAT}; {_START_OVER}")
    return doc


def write_identity(out: Path, identity: Mapping[str, Any]) -> None:
    """A fresh sweep: sweep.json first, and the runs of an earlier sweep in this folder removed."""
    runs = out / RUNS
    if runs.is_dir() and (out / SWEEP_JSON).is_file():      # only ever a folder a sweep made
        try:
            shutil.rmtree(runs)
        except OSError as exc:
            raise OutputError(runs, os_reason(exc)) from None
    atomic_write_text(out / SWEEP_JSON, json.dumps(_sealed({"format": FORMAT, **identity}), indent=2,
                                                   sort_keys=True) + "\n")


def verify_identity(out: Path, identity: Mapping[str, Any]) -> None:
    """--resume: the sweep recorded in OUT must be this one."""
    old = _read_sealed(out / SWEEP_JSON, "sweep to continue")
    diff = [f"{k}: the sweep has {_short(old.get(k))}, now {_short(v)}" for k, v in sorted(identity.items())
            if old.get(k) != json.loads(json.dumps(v))]
    if diff:
        raise FolderError(f"--resume: the sweep in {printable(str(out))} was made with other settings "
                          f"({'; '.join(diff)}); {_START_OVER}")


def _short(v: Any) -> str:
    text = json.dumps(v, sort_keys=True)
    return printable(text if len(text) <= 60 else text[:57] + "...")


def read_checks(out: Path) -> dict[str, dict[str, Any]]:
    """--resume: the verdicts recorded so far (none when the sweep stopped before its checks ended)."""
    if not (out / CHECKS_JSON).exists():
        return {}
    doc = _read_sealed(out / CHECKS_JSON, "check verdicts")
    checks = doc.get("checks")
    if not isinstance(checks, dict):
        raise FolderError(f"--resume: {printable(str(out / CHECKS_JSON))} is damaged or was edited; {_START_OVER}")
    return checks


def write_checks(out: Path, checks: Mapping[str, Mapping[str, Any]]) -> None:
    atomic_write_text(out / CHECKS_JSON, json.dumps(_sealed({"format": FORMAT, "checks": dict(sorted(checks.items()))}),
                                                    indent=2, sort_keys=True) + "\n")


def slug(text: str) -> str:
    """A folder name for a configuration or a model: letters, digits and ``=._,+-`` kept, the rest ``_``."""
    return re.sub(r"[^A-Za-z0-9=._,+-]", "_", text)[:120] or "_"


def read_run(folder: Path, expect: Mapping[str, Any], sources: Mapping[str, str], model_sha: str | None,
             episodes: int, on_row: Callable[[dict[str, str]], None]) -> bool:
    """A run folder of this sweep, verified as `bpc run --resume` verifies it: True (and every row to
    ``on_row``) when it holds all ``episodes``; False when it is missing or unfinished (it then runs
    again); a FolderError when it was made with other settings or its rows do not match its manifest."""
    man = folder / MANIFEST
    if not man.is_file():
        return False
    try:
        with open(man, "rb") as fh:
            header = json.loads(fh.readline())
        ident = Identity(header["config"], header["sources"], header["models"], header["columns"])
    except (OSError, ValueError, KeyError, TypeError):
        raise FolderError(f"--resume: {printable(str(man))} line 1 is damaged or was edited; {_START_OVER}") from None
    config = ident.config if isinstance(ident.config, dict) else {}
    wrong = [k for k, v in expect.items() if config.get(k) != v]
    if dict(ident.sources) != dict(sources):
        wrong.append("sources")
    if model_sha is not None and model_sha not in (ident.models.values() if isinstance(ident.models, dict) else ()):
        wrong.append("model file")
    if wrong:
        raise FolderError(f"--resume: the run in {printable(str(folder))} does not belong to this sweep "
                          f"({', '.join(wrong)} differ); {_START_OVER}")
    rows: list[dict[str, str]] = []
    # the folder's own header, verified against its digest, its rows against the manifest's: bpc run's check
    run = RunFolder(folder, ident, trace=False, resume=True, episodes=episodes, on_row=rows.append)
    run.close()
    if len(rows) < episodes:
        return False
    for row in rows:
        on_row(row)
    return True


__all__ = ["CHECKS_JSON", "FORMAT", "RUNS", "SWEEP_JSON", "read_checks", "read_run", "slug",
           "verify_identity", "write_checks", "write_identity"]
