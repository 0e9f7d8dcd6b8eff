"""The run-time plan of a lowered program, shared by the scalar and the batched engine.

Built once per program: every requested event of every state becomes a *site* (static events,
computed payloads, the environment's inputs, a DNN's outputs, a `replay`), and every concrete event a
site can produce gets a *slot*.  Slots fix the candidate order both engines use (event-type
declaration order, then static events by value, then computed, environment, DNN and replayed
events), so a seeded uniform draw picks the same event in both.

Unset fields of a request: finite fields (bool, int range, enum) expand to one event per value; real
fields of a non-DNN request take the field's lower bound (0 when unbounded).  A guarded request
(``request Tap as t if t.temp <= 50``, ``Request.guard``) requests those of its events that satisfy
the guard; the guard may read only the given and the finite fields of the requested event (so the
set it requests is the checker's, exactly), anything else is refused here (:func:`_request_guard`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from bpc.compiler.errors import InputError
from bpc.compiler.gcpause import without_gc
from bpc.compiler.ir import (
    AState,
    Automaton,
    Edge,
    EvField,
    IExpr,
    Lit,
    Match,
    ModifyRule,
    Program,
    Replacement,
    Request,
    Require,
)
from bpc.compiler.program import SCORE_FIELD

from .exprs import (
    ExprError,
    RunError,
    Scope,
    SFn,
    compile_match_scalar,
    compile_scalar,
    event_only,
    match_reads,
    reads,
)
from .values import Event, EventSpec, FieldSpec, event_specs, lit, make_event


class PlanError(InputError):
    """The program uses something the runtime cannot run (reported as a usage error)."""


@dataclass
class StaticSite:
    entries: tuple[Event, ...]
    prio: int
    kind: str = "static"


@dataclass
class ComputedSite:
    """A request with payload expressions: one slot per combination of its unset finite fields."""

    spec: EventSpec
    request: Request
    combos: list[tuple[int, dict[str, Any]]]          # (slot, fixed part of the payload)
    computed: list[tuple[str, SFn, FieldSpec]]
    prio: int
    kind: str = "computed"


@dataclass
class EnvSite:
    spec: EventSpec
    slot: int
    prio: int
    kind: str = "env"


@dataclass
class DnnSite:
    """A DNN's outputs: entries (slot, fixed payload, output index for the score or -1)."""

    dnn: int
    spec: EventSpec
    entries: list[tuple[int, dict[str, Any], int]]
    prio: int
    kind: str = "dnn"


@dataclass
class ReplaySite:
    spec: EventSpec
    slot: int
    prio: int
    kind: str = "replay"


Site = StaticSite | ComputedSite | EnvSite | DnnSite | ReplaySite


@dataclass
class Step:
    kind: str                 # set | require
    name: str
    fn: SFn
    expect: bool
    expr: IExpr


@dataclass
class BranchPlan:
    target: int
    steps: list[Step]


@dataclass
class EdgePlan:
    match: Match
    smatch: SFn
    branches: list[BranchPlan]
    bind: str | None
    static: bool                      # depends on the event only and changes nothing but the state


@dataclass
class BlockPlan:
    match: Match
    smatch: SFn
    event_only: bool


@dataclass
class ReplacementPlan:
    kind: str                         # self | event | pick
    spec: EventSpec | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    computed: list[tuple[str, SFn, FieldSpec]] = field(default_factory=list)
    picks: list[tuple[Match, SFn]] = field(default_factory=list)
    orelse: ReplacementPlan | None = None
    ir: Replacement | None = None


@dataclass
class ModPlan:
    matches: list[tuple[Match, SFn]]
    replacement: ReplacementPlan
    rule: ModifyRule


@dataclass
class StatePlan:
    name: str
    error: str | None
    priority: int
    sites: list[Site]
    blocks: list[BlockPlan]
    edges: list[EdgePlan]
    modifies: list[ModPlan]
    dnn_choice: bool
    by_name: dict[str | None, list[int]]   # event name -> indices of edges that can match it (None: any)
    static: bool
    ir: AState


@dataclass(frozen=True)
class Restart:
    """What a property does after a violation: it is a monitor (docs/reference.md §9), so it starts
    over to count the next violation too.  Both engines reset exactly this (the scalar engine's
    ``_restart``, the batched engine's ``_restart_rows``), the same as the automaton's start.

    Not for an error state that ends the episode (``range``, ``expression-error``), nor for a
    violation in the start state itself (nothing to start over from)."""

    state: int = 0
    """The state it starts over in: its initial state."""
    locals_reset: bool = True
    """Every local takes its initial value again (``AutoPlan.initial``)."""
    captures_cleared: bool = True
    """No captured event stays bound.  Not observable by the program (a capture is read only after
    an edge bound it on every path from the start), but the restarted automaton is then exactly a
    fresh one, in both engines."""


@dataclass
class AutoPlan:
    index: int
    name: str
    kind: str
    source: str
    states: list[StatePlan]
    locals: tuple[str, ...]
    initial: list[tuple[str, SFn]]
    captures: frozenset[str]
    ir: Automaton
    restart: Restart | None = None
    """A property's :class:`Restart` after a violation; None: a violation leaves the automaton where it is."""


@dataclass(frozen=True)
class DnnOutputs:
    """Where a DNN's outputs are in the plan, and how its model output becomes their payloads.

    The DNN's automaton requests them in its ``choosing`` state; a classifier (an output event with
    an enum field and a score field) has one slot per enum member, each taking the model's column
    ``out_index`` as its score; a regression DNN has its real fields filled from the columns in
    declaration order (``real`` one column, ``real[K]`` K columns)."""

    choosing: int
    """The state of the DNN's automaton whose sites request the outputs (the lowering's second state,
    after the one that waits for the input; a one-state automaton's only state)."""
    member: str | None
    """A classifier's enum field (None: a regression DNN)."""
    score: str | None
    """A classifier's score field: written from the model's output, not part of an output's identity
    when overrides are counted (the same action with another score is the DNN's own choice)."""


@dataclass
class DnnPlan:
    index: int
    name: str
    input: EventSpec
    outputs: tuple[EventSpec, ...]
    classifier: tuple[str, str] | None
    select: str
    model: str | None
    options: dict[str, tuple[Any, ...]]
    automaton: int
    n_in: int
    n_out: int
    out_layout: str
    input_fields: tuple[str, ...] = ()       # the input fields the model reads, in order (`inputs` option)
    layout: DnnOutputs = DnnOutputs(0, None, None)
    """Its outputs' place in the plan (set once the automata are built)."""

    @property
    def score(self) -> str:
        """A classifier's score field (:attr:`DnnOutputs.score`); asked only of a classifier."""
        assert self.layout.score is not None, f"dnn `{self.name}` is not a classifier"
        return self.layout.score


@dataclass
class SlotPlan:
    id: int
    spec: EventSpec
    kind: str
    event: Event | None                # static slots
    site_auto: int = -1                # the automaton of a computed/replay site
    dnn: int = -1                      # the DNN whose output this is
    out_index: int = -1                # its score's index in the model output (classifiers)


@dataclass(frozen=True)
class EnvRole:
    """The automaton that plays the environment (the program's input and output events), and its
    sense state: while it is there the environment's observation is offered as the input events;
    leaving it uses them up; coming back to it (after an output event) asks the environment for a
    step with that output.  Away from it, nothing requested is a ``stall``: the environment waits
    for an output nobody requests."""

    automaton: int
    sense: int = 0
    """The lowering starts the environment automaton in its sense state."""


@dataclass(frozen=True)
class Observation:
    """How an environment's observation maps onto the input events (:func:`.executor.normalize_inputs`):
    ``{input event name: payload}``, or one bare payload for ``bare``."""

    inputs: tuple[str, ...]
    """The program's input events, in declaration order."""
    bare: str | None
    """The input event a bare payload (a dict of fields, no event name) is for: the only input event
    when there is exactly one, else None (a bare payload is then an error)."""


PICK_WEIGHT = SCORE_FIELD
"""The field that weights a modifier's `pick` when every picked event has it (docs/reference.md §7:
"weighted by the DNN score where there is one"), else the pick is uniform."""


@dataclass
class Plan:
    program: Program
    specs: dict[str, EventSpec]
    autos: list[AutoPlan]
    modifiers: list[int]
    env: int | None
    dnns: list[DnnPlan]
    slots: list[SlotPlan]
    strategy: str
    static: bool
    has_outputs: bool
    dnn_by_auto: dict[int, int]
    env_role: EnvRole | None = None
    """Which automaton plays the environment (None: the program has no environment)."""
    observation: Observation = Observation((), None)
    """How observations become input events."""

    @property
    def inputs(self) -> list[str]:
        return [n for n, s in self.specs.items() if s.direction == "input"]


def _sort_key(spec: EventSpec, p: dict[str, Any]) -> tuple[Any, ...]:
    out: list[Any] = []
    for f in spec.fields:
        v = p[f.name]
        out.append(f.member_index(v) if f.kind == "enum" else v)
    return tuple(out)


def _expand(spec: EventSpec, fixed: dict[str, Any], skip: set[str]) -> list[dict[str, Any]]:
    """Payload dicts for every value of the unset finite fields (declaration order), reals defaulted."""
    doms: list[tuple[str, tuple[Any, ...]]] = []
    for f in spec.fields:
        if f.name in fixed or f.name in skip:
            continue
        if f.finite_domain is not None:
            doms.append((f.name, f.finite_domain))
    out = []
    for combo in itertools.product(*(d for _, d in doms)):
        p: dict[str, Any] = {}
        vals = dict(zip((n for n, _ in doms), combo, strict=True))
        for f in spec.fields:
            if f.name in fixed:
                p[f.name] = f.convert(fixed[f.name])
            elif f.name in vals:
                p[f.name] = vals[f.name]
            elif f.name in skip:
                p[f.name] = None
            else:
                p[f.name] = f.default()
        out.append(p)
    return out


class _SlotMaker:
    def __init__(self) -> None:
        self.pending: list[tuple[tuple[Any, ...], Callable[[int], None]]] = []
        self.static: dict[tuple[Any, ...], list[Callable[[int], None]]] = {}
        self.static_info: dict[tuple[Any, ...], tuple[EventSpec, dict[str, Any]]] = {}

    def static_slot(self, spec: EventSpec, p: dict[str, Any], setter: Callable[[int], None]) -> None:
        key = (spec.name, *(p[f.name] for f in spec.fields))
        if key not in self.static:
            self.static[key] = []
            self.static_info[key] = (spec, p)
        self.static[key].append(setter)

    def dynamic(self, key: tuple[Any, ...], setter: Callable[[int], None]) -> None:
        self.pending.append((key, setter))


@without_gc
def build_plan(program: Program) -> Plan:
    """Compile a lowered program for execution (raises PlanError for what the runtime cannot run)."""
    specs = event_specs(program.events)
    autos_ir = list(program.automata) + list(program.modifiers)
    mk = _SlotMaker()
    dynamic_slots: list[tuple[tuple[Any, ...], EventSpec, str, int]] = []
    dnn_by_auto: dict[int, int] = {}
    dnn_index = {d.name: i for i, d in enumerate(program.dnns)}
    for ai, a in enumerate(autos_ir):
        if a.kind == "dnn" and a.name in dnn_index:
            dnn_by_auto[ai] = dnn_index[a.name]

    dnns: list[DnnPlan] = []
    for i, d in enumerate(program.dnns):
        ispec = specs[d.input]
        outs = tuple(specs[o] for o in d.outputs)
        if d.classifier is not None:
            enum_field = outs[0].field(d.classifier[0])
            n_out = len(enum_field.members) if enum_field is not None else 0
            lay = f"one score per `{d.classifier[0]}` value ({n_out})"
        else:
            reals = [f for f in outs[0].fields if f.kind in ("real", "vec")]
            n_out = sum(f.size for f in reals)
            lay = ", ".join(f"{f.name}: {f.size}" for f in reals) or "no real fields"
        auto = next((ai for ai, di in dnn_by_auto.items() if di == i), -1)
        chosen = tuple(str(x) for x in d.options.get("inputs", ())) or tuple(f.name for f in ispec.fields)
        n_in = sum(f.size for f in ispec.fields if f.name in chosen)
        dnns.append(DnnPlan(i, d.name, ispec, outs, d.classifier, d.select, d.model, dict(d.options), auto,
                            n_in, n_out, lay, chosen))

    autos: list[AutoPlan] = []
    site_order = itertools.count()
    for ai, a in enumerate(autos_ir):
        captures = frozenset(e.bind for s in a.states for e in s.edges if e.bind) & _read_captures(a)
        scope = Scope(captures, frozenset(a.locals))
        mscope = Scope(captures, frozenset(a.locals), modify=True)
        states: list[StatePlan] = []
        for s in a.states:
            sites: list[Site] = []
            for r in s.requests:
                spec = specs.get(r.event)
                if spec is None:
                    raise PlanError(f"`{a.name}` requests the unknown event `{r.event}`")
                sites.append(_site(a, ai, s, r, spec, scope, mk, dnn_by_auto, dnns, next(site_order),
                                   dynamic_slots))
            blocks = [BlockPlan(m, compile_match_scalar(m, scope), event_only(m)) for m in s.blocks]
            edges = [_edge(e, scope) for e in s.edges]
            for ep in edges:
                if ep.bind is not None and ep.bind not in captures:
                    ep.bind = None      # nothing reads it later: no need to keep the event
                    ep.static = ep.static or (event_only(ep.match) and len(ep.branches) == 1
                                              and not ep.branches[0].steps)
            by_name: dict[str | None, list[int]] = {}
            for k, e in enumerate(edges):
                by_name.setdefault(e.match.event, []).append(k)
            mods = [_modify(m, mscope, specs) for m in s.modifies]
            static = (all(isinstance(x, StaticSite) for x in sites) and all(b.event_only for b in blocks)
                      and not mods and not s.dnn_choice and a.kind != "environment"
                      and all(e.static for e in edges))
            states.append(StatePlan(s.name, s.error, s.priority, sites, blocks, edges, mods, s.dnn_choice, by_name,
                                    static, s))
        initial = [(n, compile_scalar(x, scope)) for n, x in a.initial_locals]
        autos.append(AutoPlan(ai, a.name, a.kind, a.source, states, tuple(a.locals), initial, captures, a,
                              Restart() if a.kind == "property" else None))
    for dp in dnns:
        n_states = len(autos[dp.automaton].states) if dp.automaton >= 0 else 1
        dp.layout = DnnOutputs(1 if n_states > 1 else 0, *(dp.classifier or (None, None)))

    # slot ids: static events by value, then dynamic ones in site order
    order: list[tuple[tuple[Any, ...], Callable[[int], None] | list[Callable[[int], None]], EventSpec, str,
                      tuple[Any, ...] | None]] = []
    for key, static_setters in mk.static.items():
        spec, p = mk.static_info[key]
        order.append(((spec.code, 0, _sort_key(spec, p)), static_setters, spec, "static", key))
    for (skey, setter), (_, spec, kind, auto) in zip(mk.pending, dynamic_slots, strict=True):
        order.append(((spec.code, *skey), setter, spec, kind, (auto,)))
    order.sort(key=lambda x: x[0])
    slots: list[SlotPlan] = []
    for sid, (_, setters, spec, kind, extra) in enumerate(order):
        if kind == "static":
            assert extra is not None and isinstance(setters, list)
            _, p = mk.static_info[extra]
            ev = make_event(spec, dict(p), sid)
            slots.append(SlotPlan(sid, spec, kind, ev))
            for st in setters:
                st(sid)
        else:
            slots.append(SlotPlan(sid, spec, kind, None, extra[0] if extra else -1))
            assert callable(setters)
            setters(sid)
    # static sites now hold placeholder events; swap in the slot's event
    for ap in autos:
        for sp in ap.states:
            for site in sp.sites:
                if isinstance(site, StaticSite):
                    site.entries = tuple(slots[e.slot].event for e in site.entries)  # type: ignore[misc]
                elif isinstance(site, DnnSite):
                    for sid, _, k in site.entries:
                        slots[sid].dnn = site.dnn
                        slots[sid].out_index = k
    env = next((i for i, a in enumerate(autos_ir) if a.kind == "environment"), None)
    modifiers = [i for i, a in enumerate(autos_ir) if i >= len(program.automata)]
    static = (env is None and not dnns and all(not ap.locals for ap in autos)
              and all(sp.static for ap in autos for sp in ap.states))
    inputs = tuple(n for n, sp in specs.items() if sp.direction == "input")
    return Plan(program, specs, autos, modifiers, env, dnns, slots, program.strategy, static,
                bool(program.outputs), dnn_by_auto, EnvRole(env) if env is not None else None,
                Observation(inputs, inputs[0] if len(inputs) == 1 else None))


def _site(a: Automaton, ai: int, s: AState, r: Request, spec: EventSpec, scope: Scope, mk: _SlotMaker,
          dnn_by_auto: dict[int, int], dnns: list[DnnPlan], order: int,
          dynamic_slots: list[tuple[tuple[Any, ...], EventSpec, str, int]]) -> Site:
    prio = s.priority
    if a.kind == "environment":
        site_e = EnvSite(spec, -1, prio)
        mk.dynamic((2, 0), lambda sid: setattr(site_e, "slot", sid))
        dynamic_slots.append(((2, 0), spec, "env", ai))
        return site_e
    if r.replay:
        site_r = ReplaySite(spec, -1, prio)
        mk.dynamic((4, order), lambda sid: setattr(site_r, "slot", sid))
        dynamic_slots.append(((4, order), spec, "replay", ai))
        return site_r
    guard = _request_guard(a, s, r, spec)
    if s.dnn_choice and ai in dnn_by_auto:
        d = dnns[dnn_by_auto[ai]]
        entries: list[tuple[int, dict[str, Any], int]] = []
        site_d = DnnSite(d.index, spec, entries, prio)
        if d.classifier is not None and spec.field(d.classifier[0]) is not None:
            ef, sf = d.classifier
            enum_field = spec.field(ef)
            assert enum_field is not None
            payloads = []
            for k, member in enumerate(enum_field.members):
                for p in _expand(spec, {ef: member}, {sf}):
                    payloads.append((p, k))
        else:
            skip = {f.name for f in spec.fields if f.kind in ("real", "vec")}
            payloads = [(p, -1) for p in _expand(spec, {}, skip)]
        for j, (p, k) in enumerate(payloads):
            def setter(sid: int, p: dict[str, Any] = p, k: int = k) -> None:
                entries.append((sid, p, k))
            mk.dynamic((3, d.index, j), setter)
            dynamic_slots.append(((3, d.index, j), spec, "dnn", ai))
        return site_d
    fixed = {k: lit(v) for k, v in r.fixed}
    if not r.computed:
        placeholders: list[Event] = []
        site_s = StaticSite((), prio)
        keep = compile_scalar(guard, scope) if guard is not None else None
        free = [] if guard is None else [f for f in spec.fields if f.name not in fixed and f.finite_domain is None
                                         and f.name in _event_fields(guard, set())]
        where = f"{s.request_span}: " if s.request_span is not None else ""
        for p0 in _expand(spec, fixed, set()):
            pg: dict[str, Any] | None = p0
            if guard is not None and keep is not None:
                pg = _guarded_payload(spec, p0, guard, keep, free, where)
            if pg is None:
                continue                     # outside the request's guard: not requested
            p = pg
            holder = make_event(spec, p, -1)
            placeholders.append(holder)

            def set_static(sid: int, holder: Event = holder) -> None:
                holder.slot = sid
            mk.static_slot(spec, p, set_static)
        site_s.entries = tuple(placeholders)
        return site_s
    computed: list[tuple[str, SFn, FieldSpec]] = []
    for k, x in r.computed:
        f = spec.field(k)
        if f is None:
            raise PlanError(f"`{a.name}` requests `{spec.name}` with the unknown field `{k}`")
        computed.append((k, compile_scalar(x, scope), f))
    combos: list[tuple[int, dict[str, Any]]] = []
    site_c = ComputedSite(spec, r, combos, computed, prio)
    for j, p in enumerate(_expand(spec, fixed, {k for k, _ in r.computed})):
        def set_c(sid: int, p: dict[str, Any] = p) -> None:
            combos.append((sid, p))
        mk.dynamic((1, order, j), set_c)
        dynamic_slots.append(((1, order, j), spec, "computed", ai))
    return site_c


def _event_fields(e: IExpr | None, out: set[str]) -> set[str]:
    """The fields of the matched/requested event (``EvField(var="e")``) an expression reads."""
    if isinstance(e, EvField):
        if e.var == "e":
            out.add(e.field)
    elif e is not None and hasattr(e, "args"):
        for x in e.args:
            _event_fields(x, out)
    return out


def _request_guard(a: Automaton, s: AState, r: Request, spec: EventSpec) -> IExpr | None:
    """The guard of ``request E ... as e if g`` when the runtime can run it exactly, else a PlanError.

    The events requested are those of the unguarded request (unset finite fields expanded) that
    satisfy ``g``: decided once, when the plan is built.  So ``g`` may read only the event's given and
    finite fields; an unset scalar real field the guard reads gets the first value (see
    :func:`_guarded_payload`) that satisfies it, and a guard on locals, on other events or on a computed payload would make the
    request depend on the run, which is written `if g { request ... }` instead.
    """
    guard: IExpr | None = getattr(r, "guard", None)
    if guard is None:
        return None
    where = f"{s.request_span}: " if s.request_span is not None else ""
    head = f"{where}`{a.name}` requests `{spec.name}` with a guard ({guard})"
    if r.replay or r.computed or s.dnn_choice or a.kind == "environment":
        raise PlanError(f"{head} and a computed or replayed payload: `bpc run` cannot run it; "
                        f"help: test the condition first: `if ... {{ request {spec.name}(...) }}`")
    if reads(guard) - {"e"}:
        raise PlanError(f"{head} that reads locals or other events: `bpc run` decides a guarded request "
                        f"from the requested event alone; help: test the rest first: `if ... {{ request ... }}`")
    fixed = dict(r.fixed)
    for name in sorted(_event_fields(guard, set())):
        f = spec.field(name)
        if f is None:
            raise PlanError(f"{head}: `{spec.name}` has no field `{name}`")
        if name not in fixed and f.finite_domain is None and f.kind != "real":
            raise PlanError(f"{head} on the unset vector field `{name}`: `bpc run` picks values only for "
                            f"scalar real fields; help: give it one: `request {spec.name}({name} = ...)`")
    return guard


GUARD_SEARCH_LIMIT = 4096   # candidate payloads tried for the unset real fields of one guarded request


def _guard_points(guard: IExpr, f: FieldSpec) -> list[float]:
    """Candidate values of an unset real field for a guarded request, ascending: the bounds, every
    number the guard states, and the midpoints between consecutive ones (so strict comparisons hold)."""
    nums: set[float] = set()

    def walk(e: IExpr) -> None:
        if isinstance(e, Lit):
            if isinstance(e.value, int | float | Fraction) and not isinstance(e.value, bool):
                nums.add(float(e.value))
        for x in getattr(e, "args", ()):
            walk(x)

    walk(guard)
    lo = 0.0 if f.lo is None else float(f.lo)
    hi = (max(nums | {lo}) + 1.0) if f.hi is None else float(f.hi)
    pts = sorted({lo, hi} | {x for x in nums if lo <= x <= hi})
    mids = [(a + b) / 2 for a, b in itertools.pairwise(pts)]
    return sorted(set(pts) | set(mids))


def _guarded_payload(spec: EventSpec, p: dict[str, Any], guard: IExpr, keep: SFn, free: list[FieldSpec],
                     where: str) -> dict[str, Any] | None:
    """A payload of a guarded request: ``p`` when it satisfies the guard, else the first (in ascending
    order, so both engines and every run agree) choice of the unset real fields read by the guard that
    does; None when the guard fails for every choice of the finite fields' given values.  A guard
    whose evaluation fails (an expression error) holds for no payload: the lowering sends entering
    the state to an expression-error state first (a finite member), or it picks another candidate."""
    def holds(q: dict[str, Any]) -> bool:
        try:
            return bool(keep(make_event(spec, q, -1), {}, {}, None))
        except ExprError:
            return False

    if holds(p):
        return p
    if not free:
        return None
    options = [_guard_points(guard, f) for f in free]
    n = 1
    for o in options:
        n *= len(o)
    if n > GUARD_SEARCH_LIMIT:
        options = [o[:: max(1, len(o) // 8)] for o in options]
    for combo in itertools.product(*options):
        q = dict(p)
        for f, v in zip(free, combo, strict=True):
            q[f.name] = f.convert(v)
        if holds(q):
            return q
    raise PlanError(f"{where}`bpc run` found no values of {', '.join(f'`{f.name}`' for f in free)} that satisfy "
                    f"the request's guard ({guard}); help: give the payload explicitly: "
                    f"`request {spec.name}({free[0].name} = ...)`")


def _read_captures(a: Automaton) -> set[str]:
    """The kept-event names some expression of the automaton actually reads."""
    out: set[str] = set()
    for s in a.states:
        for r in s.requests:
            for _, x in r.computed:
                reads(x, out)
        for m in s.blocks:
            match_reads(m, out)
        for e in s.edges:
            match_reads(e.match, out)
            for b in e.branches:
                for st in b.steps:
                    reads(st.cond if isinstance(st, Require) else st.value, out)
        for mod in s.modifies:
            for m in mod.matches:
                match_reads(m, out)
            rp: Replacement | None = mod.replacement
            while rp is not None:
                if rp.request is not None:
                    for _, x in rp.request.computed:
                        reads(x, out)
                for m in rp.pick:
                    match_reads(m, out)
                rp = rp.orelse
    for _, x in a.initial_locals:
        reads(x, out)
    return {v[4:] for v in out if v.startswith("cap:")}


def _edge(e: Edge, scope: Scope) -> EdgePlan:
    branches: list[BranchPlan] = []
    has_steps = False
    for b in e.branches:
        steps: list[Step] = []
        for st in b.steps:
            has_steps = True
            if isinstance(st, Require):
                steps.append(Step("require", "", compile_scalar(st.cond, scope), st.expect, st.cond))
            else:
                steps.append(Step("set", st.name, compile_scalar(st.value, scope), True, st.value))
        branches.append(BranchPlan(b.target, steps))
    static = event_only(e.match) and not has_steps and e.bind is None and len(branches) == 1
    return EdgePlan(e.match, compile_match_scalar(e.match, scope), branches, e.bind, static)


def _modify(m: ModifyRule, scope: Scope, specs: dict[str, EventSpec]) -> ModPlan:
    return ModPlan([(x, compile_match_scalar(x, scope)) for x in m.matches], _replacement(m.replacement, scope, specs),
                   m)


def _replacement(r: Replacement, scope: Scope, specs: dict[str, EventSpec]) -> ReplacementPlan:
    if r.kind == "self":
        return ReplacementPlan("self", ir=r)
    if r.kind == "event":
        assert r.request is not None
        spec = specs[r.request.event]
        fixed = {k: lit(v) for k, v in r.request.fixed}
        computed = []
        for k, x in r.request.computed:
            f = spec.field(k)
            if f is None:
                raise PlanError(f"a replacement `{spec.name}` has the unknown field `{k}`")
            computed.append((k, compile_scalar(x, scope), f))
        unset = [f.name for f in spec.fields if f.name not in fixed and f.name not in dict(r.request.computed)]
        if any(spec.field(n).finite_domain is not None for n in unset):  # type: ignore[union-attr]
            raise PlanError(f"a `modify` replacement must give every finite field of `{spec.name}` "
                            f"(missing: {', '.join(unset)})")
        return ReplacementPlan("event", spec, fixed, computed, ir=r)
    picks = [(x, compile_match_scalar(x, scope)) for x in r.pick]
    orelse = _replacement(r.orelse, scope, specs) if r.orelse is not None else None
    return ReplacementPlan("pick", picks=picks, orelse=orelse, ir=r)


__all__ = ["DnnOutputs", "EnvRole", "Observation", "PICK_WEIGHT", "Plan", "PlanError", "Restart", "RunError",
           "build_plan"]
