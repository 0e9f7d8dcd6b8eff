"""A Plan compiled for the batched engine: the tables and vectorized records :mod:`.batch` steps with.

What a match can decide from a slot's known fields (name, enum values, static events) is decided
here, once per program: request sites as flat arrays (:func:`.kernels.requests`), the (automaton,
state, slot) tables of moves and blocks, the modifiers' facts, the DNN output groups.  A program
this engine does not vectorize raises :class:`~.exprs.Unsupported` here; the runner then uses the
scalar engine (:func:`unchecked_partial` and :data:`TABLE_CELLS` name the other reasons).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bpc.compiler.gcpause import without_gc
from bpc.compiler.ir import Match, Replacement
from bpc.compiler.machine import may_fail

from .executor import (
    ENDING_KINDS,
)
from .exprs import Codes, Scope, Unsupported, VFn, compile_vec, compile_vguard, compile_vmatch, event_only
from .plan import (
    PICK_WEIGHT,
    BlockPlan,
    ComputedSite,
    DnnSite,
    EnvSite,
    Plan,
    ReplacementPlan,
    ReplaySite,
    SlotPlan,
    StaticSite,
)
from .sync import DnnKind, SyncProgram
from .values import EventSpec, FieldSpec, lit


@dataclass
class VSite:
    auto: int
    state: int
    kind: str
    slots: np.ndarray
    prio: int
    site: Any
    computed: list[tuple[str, VFn, FieldSpec]]


@dataclass
class VBlock:
    auto: int
    state: int
    always: np.ndarray                 # slot ids this block matches whatever the payload
    always_mask: np.ndarray            # the same as a mask over slots
    guarded: list[tuple[int, VFn]]     # slots matched through an expression on the slot's view
    vmatch: VFn                        # the same match on a record (a modifier's result)
    plan: BlockPlan


@dataclass
class VStep:
    kind: str
    name: str
    fn: VFn
    expect: bool


@dataclass
class VEdge:
    type_code: int | None
    vmatch: VFn
    branches: list[tuple[int, list[VStep]]]
    bind: str | None
    bind_fields: list[str]
    guard: VFn | None = None           # the match's guard alone, when the match is `E [as x] if guard`


@dataclass(frozen=True)
class SimpleReplacement:
    """An automaton whose every payload-dependent move is one guarded edge to a plain target."""

    guard: VFn
    target: int


@dataclass
class VRepl:
    kind: str
    spec: EventSpec | None
    values: list[tuple[str, Any, bool]]          # (field, value or fn, is_fn)
    picks: list[VFn]
    orelse: VRepl | None
    fields: list[str]                             # what the replacement may write (besides @type)
    group: tuple[int, np.ndarray] | None = None   # pick among one classifier DNN's outputs only
    types: frozenset[int] = frozenset()           # the event types it can make (with its `else`)
    fast: tuple[str, str | None, np.ndarray] | None = None   # group pick by one kernel: score, enum, values
    bare: tuple[str, list[VFn | None]] | None = None        # a pick of one event type by its conditions alone


def _known(slot: SlotPlan, plan: Plan) -> dict[str, Any]:
    """Field values of a slot that are the same in every episode."""
    if slot.event is not None:
        return dict(slot.event.p)
    for ap in plan.autos:
        for sp in ap.states:
            for site in sp.sites:
                if isinstance(site, DnnSite):
                    for sid, fixed, _ in site.entries:
                        if sid == slot.id:
                            return {k: v for k, v in fixed.items() if v is not None}
                elif isinstance(site, ComputedSite):
                    comp = {k for k, _, _ in site.computed}
                    for sid, fixed in site.combos:
                        if sid == slot.id:
                            return {k: v for k, v in fixed.items() if k not in comp and v is not None}
    return {}


def static_match(m: Match, slot: SlotPlan, known: dict[str, Any]) -> bool | None:
    """Whether a match holds for every event of a slot (True), none (False), or it depends (None)."""
    if m.event is None:
        if m.guard is not None:
            return None
        for x in m.excepts:
            r = static_match(x, slot, known)
            if r is True:
                return False
            if r is None:
                return None
        return True
    if m.event != slot.spec.name:
        return False
    for k, v in m.fixed:
        if k not in known:
            return None
        if known[k] != lit(v):
            return False
    if m.guard is None:
        return True
    return None


class BatchProgram:
    """Everything the batched engine needs, compiled once per plan."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        where = unchecked_partial(plan)
        if where is not None:
            raise Unsupported(f"a partial operation {where} may fail where the program has no branch for it")
        self._record_layout(plan)
        self._slot_facts(plan)
        self._compile_automata(plan)
        self._dnn_facts(plan)
        self._duplicate_slots()
        self._tables(plan)
        self._same_keys(plan)
        self._mod_facts()
        self._site_tables()

    def _record_layout(self, plan: Plan) -> None:
        """Event-type codes and the record's fields, unified over event types (a field name has one
        type in every event, else :class:`Unsupported`); refuses a program whose tables are too big."""
        specs = plan.specs
        self.codes = Codes(specs)
        self.type_code = {n: s.code for n, s in specs.items()}
        self.spec_by_code = {s.code: s for s in specs.values()}
        fields: dict[str, tuple[str, int]] = {}
        for es_ in specs.values():
            for f in es_.fields:
                fk = ("num" if f.kind in ("real", "int") else f.kind, f.size if f.kind == "vec" else 1)
                if fields.setdefault(f.name, fk) != fk:
                    raise Unsupported(f"field `{f.name}` has different types in different events")
        self.fields = fields
        self.S = S = len(plan.slots)
        cells = sum(sum(1 for sp in ap.states if sp.edges) for ap in plan.autos) * (S + 1)
        if cells > TABLE_CELLS:
            raise Unsupported(f"its transition tables would hold {cells:,} state x slot cells "
                              f"(more than {TABLE_CELLS:,}: a large enum carried in a state, say)")

    def _slot_facts(self, plan: Plan) -> None:
        """Per slot: its type, input or not, kind, known fields and view; the sources overrides and
        violations are counted by; the output events the environment gets."""
        specs, S = plan.specs, self.S
        self.slot_type = np.array([s.spec.code for s in plan.slots], dtype=np.int64)
        self.is_input = np.array([s.spec.direction == "input" for s in plan.slots], dtype=bool)
        self.slot_kind = [s.kind for s in plan.slots]
        self.known = [_known(s, plan) for s in plan.slots]
        self.static_views: list[dict[str, Any] | None] = [None] * S
        for sl in plan.slots:
            if sl.event is not None:
                self.static_views[sl.id] = self.view_of_payload(sl.spec, sl.event.p)
        sources: list[str] = []
        for ap in plan.autos:
            if ap.source not in sources:
                sources.append(ap.source)
        self.sources = sources
        self.src_index = {src: i for i, src in enumerate(sources)}
        self.auto_src = [self.src_index[ap.source] for ap in plan.autos]
        self.output_names = [n for n, sp in specs.items() if sp.direction == "output"]
        self.output_fields = list(dict.fromkeys(f.name for n in self.output_names for f in specs[n].fields))
        self.enum_members = {f.name: tuple(m.member for m in f.members)
                             for sp in specs.values() for f in sp.fields if f.kind == "enum"}

    def _compile_automata(self, plan: Plan) -> None:
        """Every automaton's sites, blocks, edges and `modify` clauses as vectorized records."""
        specs = plan.specs
        self.mod_fields: list[str] = ["@type"]          # what any modifier may write
        self._group_views: dict[int, dict[str, Any]] = {}
        self.sites: list[VSite] = []
        self.blocks: list[VBlock] = []
        self.edges: list[list[list[VEdge]]] = []
        self.mods: list[list[list[tuple[list[VFn], VRepl, frozenset[int] | None]]]] = []
        self.choice: list[np.ndarray | None] = []
        self.errors: list[list[int]] = []
        self.range_states: list[dict[int, str]] = []     # error states that end the episode -> outcome
        for ap in plan.autos:
            scope = Scope(ap.captures, frozenset(ap.locals))
            mscope = Scope(ap.captures, frozenset(ap.locals), modify=True)
            a_edges: list[list[VEdge]] = []
            a_mods: list[list[tuple[list[VFn], VRepl, frozenset[int] | None]]] = []
            for si, sp in enumerate(ap.states):
                for site in sp.sites:
                    self.sites.append(self._site(ap.index, si, site, scope))
                for b in sp.blocks:
                    self.blocks.append(self._block(ap.index, si, b, scope))
                es: list[VEdge] = []
                for e in sp.edges:
                    tc = self.type_code[e.match.event] if e.match.event is not None else None
                    vm = compile_vmatch(e.match, scope, self.codes, self.type_code)
                    brs = [(br.target, [VStep(st.kind, st.name, compile_vec(st.expr, scope, self.codes), st.expect)
                                        for st in br.steps]) for br in e.branches]
                    bf = [f.name for f in specs[e.match.event].fields] if e.match.event is not None \
                        else list(self.fields)
                    bare = e.match.event is not None and not e.match.fixed and not e.match.excepts and \
                        e.match.guard is not None
                    es.append(VEdge(tc, vm, brs, e.bind, bf,
                                     compile_vguard(e.match.guard, scope, self.codes) if bare else None))
                a_edges.append(es)
                a_mods.append([([compile_vmatch(m, mscope, self.codes, self.type_code) for m, _ in mp.matches],
                                self._repl(mp.replacement, mscope), _match_types(mp.matches, self.type_code))
                               for mp in sp.modifies])
            self.edges.append(a_edges)
            self.mods.append(a_mods)
            for rules in a_mods:
                for _, repl, _ in rules:
                    r: VRepl | None = repl
                    while r is not None:
                        self.mod_fields.extend(f for f in r.fields if f not in self.mod_fields)
                        r = r.orelse
            self.choice.append(np.array([x.dnn_choice for x in ap.states]) if ap.index in plan.dnn_by_auto else None)
            self.errors.append([i for i, x in enumerate(ap.states) if x.error])
            # error states that end the episode (range, expression-error), with their outcome
            self.range_states.append({i: ENDING_KINDS[x.ir.error_kind] for i, x in enumerate(ap.states)
                                      if x.error and x.ir.error_kind in ENDING_KINDS})
        # per modifier, only the states that modify something
        self.mod_states = [(mi, [(si, rules) for si, rules in enumerate(self.mods[mi]) if rules])
                           for mi in plan.modifiers]
        # automata whose moves have side effects (_after_moves): the environment, DNNs, error states
        self.special = np.array([ap.index == plan.env or self.choice[ap.index] is not None or bool(self.errors[ap.index])
                                 for ap in plan.autos], dtype=bool)

    def _dnn_facts(self, plan: Plan) -> None:
        """Every DNN's output slots (ascending) and the model column of each; which slots' events carry
        the field that weights a `pick` (:data:`.plan.PICK_WEIGHT`)."""
        self.dnn_slots: list[np.ndarray] = []
        self.dnn_out: list[np.ndarray] = []
        for dp in plan.dnns:
            ids = sorted(x.id for x in plan.slots if x.dnn == dp.index)
            self.dnn_slots.append(np.array(ids, dtype=np.int64))
            self.dnn_out.append(np.array([plan.slots[i].out_index for i in ids], dtype=np.int64))
        self.has_score = np.array([x.spec.field(PICK_WEIGHT) is not None for x in plan.slots], dtype=bool)

    def _duplicate_slots(self) -> None:
        """Slot pairs that may carry the same concrete event (then they are one candidate)."""
        S = self.S
        self.dup_pairs: list[tuple[int, int]] = []
        same_type: dict[int, list[int]] = {}        # earlier slots by event type: all, and the non-static
        loose: dict[int, list[int]] = {}            # (two static slots never pair: linear in static slots)
        for k in range(S):
            t, static = int(self.slot_type[k]), self.slot_kind[k] == "static"
            for j in (loose if static else same_type).get(t, ()):
                kj, kk = self.known[j], self.known[k]
                if any(f in kk and kj[f] != kk[f] for f in kj):
                    continue
                self.dup_pairs.append((j, k))
            same_type.setdefault(t, []).append(k)
            if not static:
                loose.setdefault(t, []).append(k)

    def _same_keys(self, plan: Plan) -> None:
        """Whether two DNN output slots are the same output but for the score (override counting):
        one key per slot, equal for such slots (-1: not a DNN's), so :meth:`same_id` needs no S x S
        table (a 100,000-member enum made it 9 GiB)."""
        S = self.S
        self.same_key = np.full(S + 1, -1, dtype=np.int64)
        groups: dict[Any, int] = {}
        for dp, arr in zip(plan.dnns, self.dnn_slots, strict=True):
            score = dp.score if dp.classifier is not None else None
            for ia in arr.tolist():
                ka = {k: v for k, v in self.known[ia].items() if k != score}
                whole = score is not None and len(ka) == len(plan.slots[ia].spec.fields) - 1
                key = (dp.index, tuple(sorted(ka.items(), key=lambda kv: kv[0]))) if whole else ("slot", ia)
                self.same_key[ia] = groups.setdefault(key, len(groups))

    def same_id(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per row: whether DNN output slots ``a`` and ``b`` are the same output but for the score."""
        ka = self.same_key[a]
        return (ka >= 0) & (ka == self.same_key[b])

    def _site_tables(self) -> None:
        """The request sites as flat arrays for :func:`.kernels.requests`, and what every sync's
        selection (:func:`.sync.select`) reads of the program (:class:`.sync.SyncProgram`).

        Flag rows (the executor's ``flags``): one per input for "an observation is here", one per input
        for "a value to replay", one per DNN for "its outputs are ready"."""
        plan = self.plan
        inputs = list(plan.inputs)
        flag: list[int] = []
        for vs in self.sites:
            if vs.kind == "env":
                flag.append(inputs.index(vs.site.spec.name))
            elif vs.kind == "replay":
                flag.append(len(inputs) + inputs.index(vs.site.spec.name))
            elif vs.kind == "dnn":
                flag.append(2 * len(inputs) + vs.site.dnn)
            else:
                flag.append(-1)
        self.n_flags = 2 * len(inputs) + len(plan.dnns)
        self.replayed = [name for name in inputs if any(vs.kind == "replay" and vs.site.spec.name == name
                                                        for vs in self.sites)]
        self.site_auto = np.array([vs.auto for vs in self.sites], dtype=np.int64)
        self.site_state = np.array([vs.state for vs in self.sites], dtype=np.int64)
        self.site_flag = np.array(flag, dtype=np.int64)
        self.site_prio = np.array([vs.prio for vs in self.sites], dtype=np.int64)
        self.site_ptr = np.cumsum([0] + [len(vs.slots) for vs in self.sites]).astype(np.int64)
        self.site_slots = (np.concatenate([vs.slots for vs in self.sites]) if self.sites
                           else np.zeros(0)).astype(np.int64)
        kinds = [DnnKind.REGRESSION if dp.classifier is None else
                 DnnKind.SAMPLE if dp.select == "sample" else DnnKind.ARGMAX for dp in plan.dnns]
        role = plan.env_role
        env = role.automaton if role is not None and plan.has_outputs else -1
        self.sync = SyncProgram(
            self.is_input, plan.strategy == "priority",
            np.concatenate([np.zeros(0, dtype=np.int64), *self.dnn_slots]).astype(np.int64),
            np.cumsum([0] + [len(ds) for ds in self.dnn_slots]).astype(np.int64),
            np.array([int(k) for k in kinds], dtype=np.int64),
            np.concatenate([np.zeros(0, dtype=np.int64), *self.dnn_out]).astype(np.int64),
            env, role.sense if role is not None else 0)

    def _mod_facts(self) -> None:
        """What the modifiers can make, known before any episode: which syncs need the general path."""
        chains: list[VRepl] = []
        for _, states in self.mod_states:
            for _, rules in states:
                for _, repl, _ in rules:
                    r: VRepl | None = repl
                    while r is not None:
                        chains.append(r)
                        r = r.orelse
        self.n_clauses = sum(len(rules) for _, states in self.mod_states for _, rules in states)
        self.mod_eventless = any(r.kind == "event" for r in chains)      # an event no slot has
        only_groups = all(r.kind == "self" or (r.kind == "pick" and r.group is not None) for r in chains)
        # overrides by slot identity alone: every modified event is one of the single DNN's slots
        self.fast_override = len(self.plan.dnns) == 1 and self.id_fields is not None and only_groups
        for r in chains:
            if r.group is None or (r.orelse is not None and r.orelse.kind != "self"):
                continue
            d, ds = r.group
            dp = self.plan.dnns[d]
            assert dp.classifier is not None
            spec = self.plan.slots[int(ds[0])].spec
            rest = [f for f in spec.fields if f.name != dp.score]
            if len(rest) <= 1 and all(f.kind == "enum" and self.static_has[f.name][ds].all() for f in rest):
                enum = rest[0].name if rest else None
                vals = self.static_val[enum][ds].astype(np.int64) if enum else np.zeros(0, dtype=np.int64)
                r.fast = (dp.score, enum, vals)

    def group_view(self, spec: EventSpec, d: int, ds: np.ndarray, score: str) -> dict[str, Any]:
        """The static part of a classifier DNN's K candidates as one (K, 1) view (cached per DNN)."""
        got = self._group_views.get(d)
        if got is None:
            got = {"@type": spec.code}
            for f in spec.fields:
                if f.name != score:
                    got[f.name] = self.static_val[f.name][ds][:, None]
            self._group_views[d] = got
        return got

    def _tables(self, plan: Plan) -> None:
        """Per-slot constants, in four parts: the moves, the blocks, the known field values, the
        identity of a DNN's choice."""
        self._move_tables(plan)
        self._block_tables(plan)
        self._field_tables(plan)
        self._identity_table(plan)

    def _move_tables(self, plan: Plan) -> None:
        """Static transitions, every automaton's and all in one table, and the hot states.

        ``trans[a][state, slot]`` is the target when the slot's event decides the edge (the state itself
        when no edge fires, -2 when it depends on the payload or the edge keeps the event, so the edges
        are evaluated); column ``S`` stands for an event a modifier made.
        """
        S = self.S
        self.trans: list[np.ndarray | None] = []
        for ap in plan.autos:
            if not any(sp.edges for sp in ap.states):
                self.trans.append(None)
                continue
            T = np.full((len(ap.states), S + 1), -1, dtype=np.int64)
            for si, sp in enumerate(ap.states):
                if not sp.edges:
                    continue
                T[si, S] = -2
                for slot in plan.slots:
                    for e in sp.edges:
                        r = static_match(e.match, slot, self.known[slot.id])
                        if r is None and slot.event is not None and event_only(e.match):
                            r = bool(e.smatch(slot.event, {}, {}, None))
                        if r is False:
                            continue
                        simple = r is True and e.bind is None and len(e.branches) == 1 and not e.branches[0].steps
                        T[si, slot.id] = e.branches[0].target if simple else -2
                        break
            stay = T == -1
            T[stay] = np.broadcast_to(np.arange(len(ap.states))[:, None], T.shape)[stay]   # no edge: stays
            self.trans.append(T)
        # all automata in one table, (automaton, state, slot) -> target, so one gather moves them all
        A = len(plan.autos)
        width = max((len(ap.states) for ap in plan.autos), default=1)
        self.any_edges = any(T is not None for T in self.trans)
        self.TT: np.ndarray | None = None
        padded = A * width * (S + 1)
        if self.any_edges and (padded <= 1 << 20 or padded <= 4 * sum(T.size for T in self.trans if T is not None)):
            TT = np.broadcast_to(np.arange(width)[None, :, None], (A, width, S + 1)).copy()
            for a, Ta in enumerate(self.trans):
                if Ta is not None:
                    TT[a, : Ta.shape[0]] = Ta
            self.TT = TT        # else (one huge automaton among many small ones) one gather per automaton
        self.auto_col = np.arange(A)[:, None]
        self.HOT = np.zeros((A, width), dtype=bool)                      # (automaton, state) -> hot
        for ap in plan.autos:
            self.HOT[ap.index, : len(ap.states)] = [st.ir.hot for st in ap.states]
        self.dyn_states = [[] if Ta is None else np.flatnonzero((Ta == -2).any(axis=1)).tolist() for Ta in self.trans]
        # ... and without the column of events a modifier made (the usual sync has none)
        self.dyn_states_slots = [[] if Ta is None else np.flatnonzero((Ta[:, :S] == -2).any(axis=1)).tolist()
                                 for Ta in self.trans]
        # automata whose payload-dependent moves (on slots' events) are all one `on E if guard -> s`
        self.simple: list[SimpleReplacement | None] = []
        for a, states in enumerate(self.dyn_states_slots):
            edges = [self.edges[a][si] for si in states]
            one = len(edges) == 1 and len(edges[0]) == 1 and edges[0][0]
            if one and one.guard is not None and one.bind is None and len(one.branches) == 1 \
                    and not one.branches[0][1]:
                self.simple.append(SimpleReplacement(one.guard, one.branches[0][0]))
            else:
                self.simple.append(None)
    def _block_tables(self, plan: Plan) -> None:
        """Blocks that hold whatever the payload, by table: (automaton with such blocks, state, slot)
        -> blocked, so one gather finds every rule's blocks (the rules' cost then does not grow with
        their number)."""
        S = self.S
        self.guarded_blocks = [b for b in self.blocks if b.guarded]
        # blocks that can block a slot's event (the others only ever block what a modifier makes)
        self.live_blocks = [b for b in self.blocks if b.always.size or b.guarded]
        autos = sorted({b.auto for b in self.blocks if b.always.size})
        self.block_autos = np.array(autos, dtype=np.int64)
        self.block_src = np.array([self.auto_src[a] for a in autos], dtype=np.int64)
        bw = max((len(plan.autos[a].states) for a in autos), default=1)
        self.BT: np.ndarray | None = None
        if autos and len(autos) * bw * S <= 1 << 20:
            BT = np.zeros((len(autos), bw, S), dtype=bool)
            for b in self.blocks:
                if b.always.size:
                    BT[autos.index(b.auto), b.state, b.always] = True
            self.BT = BT
    def _field_tables(self, plan: Plan) -> None:
        """The field values a slot fixes (``static_val``/``static_has``), where a classifier slot's
        score comes from, and every event type's fields."""
        S = self.S
        self.static_val: dict[str, np.ndarray] = {}
        self.static_has: dict[str, np.ndarray] = {}
        for name, (kind, size) in self.fields.items():
            dt = np.int64 if kind == "enum" else (bool if kind == "bool" else np.float64)
            vals = np.zeros((S, size) if kind == "vec" else S, dtype=dt)
            has = np.zeros(S, dtype=bool)
            for slot in plan.slots:
                f = slot.spec.field(name)
                if f is None or name not in self.known[slot.id]:
                    continue
                x = self.known[slot.id][name]
                vals[slot.id] = f.member_index(x) if f.kind == "enum" else x
                has[slot.id] = True
            self.static_val[name], self.static_has[name] = vals, has
        self.score_of = np.full(S, -1, dtype=np.int64)       # classifier DNN slot -> its output index
        self.score_field: dict[int, str] = {}
        for dp in plan.dnns:
            if dp.classifier is not None:
                for sl in plan.slots:
                    if sl.dnn == dp.index and sl.out_index >= 0:
                        self.score_of[sl.id] = sl.out_index
                        self.score_field[sl.id] = dp.score
        self.type_fields = {s.code: [f.name for f in s.fields] for s in plan.specs.values()}
    def _identity_table(self, plan: Plan) -> None:
        """The fields that make a DNN's choice's identity (scores aside), when it can be decided by
        table: every DNN a classifier of non-vector outputs whose other fields the slots fix."""
        id_fields: list[str] | None = []
        for dp in plan.dnns:
            for sl in plan.slots:
                if sl.dnn != dp.index:
                    continue
                for f in sl.spec.fields:
                    if dp.classifier is not None and f.name == dp.score:
                        continue
                    if dp.classifier is None or f.kind == "vec" or not self.static_has[f.name][sl.id]:
                        id_fields = None
                        break
                    if id_fields is not None and f.name not in id_fields:
                        id_fields.append(f.name)
                if id_fields is None:
                    break
            if id_fields is None:
                break
        self.id_fields = id_fields

    def view_of_payload(self, spec: EventSpec, p: dict[str, Any]) -> dict[str, Any]:
        v: dict[str, Any] = {"@type": spec.code}
        for f in spec.fields:
            x = p[f.name]
            v[f.name] = f.member_index(x) if f.kind == "enum" else (np.array(x)[None, :] if f.kind == "vec" else x)
        return v

    def _site(self, a: int, s: int, site: Any, scope: Scope) -> VSite:
        def ids(xs: Sequence[int]) -> np.ndarray:
            return np.array(list(xs), dtype=np.int64)

        if isinstance(site, StaticSite):
            return VSite(a, s, "static", ids([e.slot for e in site.entries]), site.prio, site, [])
        if isinstance(site, ComputedSite):
            comp = [(k, compile_vec(x, scope, self.codes), f)
                    for (k, _, f), (_, x) in zip(site.computed, site.request.computed, strict=True)]
            return VSite(a, s, "computed", ids([sid for sid, _ in site.combos]), site.prio, site, comp)
        if isinstance(site, EnvSite):
            return VSite(a, s, "env", ids([site.slot]), site.prio, site, [])
        if isinstance(site, DnnSite):
            return VSite(a, s, "dnn", ids([sid for sid, _, _ in site.entries]), site.prio, site, [])
        assert isinstance(site, ReplaySite)
        return VSite(a, s, "replay", ids([site.slot]), site.prio, site, [])

    def _block(self, a: int, s: int, b: BlockPlan, scope: Scope) -> VBlock:
        always: list[int] = []
        guarded: list[tuple[int, VFn]] = []
        vm = compile_vmatch(b.match, scope, self.codes, self.type_code)
        for slot in self.plan.slots:
            r = static_match(b.match, slot, self.known[slot.id])
            if r is None and slot.event is not None and event_only(b.match):
                r = bool(b.smatch(slot.event, {}, {}, None))
            if r is True:
                always.append(slot.id)
            elif r is None:
                guarded.append((slot.id, vm))
        mask = np.zeros(self.S, dtype=bool)
        mask[always] = True
        return VBlock(a, s, np.array(always, dtype=np.int64), mask, guarded, vm, b)

    def _repl(self, rp: ReplacementPlan, scope: Scope) -> VRepl:
        if rp.kind == "self":
            return VRepl("self", None, [], [], None, [])      # makes nothing new: no types
        if rp.kind == "event":
            spec = rp.spec
            assert spec is not None and rp.ir is not None and rp.ir.request is not None
            exprs = dict(rp.ir.request.computed)
            vals: list[tuple[str, Any, bool]] = []
            for f in spec.fields:
                if f.name in exprs:
                    vals.append((f.name, compile_vec(exprs[f.name], scope, self.codes), True))
                elif f.name in rp.fixed:
                    x = f.convert(rp.fixed[f.name])
                    vals.append((f.name, f.member_index(x) if f.kind == "enum" else x, False))
                else:
                    vals.append((f.name, f.default(), False))
            return VRepl("event", spec, vals, [], None, [f.name for f in spec.fields], types=frozenset({spec.code}))
        picks = [compile_vmatch(m, scope, self.codes, self.type_code) for m, _ in rp.picks]
        orelse = self._repl(rp.orelse, scope) if rp.orelse is not None else None
        cands = [sl for sl in self.plan.slots if any(static_match(m, sl, self.known[sl.id]) is not False
                                                      for m, _ in rp.picks)]
        fields = list(dict.fromkeys([f.name for sl in cands for f in sl.spec.fields] + (orelse.fields if orelse else [])))
        group = None
        dnn_ids = {sl.dnn for sl in cands}
        if len(dnn_ids) == 1 and -1 not in dnn_ids and cands:
            d = cands[0].dnn
            dp = self.plan.dnns[d]
            ds = self.dnn_slots_of(d)
            one_type = len({sl.spec.code for sl in cands}) == 1
            if dp.classifier is not None and one_type and all(f.kind != "vec" for f in cands[0].spec.fields):
                group = (d, ds)
        types = frozenset(sl.spec.code for sl in cands) | (orelse.types if orelse else frozenset())
        bare = None                 # `pick E as b if cond`, no fixed fields: the conditions alone, by type
        if all(m.event is not None and not m.fixed and not m.excepts for m, _ in rp.picks) and \
                len({m.event for m, _ in rp.picks}) == 1:
            bare = (rp.picks[0][0].event, [compile_vec(m.guard, scope, self.codes) if m.guard is not None else None
                                           for m, _ in rp.picks])
        return VRepl("pick", None, [], picks, orelse, fields, group, types, bare=bare)

    def dnn_slots_of(self, d: int) -> np.ndarray:
        return np.array(sorted(x.id for x in self.plan.slots if x.dnn == d), dtype=np.int64)


def _match_types(matches: Sequence[tuple[Any, Any]], type_code: dict[str, int]) -> frozenset[int] | None:
    """The event types a modify clause can match (``None``: `any`, every type)."""
    if any(m.event is None for m, _ in matches):
        return None
    return frozenset(type_code[m.event] for m, _ in matches)


_PROGRAMS: dict[int, BatchProgram] = {}


@without_gc
def unchecked_partial(plan: Plan) -> str | None:
    """Where a partial operation (``/``, ``%``, ``**``, ``exp``, ``log``) may fail with no branch of the
    lowering before it (:func:`bpc.compiler.machine.failures`): a block's guard on the candidate
    events, a `modify`, a real local's initial value, a request of the initial state.  (A request's
    own guard is decided when the plan is built, the same for both engines.)  The scalar engine stops there with
    ``expression-error`` (:class:`~.exprs.ExprError`); these vectors would compute NaN and go on, so
    such a program runs on the scalar engine (same rows).  None when there is no such place."""
    def matches(ms: Sequence[Match]) -> bool:
        return any(may_fail(m.guard) or matches(m.excepts) for m in ms)

    def replacement(r: Replacement | None) -> bool:
        if r is None:
            return False
        if r.request is not None and (may_fail(r.request.guard) or any(may_fail(x) for _, x in r.request.computed)):
            return True
        return matches(r.pick) or replacement(r.orelse)

    for ap in plan.autos:
        if any(may_fail(x) for _, x in ap.ir.initial_locals):
            return f"in an initial value of `{ap.name}`"
        if ap.ir.states and any(may_fail(x) for r in ap.ir.states[0].requests for _, x in r.computed):
            return f"in a request of `{ap.name}` before its first event"
        for st in ap.ir.states:
            if matches(st.blocks):
                return f"in a block guard of `{ap.name}`"
            if any(matches(m.matches) or replacement(m.replacement) for m in st.modifies):
                return f"in a `modify` of `{ap.name}`"
    return None


TABLE_CELLS = 4_000_000
"""The batched engine precomputes, per automaton, the target of every (state, slot) pair: quadratic in
a program whose states and slots both grow with one large enum (a 10,000-member enum carried from an
input to an output: 10^4 states x 10^4 slots took minutes).  Past this many cells the run goes to the
scalar engine, which gives the same rows and needs no such table."""


def batch_program(plan: Plan) -> BatchProgram:
    bp = _PROGRAMS.get(id(plan))
    if bp is None or bp.plan is not plan:
        bp = BatchProgram(plan)
        _PROGRAMS[id(plan)] = bp
    return bp
