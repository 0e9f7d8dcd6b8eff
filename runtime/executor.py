"""The scalar engine: one episode of a lowered program with concrete payloads (docs/reference.md §2, §4-§8).

Each sync, in the steps :mod:`.sync` states for both engines: every automaton's current state
contributes its requested events (:mod:`.plan` sites) and its blocks; the enabled events are the
requested ones no block matches; the state's outcome is :func:`.outcome.state_outcome`.  Selection
(inputs last, the highest priority, a deciding DNN's ``select`` or the Shield's forced choice, else
uniform, seeded) is :func:`.sync.tier_row` and :func:`.sync.pick_row` called on this one row, its
enabled candidates in slot order: the same Python functions the batched engine's kernel compiles,
so the rules exist once (:mod:`.sync` says why the scalar engine runs them in Python rather than
calling the kernel).  Then every modifier in declaration order maps
the event (``modify``); a blocked result ends the episode (``blocked-modification``).  Every automaton
and modifier then takes its first matching edge, the first branch whose ``require`` steps hold
(applying its ``x = e`` steps), and keeps the triggering event where the edge says ``bind``.

Outcomes: ``terminal`` (nothing requested), ``deadlock`` (something requested, nothing enabled),
``blocked-modification``, ``nan`` (the model returned NaN), ``model-error`` (a model's output outside
the output event's declared domain), ``stall`` (the environment waits for an output nobody requests;
``stalled`` before 2026-12-17), ``livelock`` (more than ``max_events_per_step`` events without an
environment step), ``range`` (a local assigned outside its declared domain), ``max-events``,
``expression-error`` (a partial operation failed: division or modulo by zero, `log` of a number that
is not positive..., at a source span; docs/language.md, "Partial operators"), ``error`` (the run itself failed: an environment
or a model that does not fit the program), or the environment's own (``goal``, ``collision``...).  Assertion
failures are counted per scenario/property and the run goes on.

Programs made only of static states (no payload expressions, locals, DNNs or environment) run on a
cached path: candidates (through :func:`.sync.tier_row`) and transitions are computed once per
product state, and each event draws through :func:`.sync.uniform_index`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .exprs import ExprError, RunError
from .outcome import STALL_MESSAGE, Advance, Outcome, state_outcome
from .plan import (
    PICK_WEIGHT,
    ComputedSite,
    DnnPlan,
    DnnSite,
    EnvSite,
    Plan,
    ReplacementPlan,
    ReplaySite,
    Restart,
    StatePlan,
    StaticSite,
)
from .selection import UniformStream
from .sync import DnnKind, pick_row, sample_index, tier_row, uniform_index
from .values import (
    INPUT_DOMAIN,
    Event,
    EventSpec,
    flatten,
    json_payload,
    lit,
    make_event,
    outside_domain,
    show_event,
)

Model = Callable[[np.ndarray], np.ndarray]
Inputs = Mapping[str, Mapping[str, Any]]

VIOLATION_OUTCOMES = frozenset({"deadlock", "blocked-modification", "nan", "model-error", "stall", "livelock",
                                "range", "expression-error", "error", "stalled"})
LEGACY_OUTCOMES = {"stalled": "stall"}       # outcome names older result folders hold -> today's
#: error states that end the episode (``AState.error_kind`` -> outcome); other error states count a violation
ENDING_KINDS = {"range": "range", "expression-error": "expression-error"}
DEFAULT_MAX_EVENTS_PER_STEP = 10_000         # `bpc run --max-events-per-step`, RunOptions.max_events_per_step
LIVELOCK_WINDOW = 32                         # the last events a livelock message looks for a cycle in
SCORE_TOLERANCE = 1e-4                       # classifier scores: in [-tol, 1 + tol], |sum - 1| <= tol


def nonfinite_message(auto: str, site: ComputedSite, field: str, value: Any) -> str:
    """A computed payload field that is not a finite number (an overflow, a NaN or infinite input): the
    same expression error in both engines (docs/language.md, partial operators)."""
    x = dict(site.request.computed).get(field)
    span = getattr(x, "span", None)
    where = f" (the expression at {span})" if span is not None else ""
    return f"{auto}: `{site.spec.name}.{field}` gets {value!r}, not a finite number{where}"


def first_nonfinite(v: Any) -> float | None:
    """The first value of a real (or a vector's) that is not finite, None when all are."""
    for x in (v if isinstance(v, tuple) else (v,)):
        if not math.isfinite(x):
            return float(x)
    return None


def livelock_message(names: Sequence[str], bound: int) -> str:
    """Which events cycled: the shortest period of the last events before the bound was hit."""
    w = list(names)
    for p in range(1, len(w)):
        if all(w[i] == w[i + p] for i in range(len(w) - p)):
            return (f"{bound} events without an environment step (--max-events-per-step); "
                    f"the cycle: {', '.join(w[-p:])}")
    return (f"{bound} events without an environment step (--max-events-per-step); "
            f"the last {len(w)}: {', '.join(w)}")


def output_bounds(dp: DnnPlan) -> tuple[np.ndarray, np.ndarray]:
    """Per model output column, the declared domain it must lie in (docs/reference.md §12)."""
    if dp.classifier is not None:
        return np.full(dp.n_out, -SCORE_TOLERANCE), np.full(dp.n_out, 1 + SCORE_TOLERANCE)
    lo: list[float] = []
    hi: list[float] = []
    for f in dp.outputs[0].fields:
        if f.kind in ("real", "vec"):
            lo.extend([-np.inf if f.lo is None else float(f.lo)] * f.size)
            hi.extend([np.inf if f.hi is None else float(f.hi)] * f.size)
    return np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)


def bad_outputs(dp: DnnPlan, bounds: tuple[np.ndarray, np.ndarray], y: np.ndarray,
                rows: np.ndarray | None = None) -> np.ndarray:
    """Rows (of ``rows``) of model output ``y`` (rows x outputs) outside the output event's declared
    domain: one compiled loop (a numpy statement of it costs ~10 calls per DNN step)."""
    from .kernels import bad_outputs as kernel

    out = np.empty(y.shape[0], dtype=bool)
    kernel(np.ascontiguousarray(y, dtype=np.float64), np.ones(y.shape[0], dtype=bool) if rows is None else rows,
           bounds[0], bounds[1], dp.classifier is not None, SCORE_TOLERANCE, out)
    return out


def model_error_message(dp: DnnPlan, bounds: tuple[np.ndarray, np.ndarray], row: np.ndarray) -> str:
    vals = ", ".join(f"{float(v):g}" for v in row)
    if dp.classifier is not None:
        return (f"dnn `{dp.name}` returned the scores [{vals}]: a classifier's scores must lie in [0, 1] and "
                f"sum to 1 (within {SCORE_TOLERANCE:g})")
    lo, hi = bounds
    j = next(k for k in range(len(row)) if not lo[k] <= row[k] <= hi[k])
    col = 0
    for f in dp.outputs[0].fields:
        if f.kind in ("real", "vec"):
            if j < col + f.size:
                name = f.name if f.kind == "real" else f"{f.name}[{j - col}]"
                dom = ("" if f.lo is None else f"{f.lo:g}") + ".." + ("" if f.hi is None else f"{f.hi:g}")
                return (f"dnn `{dp.name}` returned {name} = {float(row[j]):g}, outside the declared {dom} of "
                        f"`{dp.outputs[0].name}.{f.name}`")
            col += f.size
    return f"dnn `{dp.name}` returned [{vals}], outside the output event's declared domain"


def model_raised_message(dp: DnnPlan, exc: Exception) -> str:
    """A model whose forward raised: the episode ends as ``model-error`` (the exception unwound it)."""
    from bpc.compiler.safeio import printable

    lines = str(exc).strip().splitlines()
    return f"dnn `{dp.name}`'s model raised {type(exc).__name__}: {printable(lines[0] if lines else '')[:300]}"


@dataclass
class EpisodeResult:
    """What one episode did; ``trace`` holds one JSON-ready dict per triggered event when asked for."""

    episode: int
    seed: int
    outcome: str
    message: str = ""
    events: int = 0
    env_steps: int = 0
    reward: float = 0.0
    overrides: dict[str, int] = field(default_factory=dict)
    violations: dict[str, int] = field(default_factory=dict)
    trace: list[dict[str, Any]] | None = None
    triggered: list[Event] | None = None
    hot: list[str] = field(default_factory=list)   # automata in a hot state when the episode ended

    @property
    def failed(self) -> bool:
        return self.outcome in VIOLATION_OUTCOMES or bool(self.violations)


def trace_line(episode: int, i: int, ev: Event, dnn: str | None, raw: Event | None, proposed: Event,
               credit: Sequence[str], violations: Sequence[str]) -> dict[str, Any]:
    """One line of trace.jsonl (both engines write through here, so their traces are the same format)."""
    line: dict[str, Any] = {"episode": episode, "i": i, "event": ev.name, "payload": json_payload(ev.p)}
    if dnn is not None:
        line["dnn"] = dnn
        if raw is not None and raw.key != ev.key:
            line["choice"] = {"event": raw.name, "payload": json_payload(raw.p)}
    if proposed.key != ev.key:
        line["proposed"] = {"event": proposed.name, "payload": json_payload(proposed.p)}
    if credit:
        line["changed_by"] = list(credit)
    if violations:
        line["violations"] = list(violations)
    return line


def note_hot_termination(res: EpisodeResult, sources: Sequence[str]) -> None:
    """The program terminated while scenarios were hot: a liveness violation of each (as in check)."""
    for src in sources:
        res.violations[src] = res.violations.get(src, 0) + 1
    if not res.message:
        res.message = f"terminated while hot: {', '.join(res.hot)}"


def normalize_inputs(plan: Plan, obs: Any) -> dict[str, Mapping[str, Any]]:
    """An environment's observation as {input event: payload} (:class:`.plan.Observation`)."""
    ob = plan.observation
    if isinstance(obs, Mapping):
        if obs and all(k in ob.inputs for k in obs) and all(isinstance(v, Mapping) for v in obs.values()):
            return dict(obs)
        if ob.bare is not None:
            return {ob.bare: obs}
    raise TypeError("an environment must return {input event name: payload dict} "
                    f"(or one payload dict when the program has one input event); got {type(obs).__name__}")


def make_input(spec: EventSpec, payload: Mapping[str, Any], slot: int) -> Event:
    """Convert a payload from an environment to an event (checks the fields and vector sizes)."""
    p: dict[str, Any] = {}
    for f in spec.fields:
        if f.name not in payload:
            raise RunError(f"the environment's `{spec.name}` has no field `{f.name}`")
        v = f.convert(payload[f.name])
        if f.kind == "vec" and len(v) != f.size:
            raise RunError(f"the environment's `{spec.name}.{f.name}` has {len(v)} values, the program "
                           f"declares {f.size}")
        p[f.name] = v
    return make_event(spec, p, slot)


class _Cand:
    __slots__ = ("ev", "prio", "by")

    def __init__(self, ev: Event, prio: int, by: list[int]) -> None:
        self.ev = ev
        self.prio = prio
        self.by = by


@dataclass(frozen=True)
class _SyncFacts:
    """What the one-row selection (:func:`.sync.tier_row`, :func:`.sync.pick_row`) reads of a
    program: the same facts the batched kernel reads from :class:`.sync.SyncProgram`, indexed the
    scalar engine's way (by event name and slot), built once a run rather than once an event."""

    is_input: dict[str, bool]
    """Per event name: an input event (tier 1)."""
    use_prio: bool
    """``strategy priority`` (tier 2)."""
    slot_dnn: list[int]
    """Per slot: the DNN whose output it carries (-1: none)."""
    slot_out: list[int]
    """Per slot: its place among its DNN's outputs in slot order (the order of their scores)."""
    dnn_kind: list[int]
    """Per DNN: its :class:`.sync.DnnKind` code."""
    dnn_col: list[list[int]]
    """Per DNN: the model column of each output, in slot order (what a forced choice names)."""
    has_inputs: bool
    """The program has input events (else ``no_inputs`` stands for every row's ``is_input``)."""
    no_inputs: list[bool]
    """False per slot, and one more."""

    @staticmethod
    def of(plan: Plan) -> _SyncFacts:
        outs = [sorted(sl.id for sl in plan.slots if sl.dnn == dp.index) for dp in plan.dnns]
        slot_out = [-1] * len(plan.slots)
        for ids in outs:
            for k, sid in enumerate(ids):
                slot_out[sid] = k
        kinds = [DnnKind.REGRESSION if dp.classifier is None else
                 DnnKind.SAMPLE if dp.select == "sample" else DnnKind.ARGMAX for dp in plan.dnns]
        is_input = {name: sp.direction == "input" for name, sp in plan.specs.items()}
        S = len(plan.slots)
        return _SyncFacts(is_input, plan.strategy == "priority", [sl.dnn for sl in plan.slots], slot_out,
                          [int(k) for k in kinds], [[plan.slots[sid].out_index for sid in ids] for ids in outs],
                          any(is_input.values()), [False] * (S + 1))


class Executor:
    """Runs one episode.  Drive it with :meth:`run`, or step it with :meth:`advance` and the ``provide_*``."""

    def __init__(self, plan: Plan, *, stream: UniformStream, models: Sequence[Model | None] = (),
                 episode: int = 0, seed: int = 0, trace: bool = False, record: bool = False,
                 max_events: int | None = None, cache: dict[Any, Any] | None = None,
                 max_events_per_step: int | None = None) -> None:
        self.plan = plan
        self.stream = stream
        self.models = list(models)
        self.max_events = max_events
        # the livelock bound: events since the last environment step (only a program with one has steps)
        self.max_per_step = max_events_per_step if plan.env is not None and max_events_per_step else None
        self.since_step = 0
        self.recent: list[str] = []          # the names of the last events before the bound (its message)
        # a range or expression error reached during this transition (outcome, message): ends the episode
        self._range: tuple[str, str] | None = None
        self._bounds = [output_bounds(dp) for dp in plan.dnns]
        self.res = EpisodeResult(episode, seed, "running", trace=[] if trace else None,
                                 triggered=[] if record else None)
        n = len(plan.autos)
        self.cur = [0] * n
        self.loc: list[dict[str, Any]] = [{} for _ in range(n)]
        self.caps: list[dict[str, Event]] = [{} for _ in range(n)]
        self.env_obs: dict[str, Event] = {}
        self.last_input: dict[str, Event] = {}
        self.dnn_events: dict[int, list[Event]] = {}
        self.dnn_raw: dict[int, np.ndarray] = {}
        self.pending_dnn: list[tuple[int, Event]] = []
        self.pending_output: Event | None = None
        self.env_wants_step = False
        self.done = False
        self._edge_lists: dict[tuple[int, int, str], list[int] | tuple[str, dict[Any, list[int]]]] = {}
        self._cache = cache if cache is not None else {}
        self.forced = [-1] * len(plan.dnns)  # per DNN: the model column a policy outside chose (shield.py)
        self._facts: _SyncFacts | None = None
        self._keep: list[int] = []           # scratch: a row's candidates that stay (sync.tier_row)
        for ap in plan.autos:
            loc = self.loc[ap.index]
            try:
                for name, fn in ap.initial:
                    loc[name] = fn(None, loc, {}, None)
            except ExprError as exc:
                self._finish("expression-error", f"{ap.name}: {exc}")
            except (RunError, TypeError, KeyError, ValueError) as exc:
                self._finish("error", f"initial value of a local of `{ap.name}`: {exc}")
            self._entered(ap.index, 0, None)
        if self._range is not None:
            self._finish(*self._range)

    # ------------------------------------------------------------------ the outside world
    def provide_inputs(self, obs: Any) -> None:
        """The environment's observation (after reset or step): offered as the pending input events."""
        self.env_obs = {}
        try:
            for name, payload in normalize_inputs(self.plan, obs).items():
                spec = self.plan.specs[name]
                slot = self._env_slot(name)
                self.env_obs[name] = make_input(spec, payload, slot)
                if outside_domain(spec, self.env_obs[name].p):
                    v = self.res.violations
                    v[INPUT_DOMAIN] = v.get(INPUT_DOMAIN, 0) + 1
        except (RunError, TypeError, ValueError) as exc:
            self._finish("error", str(exc))

    def provide_env_step(self, obs: Any, done: bool, info: Mapping[str, Any] | None = None) -> None:
        self.res.env_steps += 1
        self.since_step = 0
        self.recent.clear()
        info = info or {}
        r = info.get("reward")
        if r is not None:
            self.res.reward += float(r)
        if done:
            self._finish(str(info.get("outcome", "done")), str(info.get("message", "")))
            return
        self.provide_inputs(obs)

    def provide_dnn(self, d: int, y: np.ndarray) -> None:
        """The model's output row for DNN ``d``: becomes its concrete requested events."""
        dp = self.plan.dnns[d]
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.size != dp.n_out:
            self._finish("error", f"dnn `{dp.name}` returned {y.size} values, expected {dp.n_out} "
                         f"({dp.out_layout})")
            return
        if np.isnan(y).any():
            self._finish("nan", f"dnn `{dp.name}` returned NaN")
            return
        if bad_outputs(dp, self._bounds[d], y[None, :])[0]:
            self._finish("model-error", model_error_message(dp, self._bounds[d], y))
            return
        self.dnn_raw[d] = y
        self.dnn_events[d] = self._dnn_events(dp, y.tolist())

    def _dnn_events(self, dp: DnnPlan, y: list[float]) -> list[Event]:
        out: list[Event] = []
        ap = self.plan.autos[dp.automaton]
        st = ap.states[dp.layout.choosing]
        for site in st.sites:
            if not isinstance(site, DnnSite):
                continue
            spec = site.spec
            for slot, fixed, k in site.entries:
                p = dict(fixed)
                if k >= 0 and dp.classifier is not None:
                    p[dp.score] = y[k]
                elif k < 0:
                    j = 0
                    for f in spec.fields:
                        if f.kind == "real":
                            p[f.name] = y[j]
                            j += 1
                        elif f.kind == "vec":
                            p[f.name] = tuple(y[j:j + f.size])
                            j += f.size
                out.append(make_event(spec, p, slot))
        out.sort(key=_slot_of)               # slot order: the order of the outputs' scores (:mod:`.sync`)
        return out

    def _env_slot(self, name: str) -> int:
        if self.plan.env is None:
            return -1
        for sp in self.plan.autos[self.plan.env].states:
            for site in sp.sites:
                if isinstance(site, EnvSite) and site.spec.name == name:
                    return site.slot
        return -1

    # ------------------------------------------------------------------ running
    def run(self, env: Any = None) -> EpisodeResult:
        """Run to the end: models are called inline, ``env`` (already reset, see :mod:`.env`) is stepped."""
        while not self.done:
            status = self.advance()
            if status is Advance.DNN:
                for d, ev in self.pending_dnn:
                    x = self.dnn_input(d, ev)
                    model = self.models[d] if d < len(self.models) else None
                    if model is None:
                        self._finish("error", f"dnn `{self.plan.dnns[d].name}` has no model")
                        break
                    try:
                        y = np.asarray(model(x[None, :]))[0]
                    except Exception as exc:  # the model's own code raised (TorchScript, a callable)
                        self._finish("model-error", model_raised_message(self.plan.dnns[d], exc))
                        break
                    self.provide_dnn(d, y)
                self.pending_dnn = []
            elif status is Advance.ENV:
                out = self.pending_output
                self.pending_output = None
                self.env_wants_step = False
                if env is None:
                    self._finish("error", "the program has input events but no environment")
                    break
                obs, done, info = env.step(out)
                self.provide_env_step(obs, done, info)
        return self.res

    def dnn_input(self, d: int, ev: Event) -> np.ndarray:
        dp = self.plan.dnns[d]
        vals: list[float] = []
        flatten(dp.input, ev.p, vals, dp.input_fields)
        return np.asarray(vals, dtype=np.float64)

    def advance(self) -> Advance:
        """Trigger events until the outside world is needed (a DNN's forward pass, an environment step)
        or the episode ends."""
        if self.done:
            return Advance.DONE
        if self.plan.static and self.res.trace is None:
            self._run_static()
            return Advance.DONE
        while not self.done:
            if self.pending_dnn:
                return Advance.DNN
            if self.env_wants_step:
                return Advance.ENV
            try:
                self._step()
            except ExprError as exc:
                self._finish("expression-error", str(exc))
            except (RunError, TypeError, KeyError, ValueError, IndexError) as exc:
                self._finish("error", f"{type(exc).__name__}: {exc}" if not isinstance(exc, RunError) else str(exc))
        return Advance.DONE

    def _finish(self, outcome: str, message: str = "") -> None:
        if not self.done:
            self.done = True
            self.res.outcome = outcome
            self.res.message = message
            hot = [ap for ap in self.plan.autos if ap.states[self.cur[ap.index]].ir.hot]
            self.res.hot = [ap.name for ap in hot]
            if outcome == "terminal" and hot:
                note_hot_termination(self.res, [ap.source for ap in hot])

    # ------------------------------------------------------------------ one sync
    def _site_events(self, site: Any, ai: int) -> Sequence[Event]:
        if isinstance(site, StaticSite):
            return site.entries
        if isinstance(site, EnvSite):
            ev = self.env_obs.get(site.spec.name)
            return (ev,) if ev is not None else ()
        if isinstance(site, DnnSite):
            return self.dnn_events.get(site.dnn, ())
        if isinstance(site, ReplaySite):
            last = self.last_input.get(site.spec.name)
            if last is None:
                return ()
            return (Event(last.name, last.p, last.key, site.slot),)
        assert isinstance(site, ComputedSite)
        loc, caps = self.loc[ai], self.caps[ai]
        out = []
        vals = {k: f.convert(fn(None, loc, caps, None)) for k, fn, f in site.computed}
        for k, _, f in site.computed:
            if f.kind in ("real", "vec"):
                bad = first_nonfinite(vals[k])
                if bad is not None:
                    raise ExprError(nonfinite_message(self.plan.autos[ai].name, site, k, bad))
        for slot, fixed in site.combos:
            p = dict(fixed)
            p.update(vals)
            out.append(make_event(site.spec, p, slot))
        return out

    def _collect(self) -> tuple[dict[Any, _Cand], list[_Cand], list[tuple[Any, int]]]:
        plan = self.plan
        cands: dict[Any, _Cand] = {}
        blockers: list[tuple[Any, int]] = []
        cur = self.cur
        for ap in plan.autos:
            ai = ap.index
            st = ap.states[cur[ai]]
            for site in st.sites:
                for ev in self._site_events(site, ai):
                    c = cands.get(ev.key)
                    if c is None:
                        cands[ev.key] = _Cand(ev, site.prio, [ai])
                    else:
                        if ev.slot < c.ev.slot:
                            c.ev = ev
                        if site.prio > c.prio:
                            c.prio = site.prio
                        c.by.append(ai)
            for b in st.blocks:
                blockers.append((b, ai))
        enabled: list[_Cand] = []
        loc, caps = self.loc, self.caps
        for c in cands.values():
            ev = c.ev
            for b, ai in blockers:
                if b.smatch(ev, loc[ai], caps[ai], None):
                    break
            else:
                enabled.append(c)
        enabled.sort(key=lambda c: c.ev.slot)
        return cands, enabled, blockers

    def _env_waits_output(self) -> bool:
        """Whether the environment automaton is away from its sense state, waiting for an output."""
        role = self.plan.env_role
        return role is not None and self.plan.has_outputs and self.cur[role.automaton] != role.sense

    def _stop(self, state: Outcome, cands: Mapping[Any, _Cand], blockers: list[tuple[Any, int]]) -> None:
        """End the episode in a state with nothing to select (:func:`.outcome.state_outcome`)."""
        if state is Outcome.DEADLOCK:
            self._finish(state.label, self._deadlock_message(cands, blockers))
        else:
            self._finish(state.label, STALL_MESSAGE if state is Outcome.STALL else "")

    def _deadlock_message(self, cands: Mapping[Any, _Cand], blockers: list[tuple[Any, int]]) -> str:
        parts = []
        names = self.plan.autos
        for c in sorted(cands.values(), key=lambda c: c.ev.slot):
            by = sorted({names[i].name for i in c.by})
            bl = sorted({names[ai].name for b, ai in blockers
                         if b.smatch(c.ev, self.loc[ai], self.caps[ai], None)})
            parts.append(f"{show_event(c.ev.name, c.ev.p)} requested by {', '.join(by)}, blocked by {', '.join(bl)}")
        return "; ".join(parts)

    def _select(self, enabled: list[_Cand]) -> tuple[_Cand, int, Event | None]:
        """The chosen candidate, the deciding DNN (-1) and the DNN's own choice ignoring blocks:
        :func:`.sync.tier_row` and :func:`.sync.pick_row` on this one row (its enabled candidates
        in slot order)."""
        facts = self._facts or self._sync_facts()
        n = len(enabled)
        if facts.has_inputs or n > len(self._keep):
            is_input = facts.is_input
            inp = [is_input[c.ev.name] for c in enabled]
            keep = [0] * n
        else:                                # (a candidate per slot at most: scratch of S + 1 will do)
            inp = facts.no_inputs
            keep = self._keep
        prio = [c.prio for c in enabled] if facts.use_prio else inp
        slot_dnn = facts.slot_dnn
        dnn = [slot_dnn[c.ev.slot] if c.ev.slot >= 0 else -1 for c in enabled] if facts.dnn_kind else inp
        m, d, kind, draw = tier_row(n, inp, prio, facts.use_prio, dnn, facts.dnn_kind, self.forced, keep)
        u = self.stream.next() if draw else 0.0
        if d < 0:
            return enabled[pick_row(u, kind, d, self.forced, m, keep, inp, 0, (), (), [])[0]], -1, None
        outs = self.dnn_events.get(d, [])
        K = len(outs)
        score = self.plan.dnns[d].layout.score
        sc = [e.p[score] for e in outs] if score is not None else [0.0] * K
        slot_out = facts.slot_out
        opos = [slot_out[c.ev.slot] if c.ev.slot >= 0 else -1 for c in enabled]
        c, kr = pick_row(u, kind, d, self.forced, m, keep, opos, K, sc, facts.dnn_col[d], [0.0] * m)
        return enabled[c], d, outs[kr] if kr >= 0 else None

    def _sync_facts(self) -> _SyncFacts:
        """What :func:`.sync.tier_row` reads of the program, per candidate (built once a run)."""
        facts = self._cache.get("sync")
        if facts is None:
            facts = self._cache["sync"] = _SyncFacts.of(self.plan)
        self._facts = facts
        self._keep = [0] * len(facts.no_inputs)
        return facts

    def _replace(self, rp: ReplacementPlan, src: Event, mi: int, enabled: list[_Cand]) -> Event:
        loc, caps = self.loc[mi], self.caps[mi]
        if rp.kind == "self":
            return src
        if rp.kind == "event":
            spec = rp.spec
            assert spec is not None
            p: dict[str, Any] = {}
            for f in spec.fields:
                if f.name in rp.fixed:
                    p[f.name] = f.convert(rp.fixed[f.name])
                else:
                    p[f.name] = f.default()
            for k, fn, f in rp.computed:
                p[k] = f.convert(fn(None, loc, caps, src))
            return make_event(spec, p, -1)   # a made event has no slot
        picks = [c.ev for c in enabled if any(pm(c.ev, loc, caps, src) for _, pm in rp.picks)]
        if not picks:
            return self._replace(rp.orelse, src, mi, enabled) if rp.orelse is not None else src
        if len(picks) == 1:
            return picks[0]
        u = self.stream.next()
        if all(self.plan.specs[e.name].field(PICK_WEIGHT) is not None for e in picks):
            return picks[sample_index(u, [float(e.p[PICK_WEIGHT]) for e in picks], len(picks), True)]
        return picks[uniform_index(u, len(picks))]

    def _step(self) -> None:
        plan = self.plan
        cands, enabled, blockers = self._collect()
        state = state_outcome(bool(cands), bool(enabled), self._env_waits_output())
        if state is not Outcome.LIVE:
            self._stop(state, cands, blockers)
            return
        chosen, dnn, raw = self._select(enabled)
        ev = chosen.ev
        proposed = ev
        changed_by: list[str] = []
        for mi in plan.modifiers:
            ap = plan.autos[mi]
            st = ap.states[self.cur[mi]]
            for mod in st.modifies:
                if any(sm(ev, self.loc[mi], self.caps[mi], None) for _, sm in mod.matches):
                    new = self._replace(mod.replacement, ev, mi, enabled)
                    if new.key != ev.key:
                        changed_by.append(ap.source)
                    ev = new
                    break
        if ev.key != proposed.key:
            for b, ai in blockers:
                if b.smatch(ev, self.loc[ai], self.caps[ai], None):
                    self._finish("blocked-modification",
                                 f"modifier {', '.join(changed_by)} produced {show_event(ev.name, ev.p)}, "
                                 f"blocked by {plan.autos[ai].name}")
                    return
        credit: list[str] = []
        if dnn >= 0 and raw is not None and _identity(plan, dnn, raw) != _identity(plan, dnn, ev):
            for b, ai in blockers:
                if b.smatch(raw, self.loc[ai], self.caps[ai], None):
                    credit.append(plan.autos[ai].source)
        credit.extend(changed_by)
        if plan.slots[proposed.slot].kind == "replay" if proposed.slot >= 0 else False:
            credit.append(plan.autos[plan.slots[proposed.slot].site_auto].source)
        credit = list(dict.fromkeys(credit))
        for s in credit:
            self.res.overrides[s] = self.res.overrides.get(s, 0) + 1
        violations = self._transition(ev)
        self._record(ev, dnn, raw, proposed, credit, violations)

    def _record(self, ev: Event, dnn: int, raw: Event | None, proposed: Event, credit: list[str],
                violations: list[str]) -> None:
        res = self.res
        res.events += 1
        if res.triggered is not None:
            res.triggered.append(ev)
        if res.trace is not None:
            res.trace.append(trace_line(res.episode, res.events - 1, ev, self.plan.dnns[dnn].name if dnn >= 0 else None,
                                        raw, proposed, credit, violations))
        if self.max_events is not None and res.events >= self.max_events and not self.done:
            self._finish("max-events", f"stopped after {res.events} events")
        if self.max_per_step is not None:
            self.since_step += 1
            if self.since_step > self.max_per_step - LIVELOCK_WINDOW:
                self.recent.append(ev.name)
                if self.since_step > self.max_per_step and not self.done:
                    self._finish("livelock", livelock_message(self.recent, self.max_per_step))

    # ------------------------------------------------------------------ transitions
    def _edges_for(self, ai: int, si: int, st: StatePlan, ev: Event) -> Sequence[int]:
        """The edges of a state that may take `ev`, in order.  Where they all fix one field of the event
        and nothing else (a state that waits for each member of a large enum), they are looked up by
        that field's value instead of tried one by one: 10,000 edges made every event cost 10,000 tests."""
        key = (ai, si, ev.name)
        entry = self._edge_lists.get(key)
        if entry is None:
            entry = _edge_index(st, sorted(st.by_name.get(ev.name, []) + st.by_name.get(None, [])))
            self._edge_lists[key] = entry
        if isinstance(entry, list):
            return entry
        field_name, buckets = entry
        try:
            return buckets.get(ev.p[field_name], ())
        except TypeError:               # an unhashable value: the edges fix only hashable ones
            return ()

    def _transition(self, ev: Event) -> list[str]:
        plan = self.plan
        violations: list[str] = []
        name = ev.name
        spec = plan.specs[name]
        if spec.direction == "input":
            self.last_input[name] = ev
        for ap in plan.autos:
            ai = ap.index
            si = self.cur[ai]
            st = ap.states[si]
            if not st.edges:
                continue
            loc, caps = self.loc[ai], self.caps[ai]
            for k in self._edges_for(ai, si, st, ev):
                edge = st.edges[k]
                if not edge.smatch(ev, loc, caps, None):
                    continue
                target = -1
                for br in edge.branches:
                    if not br.steps:
                        target = br.target
                        break
                    tmp = dict(loc)
                    ok = True
                    for step in br.steps:
                        v = step.fn(ev, tmp, caps, None)
                        if step.kind == "require":
                            if bool(v) != step.expect:
                                ok = False
                                break
                        else:
                            tmp[step.name] = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v
                    if ok:
                        self.loc[ai] = loc = tmp
                        target = br.target
                        break
                if target < 0:
                    break
                if edge.bind is not None:
                    caps[edge.bind] = ev
                self.cur[ai] = target
                self._after_move(ai, si, target, ev, violations)
                break
        if plan.env is not None and not plan.has_outputs and ev.name in self.env_obs \
                and self.env_obs[ev.name].key == ev.key:
            del self.env_obs[ev.name]
            self.pending_output = None
            self.env_wants_step = True
        if self._range is not None:          # after every automaton moved, as the batched engine does
            self._finish(*self._range)
        return violations

    def _after_move(self, ai: int, old: int, new: int, ev: Event, violations: list[str]) -> None:
        plan = self.plan
        ap = plan.autos[ai]
        role = plan.env_role
        if role is not None and ai == role.automaton:
            if old == role.sense and new != role.sense:
                self.env_obs = {}
            elif old != role.sense and new == role.sense:
                self.pending_output = ev
                self.env_wants_step = True
        d = plan.dnn_by_auto.get(ai)
        if d is not None:
            if ap.states[new].dnn_choice and not ap.states[old].dnn_choice:
                self.dnn_events.pop(d, None)
                self.pending_dnn.append((d, ev))
            elif not ap.states[new].dnn_choice:
                self.dnn_events.pop(d, None)
        if new != old or ap.states[new].error:
            self._entered(ai, new, violations)

    def _entered(self, ai: int, si: int, violations: list[str] | None) -> None:
        ap = self.plan.autos[ai]
        msg = ap.states[si].error
        if msg is None:
            return
        ending = ENDING_KINDS.get(ap.states[si].ir.error_kind)
        if ending is not None:
            # a local assigned outside its declared domain, an expression that failed: the episode ends
            if self._range is None:
                self._range = (ending, f"{ap.name}: {msg}")
        else:
            self.res.violations[ap.source] = self.res.violations.get(ap.source, 0) + 1
        if violations is not None:
            violations.append(f"{ap.name}: {msg}")
        elif self.res.trace is not None:
            self.res.trace.append({"episode": self.res.episode, "i": -1, "violations": [f"{ap.name}: {msg}"]})
        if ap.restart is not None and violations is not None and si != ap.restart.state and ending is None:
            self._restart(ai, ap.restart)

    def _restart(self, ai: int, restart: Restart) -> None:
        """A property is a monitor: after a violation it starts over (:class:`.plan.Restart`)."""
        ap = self.plan.autos[ai]
        self.cur[ai] = restart.state
        if restart.locals_reset:
            loc: dict[str, Any] = {}
            for name, fn in ap.initial:
                loc[name] = fn(None, loc, {}, None)
            self.loc[ai] = loc
        if restart.captures_cleared:
            self.caps[ai] = {}

    # ------------------------------------------------------------------ the incremental path
    def _run_static(self) -> None:
        """Static programs (every event known at compile time): incremental candidate bookkeeping.

        Per automaton state the requested slots, the blocked slots and a slot -> target table are
        computed once (lazily, shared across episodes through ``cache``: :class:`_StaticBook`).  A
        step then touches only the automata that react to the triggered event, and the enabled list
        is rebuilt only when a request or a block changed: :func:`.sync.tier_row` once per product
        state (cached), then per event the draw it asks for through :func:`.sync.uniform_index`
        (:func:`.sync.pick_row`'s branch for a row no DNN decides, written out: a static program has
        no inputs and no DNN).
        """
        plan = self.plan
        slots = plan.slots
        autos = plan.autos
        res = self.res
        rec = res.triggered
        priority = plan.strategy == "priority"
        max_events = self.max_events if self.max_events is not None else -1
        cur = self.cur
        book = _StaticBook(self, priority)
        tables, deltas = book.tables, book.deltas
        req_count, block_count, listen = book.req_count, book.block_count, book.listen
        for ap in autos:
            book.enter(ap.index, cur[ap.index], 1)
        n_events = res.events
        kept: list[Event] = []
        draws = False
        dirty = True
        syncs: dict[tuple[int, ...], tuple[list[Event], bool]] = self._cache.setdefault("syncs", {})
        draw = self.stream.next
        while True:
            if dirty:
                key = tuple(cur)
                got = syncs.get(key)
                if got is None:
                    got = book.candidates(slots)
                    if len(syncs) > 100_000:
                        syncs.clear()
                    syncs[key] = got
                kept, draws = got
                dirty = False
                if not kept:
                    res.events = n_events
                    state = state_outcome(any(c > 0 for c in req_count.values()), False, False)
                    cands, _, blockers = self._collect() if state is Outcome.DEADLOCK else ({}, [], [])
                    self._stop(state, cands, blockers)
                    return
            ev = kept[uniform_index(draw(), len(kept))] if draws else kept[0]   # pick_row's uniform branch
            sid = ev.slot
            for ai in tuple(listen.get(sid, ())):
                si = cur[ai]
                target = tables[(ai, si)][2][sid]
                if target == si:
                    continue
                cur[ai] = target
                if priority:
                    book.enter(ai, si, -1)
                    book.enter(ai, target, 1)
                    dirty = True
                else:
                    dl = deltas.get((ai, si, target))
                    if dl is None:
                        dl = deltas[(ai, si, target)] = book.delta(ai, si, target)
                    dreq, dblk, lrem, ladd = dl
                    if dreq or dblk:
                        dirty = True
                        for x, d in dreq:
                            req_count[x] = req_count.get(x, 0) + d
                        for x, d in dblk:
                            block_count[x] = block_count.get(x, 0) + d
                    for x in lrem:
                        listen[x].discard(ai)
                    for x in ladd:
                        lst2 = listen.get(x)
                        if lst2 is None:
                            listen[x] = {ai}
                        else:
                            lst2.add(ai)
                if autos[ai].states[target].error is not None:
                    self._static_error(book, ai, target)
            n_events += 1
            if rec is not None:
                rec.append(ev)
            if self._range is not None:
                res.events = n_events
                self._finish(*self._range)
                return
            if n_events == max_events:
                res.events = n_events
                self._finish("max-events", f"stopped after {n_events} events")
                return

    def _static_error(self, book: _StaticBook, ai: int, target: int) -> None:
        """Automaton ``ai`` of a static program entered the error state ``target``: an ending error is
        noted for the end of the event, another counts a violation (and a property starts over)."""
        ap = self.plan.autos[ai]
        st = ap.states[target]
        ending = ENDING_KINDS.get(st.ir.error_kind)
        if ending is not None:
            if self._range is None:
                self._range = (ending, f"{ap.name}: {st.error}")
            return
        res = self.res
        res.violations[ap.source] = res.violations.get(ap.source, 0) + 1
        restart = ap.restart
        if restart is not None and target != restart.state:   # a monitor starts over
            r0 = restart.state               # (a static program has no locals or captures)
            dl = book.deltas.get((ai, target, r0))
            if dl is None:
                dl = book.deltas[(ai, target, r0)] = book.delta(ai, target, r0)
            self.cur[ai] = r0
            for x in dl[2]:
                book.listen[x].discard(ai)
            for x in dl[3]:
                book.listen.setdefault(x, set()).add(ai)


_Table = tuple[tuple[tuple[int, int], ...], tuple[int, ...], dict[int, int]]
_Delta = tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...], tuple[int, ...], tuple[int, ...]]


class _StaticBook:
    """The incremental bookkeeping of a static program's run (:meth:`Executor._run_static`): per
    slot how many automata request it (and at which priorities), how many block it, and which
    automata have an edge for it; per automaton state its table (requests, blocks, slot -> target),
    and per move what it changes, both cached across the episodes of a run."""

    __slots__ = ("ex", "priority", "tables", "deltas", "req_count", "prio_of", "block_count", "listen", "by_name")

    def __init__(self, ex: Executor, priority: bool) -> None:
        self.ex = ex
        self.priority = priority
        self.tables: dict[tuple[int, int], _Table] = ex._cache.setdefault("static", {})
        self.deltas: dict[tuple[int, int, int], _Delta] = ex._cache.setdefault("deltas", {})
        self.req_count: dict[int, int] = {}
        self.prio_of: dict[int, list[int]] = {}
        self.block_count: dict[int, int] = {}
        self.listen: dict[int, set[int]] = {}
        self.by_name: dict[str, list[Any]] = {}
        for sl in ex.plan.slots:
            self.by_name.setdefault(sl.spec.name, []).append(sl)

    def table(self, ai: int, si: int) -> _Table:
        """State ``si`` of automaton ``ai``: its requests (slot, priority), its blocked slots, and the
        target of every slot it has an edge for."""
        t = self.tables.get((ai, si))
        if t is None:
            ex = self.ex
            slots = ex.plan.slots
            st = ex.plan.autos[ai].states[si]
            reqs = tuple((ev.slot, site.prio) for site in st.sites for ev in site.entries)  # type: ignore[union-attr]
            blocked = tuple(sl.id for sl in slots if sl.event is not None
                            and any(b.smatch(sl.event, {}, {}, None) for b in st.blocks))
            trans: dict[int, int] = {}
            names = set(st.by_name)
            for sl in (slots if None in names else [x for nm in names if nm is not None
                                                     for x in self.by_name.get(nm, ())]):
                ev = sl.event
                assert ev is not None
                for k in ex._edges_for(ai, si, st, ev):
                    if st.edges[k].smatch(ev, {}, {}, None):
                        trans[sl.id] = st.edges[k].branches[0].target
                        break
            t = (reqs, blocked, trans)
            self.tables[(ai, si)] = t
        return t

    def enter(self, ai: int, si: int, sign: int) -> None:
        """Automaton ``ai`` enters (``sign`` 1) or leaves (-1) state ``si``."""
        reqs, blocked, trans = self.table(ai, si)
        req_count, block_count, listen = self.req_count, self.block_count, self.listen
        for sid, pr in reqs:
            req_count[sid] = req_count.get(sid, 0) + sign
            if self.priority:
                lst = self.prio_of.setdefault(sid, [])
                if sign > 0:
                    lst.append(pr)
                else:
                    lst.remove(pr)
        for sid in blocked:
            block_count[sid] = block_count.get(sid, 0) + sign
        for sid in trans:
            if sign > 0:
                listen.setdefault(sid, set()).add(ai)
            else:
                listen[sid].discard(ai)

    def delta(self, ai: int, si: int, ti: int) -> _Delta:
        """What moving ai from si to ti changes: requests, blocks, listened-to slots."""
        a, b = self.table(ai, si), self.table(ai, ti)
        dr: dict[int, int] = {}
        for x, _ in a[0]:
            dr[x] = dr.get(x, 0) - 1
        for x, _ in b[0]:
            dr[x] = dr.get(x, 0) + 1
        db: dict[int, int] = {}
        for x in a[1]:
            db[x] = db.get(x, 0) - 1
        for x in b[1]:
            db[x] = db.get(x, 0) + 1
        return (tuple((x, d) for x, d in dr.items() if d), tuple((x, d) for x, d in db.items() if d),
                tuple(x for x in a[2] if x not in b[2]), tuple(x for x in b[2] if x not in a[2]))

    def candidates(self, slots: Sequence[Any]) -> tuple[list[Event], bool]:
        """The candidates now, in slot order, and whether the choice draws: requested, not blocked,
        then :func:`.sync.tier_row` (the highest priority only under ``strategy priority``)."""
        block_count, prio_of = self.block_count, self.prio_of
        ids = sorted(sid for sid, c in self.req_count.items() if c > 0 and not block_count.get(sid, 0))
        n = len(ids)
        prio = [max(prio_of[sid]) for sid in ids] if self.priority else ids
        keep = [0] * n
        m, _, _, draw = tier_row(n, [False] * n, prio, self.priority, ids, (), (), keep)
        return [slots[ids[keep[t]]].event for t in range(m)], draw


def _slot_of(ev: Event) -> int:
    return ev.slot


def _identity(plan: Plan, d: int, ev: Event) -> tuple[Any, ...]:
    """An output's identity for override counting: everything but a classifier's score."""
    dp = plan.dnns[d]
    if dp.classifier is None:
        return ev.key
    score = dp.score
    return (ev.name, *(v for k, v in ev.p.items() if k != score))



EDGE_INDEX_MIN = 16


def _edge_index(st: StatePlan, edges: list[int]) -> list[int] | tuple[str, dict[Any, list[int]]]:
    """``edges`` as they are, or a field name and its value -> edges table when every edge is
    ``Event(field = literal)`` with no guard (the only shape where a lookup is exactly the test)."""
    if len(edges) < EDGE_INDEX_MIN:
        return edges
    field_name: str | None = None
    buckets: dict[Any, list[int]] = {}
    for k in edges:
        m = st.edges[k].match
        if m.event is None or m.guard is not None or m.excepts or len(m.fixed) != 1:
            return edges
        (f, v), = m.fixed
        if field_name is None:
            field_name = f
        value = lit(v)
        if f != field_name or isinstance(value, float) and math.isnan(value):
            return edges
        try:
            buckets.setdefault(value, []).append(k)
        except TypeError:
            return edges
    assert field_name is not None
    return field_name, buckets
