"""Differential test of the concrete replay (issue 13): random programs with non-linear guards
(`x ** 2`, `exp`, `x * y`) and real locals that accumulate payloads are checked, and every violation
the report calls definite is replayed again by an oracle written here, independently of
verify/replay.py and of compiler.ir.evaluate: its own float arithmetic over the IR, the concrete
payloads the report prints, and its own final checks.  None may fail to reproduce.  The programs are
built so that the spurious traces the abstraction can produce (opaque predicates, untracked locals)
do occur, and the test also asserts that some were caught (marked possibly spurious).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from typing import Any

import pytest

from bpc.compiler.frontend import check_source
from bpc.compiler.ir import (
    AState,
    Automaton,
    EvField,
    IExpr,
    IsMatch,
    Lit,
    Local,
    Match,
    Op,
    Program,
    Require,
)
from bpc.compiler.lower import lower
from bpc.compiler.types import EnumVal
from bpc.verify.report import Report, check_program

SEEDS = range(40)


# ---------------------------------------------------------------- random programs

def _atom(rng: random.Random, v: str) -> str:
    c = rng.choice(["0.25", "0.5", "0.8", "1.5", "2.5", "4", "9"])
    k = rng.randrange(7)
    if k == 0:
        return f"{v}.x ** 2 > {c}"
    if k == 1:
        return f"exp({v}.x) > {c}"
    if k == 2:
        return f"{v}.x * {v}.y > {c}"
    if k == 3:
        return f"{v}.x + {v}.y < {c}"
    if k == 4:
        return f"{v}.y ** 3 < {c}"
    if k == 5:
        return f"abs({v}.x - {v}.y) > {c}"
    return f"{v}.x > {c}"


def _guard(rng: random.Random, v: str) -> str:
    g = _atom(rng, v)
    if rng.random() < 0.3:
        g = f"{g} {rng.choice(['and', 'or'])} {_atom(rng, v)}"
    return g


def program(seed: int) -> str:
    """A random program: a controller, rules with non-linear guards, monitors with real locals."""
    rng = random.Random(seed)
    hi = rng.choice(["1", "2", "3"])
    out = [f"input event Obs(x: real 0..{hi}, y: real 0..{hi})", "output event Act", "output event Halt", ""]
    out += ["scenario Ctl {", "  loop {", "    wait Obs", "    request Act" if rng.random() < 0.8 else
            "    request Act, Halt", "  }", "}", ""]
    for k in range(rng.randrange(1, 3)):
        out += [f"rule R{k} {{", f"  when Obs as o if {_guard(rng, 'o')}",
                f"  block {rng.choice(['Act', 'Act', 'Halt'])}", "}", ""]
    if rng.random() < 0.7:
        t = rng.choice(["1", "2.5", "4", "7"])
        term = rng.choice(["s.x", "s.x * s.y", "s.x ** 2", "exp(s.y) - 1"])
        out += ["scenario Acc {", "  var total: real = 0", "  loop {", "    wait Obs as s",
                f"    total = total + {term}", f"    if total > {t} {{", "      assert false, \"total too big\"",
                "    }", "  }", "}", ""]
    if rng.random() < 0.5:
        out += ["scenario Mon {", "  loop {", "    wait Obs as o", f"    if {_guard(rng, 'o')} {{",
                "      assert false, \"bad observation\"", "    }", "  }", "}", ""]
    return "\n".join(out)


# ---------------------------------------------------------------- the oracle (independent of verify/replay.py)

def _num(v: Any) -> Any:
    if isinstance(v, bool | EnumVal | str):
        return v
    if isinstance(v, list | tuple):
        return [float(x) for x in v]
    return float(v)


class Oracle:
    """Float semantics of the IR, written from docs/reference.md and docs/language.md, sharing no code with the checker."""

    def __init__(self, prog: Program) -> None:
        self.prog = prog
        self.autos: list[Automaton] = list(prog.automata) + list(prog.modifiers)
        self.cur = [0] * len(self.autos)
        self.loc: list[dict[str, Any]] = [{} for _ in self.autos]
        self.caps: list[dict[str, tuple[str, dict[str, Any]]]] = [{} for _ in self.autos]
        for i, a in enumerate(self.autos):
            for name, ex in a.initial_locals:
                self.loc[i][name] = self.ev(ex, i, None)

    def ev(self, e: IExpr, i: int, event: tuple[str, Mapping[str, Any]] | None) -> Any:
        if isinstance(e, Lit):
            return _num(e.value)
        if isinstance(e, EvField):
            src = event if e.var == "e" else self.caps[i][e.var]
            assert src is not None
            v = src[1][e.field]
            return float(v[e.index]) if e.index is not None else _num(v)
        if isinstance(e, Local):
            return self.loc[i][e.name]
        if isinstance(e, IsMatch):
            return event is not None and self.match(e.match, i, event)
        assert isinstance(e, Op)
        a = e.args
        if e.op == "and":
            return bool(self.ev(a[0], i, event)) and bool(self.ev(a[1], i, event))
        if e.op == "or":
            return bool(self.ev(a[0], i, event)) or bool(self.ev(a[1], i, event))
        if e.op == "if":
            return self.ev(a[1] if self.ev(a[0], i, event) else a[2], i, event)
        xs = [self.ev(x, i, event) for x in a]
        fns: dict[str, Any] = {
            "+": lambda p, q: p + q, "-": lambda p, q: p - q, "*": lambda p, q: p * q, "/": lambda p, q: p / q,
            "**": lambda p, q: p ** q, "<": lambda p, q: p < q, "<=": lambda p, q: p <= q,
            ">": lambda p, q: p > q, ">=": lambda p, q: p >= q, "==": lambda p, q: p == q,
            "!=": lambda p, q: p != q, "not": lambda p: not p, "neg": lambda p: -p, "abs": abs,
            "exp": math.exp, "log": math.log, "min": min, "max": max,
            "clip": lambda p, lo, hi: min(max(p, lo), hi)}
        return fns[e.op](*xs)

    def match(self, m: Match, i: int, event: tuple[str, Mapping[str, Any]]) -> bool:
        name, p = event
        if m.event is not None and m.event != name:
            return False
        if m.event is None and any(self.match(x, i, event) for x in m.excepts):
            return False
        if any(_num(p.get(k)) != _num(v) for k, v in m.fixed):
            return False
        return m.guard is None or bool(self.ev(m.guard, i, event))

    def state(self, i: int) -> AState:
        return self.autos[i].states[self.cur[i]]

    def requested(self, name: str) -> bool:
        return any(r.event == name for i in range(len(self.prog.automata)) for r in self.state(i).requests)

    def blocked(self, event: tuple[str, Mapping[str, Any]]) -> bool:
        inputs = set(self.prog.inputs)
        return any(self.match(b, i, event) for i, a in enumerate(self.prog.automata)
                   if not (event[0] in inputs and a.kind != "environment") for b in self.state(i).blocks)

    def take(self, event: tuple[str, dict[str, Any]]) -> None:
        for i in range(len(self.autos)):
            for edge in self.state(i).edges:
                if not self.match(edge.match, i, event):
                    continue
                for br in edge.branches:
                    tmp = dict(self.loc[i])
                    ok = True
                    for st in br.steps:
                        if isinstance(st, Require):
                            saved, self.loc[i] = self.loc[i], tmp
                            ok = bool(self.ev(st.cond, i, event)) == st.expect
                            self.loc[i] = saved
                            if not ok:
                                break
                        else:
                            saved, self.loc[i] = self.loc[i], tmp
                            tmp[st.name] = self.ev(st.value, i, event)
                            self.loc[i] = saved
                    if ok:
                        self.loc[i] = tmp
                        self.cur[i] = br.target
                        if edge.bind is not None:
                            self.caps[i][edge.bind] = event
                        break
                break


def oracle_reproduces(prog: Program, v: Mapping[str, Any]) -> tuple[bool, str]:
    """Whether the report's trace (names and printed payloads) is a run of the program ending in ``v``."""
    o = Oracle(prog)
    for k, st in enumerate(v["trace"], 1):
        name = st["name"]
        payload = dict(st["payload"]) if st["payload"] else {}
        info = prog.events[name]
        for f in info.fields:
            payload.setdefault(f.name, 0.0)
        event = (name, payload)
        if not o.requested(name):
            return False, f"step {k}: {name} is not requested"
        if o.blocked(event):
            return False, f"step {k}: {name}{payload} is blocked"
        if name in prog.inputs:
            internal = [r.event for i in range(len(prog.automata)) for r in o.state(i).requests
                        if r.event not in prog.inputs and not o.blocked((r.event, {}))]
            if internal:
                return False, f"step {k}: an input while {internal[0]} is enabled"
        o.take(event)
    if v["kind"] == "assertion":
        ok = any(o.state(i).error is not None for i in range(len(o.autos)))
        return ok, "no error state reached"
    if v["kind"] == "deadlock":
        reqs = [r for i in range(len(prog.automata)) for r in o.state(i).requests]
        if not reqs:
            return False, "nothing requested"
        if any(r.event in prog.inputs for r in reqs):
            return False, "an input is requested (inputs are never blocked)"
        free = [r.event for r in reqs if not o.blocked((r.event, {}))]
        return not free, f"{free[0] if free else ''} is enabled"
    return True, "kind not checked by the oracle"


# ---------------------------------------------------------------- the test

def _check(src: str) -> tuple[Report, Program]:
    checked = check_source(src, "t.bp")
    return check_program(checked), lower(checked)


@pytest.mark.parametrize("seed", SEEDS)
def test_definite_violations_replay(seed: int) -> None:
    rep, prog = _check(program(seed))
    for v in rep.violations:
        if v["kind"] == "dead-rule":
            continue
        assert "replay" in v, v
        if v["possibly_spurious"]:
            continue
        ok, why = oracle_reproduces(prog, v)
        assert ok, f"seed {seed}: definite {v['kind']} not reproduced by the oracle: {why}\n{program(seed)}"


def test_spurious_traces_are_caught() -> None:
    """Across the seeds the abstraction does produce spurious traces, and each is marked, never definite."""
    caught = 0
    for seed in SEEDS:
        rep, prog = _check(program(seed))
        for v in rep.violations:
            if v["kind"] == "dead-rule":
                continue
            ok, _ = oracle_reproduces(prog, v)
            if not ok:
                assert v["possibly_spurious"], (seed, v)
                assert v["replay"]["reproduced"] is False and v["replay"]["reason"]
                caught += 1
    assert caught >= 3


def test_non_linear_guard_outside_its_range_is_not_definite() -> None:
    """Issue 13 item 3: `o.x ** 2 > 4` with x in 0..1 can never fire: no definite deadlock."""
    src = """input event Obs(x: real 0..1)
output event Act
rule R1 {
  when Obs as o if o.x ** 2 > 4
  block Act
}
scenario Ctl {
  loop {
    wait Obs
    request Act
  }
}
"""
    rep, _ = _check(src)
    assert all(v["possibly_spurious"] for v in rep.violations if v["kind"] == "deadlock")
    assert not [v for v in rep.violations if v["kind"] != "dead-rule" and not v["possibly_spurious"]]


def test_real_local_trace_is_marked() -> None:
    """Issue 13 item 4: `total` needs many events to pass 100; a one-event trace is not definite."""
    src = """input event Sense(temp: real 0..50)
output event Act
scenario Acc {
  var total: real = 0
  loop {
    wait Sense as s
    total = total + s.temp
    if total > 100 { assert false }
  }
}
scenario Ctl {
  loop {
    wait Sense
    request Act
  }
}
"""
    rep, _ = _check(src)
    assert rep.imprecision and any("total" in x for x in rep.imprecision)
    short = [v for v in rep.violations if v["kind"] == "assertion" and len(v["trace"]) < 3]
    assert short
    for v in short:
        assert v["possibly_spurious"] and not v["replay"]["reproduced"]
        assert v["replay"]["step"] == len(v["trace"])
