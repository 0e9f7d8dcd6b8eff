"""A readable text form of lowered automata, for golden tests and `bpc graph --text`."""

from __future__ import annotations

from .ir import Automaton, Program


def dump_automaton(a: Automaton) -> str:
    lines = [f"{a.kind} {a.name}: {len(a.states)} states"]
    for i, s in enumerate(a.states):
        flags = []
        if s.hot:
            flags.append("hot")
        if s.priority:
            flags.append(f"priority {s.priority}")
        if s.error:
            flags.append(f"error {s.error!r}")
        if s.dnn_choice:
            flags.append("dnn-choice")
        head = f"  {'*' if i == 0 else ' '}{i} {s.name}" + (f" ({', '.join(flags)})" if flags else "")
        lines.append(head)
        if s.requests:
            lines.append("      R: " + ", ".join(map(str, s.requests)))
        if s.blocks:
            lines.append("      B: " + ", ".join(map(str, s.blocks)))
        for m in s.modifies:
            lines.append("      modify " + ", ".join(map(str, m.matches)) + f" -> {m.replacement}")
        for e in s.edges:
            outs = []
            for b in e.branches:
                steps = "; ".join(map(str, b.steps))
                outs.append(f"[{steps}] {b.target}" if steps else str(b.target))
            skip = " (may skip)" if e.may_skip else ""
            lines.append(f"      on {e.match}{skip} -> " + " | ".join(outs))
    return "\n".join(lines)


def dump_program(p: Program) -> str:
    return "\n".join(dump_automaton(a) for a in p.automata + p.modifiers) + "\n"
