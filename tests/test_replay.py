"""Unit tests of the concrete replay (verify/replay.py): cycles whose real locals change, and the
concrete semantics it follows (kept events, modifiers, priorities).  Each program states its answer."""

from __future__ import annotations

from bpc.compiler.frontend import check_source
from bpc.verify.report import Report, check_program


def run(src: str) -> Report:
    return check_program(check_source(src, "t.bp"))


def only(rep: Report, kind: str) -> dict[str, object]:
    hits = [v for v in rep.violations if v["kind"] == kind]
    assert hits, rep.violations
    return hits[0]


def test_a_hot_cycle_that_only_counts_is_real() -> None:
    rep = run("""event A
scenario P {
  loop {
    request A
  }
}
scenario H {
  var n: real = 0
  loop {
    wait A hot
    n = n + 1
  }
}
""")
    assert only(rep, "hot-cycle")["replay"] == {"reproduced": True}


def test_a_hot_cycle_that_a_counter_ends_is_not_definite() -> None:
    rep = run("""event A
event B
scenario P {
  loop {
    request A
  }
}
scenario H {
  var n: real = 0
  loop {
    wait A hot
    n = n + 1
    if n > 5 {
      wait B
    }
  }
}
""")
    v = only(rep, "hot-cycle")
    replay = v["replay"]
    assert isinstance(replay, dict) and replay["reproduced"] is False and "repetition 6" in replay["reason"]
    assert v["possibly_spurious"] and rep.exit_code == 3


def test_a_kept_event_is_read_later() -> None:
    rep = run("""event A(v: real 0..1)
event Done
scenario S {
  request A
}
scenario K {
  wait A as a
  request Done
  if a.v > 0.5 {
    assert false, "big"
  }
}
""")
    v = only(rep, "assertion")
    assert v["replay"] == {"reproduced": True}
    trace = v["trace"]
    assert isinstance(trace, list) and trace[0]["payload"]["v"] > 0.5


def test_priority_is_respected_by_the_replay() -> None:
    rep = run("""strategy priority
event A
event B
scenario S1 {
  request A priority 1
}
scenario S2 {
  request B priority 2
  wait A
}
property P {
  wait B
  wait A
  assert false, "B then A"
}
""")
    assert only(rep, "assertion")["replay"] == {"reproduced": True}


def test_modified_event_is_replayed_through_the_modifier() -> None:
    rep = run("""event A(v: real 0..1)
event B(v: real 0..1)
scenario Src {
  request A
}
modifier M {
  state s {
    modify A as a -> B(v = a.v / 2)
  }
}
property P {
  wait B as b
  assert b.v > 0.4, "small"
}
""")
    v = only(rep, "assertion")
    assert v["replay"] == {"reproduced": True}
    trace = v["trace"]
    assert isinstance(trace, list) and trace[0]["selected"] == "A" and trace[0]["payload"]["v"] <= 0.4
