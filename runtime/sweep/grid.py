"""`--grid NAME=a:b:step` and `--grid NAME=v1,v2,...`: the consts a sweep varies, and their product.

Values are kept as the text `--set` would take (``0.15``, ``3``, ``true``), because that is what a
sweep's run records and what its table shows; ranges are computed exactly (decimal text read as a
:class:`~fractions.Fraction`), so ``0.15:0.30:0.05`` is the four values 0.15, 0.2, 0.25, 0.3 and
never 0.30000000000000004.  A value the program's const cannot take is the front end's error (at the
const's declaration), found before any work starts.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction

from bpc.compiler.errors import UsageError

#: more configurations than this is a typo in a step, not a sweep (10^5 episode-configurations is
#: the issue's large showcase; every configuration is at least one check and one run)
MAX_CONFIGURATIONS = 100_000


@dataclass(frozen=True)
class Axis:
    """One swept const: its name and its values in the order given (as `--set` text)."""

    name: str
    values: tuple[str, ...]


def _number(text: str, spec: str, what: str) -> Fraction:
    try:
        return Fraction(text.strip())
    except (ValueError, ZeroDivisionError):
        raise UsageError(f"--grid {spec}: {what} `{text}` is not a number",
                         help="write a range as NAME=START:STOP:STEP (e.g. FRONT=0.15:0.30:0.05) "
                         "or a list as NAME=V1,V2,... (numbers, true or false)") from None


def show(x: Fraction) -> str:
    """A value as decimal text, exact (ranges of decimals stay decimals): the front end's own `show`."""
    from bpc.compiler.types import show as show_value

    return show_value(x)


def parse_axis(spec: str) -> Axis:
    """One `--grid` option; a malformed one is a :class:`UsageError` (exit 2) that says what is wrong."""
    name, sep, rest = spec.partition("=")
    name = name.strip()
    if not sep or not name:
        raise UsageError(f"--grid expects NAME=START:STOP:STEP or NAME=V1,V2,..., got `{spec}`",
                         help="e.g. --grid FRONT=0.15:0.30:0.05 --grid THRESHOLD=0.1,0.2,0.3")
    if not name.isidentifier():
        raise UsageError(f"--grid {spec}: `{name}` is not a const name",
                         help="name a `const` of the program, e.g. --grid FRONT=0.15:0.30:0.05")
    rest = rest.strip()
    if ":" in rest:
        parts = rest.split(":")
        if len(parts) != 3:
            raise UsageError(f"--grid {spec}: a range has three parts, START:STOP:STEP",
                             help=f"e.g. --grid {name}=0.15:0.30:0.05 (both ends included when the steps reach them)")
        start, stop, step = (_number(p, spec, w) for p, w in zip(parts, ("start", "stop", "step"), strict=True))
        if step <= 0:
            raise UsageError(f"--grid {spec}: the step must be positive, got {show(step)}",
                             help=f"count down by swapping the ends: --grid {name}={parts[1]}:{parts[0]}:{parts[2]}")
        if stop < start:
            raise UsageError(f"--grid {spec}: the range is empty (stop {show(stop)} is below start {show(start)})",
                             help=f"swap the ends: --grid {name}={parts[1]}:{parts[0]}:{parts[2]}")
        count = int((stop - start) / step) + 1
        if count > MAX_CONFIGURATIONS:
            raise UsageError(f"--grid {spec}: {count:,} values; at most {MAX_CONFIGURATIONS:,} configurations",
                             help="take a larger step")
        values = tuple(show(start + k * step) for k in range(count))
    else:
        values = tuple(v.strip() for v in rest.split(","))
        if not rest or any(not v for v in values):
            raise UsageError(f"--grid {spec}: an empty value in the list",
                             help=f"e.g. --grid {name}=0.1,0.2,0.3")
        for v in values:
            if v not in ("true", "false"):
                _number(v, spec, "value")
    canon = [v if v in ("true", "false") else Fraction(v) for v in values]
    for k, c in enumerate(canon):
        if c in canon[:k]:
            raise UsageError(f"--grid {spec}: the value {values[k]} is given twice",
                             help="list each value once")
    return Axis(name, values)


def parse_grid(specs: Sequence[str]) -> tuple[Axis, ...]:
    """Every `--grid` option; a const named twice is a usage error."""
    axes = tuple(parse_axis(s) for s in specs)
    seen: set[str] = set()
    for a in axes:
        if a.name in seen:
            raise UsageError(f"--grid names `{a.name}` twice",
                             help=f"give all of {a.name}'s values in one --grid, e.g. {a.name}=0.1,0.2,0.3")
        seen.add(a.name)
    total = 1
    for a in axes:
        total *= len(a.values)
    if total > MAX_CONFIGURATIONS:
        raise UsageError(f"the grid has {total:,} configurations; at most {MAX_CONFIGURATIONS:,}",
                         help="take larger steps or fewer values")
    return axes


def configurations(axes: Sequence[Axis]) -> Iterator[tuple[tuple[str, str], ...]]:
    """Every combination of the axes' values, the first axis slowest, as ((name, value), ...)."""
    for combo in itertools.product(*(a.values for a in axes)):
        yield tuple(zip((a.name for a in axes), combo, strict=True))


__all__ = ["MAX_CONFIGURATIONS", "Axis", "configurations", "parse_axis", "parse_grid", "show"]
