"""Opt-in reduction: merge the states of one automaton that behave identically (`--reduce`).

Two states are merged when they request, block, mark hot/priority/errors and modify the same, and
every edge leads, with the same steps, into the same class.  This is partition refinement (the
coarsest stable partition, i.e. strong bisimulation on the automaton).  Counts reported after a
reduction are of the reduced program, so reports made with it say so.
"""

from __future__ import annotations

import dataclasses

from .ir import AState, Automaton, Branch, Program


def _signature(s: AState) -> tuple[object, ...]:
    return (s.requests, s.blocks, s.hot, s.priority, s.error, s.modifies, s.dnn_choice, s.carries)


def reduce_automaton(a: Automaton) -> Automaton:
    """The automaton with bisimilar states merged; the class of the initial state stays index 0."""
    n = len(a.states)
    cls = [0] * n
    sigs: dict[tuple[object, ...], int] = {}
    for i, s in enumerate(a.states):
        cls[i] = sigs.setdefault(_signature(s), len(sigs))
    while True:
        keys: dict[tuple[object, ...], int] = {}
        new = [0] * n
        for i, s in enumerate(a.states):
            shape = tuple((e.match, e.may_skip, e.bind, tuple((cls[b.target], b.steps) for b in e.branches))
                          for e in s.edges)
            new[i] = keys.setdefault((cls[i], shape), len(keys))
        if len(keys) == len(set(cls)):
            break
        cls = new
    order: dict[int, int] = {}
    for i in range(n):  # number classes by first member so the initial state's class is 0
        order.setdefault(cls[i], len(order))
    reps: dict[int, int] = {}
    for i in range(n):
        reps.setdefault(order[cls[i]], i)
    states = []
    for c in range(len(reps)):
        s = a.states[reps[c]]
        edges = tuple(dataclasses.replace(e, branches=tuple(Branch(order[cls[b.target]], b.steps)
                                                            for b in e.branches)) for e in s.edges)
        states.append(dataclasses.replace(s, edges=edges))
    return Automaton(a.name, a.kind, tuple(states), a.source, a.span, a.locals, a.initial_locals)


def reduce_program(p: Program) -> Program:
    return Program(p.file, p.events, p.consts, tuple(reduce_automaton(a) for a in p.automata),
                   tuple(reduce_automaton(m) for m in p.modifiers), p.dnns, p.strategy, p.environment, p.warnings)
