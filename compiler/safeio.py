"""Replacing a user's file or a result so that a failure never loses what was there.

Every file bpc replaces (a source under `bpc fmt --write`, summary.json, reports, SARIF, DOT, figures)
goes through `atomic_write_*`: the new bytes are written to a temp file beside the target (same folder,
so the rename cannot cross a file system), flushed and fsynced, then renamed over the target, and the
folder is fsynced so the rename itself survives a crash.  On any failure (a full disk, a file-size limit,
a read-only folder) the temp file is removed, the old file is untouched, and an `OutputError` names the
path and the operating system's reason; the CLI turns it into exit 2.

Temp names carry the process id and a random part, so two processes writing beside each other never
share one (a shared `summary.json.tmp` let two runs overwrite each other's half-written file).

`printable` makes program text safe to show on a terminal: a message from an `assert` or an event
name may hold escape sequences that would set the window title or clear the screen.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from .errors import InputError


class OutputError(InputError):
    """A file could not be written; the old one, if any, is untouched."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot write {self.path}: {reason}")


def os_reason(exc: OSError) -> str:
    """The OS's words for an error (`No space left on device`), never a Python repr."""
    if exc.errno is not None:
        name = errno.errorcode.get(exc.errno, "")
        text = exc.strerror or os.strerror(exc.errno)
        return f"{text} ({name})" if name else text
    return str(exc) or type(exc).__name__


def temp_name(path: Path) -> Path:
    """A temp file beside `path`, unique to this process and this call."""
    import secrets  # here, not at the top: it costs `bpc --version` 6 ms (hashlib, random)

    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return                      # some file systems do not let a folder be opened: best effort
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def special_file(path: Path) -> bool:
    """Whether `path` exists as something other than a regular file, a folder or a link (a device such
    as /dev/full, a pipe, a socket): replacing one by a file would destroy it, so writers refuse."""
    try:
        mode = os.lstat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode) or stat.S_ISLNK(mode))


def _refuse_special(target: Path) -> None:
    if special_file(target):
        raise OutputError(target, "it is not a regular file (a device, a pipe or a socket); bpc replaces only "
                          "regular files")


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8",
                newline: str | None = None) -> Iterator[IO[str]]:
    """Open a temp file beside `path` for writing; on a clean exit it replaces `path` atomically.

    The file keeps the old file's permission bits when there is one (a formatter must not make a
    user's source world-readable or drop its executable bit)."""
    target = Path(path)
    if target.is_dir():
        raise OutputError(target, "it is a directory")
    _refuse_special(target)
    tmp = temp_name(target)
    try:
        fh = open(tmp, mode, encoding=None if "b" in mode else encoding,  # noqa: SIM115
                  newline=None if "b" in mode else newline)
    except OSError as exc:
        raise OutputError(target, os_reason(exc)) from None
    ok = False
    try:
        try:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        finally:
            fh.close()
        with contextlib.suppress(OSError):
            os.chmod(tmp, os.stat(target).st_mode & 0o7777)
        os.replace(tmp, target)
        ok = True
    except OSError as exc:
        raise OutputError(target, os_reason(exc)) from None
    finally:
        if not ok:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    _fsync_dir(target.parent if str(target.parent) else Path("."))


def make_dir(path: str | os.PathLike[str]) -> Path:
    """Create an output folder (and its parents), or raise an `OutputError` saying why not (a file in
    the way, a read-only file system, no permission) instead of a bare OSError."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(folder, "it exists and is not a folder") from None
    except OSError as exc:
        raise OutputError(folder, os_reason(exc)) from None
    return folder


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace `path` with `data`, all or nothing."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)  # type: ignore[arg-type]


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> None:
    """Replace `path` with `text`, all or nothing (newlines written as given)."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_save(path: str | os.PathLike[str], save: Callable[[Path], None]) -> None:
    """Let a library that writes by file name (matplotlib's `savefig`) write atomically too:
    `save(tmp)` writes the temp file, which then replaces `path`.  The temp name keeps the suffix,
    since such libraries choose the format from it."""
    target = Path(path)
    _refuse_special(target)
    tmp = temp_name(target).with_suffix(target.suffix)
    try:
        save(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        raise OutputError(target, os_reason(exc)) from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    _fsync_dir(target.parent if str(target.parent) else Path("."))


_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def printable(text: str, keep_newlines: bool = False) -> str:
    """Program text made safe for a terminal: control characters (ESC, BEL, CR, DEL, C1, bidi
    overrides...) shown as escapes (`\\x1b`), so a message can never move the cursor, retitle the
    window or clear the screen."""
    out = []
    for ch in text:
        if ch == "\n" and keep_newlines:
            out.append(ch)
        elif ch.isprintable() or ch == " ":
            out.append(ch)
        elif ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        else:
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}")
    return "".join(out)
