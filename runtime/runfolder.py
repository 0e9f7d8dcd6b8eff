"""What a `bpc run --out DIR` folder is: one owner, a manifest, and verification before every resume.

A run folder holds ``episodes.csv``, ``trace.jsonl`` (with ``--trace``), ``summary.json``,
``manifest.jsonl`` and ``.lock``.  The CSV and the trace are append-only logs; the manifest says which
of their bytes are finished episodes, so that a folder is never trusted on its word:

* **One owner.**  The run holds an exclusive ``flock`` on ``DIR/.lock`` from before it reads or writes
  anything until it ends; a second ``bpc run`` on the same folder (with or without ``--resume``) is
  refused at once.  The lock dies with its process, so a killed run never blocks the next one.
* **The manifest** (``manifest.jsonl``).  Line 1, written atomically before any data, holds what
  the results depend on: the run's ``config`` (the one summary.json shows), the sha256 of every
  source file the front end read (imports too) and of every model file, and the CSV columns, plus a
  ``check`` digest of the line itself.  Then one line per finished episode, appended after the
  episode's trace lines and CSV row: the byte length and digest of its CSV row and of its trace
  lines, and a ``chain`` digest over the previous line's chain and this line, so that an edited,
  moved or deleted line is seen.  Per episode rather than per chunk: a resume then says which
  episode does not match, and a kill loses at most the one episode being written.
* **Order of writes.**  Trace lines, then the CSV row, then the manifest line, each one ``write`` to a
  file opened for appending.  A kill between any two of them (or in the middle of one) leaves bytes
  after the last manifest-recorded episode: an incomplete tail, which ``--resume`` drops (the
  episode is recomputed to the same bytes).  Nothing before it is ever rewritten in place.
* **Resume verifies.**  Every recorded episode's row and trace lines are read back and compared with
  the manifest; anything that differs (an edited row, a missing file, a damaged manifest, another
  program, model or setting, fewer ``--episodes`` than done) is a :class:`FolderError` (exit 2)
  that says what and where.  Only verified rows reach the totals.

Files that are replaced (the manifest's first version, the CSV header, summary.json, a file cut back
to its verified part) go through :mod:`bpc.compiler.safeio`: temp file beside it, fsync, rename.

Test hook (harmless; unset in normal use): ``BPC_RUN_FAULT=kill:N`` makes the process SIGKILL itself
at its N-th write into the folder, halfway through that write (an atomic replace: after its temp file
is written, before the rename); ``stop:N`` makes it SIGSTOP itself just before the N-th write (it
then holds the lock).  tests/test_run_faults.py uses it to kill a run at chosen points.  It can only
stop or kill the bpc process itself.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import os
import signal
import stat
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from bpc.compiler.errors import InputError
from bpc.compiler.safeio import OutputError, atomic_open, os_reason, printable

FORMAT = "bpc-run/1"
MANIFEST, CSV_NAME, TRACE_NAME, SUMMARY_NAME, LOCK_NAME = \
    "manifest.jsonl", "episodes.csv", "trace.jsonl", "summary.json", ".lock"
COUNT_COLUMNS = ("events", "env_steps", "overrides", "violations")
_START_OVER = "run without --resume to start over (that replaces the folder's results)"


class FolderError(InputError):
    """The folder cannot be used as asked (locked, not a folder, does not verify): exit 2."""


def digest(data: bytes) -> str:
    """128 bits of sha256: enough to tell a changed row from the one written, short enough per episode."""
    return hashlib.sha256(data).hexdigest()[:32]


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8", "surrogateescape")).hexdigest()


def _canon(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()


def _show(path: Path) -> str:
    return printable(str(path))


# ---------------------------------------------------------------- the test hook


class _Faults:
    """``BPC_RUN_FAULT=kill:N|stop:N`` (see the module docstring); counts writes into the folder."""

    def __init__(self) -> None:
        spec = os.environ.get("BPC_RUN_FAULT", "")
        self.mode, _, n = spec.partition(":")
        self.at = int(n) if self.mode in ("kill", "stop") and n.isdigit() else 0
        self.count = 0

    def point(self, half: Callable[[], None] | None = None) -> None:
        if not self.at:
            return
        self.count += 1
        if self.count != self.at:
            return
        if self.mode == "stop":
            os.kill(os.getpid(), signal.SIGSTOP)
            return
        if half is not None:
            half()
        os.kill(os.getpid(), signal.SIGKILL)


# ---------------------------------------------------------------- the lock


class FolderLock:
    """An exclusive ``flock`` on DIR/.lock, holding this process's id for the refusal message."""

    def __init__(self, out: Path) -> None:
        self.path = out / LOCK_NAME
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise FolderError(f"cannot use {_show(self.path)} as the lock of the --out folder: {os_reason(exc)}") \
                from None
        import fcntl

        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            pid = ""
            with contextlib.suppress(OSError, ValueError):
                pid = os.pread(self.fd, 32, 0).decode("ascii", "replace").strip()
            os.close(self.fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f"pid {pid}" if pid.isdigit() else "pid unknown"
                raise FolderError(f"{_show(out)} is being written by another bpc run ({who}); "
                                  "wait for it or choose another --out") from None
            raise FolderError(f"cannot lock {_show(self.path)}: {os_reason(exc)} (the folder's file system "
                              "does not support locks; choose an --out on a local disk)") from None
        with contextlib.suppress(OSError):
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)        # closing the last descriptor releases the flock
            self.fd = -1


def prepare_folder(out: Path) -> None:
    """Make DIR (and its parents); a file in its place, or an unwritable place, is a FolderError."""
    if out.exists() and not out.is_dir():
        raise FolderError(f"--out {_show(out)} is a file, not a folder; choose a folder name")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FolderError(f"cannot make the --out folder {_show(out)}: {os_reason(exc)}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise FolderError(f"cannot write into the --out folder {_show(out)}: Permission denied (EACCES)")


# ---------------------------------------------------------------- the manifest


@dataclass(frozen=True)
class Identity:
    """What a run's results depend on: compared field by field before a resume."""

    config: Mapping[str, Any]
    sources: Mapping[str, str]            # file name as diagnostics show it -> sha256 of its text
    models: Mapping[str, str | None]      # dnn -> sha256 of its model file (None: not a file)
    columns: Sequence[str]

    def header(self) -> dict[str, Any]:
        body = {"format": FORMAT, "config": dict(self.config), "sources": dict(sorted(self.sources.items())),
                "models": dict(sorted(self.models.items())), "columns": list(self.columns)}
        return {**body, "check": digest(_canon(body))}


def _values(v: Any) -> str:
    text = json.dumps(v, sort_keys=True)
    return printable(text if len(text) <= 60 else text[:57] + "...")


def identity_diff(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """What differs between a manifest's header and this run's, in words."""
    def as_dict(v: Any) -> Mapping[str, Any]:
        return v if isinstance(v, dict) else {}          # a forged header of another shape differs everywhere

    out: list[str] = []
    oc, nc = as_dict(old.get("config")), new["config"]
    for k in sorted(set(oc) | set(nc)):
        if k == "sha256" or oc.get(k) == nc.get(k):
            continue
        out.append(f"{k}: the run has {_values(oc.get(k))}, now {_values(nc.get(k))}")
    os_, ns = as_dict(old.get("sources")), new["sources"]
    changed = [f for f in sorted(set(os_) | set(ns)) if os_.get(f) != ns.get(f)]
    for f in changed:
        what = "is new" if f not in os_ else "is no longer read" if f not in ns else "changed"
        out.append(f"source {printable(f)} {what}")
    om, nm = as_dict(old.get("models")), new["models"]
    for d in sorted(set(om) | set(nm)):
        if om.get(d) != nm.get(d):
            out.append(f"the model file of dnn `{printable(d)}` changed")
    if old.get("columns") != new["columns"]:
        out.append("the columns of episodes.csv")
    return out


def parse_row(columns: Sequence[str], raw: bytes, path: str, line: int) -> dict[str, str]:
    """One verified CSV row as a dict; any field that is not what bpc writes is a FolderError."""
    where = f"{path} line {line}"
    try:
        values = next(csv.reader(io.StringIO(raw.decode("utf-8"))))
    except (UnicodeDecodeError, StopIteration, csv.Error):
        raise FolderError(f"{where} is not a CSV row") from None
    if len(values) != len(columns):
        raise FolderError(f"{where} has {len(values)} fields, episodes.csv has {len(columns)} columns")
    row = dict(zip(columns, values, strict=True))
    counts = [c for c in columns if c in ("episode", "seed", *COUNT_COLUMNS)
              or c.startswith(("override.", "violations."))]
    for c in counts:
        v = row[c]
        if not (v.isascii() and v.isdigit()):
            raise FolderError(f"{where}: `{printable(c)}` is `{printable(v[:40])}`, not a count")
    try:
        float(row.get("reward", "0"))
    except ValueError:
        raise FolderError(f"{where}: `reward` is `{printable(row['reward'][:40])}`, not a number") from None
    if not row.get("outcome"):
        raise FolderError(f"{where}: `outcome` is empty")
    return row


class _Reader:
    """Exact-length reads from a file that the manifest describes, with line numbers for messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fh: BinaryIO = open(path, "rb")  # noqa: SIM115
        self.pos = 0
        self.line = 1

    def read(self, n: int) -> bytes:
        data = self.fh.read(max(0, min(n, self.size() - self.pos)))     # a forged length allocates nothing
        self.pos += len(data)
        return data

    def context(self, start: int) -> str:
        """The line at byte `start` as it reads now, for a message."""
        self.fh.seek(start)
        text = self.fh.read(200).split(b"\n", 1)[0].decode("utf-8", "replace")
        return printable(text[:80] + ("..." if len(text) > 80 else ""))

    def size(self) -> int:
        return os.fstat(self.fh.fileno()).st_size

    def close(self) -> None:
        self.fh.close()


@dataclass
class Verified:
    """What --resume found: how many finished episodes, and where each file's verified part ends."""

    count: int = 0
    csv_end: int = 0
    trace_end: int = 0
    manifest_end: int = 0
    chain: str = ""
    repaired: list[str] = field(default_factory=list)


def _manifest_lines(path: Path) -> Iterator[tuple[int, bytes, bool]]:
    """(line number, bytes, complete) for each line of the manifest."""
    with open(path, "rb") as fh:
        for n, line in enumerate(fh, start=1):
            yield n, line, line.endswith(b"\n")


def verify(out: Path, ident: Identity, trace: bool, episodes: int,
           on_row: Callable[[dict[str, str]], None]) -> Verified:
    """Check every recorded episode of DIR against its manifest; FolderError on anything that does not match.

    `on_row` sees each verified row in order (the totals are built from these, never from unchecked
    bytes).  Bytes after the last recorded episode (a kill's incomplete tail) are left for
    :meth:`RunFolder._resume` to drop."""
    man, csv_path, trace_path = out / MANIFEST, out / CSV_NAME, out / TRACE_NAME
    if not man.is_file():
        what = "no run to continue" if not csv_path.exists() else \
            "episodes.csv but no manifest.jsonl (written by a bpc before manifests, or the manifest was deleted)"
        raise FolderError(f"--resume: {_show(out)} has {what}; {_START_OVER}")
    new = ident.header()
    lines = _manifest_lines(man)
    first = next(lines, None)
    try:
        if first is None or not first[2]:
            raise ValueError
        old = json.loads(first[1])
        if not isinstance(old, dict) or old.get("check") != digest(_canon({k: v for k, v in old.items()
                                                                            if k != "check"})):
            raise ValueError
    except ValueError:
        raise FolderError(f"--resume: {_show(man)} line 1 is damaged or was edited; {_START_OVER}") from None
    if old.get("format") != FORMAT:
        raise FolderError(f"--resume: {_show(man)} is format {_values(old.get('format'))}, this bpc writes "
                          f"{FORMAT}; {_START_OVER}")
    diff = identity_diff(old, new)
    if diff:
        raise FolderError(f"--resume: the run in {_show(out)} was made with other settings ({'; '.join(diff)}); "
                          f"{_START_OVER}")
    v = Verified(manifest_end=len(first[1]), chain=old["check"])
    header = (",".join(ident.columns) + "\n").encode()
    csv_r = _Reader(csv_path) if csv_path.is_file() else None
    csv_problem = "is missing" if csv_r is None else None
    if csv_r is not None and csv_r.read(len(header)) != header:
        csv_problem = f"does not start with this run's columns (`{csv_r.context(0)}`)"
    trace_r = _Reader(trace_path) if trace and trace_path.is_file() else None
    v.csv_end = len(header)
    csv_shown = _show(csv_path)
    try:
        for n, line, complete in lines:
            if not complete:
                v.repaired.append(f"{MANIFEST}: a cut line after episode {v.count - 1} dropped")
                break
            j = v.count
            entry = _entry(line, j, v.chain, trace)
            if entry is None:
                raise FolderError(f"--resume: {_show(man)} line {n} (episode {j}) is damaged or was edited; "
                                  f"{_START_OVER}")
            if j >= episodes:
                total = _count_rest(j, lines)
                raise FolderError(f"--resume --episodes {episodes}: the run in {_show(out)} already has {total} "
                                  f"finished episodes; give --episodes {total} or more, or {_START_OVER}")
            (cn, ch), tr, v.chain = entry["csv"], entry.get("trace"), entry["chain"]
            if csv_problem is not None or csv_r is None:
                raise FolderError(f"--resume: {_show(csv_path)} {csv_problem}, but the manifest records finished "
                                  f"episodes; {_START_OVER}")
            start = csv_r.pos
            raw = csv_r.read(cn)
            if not raw:
                total = _count_rest(j, lines)
                raise FolderError(f"--resume: {_show(csv_path)} ends after episode {j - 1}, but the manifest "
                                  f"records {total} finished episodes; {_START_OVER}")
            if digest(raw) != ch:
                if len(raw) < cn and b"\n" not in raw and csv_r.pos >= csv_r.size():
                    raise FolderError(f"--resume: {_show(csv_path)} ends in the middle of the row of episode {j} "
                                      f"(line {j + 2}), which the manifest records as finished; {_START_OVER}")
                raise FolderError(f"--resume: {_show(csv_path)} line {j + 2} (episode {j}) is not the row this run "
                                  f"wrote: `{csv_r.context(start)}`; {_START_OVER}")
            row = parse_row(ident.columns, raw, csv_shown, j + 2)
            if row["episode"] != str(j):
                raise FolderError(f"--resume: {_show(csv_path)} line {j + 2} is episode {printable(row['episode'])}, "
                                  f"expected {j}; {_START_OVER}")
            if trace and tr is not None:
                tn, th = tr
                if trace_r is None:
                    raise FolderError(f"--resume: {_show(trace_path)} is missing, but the run has --trace and the "
                                      f"manifest records finished episodes; {_START_OVER}")
                got = trace_r.read(tn)
                lines_in = got.count(b"\n")
                if digest(got) != th:
                    span = f"line {trace_r.line}" if lines_in <= 1 else f"lines {trace_r.line}-{trace_r.line + lines_in - 1}"
                    what = "the file ends before them" if len(got) < tn and trace_r.pos >= trace_r.size() else \
                        _first_bad_json(got, trace_r.line)
                    raise FolderError(f"--resume: {_show(trace_path)} {span} (the events of episode {j}) are not what "
                                      f"this run wrote{what}; {_START_OVER}")
                trace_r.line += lines_in
                v.trace_end = trace_r.pos
            v.csv_end = csv_r.pos
            v.manifest_end += len(line)
            v.count += 1
            on_row(row)
    finally:
        for r in (csv_r, trace_r):
            if r is not None:
                r.close()
    return v


def _first_bad_json(chunk: bytes, first_line: int) -> str:
    """`: line N is not JSON (`...`)` for the first such line of a trace chunk, else ""."""
    for k, line in enumerate(chunk.split(b"\n")[:-1]):
        try:
            json.loads(line)
        except ValueError:
            text = line.decode("utf-8", "replace")
            return f": line {first_line + k} is not a JSON object (`{printable(text[:80])}`)"
    return ""


def _count_rest(j: int, lines: Iterator[tuple[int, bytes, bool]]) -> int:
    """How many episodes the manifest records in all, given that `j` were read before."""
    return j + 1 + sum(1 for _n, _line, complete in lines if complete)


def _entry(line: bytes, j: int, prev: str, trace: bool) -> dict[str, Any] | None:
    try:
        e = json.loads(line)
        cn, ch = e["csv"]
        ok = e["episode"] == j and isinstance(cn, int) and cn > 0 and isinstance(ch, str)
        if trace:
            tn, th = e["trace"]
            ok = ok and isinstance(tn, int) and tn >= 0 and isinstance(th, str)
        elif "trace" in e:
            ok = False
    except (ValueError, KeyError, TypeError):
        return None
    if not ok or e.get("chain") != _chain(prev, j, e["csv"], e.get("trace")):
        return None
    return dict(e)


def _chain(prev: str, j: int, csv_part: Sequence[Any], trace_part: Sequence[Any] | None) -> str:
    return digest(_canon([prev, j, list(csv_part), list(trace_part) if trace_part is not None else None]))


def entry_line(j: int, prev: str, row: bytes, trace: bytes | None) -> tuple[bytes, str]:
    """The manifest line of episode `j` and its chain digest."""
    c = [len(row), digest(row)]
    t = [len(trace), digest(trace)] if trace is not None else None
    chain = _chain(prev, j, c, t)
    e: dict[str, Any] = {"episode": j, "csv": c}
    if t is not None:
        e["trace"] = t
    e["chain"] = chain
    return json.dumps(e, separators=(",", ":")).encode() + b"\n", chain


# ---------------------------------------------------------------- writing


def _copy_prefix(path: Path, n: int, faults: _Faults) -> None:
    """Replace `path` with its first `n` bytes (atomically: a kill leaves the old file or the new one)."""
    with atomic_open(path, "wb") as dst, open(path, "rb") as src:
        left = n
        while left > 0:
            block = src.read(min(left, 1 << 20))
            if not block:
                break
            dst.write(block)
            left -= len(block)
        dst.flush()
        faults.point()


def remove_stale_temps(out: Path) -> None:
    """Temp files that a killed run left beside its files (we hold the lock: nobody else is writing)."""
    for name in (MANIFEST, CSV_NAME, TRACE_NAME, SUMMARY_NAME):
        for p in out.glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()


class RunFolder:
    """The files of one run folder, held under its lock: a fresh start or a verified resume, then appends."""

    def __init__(self, out: Path, ident: Identity, *, trace: bool, resume: bool, episodes: int,
                 on_row: Callable[[dict[str, str]], None]) -> None:
        self.out, self.ident, self.trace = out, ident, trace
        self.faults = _Faults()
        self.fds: dict[str, int] = {}
        self.broken = False
        self.repaired: list[str] = []
        if resume and not out.is_dir():
            raise FolderError(f"--resume: {_show(out)} has no run to continue (there is no such folder); "
                              "run without --resume to start one")
        prepare_folder(out)
        self.lock = FolderLock(out)
        try:
            remove_stale_temps(out)
            if resume:
                self._resume(episodes, on_row)
            else:
                self._fresh()
            for name in (TRACE_NAME, CSV_NAME, MANIFEST) if trace else (CSV_NAME, MANIFEST):
                try:
                    self.fds[name] = os.open(out / name, os.O_WRONLY | os.O_APPEND | os.O_CLOEXEC)
                except OSError as exc:
                    raise OutputError(out / name, os_reason(exc)) from None
        except BaseException:
            self.close()
            raise

    @property
    def header_bytes(self) -> bytes:
        return (",".join(self.ident.columns) + "\n").encode()

    def _replace(self, name: str, data: bytes) -> None:
        path = self.out / name
        with atomic_open(path, "wb") as fh:
            fh.write(data)
            fh.flush()
            self.faults.point()

    def _fresh(self) -> None:
        """The manifest first (a kill after it leaves a folder that resumes from episode 0), then the data files."""
        header = self.ident.header()
        self._replace(MANIFEST, json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\n")
        self.chain = header["check"]
        self.done = 0
        self._replace(CSV_NAME, self.header_bytes)
        trace_path = self.out / TRACE_NAME
        if self.trace:
            self._replace(TRACE_NAME, b"")
        elif trace_path.exists():
            try:
                trace_path.unlink()
            except OSError as exc:
                raise OutputError(trace_path, os_reason(exc)) from None

    def _resume(self, episodes: int, on_row: Callable[[dict[str, str]], None]) -> None:
        try:
            v = verify(self.out, self.ident, self.trace, episodes, on_row)
        except OSError as exc:
            raise FolderError(f"--resume: cannot read {printable(str(exc.filename or self.out))}: "
                              f"{os_reason(exc)}") from None
        self.chain, self.done = v.chain, v.count
        self.repaired = list(v.repaired)
        csv_path, trace_path, man = self.out / CSV_NAME, self.out / TRACE_NAME, self.out / MANIFEST
        if not csv_path.is_file() or _head(csv_path, len(self.header_bytes)) != self.header_bytes:
            # only reached with no finished episode (verify refuses otherwise): nothing of value to keep
            self.repaired.append(f"{CSV_NAME}: rewritten (it had no finished episode)")
            self._replace(CSV_NAME, self.header_bytes)
        elif csv_path.stat().st_size > v.csv_end:
            self.repaired.append(f"{CSV_NAME}: {csv_path.stat().st_size - v.csv_end} bytes after episode "
                                 f"{self.done - 1} dropped")
            _copy_prefix(csv_path, v.csv_end, self.faults)
        if self.trace:
            if not trace_path.is_file():
                self.repaired.append(f"{TRACE_NAME}: rewritten (it had no finished episode)")
                self._replace(TRACE_NAME, b"")
            elif trace_path.stat().st_size > v.trace_end:
                self.repaired.append(f"{TRACE_NAME}: {trace_path.stat().st_size - v.trace_end} bytes after episode "
                                     f"{self.done - 1} dropped")
                _copy_prefix(trace_path, v.trace_end, self.faults)
        if man.stat().st_size > v.manifest_end:
            _copy_prefix(man, v.manifest_end, self.faults)

    def _append(self, name: str, data: bytes) -> None:
        fd = self.fds[name]
        view = memoryview(data)

        def half() -> None:
            os.write(fd, view[: len(view) // 2])

        self.faults.point(half)
        try:
            while view:
                n = os.write(fd, view)
                view = view[n:]
        except OSError as exc:
            self.broken = True
            raise OutputError(self.out / name, os_reason(exc)) from None

    def append(self, row: bytes, trace: bytes | None) -> None:
        """Record one finished episode: its trace lines, its CSV row, then its manifest line."""
        if self.broken:
            raise OutputError(self.out, "an earlier write failed")
        if self.trace:
            self._append(TRACE_NAME, trace or b"")
        self._append(CSV_NAME, row)
        line, chain = entry_line(self.done, self.chain, row, (trace or b"") if self.trace else None)
        self._append(MANIFEST, line)
        self.chain = chain
        self.done += 1

    def sync(self) -> None:
        """fsync the logs, data before manifest (so that after a power loss the manifest rarely runs ahead)."""
        for name in (TRACE_NAME, CSV_NAME, MANIFEST):
            fd = self.fds.get(name)
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.fsync(fd)

    def write_summary(self, data: bytes) -> None:
        if self.broken:
            return
        with atomic_open(self.out / SUMMARY_NAME, "wb") as fh:
            fh.write(data)
            fh.flush()
            self.faults.point()

    def close(self) -> None:
        for fd in self.fds.values():
            with contextlib.suppress(OSError):
                os.close(fd)
        self.fds = {}
        lock = getattr(self, "lock", None)
        if lock is not None:
            lock.release()


def _head(path: Path, n: int) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def model_digests(paths: Mapping[str, Path | None]) -> dict[str, str | None]:
    """sha256 of each dnn's model file (a regular file; anything else has no digest)."""
    out: dict[str, str | None] = {}
    for name, p in paths.items():
        out[name] = None
        if p is None:
            continue
        try:
            if stat.S_ISREG(os.stat(p).st_mode):
                out[name] = file_sha256(p)
        except OSError:
            pass
    return out


__all__ = ["FORMAT", "FolderError", "FolderLock", "Identity", "RunFolder", "digest",
           "entry_line", "identity_diff", "model_digests", "parse_row", "prepare_folder", "text_sha256",
           "verify"]
