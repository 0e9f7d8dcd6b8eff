"""The front end in one call: read a file, parse, resolve imports, check.  Used by the CLI, the API and
the tests.

Reading is bounded: a program is a regular file of at most :data:`MAX_SOURCE_BYTES` (a FIFO, a device
such as `/dev/zero` or a multi-gigabyte file is refused with a diagnostic, never read).  Every file
read, imported ones included, is kept in ``sources`` so diagnostics inside an imported file are quoted
from that file: :attr:`Checked.sources` on success, ``CompileError.sources`` on failure.
"""

from __future__ import annotations

import dataclasses
import os
import stat
from collections.abc import Mapping
from pathlib import Path

from . import ast as A
from .check import check
from .diagnostics import CompileError, Diagnostic, Label, Span, error
from .parse import parse
from .program import Checked
from .types import Value

#: how deep imports may nest (main file -> a -> b -> ...)
MAX_IMPORT_DEPTH = 64
#: the largest program file read (a `.bp` program is text written by people; 16 MiB is far beyond that)
MAX_SOURCE_BYTES = 16 << 20


def _file_span(p: str) -> Span:
    return Span(p, 0, 0, 0, 0)


def read_source(path: str | Path, *, at: Span | None = None, what: str = "") -> str:
    """The text of a `.bp` file: a regular file of at most MAX_SOURCE_BYTES, valid UTF-8.

    ``at`` is where the file was named (an `import`): errors are reported there instead of at the
    file itself.
    """
    p = Path(path)
    where = at or _file_span(str(p))
    name = what or str(p)

    def fail(code: str, msg: str, hint: str = "") -> CompileError:
        return CompileError([error(code, msg, where, help=hint or ())])

    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise fail("file", f"no such file: {name}", "check the path; an import's path is relative to the "
                   "importing file" if at else "check the path; `.bp` files live under rules/") from None
    except OSError as exc:
        raise fail("file", f"cannot read {name}: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise fail("file", f"{name} is a directory, not a `.bp` file", "name a `.bp` file")
    if not stat.S_ISREG(st.st_mode):
        raise fail("file", f"{name} is not a regular file (a device, pipe or socket)",
                   "a program is read from a regular `.bp` file; save the text to a file first")
    if st.st_size > MAX_SOURCE_BYTES:
        raise fail("file", f"{name} is too large ({st.st_size:,} bytes; at most {MAX_SOURCE_BYTES:,})",
                   "a `.bp` program is source text; split it with `import`, or check that this is the right file")
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(MAX_SOURCE_BYTES + 1)
    except OSError as exc:
        raise fail("file", f"cannot read {name}: {exc.strerror}") from None
    if len(data) > MAX_SOURCE_BYTES:          # it grew between stat and read
        raise fail("file", f"{name} is too large (more than {MAX_SOURCE_BYTES:,} bytes)",
                   "a `.bp` program is source text; check that this is the right file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        col = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        err = CompileError([error("encoding", "the file is not valid UTF-8", Span(str(p), line, col, line, col + 1),
                                  help="save the file as UTF-8")])
        err.sources = {str(p): data.decode("utf-8", errors="replace")}
        raise err from None


# ---------------------------------------------------------------- imports

def _display(path: Path, absolute: bool) -> str:
    """How an imported file is named in diagnostics: like the main file was (relative to the working
    directory, or absolute)."""
    if absolute:
        return str(path)
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def resolve_imports(module: A.Module, text: str, sources: dict[str, str]) -> A.Module:
    """The program with every `import` replaced by the imported file's declarations (recursively).

    A file imported twice (by any path) joins once; an import cycle is an error at the import that
    closes it, naming the cycle; a missing file is an error at the import.  Names declared in two
    files are reported by the checker (duplicate, with both spans).
    """
    sources.setdefault(module.file, text)
    if not any(isinstance(d, A.Import) for d in module.decls):
        return module
    root = Path(module.file)
    absolute = root.is_absolute()
    diags: list[Diagnostic] = []
    done: set[Path] = {root.resolve()}
    decls: list[A.Decl] = []
    files: list[str] = [module.file]

    def visit(mod: A.Module, here: Path, stack: list[tuple[Path, str, Span | None]]) -> None:
        for d in mod.decls:
            if not isinstance(d, A.Import):
                decls.append(d)
                continue
            target = (here.parent / d.path).resolve()
            shown = _display(target, absolute)
            on_stack = [i for i, (p, _, _) in enumerate(stack) if p == target]
            if on_stack:
                cycle = [name for _, name, _ in stack[on_stack[0]:]] + [shown]
                labels = [Label(sp, "imported here") for _, _, sp in stack[on_stack[0] + 1:] if sp is not None]
                diags.append(error("import-cycle", "import cycle: " + " -> ".join(cycle), d.path_span,
                                   label="closes the cycle", labels=labels,
                                   help="move the shared declarations into a file both import, and import "
                                   "it from each"))
                continue
            if target in done:
                continue                      # imported before: its declarations joined once already
            done.add(target)
            if len(stack) > MAX_IMPORT_DEPTH:
                diags.append(error("import-depth", f"imports nest more than {MAX_IMPORT_DEPTH} files deep",
                                   d.path_span, label="one import too many",
                                   help="import the libraries from one file instead of chaining them"))
                continue
            try:
                sub_text = read_source(target, at=d.path_span, what=f"`{d.path}`")
            except CompileError as exc:
                diags.extend(exc.diagnostics)
                sources.update(exc.sources)
                continue
            sources[shown] = sub_text          # before parsing: a syntax error in it is quoted too
            try:
                sub = parse(sub_text, shown)
            except CompileError as exc:
                diags.extend(exc.diagnostics)
                continue
            files.append(shown)
            visit(sub, target, stack + [(target, shown, d.path_span)])

    visit(module, root, [(root.resolve(), module.file, None)])
    if diags:
        err = CompileError(diags)
        err.sources = dict(sources)
        raise err
    return A.Module(module.file, tuple(decls), tuple(files))


def check_source(text: str, file: str = "<input>", overrides: Mapping[str, Value] | None = None,
                 sources: dict[str, str] | None = None) -> Checked:
    """Parse and check source text (raises CompileError); imports resolve relative to ``file``."""
    srcs = sources if sources is not None else {}
    srcs.setdefault(file, text)
    try:
        module = resolve_imports(parse(text, file), text, srcs)
        checked = check(module, overrides)
    except CompileError as exc:
        if not getattr(exc, "sources", None):
            exc.sources = dict(srcs)
        raise
    return dataclasses.replace(checked, sources=dict(srcs))


def load(path: str | Path, overrides: Mapping[str, Value] | None = None) -> tuple[str, Checked]:
    """Read, parse and check a file; returns the text (for rendering diagnostics) and the program.

    ``checked.sources`` (and ``CompileError.sources``) hold the text of every file read, by the name
    its diagnostics use.
    """
    text = read_source(path)
    return text, check_source(text, str(path), overrides)
