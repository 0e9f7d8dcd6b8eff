"""Violating states found by the search, turned into :class:`Violation` records with traces and messages."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .product import ProductModel, bit
from .results import KINDS, BlockedRequest, Step, Violation
from .tables import ProductTables, members, words

DETAIL_LIMIT = 1000        # violations that get an eager trace and deadlock details (collect_all)

U64 = np.uint64


@dataclass
class Found:
    """Violating state ids found so far, per kind (only the first unless collect_all), and counts."""

    collect_all: bool
    hits: dict[str, list[int]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, kind: str, ids: np.ndarray) -> None:
        if ids.size == 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + int(ids.size)
        lst = self.hits.setdefault(kind, [])
        if self.collect_all:
            lst.extend(ids.tolist())
        elif not lst:
            lst.append(int(ids[0]))


def _flag(arr: np.ndarray | None, s: int) -> bool:
    return arr is not None and bool(arr[s])


def blocked_requests(tables: ProductTables, state: Sequence[int]) -> tuple[BlockedRequest, ...]:
    """Every event requested in ``state`` with who requests and who blocks it (thread indices)."""
    out: list[BlockedRequest] = []
    W = words(tables.n_events)
    R = np.zeros(W, dtype=U64)
    for i, t in enumerate(tables.threads):
        R |= np.asarray(t.req, dtype=U64)[state[i]]
    for e in members(R):
        w, b = bit(e)
        reqs = tuple(i for i, t in enumerate(tables.threads) if int(t.req[state[i], w]) & int(b))
        blks = tuple(i for i, t in enumerate(tables.threads) if int(t.blk[state[i], w]) & int(b))
        out.append(BlockedRequest(e, reqs, blks))
    return tuple(out)


class ViolationBuilder:
    """Turns violating state ids into Violation objects with traces and messages."""

    def __init__(self, model: ProductModel, codes: np.ndarray, parents: np.ndarray, e0: np.ndarray,
                 fin: np.ndarray, level_offsets: np.ndarray) -> None:
        self.model = model
        self.codes = codes
        self.parents = parents
        self.e0 = e0
        self.fin = fin
        self.level_offsets = level_offsets

    def label(self, e: int) -> str:
        labels = self.model.tables.event_labels
        return labels[e] if 0 <= e < len(labels) else f"#{e}"

    def name(self, c: int) -> str:
        t = self.model.tables
        return t.threads[c].name if c < self.model.N else t.modifiers[c - self.model.N].name

    def trace(self, sid: int) -> tuple[Step, ...]:
        ids: list[int] = []
        i = sid
        while i > 0:
            ids.append(i)
            i = int(self.parents[i])
        ids.reverse()
        return tuple(Step(int(self.e0[k]), int(self.fin[k]), self.model.decode_at(self.codes, k)) for k in ids)

    def depth(self, sid: int) -> int:
        return int(np.searchsorted(self.level_offsets, sid, side="right")) - 1

    def error_message(self, kind: str, state: tuple[int, ...]) -> tuple[tuple[int, ...], str]:
        m = self.model
        k = m.err_kinds.index(kind)
        threads = tuple(i for i, ek in enumerate(m.errkind) if ek is not None and int(ek[state[i]]) == k)
        msgs = []
        for i in threads:
            t = m.tables.threads[i]
            assert t.error is not None
            e = int(t.error[state[i]])
            text = t.errors[e] if 0 <= e < len(t.errors) else f"error {e}"
            msgs.append(f"{t.name}: {text}")
        head = {"assertion": "assertion failed", "range": "value out of range"}.get(kind, f"{kind} violation")
        return threads, head + ": " + "; ".join(msgs)

    def build(self, found: Found, blocked_mod: dict[int, tuple[int, int]],
              hot_cycles: list[tuple[int, int, tuple[Step, ...]]],
              livelocks: list[tuple[int, tuple[Step, ...]]],
              hot_systems: Sequence[tuple[int, tuple[Step, ...]]] = ()) -> tuple[Violation, ...]:
        m = self.model
        out: list[Violation] = []
        n_detail = 0
        order = list(KINDS)
        extra = [k for k in m.err_kinds if k not in order]
        order[order.index("range") + 1: order.index("range") + 1] = extra
        entries: list[tuple[str, int, int, tuple[Step, ...]]] = []
        for kind in order:
            if kind == "hot-cycle":
                entries += [(kind, sid, thread, cyc) for thread, sid, cyc in hot_cycles]
            elif kind == "livelock":
                entries += [(kind, sid, -1, cyc) for sid, cyc in livelocks]
            elif kind == "hot-system":
                entries += [(kind, sid, -1, cyc) for sid, cyc in hot_systems]
            else:
                entries += [(kind, sid, -1, ()) for sid in found.hits.get(kind, [])]
        for kind, sid, thread, cyc in entries:
            code = m.code_at(self.codes, sid)
            state = m.decode_at(self.codes, sid)
            detail = n_detail < DETAIL_LIMIT
            n_detail += 1
            trace = self.trace(sid) if detail else None
            depth = self.depth(sid)
            threads: tuple[int, ...] = ()
            blocked: tuple[BlockedRequest, ...] = ()
            ev: int | None = None
            fe: int | None = None
            if kind in m.err_kinds:
                threads, message = self.error_message(kind, state)
            elif kind == "deadlock":
                blocked = blocked_requests(m.tables, state) if detail else ()
                if blocked:
                    bits = []
                    for br in blocked:
                        who = ", ".join(self.name(i) for i in br.requesters)
                        by = ", ".join(self.name(i) for i in br.blockers)
                        bits.append(f"{self.label(br.event)} (requested by {who}; blocked by {by})")
                    message = "deadlock: every requested event is blocked: " + "; ".join(bits)
                else:
                    message = "deadlock: every requested event is blocked"
            elif kind == "stall":
                threads = tuple(i for i in m.env if bool(m.env_wait[i][state[i]]))
                message = "stall: the environment waits for an output event, but nothing is requested"
            elif kind == "hot-termination":
                threads = tuple(i for i in range(m.N) if _flag(m.hot[i], state[i]))
                message = "program terminates while hot: " + ", ".join(self.name(i) for i in threads)
            elif kind == "hot-cycle":
                threads = (thread,)
                message = f"{self.name(thread)} can stay hot forever (a cycle of hot states)"
            elif kind == "hot-system":
                threads = tuple(i for i in range(m.N) if _flag(m.hot[i], state[i]))
                message = ("the program can run forever while some scenario is hot in every state "
                           "(a hot system: not always the same scenario)")
            elif kind == "livelock":
                message = ("livelock: the program can cycle through these events forever, with positive "
                           "probability, and the environment never gets a step (no new input is delivered)")
            else:
                ev, fe = blocked_mod.get(sid, (-1, -1))
                message = (f"modifier produced a blocked event: {self.label(ev)} was selected and modified "
                           f"into {self.label(fe)}, which is blocked")
            out.append(Violation(kind=kind, code=code, state=state, message=message, trace=trace,
                                 state_id=sid, depth=depth, threads=threads, blocked=blocked,
                                 event=ev, final_event=fe, cycle=cyc))
        return tuple(out)
