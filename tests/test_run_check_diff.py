"""Check against run: every failure `bpc run` can show must be a violation `bpc check` reports.

Random small programs (seeded) with an input ``O(x: real 0..1)`` and an output ``Act`` are built from
parts that can each fail one way: a guarded responder (stall), a sync point that blocks ``Act`` until
an ``A`` nobody requests (deadlock), an assertion on the input, a loop of internal events that keeps
``Act`` blocked (livelock), a bounded counter (range), a `log` of
``x - c`` (expression-error).  Each program is run (`random` environment,
a few short episodes, both engines agree elsewhere) and checked; for every failure outcome of the run,
the check must report a violation of the same kind (docs/reference.md §12: "check reports every failure
outcome run can produce").  A path of the check ends at a failed assertion while an episode goes on
after one, so an episode's outcome is compared only when no assertion failed in it.  The runs are seeded, so the programs and outcomes are the same every time.
"""

from __future__ import annotations

import random
from typing import Any

import pytest

from bpc.compiler.diagnostics import CompileError
from bpc.compiler.frontend import check_source
from bpc.compiler.lower import lower
from bpc.runtime import RunOptions
from bpc.runtime.compile import compile_text
from bpc.runtime.env import get_env
from bpc.runtime.executor import LEGACY_OUTCOMES
from bpc.runtime.runner import run_episodes
from bpc.verify.report import check_program

HEADER = "input event O(x: real 0..1)\noutput event Act\nevent A\nevent B\n"
PROGRAMS = 40


PROBE = """input event O(x: real 0..1)
output event Act
scenario R { loop { wait O
  request Act } }
scenario C { var h: int 0..1 = 1
  o = wait O
  if o.x > 0.5 { h = h + 1 }
  wait O }
"""


def lowers_range_errors() -> bool:
    """Whether the frontend lowers an out-of-domain assignment to an error state of kind `range`
    (before, it is a compile error, and a counter that overflows in a loop is enumerated without end,
    so the generator leaves counters out)."""
    try:
        program = lower(check_source(PROBE, "probe.bp"))
    except CompileError:
        return False
    return any(s.error_kind == "range" for a in program.automata for s in a.states)


RANGES = lowers_range_errors()


def _c(rnd: random.Random) -> str:
    return f"0.{rnd.randint(1, 9)}"


def _parts(rnd: random.Random, i: int) -> list[str]:
    """The scenarios that can fail: each is kept with some probability, with random constants."""
    parts = []
    if rnd.random() < 0.35:      # deadlock: Act stays blocked until an A that nobody requests
        parts.append(f"scenario Q{i} {{ loop {{ o = wait O\n  if o.x > {_c(rnd)} {{ wait A block Act }} }} }}")
    if rnd.random() < 0.35:      # assertion on the input
        parts.append(f"scenario P{i} {{ loop {{ o = wait O\n  assert o.x < {_c(rnd)}, \"x too big\" }} }}")
    if rnd.random() < 0.3:       # livelock: internal events forever, Act blocked meanwhile
        parts.append(f"scenario L{i} {{ loop {{ o = wait O\n  if o.x > {_c(rnd)} {{ loop {{ request B block Act }} }} }} }}")
    if rnd.random() < 0.3 and RANGES:        # range: a counter of big inputs in 0..k
        parts.append(f"scenario C{i} {{ var h: int 0..{rnd.randint(1, 3)} = 0\n"
                     f"  loop {{ o = wait O\n  if o.x > {_c(rnd)} {{ h = h + 1 }} }} }}")
    return parts


def program(seed: int) -> str:
    rnd = random.Random(seed)
    if rnd.random() < 0.4:       # stall: the only responder answers big inputs only
        resp = f"scenario R {{ loop {{ wait O as o if o.x > {_c(rnd)}\n  request Act }} }}"
    else:
        resp = "scenario R { loop { wait O\n  request Act } }"
    parts = [resp]
    for i in range(rnd.randint(1, 2)):
        parts.extend(_parts(rnd, i))
    ex = random.Random(seed * 7919 + 1)      # its own stream: the other parts stay what they were
    if ex.random() < 0.3:        # expression error: `log` of a number that is not positive, for small inputs
        parts.append(f"scenario E {{ loop {{ o = wait O\n  if log(o.x - {_c(ex)}) > 5 {{ request B }} }} }}")
    return HEADER + "\n".join(parts) + "\n"


RUN_KINDS = {"deadlock": "deadlock", "stall": "stall", "livelock": "livelock", "range": "range",
             "expression-error": "expression-error"}


def run_failures(text: str) -> set[str]:
    """The failure kinds of a few seeded episodes of the program (empty if it does not compile)."""
    plan = compile_text(text, "diff.bp")
    opts = RunOptions(episodes=6, seed=1, batch=6, max_events=2_000, max_events_per_step=200,
                      env_options={"steps": "12"}, trace=True)
    out: set[str] = set()
    for r in run_episodes(plan, get_env("random"), [], opts):
        if r.violations:                 # no part is hot: every counted violation is a failed assertion
            out.add("assertion")
            # the checker ends a path at a failed assertion, `bpc run` counts it and goes on: how such an
            # episode ends afterwards is nothing the check speaks about (a range error is not counted
            # here: it ends the episode with outcome `range`)
            continue
        o = LEGACY_OUTCOMES.get(r.outcome, r.outcome)
        if o in RUN_KINDS:
            out.add(RUN_KINDS[o])
    return out


def check_kinds(text: str) -> set[str] | None:
    rep = check_program(check_source(text, "diff.bp"), collect_all=True, timeout=20)
    if not rep.result.complete:
        return None
    return {str(v["kind"]) for v in rep.violations}


_cache: dict[int, tuple[str, set[str], set[str] | None] | None] = {}


def case(seed: int) -> tuple[str, set[str], set[str] | None] | None:
    """(program, run's failure kinds, check's violation kinds) for one seed; None if it does not compile."""
    if seed not in _cache:
        text = program(seed)
        try:
            ran = run_failures(text)
        except CompileError:
            _cache[seed] = None
        else:
            _cache[seed] = (text, ran, check_kinds(text) if ran else set())
    return _cache[seed]




@pytest.mark.parametrize("kind", [
    "deadlock",
    "assertion",
    "stall",
    "livelock",
    "range",
    "expression-error",
])
def test_every_run_failure_is_a_check_violation(kind: str) -> None:
    seen = 0
    missed: list[tuple[int, str, Any]] = []
    for seed in range(PROGRAMS):
        got = case(seed)
        if got is None or kind not in got[1]:
            continue
        text, _, kinds = got
        if kinds is None:                # the check was incomplete: no answer to compare with
            continue
        seen += 1
        if kind not in kinds:
            missed.append((seed, text, sorted(kinds)))
    assert seen, f"no random program failed with `{kind}` at run time"
    assert not missed, "run failed, check did not report it:\n" + "\n".join(
        f"seed {s} (check: {k}):\n{t}" for s, t, k in missed)


def test_the_random_programs_compile_and_fail_in_every_way() -> None:
    """The generator is worth something: most programs compile, and run sees several kinds of failure."""
    compiled = [c for c in (case(s) for s in range(PROGRAMS)) if c is not None]
    assert len(compiled) >= PROGRAMS // 2
    kinds = set().union(*(c[1] for c in compiled))
    assert {"deadlock", "assertion", "stall", "livelock"} <= kinds
