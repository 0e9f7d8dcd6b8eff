"""The BFS tree on disk, for fingerprint mode (`bpc check --fingerprint`; docs/check.md, "Fingerprint mode").

In fingerprint mode memory holds only the fingerprints of the visited states; everything else the
search keeps per state goes here, in BFS id order: the state's code (one int64, or a row of int64
words), its parent's id (int64) and the two events that discovered it (selected and final, int32
each).  One file per column in a private temporary folder: a level is a contiguous range of ids, so
the frontier is read back a chunk at a time from the codes file, and a trace is rebuilt by following
parent ids through the parent file.  At the end the files are mapped read-only (``np.memmap``: only
the pages a trace touches are read).

The files are unlinked, and their folder removed, as soon as they are open: the search reaches them
through its descriptors only, so nothing is left on disk however the process ends (an error, SIGINT,
SIGTERM, even SIGKILL), and the space is freed when the last descriptor or mapping goes.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

try:
    from ..compiler.errors import IncompleteError
except ImportError:  # the source tree's verify/ imported as a top-level package
    from compiler.errors import IncompleteError

I64 = np.int64
KEEP_NAMES = False      # tests set it to look at the files while a search runs

COLUMNS = (("codes", np.dtype(np.int64)), ("parent", np.dtype(np.int64)), ("e0", np.dtype(np.int32)),
           ("fin", np.dtype(np.int32)))


class SpillError(IncompleteError):
    """Writing the spilled states failed (the disk is full, the folder went away); the message says which.
    The search turns it into the stop reason "disk" (exit 3, with what was explored)."""


class SpillTree:
    """Append-only columns of the BFS tree in a fresh folder under ``parent_dir`` (the system's temporary
    folder when None)."""

    def __init__(self, parent_dir: str | None, n_words: int, wide: bool) -> None:
        try:
            self.dir = Path(tempfile.mkdtemp(prefix="bpc-fingerprint-", dir=parent_dir))
        except OSError as exc:
            where = parent_dir or tempfile.gettempdir()
            raise SpillError(f"creating a folder for the spilled states in {where} failed: "
                             f"{exc.strerror or exc}") from None
        self.n_words = n_words
        self.wide = wide                # codes are (n, n_words) rows, even of one word
        self.count = 0
        self.fds: dict[str, int] = {}
        self.itemsize = {name: dt.itemsize * (n_words if name == "codes" else 1) for name, dt in COLUMNS}
        try:
            for name, _ in COLUMNS:
                path = self.dir / f"{name}.bin"
                self.fds[name] = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
                if not KEEP_NAMES:
                    os.unlink(path)
        except OSError as exc:
            self.close()
            raise SpillError(f"creating the files for the spilled states in {self.dir} failed: "
                             f"{exc.strerror or exc}") from None
        finally:
            if not KEEP_NAMES:
                shutil.rmtree(self.dir, ignore_errors=True)

    @property
    def nbytes(self) -> int:
        """Bytes on disk."""
        return self.count * sum(self.itemsize.values())

    def append(self, codes: np.ndarray, parent: np.ndarray, e0: np.ndarray, fin: np.ndarray) -> None:
        """Store the next ``len(codes)`` states (ids ``count ..``)."""
        n = codes.shape[0]
        if n == 0:
            return
        cols = {"codes": codes.astype(I64, copy=False), "parent": parent.astype(I64, copy=False),
                "e0": e0.astype(np.int32, copy=False), "fin": fin.astype(np.int32, copy=False)}
        for name, arr in cols.items():
            self._write(name, np.ascontiguousarray(arr), self.count * self.itemsize[name])
        self.count += n

    def _write(self, name: str, arr: np.ndarray, at: int) -> None:
        view = arr.data.cast("B")
        done = 0
        try:
            while done < len(view):
                done += os.pwrite(self.fds[name], view[done:], at + done)
        except OSError as exc:
            raise SpillError(f"writing the states to {self.dir} failed: {exc.strerror or exc}") from None

    def codes(self, start: int, stop: int) -> np.ndarray:
        """The codes of ids [start, stop) read into memory."""
        n = stop - start
        shape = (n, self.n_words) if self.wide else (n,)
        out = np.empty(shape, dtype=I64)
        view = out.data.cast("B")
        at, got = start * self.itemsize["codes"], 0
        while got < len(view):
            k = os.preadv(self.fds["codes"], [view[got:]], at + got)
            if k <= 0:
                raise SpillError(f"reading the states back from {self.dir} failed: the file is shorter than written")
            got += k
        return out

    def truncate(self, count: int) -> None:
        """Forget the states from id ``count`` on."""
        for name, fd in self.fds.items():
            os.ftruncate(fd, count * self.itemsize[name])
        self.count = min(self.count, count)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The four columns mapped read-only: (codes, parents, selected e0, final events)."""
        out = []
        for name, dt in COLUMNS:
            shape: tuple[int, ...] = (self.count, self.n_words) if (name == "codes" and self.wide) else (self.count,)
            with open(self.fds[name], "rb", closefd=False) as fh:     # the mapping keeps its own descriptor
                out.append(np.memmap(fh, dtype=dt, mode="r", shape=shape))
        return out[0], out[1], out[2], out[3]

    def close(self) -> None:
        """Close the files (mapped columns stay readable until dropped) and remove the folder if it is still
        there."""
        for fd in self.fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        self.fds = {}
        shutil.rmtree(self.dir, ignore_errors=True)
