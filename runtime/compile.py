"""From a `.bp` file (or its text) to a runnable :class:`~.plan.Plan`: the front end, the lowering and
the plan in one call.

Why one module: the chain ``build_plan(lower(load(path, sets)[1]))`` was spelled out wherever a plan
was needed (`bpc run`, :func:`bpc.runtime.run_file`, the case studies' experiments, tests, benchmarks),
and a change to it (a budget, a pass, where the sources of an error are kept) had to be made in each.
:func:`compile_program` keeps what `bpc run` needs besides the plan (the text it hashes, the files the
front end read); :func:`compile_plan` (a file), :func:`compile_text` (source text) and :func:`plan_of`
(a program already checked) return the plan alone.

Errors: :class:`~bpc.compiler.diagnostics.CompileError` for a program with errors (front end or
lowering; its ``sources`` hold every file read, so the CLI can quote them without reading a file
twice) and :class:`~.plan.PlanError` for what the runtime cannot run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bpc.compiler.diagnostics import CompileError

if TYPE_CHECKING:
    from bpc.compiler.program import Checked
    from bpc.compiler.types import Value

    from .plan import Plan


@dataclass(frozen=True)
class Compiled:
    """A program on its way to the runtime: what was read, what the checker made of it, the plan.

    `bpc run` records the text's digest and every source's in its run folder's manifest, so it needs
    more than the plan."""

    text: str            # the program's own text, as read (once: the path may be a pipe)
    checked: Checked     # the checked program (``checked.sources``: every file the front end read)
    plan: Plan


def compile_program(path: str | Path, sets: Mapping[str, Value] | None = None) -> Compiled:
    """Read, check, lower and plan the program at ``path`` with the ``--set`` overrides ``sets``."""
    from bpc.compiler.frontend import load

    text, checked = load(path, sets)
    return Compiled(text, checked, _plan(checked, {str(path): text}))


def compile_plan(path: str | Path, sets: Mapping[str, Value] | None = None) -> Plan:
    """The plan of the program at ``path`` (see :func:`compile_program`)."""
    return compile_program(path, sets).plan


def compile_text(text: str, file: str = "<input>", sets: Mapping[str, Value] | None = None) -> Plan:
    """The plan of program text; ``file`` names it in diagnostics, and its imports resolve next to it."""
    from bpc.compiler.frontend import check_source

    return _plan(check_source(text, file, sets), {file: text})


def plan_of(checked: Checked) -> Plan:
    """The plan of a program already checked (by :func:`bpc.compiler.frontend.load` or ``check_source``)."""
    return _plan(checked, {})


def _plan(checked: Checked, read: dict[str, str]) -> Plan:
    from bpc.compiler.lower import lower

    from .plan import build_plan

    try:
        program = lower(checked)
    except CompileError as exc:        # the lowering's errors quote the files the front end read
        exc.sources = {**exc.sources, **{k: v for k, v in read.items() if k not in exc.sources}}
        raise
    return build_plan(program)


__all__ = ["Compiled", "compile_plan", "compile_program", "compile_text", "plan_of"]
