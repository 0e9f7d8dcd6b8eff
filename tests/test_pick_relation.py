"""Modifier guards the abstract classes do not decide: a `pick` whose guard relates the candidate to
the modified event (`pick E as b if b.v > a.v`), and `modify` and `on` guards that read a real local.

Such a guard is no predicate of either event's class; the checker decides it per pair of classes with
z3 (docs/language.md, "Modifier scenarios"; docs/check.md, "Modifiers that pick"). Before, it was read as a
predicate of one event (`v > v`, never true), so the checker never took the pick: a program whose only
violation goes through it was reported proved (a false proof that `bpc run` contradicted). Each program
here is checked and run, and the two must agree. The same held for a modifier's `modify` or `on`
guard on a real local (the search does not track it): the rule was taken as always applying, so the
runs where it does not were never explored; now both outcomes are.
"""

from __future__ import annotations

import pytest

from bpc.compiler.frontend import check_source
from bpc.runtime import RunOptions
from bpc.runtime.compile import compile_text
from bpc.runtime.env import get_env
from bpc.runtime.runner import run_episodes
from bpc.verify.report import check_program

# only the pick makes 0.7 happen: E(0.2) always wins the selection, the modifier picks a larger enabled one
PICKED = """strategy priority
event E(v: real 0..1)
scenario R { loop { request E(v = 0.2) priority 5 } }
scenario R2 { loop { request E(v = 0.7) priority 1 } }
modifier M { state s { modify E as a if a.v < 0.5 -> pick E as b if b.v > a.v else a } }
property P { loop { x = wait E ; assert x.v != 0.7, "modified to 0.7" } }
"""

# a larger enabled event always exists, so the `else` (E(v = 0)) is never taken
NEVER_ELSE = """event E(v: real 0..1)
scenario R { loop { request E(v = 0.2), E(v = 0.7) } }
modifier M { state s { modify E as a if a.v < 0.5 -> pick E as b if b.v > a.v else E(v = 0) } }
property P { loop { x = wait E ; assert x.v != 0, "else taken" } }
"""

# no candidate is larger than 0.7: the `else` is taken
ELSE_TAKEN = """event E(v: real 0..1)
scenario R { loop { request E(v = 0.7) } }
modifier M { state s { modify E as a if a.v < 0.9 -> pick E as b if b.v > a.v else E(v = 0) } }
property P { loop { x = wait E ; assert x.v != 0, "else taken" } }
"""

# a DNN's scores: the next-larger score among the others (the guard p1.bp-style programs use)
SCORES = """enum Action { Forward, Left, Right }
input  event Observe(x: real 0..1)
output event Act(action: Action, score: real 0..1)
dnn Policy: Observe -> Act { select sample }
modifier M { state s { modify Act as a if a.score < 0.3 -> pick Act as b if b.score > a.score else a } }
property P { loop { x = wait Act ; assert x.score >= 0.3 or x.score > 0.2, "low score kept" } }
"""


# the modify guard reads a real local the search does not track: at first the event passes unchanged
MODIFY_ON_LOCAL = """event E(v: real 0..1)
event Tick
scenario R { loop { request E(v = 0.2) ; request Tick } }
modifier M {
  var t: real = 0
  state s {
    modify E as a if a.v < t -> E(v = 0.9)
    on Tick do t = t + 0.15 -> s
  }
}
property P { loop { x = wait E ; assert x.v != 0.2, "unmodified" } }
"""

# the `on` guard reads it: the modifier is armed only after a few ticks
ON_LOCAL = """event E(v: real 0..1)
event Tick
scenario R { loop { request Tick ; request E(v = 0.2) } }
modifier M {
  var t: real = 0
  state idle {
    on Tick if t > 0.2 -> armed
    on Tick do t = t + 0.15 -> idle
  }
  state armed { modify E as a -> E(v = 0.9) }
}
property P { loop { x = wait E ; assert x.v != 0.2, "unmodified" } }
"""


def verdict(text: str) -> tuple[list[str], int]:
    rep = check_program(check_source(text, "pick.bp"))
    return sorted(v["kind"] for v in rep.violations), rep.exit_code


def run_violations(text: str) -> int:
    plan = compile_text(text, "pick.bp")
    opts = RunOptions(episodes=3, seed=0, batch=3, max_events=30)
    return sum(sum(r.violations.values()) for r in run_episodes(plan, get_env("random"), [], opts))


@pytest.mark.parametrize("text, kinds, failing", [
    (PICKED, ["assertion"], True),
    (NEVER_ELSE, [], False),
    (ELSE_TAKEN, ["assertion"], True),
    (MODIFY_ON_LOCAL, ["assertion"], True),
    (ON_LOCAL, ["assertion"], True),
])
def test_check_and_run_agree(text: str, kinds: list[str], failing: bool) -> None:
    got, code = verdict(text)
    assert got == kinds
    assert code == (1 if kinds else 0)        # definite: the replay reproduced it
    assert (run_violations(text) > 0) == failing


def test_undecided_pairs_keep_both_outcomes_and_say_so() -> None:
    """Two scores below 0.3 are not ordered by their classes, so the pick may take the other low one
    (scores 0.1 -> 0.15: the property fails, and the replay confirms it); the report says why the pair
    was left open."""
    rep = check_program(check_source(SCORES, "pick.bp"))
    assert [v["kind"] for v in rep.violations] == ["assertion"]
    assert rep.exit_code == 1
    assert any("pick guard" in n and "modifier `M`" in n for n in rep.imprecision)
