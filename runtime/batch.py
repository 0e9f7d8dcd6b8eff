"""The batched engine: N episodes of one program in lockstep, every sync vectorized with numpy.

It implements exactly the semantics of :mod:`.executor` (the scalar engine is the reference; the
tests compare traces), but each sync costs a fixed number of numpy operations whatever N is:
requests are (slot x episode) masks, blocks and guards are evaluated on whole columns, the DNN runs
one forward pass over the whole batch, and the environment steps all waiting episodes at once.  Its
per-event cost therefore shrinks with N, which is what keeps rules cheap next to a batched simulator
and policy.  The row-by-row decisions (requests and blocks by table, the event selection, a group
`pick`, override credits, transitions and their side effects) are compiled loops in :mod:`.kernels`
and :mod:`.sync` (the selection, one kernel for every program), and guards of a few operations a
compiled stack machine (:mod:`.vm`): at 64 rows a numpy call costs about a microsecond whatever it
computes, so one call per decision instead of one per operation is what keeps a rule's cost near
its guard's.  One sync over the rows that take part is :meth:`BatchExecutor.sync_rows`, in the
steps of :mod:`.sync`; the tables it reads are compiled from the Plan in :mod:`.batchplan`.

Representation: a triggered event is a column of a *record*: ``rec["@type"]`` (event-type code) and
one array per field name (unified over event types; enums as member indices).  Slot payloads are
*views* of the same shape (scalars where a value is the same in every episode).  What a match can
decide from a slot's known fields (name, enum values, static events) is decided once, when the
program is compiled (:mod:`.batchplan`).  Programs that use something this engine does not vectorize
raise :class:`~.exprs.Unsupported` there; the runner then uses the scalar engine.

The model always sees the whole batch, padded to the batch size (every row, in a fixed order), so a
row's scores do not depend on which other episodes happen to need the DNN, nor on how many episodes
the last batch of a run holds (BLAS kernels round differently for other shapes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from . import kernels
from .batchplan import BatchProgram, VEdge, VRepl, VSite, batch_program
from .executor import (
    LIVELOCK_WINDOW,
    EpisodeResult,
    bad_outputs,
    first_nonfinite,
    livelock_message,
    model_error_message,
    model_raised_message,
    nonfinite_message,
    output_bounds,
    trace_line,
)
from .exprs import Scope, Unsupported, compile_vec
from .outcome import STALL_MESSAGE, Outcome
from .plan import PICK_WEIGHT, ComputedSite, DnnSite, Plan, Restart
from .selection import UniformBuffers
from .sync import Draws, SyncOut, SyncRows, select
from .values import INPUT_DOMAIN, Event, EventSpec, make_event, show_event


class Rec(dict[str, Any]):
    """A record (field -> array, ``"@type"``); ``masks`` caches ``@type == code`` during one sync."""

    masks: dict[int, np.ndarray] | None = None


def _kth_true(m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Per column of a (slots, rows) mask: the index of its k-th True entry."""
    cs = np.cumsum(m, axis=0)
    return np.argmax((cs > k[None, :]) & m, axis=0)


def _member(x: np.ndarray, values: Sequence[int], size: int) -> np.ndarray:
    """``np.isin`` for small non-negative ints below ``size`` + 1, by table (a tenth of its cost)."""
    table = np.zeros(size + 1, dtype=bool)
    table[list(values)] = True
    return table[x]


def _as_bool(x: Any, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=bool)
    if a.shape == (n,):
        return a
    if a.ndim == 0:                  # a constant: np.full is a tenth of np.broadcast_to's cost
        return np.full(n, bool(a))
    return np.broadcast_to(a, (n,))


class _Rows:
    """The rows of one sync and their ``state == s`` masks, each computed once per (automaton, state)."""

    __slots__ = ("part", "cur", "cache")

    def __init__(self, part: np.ndarray, cur: list[np.ndarray]) -> None:
        self.part = part
        self.cur = cur
        self.cache: dict[tuple[int, int], np.ndarray] = {}

    def at(self, a: int, s: int) -> np.ndarray:
        """The rows of the sync where automaton ``a`` is in state ``s``."""
        m = self.cache.get((a, s))
        if m is None:
            m = self.cache[(a, s)] = (self.cur[a] == s) & self.part
        return m

    def restrict(self, part: np.ndarray) -> None:
        """Fewer rows take part (some ended before any event)."""
        self.part = part
        self.cache.clear()


class BatchExecutor:
    """N episodes stepped together; drive with :meth:`run` (models and a VecEnvironment)."""

    def __init__(self, plan: Plan, episodes: Sequence[int], seed: int, gens: Sequence[np.random.Generator],
                 models: Sequence[Any], *, trace: bool = False, max_events: int | None = None,
                 pad_to: int = 0, record: bool = False, max_events_per_step: int | None = None) -> None:
        self.plan = plan
        self.bp = bp = batch_program(plan)
        n = self.n = len(episodes)
        self.models = list(models)
        self.max_events = max_events
        # the livelock bound (see executor.py): events since a row's last environment step
        self.max_per_step = max_events_per_step if plan.env is not None and max_events_per_step else None
        self.step_base = np.zeros(n, dtype=np.int64)     # a row's event count at its last environment step
        self._recent: dict[int, list[str]] = {}
        self._syncs = 0
        self._ll_next = 0                                # the first sync at which a row can be near the bound
        self._range_rows = np.zeros(n, dtype=bool)       # rows that reached a range error this transition
        self._range_msg: dict[int, tuple[str, str]] = {}   # row -> (outcome, message) of its first one
        self._bounds = [output_bounds(dp) for dp in plan.dnns]
        self.unif = UniformBuffers(gens)
        self.results = [EpisodeResult(int(e), int(seed), "running", trace=[] if trace else None,
                                      triggered=[] if record else None) for e in episodes]
        self.record = record
        self.all_rows = np.ones(n, dtype=bool)
        self.row_index = np.arange(n)
        self._no_enum = np.zeros(n, dtype=np.int64)     # the enum argument of a kernel with no enum field
        self._no_prio = np.zeros((1, 1), dtype=np.int64)  # ... and the others a program may not have
        self._no_sc = np.zeros((0, n))
        self._no_forced = np.full((len(plan.dnns), n), -1, dtype=np.int64)   # no policy outside chooses here
        self._zero_sc = [np.zeros((len(ds), n)) for ds in bp.dnn_slots]   # a regression DNN has no scores
        self._none_buf = np.zeros(n, dtype=bool)        # scratch of the fast pick: its rows left to `else`
        self._ones: dict[int, np.ndarray] = {}
        self._mod_slot_buf = np.zeros(n, dtype=np.int64)
        self.trace = trace
        A = len(plan.autos)
        self.C = np.zeros((A, n), dtype=np.int64)       # automaton states, one row per automaton
        self.cur = list(self.C)                           # views of its rows (never rebound)
        self.alive = np.ones(n, dtype=bool)
        self.waiting = np.zeros(n, dtype=bool)
        self.events = np.zeros(n, dtype=np.int64)
        self.credit_counts = np.zeros((n, len(bp.sources)), dtype=np.int64)
        self.viol_counts = np.zeros((n, len(bp.sources)), dtype=np.int64)
        self.domain_counts = np.zeros(n, dtype=np.int64)   # inputs outside their declared domains
        self.rec = self._new_view()
        self.loc: list[dict[str, np.ndarray]] = [{} for _ in range(A)]
        self.caps: list[dict[str, Rec]] = [{v: self._new_view() for v in ap.captures} for ap in plan.autos]
        inputs = plan.inputs
        self.env_obs = {name: self._new_view(plan.specs[name].code) for name in inputs}
        self.flags = np.zeros((max(bp.n_flags, 1), n), dtype=bool)      # rows: see BatchProgram._site_tables
        self.env_has = {name: self.flags[k] for k, name in enumerate(inputs)}
        self.last_in = {name: self._new_view(plan.specs[name].code) for name in inputs}
        self.last_has = {name: self.flags[len(inputs) + k] for k, name in enumerate(inputs)}
        self.scores = [np.zeros((n, max(dp.n_out, 1))) for dp in plan.dnns]
        self.dnn_has = [self.flags[2 * len(inputs) + d] for d in range(len(plan.dnns))]
        self.need_dnn = [np.zeros(n, dtype=bool) for _ in plan.dnns]
        self.model_rows = max(n, pad_to)   # the model always sees this many rows (see the module docstring)
        self.dnn_x = [np.zeros((self.model_rows, dp.n_in)) for dp in plan.dnns]
        self.out_rec = self._new_view()
        self.env_steps = np.zeros(n, dtype=np.int64)
        self.reward = np.zeros(n)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self._init_locals()
        first_range: tuple[str, str] | None = None
        for ap in plan.autos:
            if ap.states[0].error:
                if 0 in bp.range_states[ap.index]:
                    first_range = first_range or (bp.range_states[ap.index][0], f"{ap.name}: {ap.states[0].error}")
                else:
                    self.viol_counts[:, bp.auto_src[ap.index]] += 1
                if trace:
                    for r in self.results:
                        assert r.trace is not None
                        r.trace.append({"episode": r.episode, "i": -1,
                                        "violations": [f"{ap.name}: {ap.states[0].error}"]})
        if first_range is not None:
            self._finish(self.all_rows, *first_range)

    def _new_view(self, code: int = 0) -> Rec:
        n = self.n
        v = Rec({"@type": np.full(n, code, dtype=np.int64)})
        for name, (kind, size) in self.bp.fields.items():
            if kind == "vec":
                v[name] = np.zeros((n, size))
            elif kind == "enum":
                v[name] = np.zeros(n, dtype=np.int64)
            elif kind == "bool":
                v[name] = np.zeros(n, dtype=bool)
            else:
                v[name] = np.zeros(n)
        return v

    def _init_locals(self) -> None:
        codes = self.bp.codes
        for ap in self.plan.autos:
            scope = Scope(ap.captures, frozenset(ap.locals))
            loc = self.loc[ap.index]
            for name in ap.locals:
                loc[name] = np.zeros(self.n)
            for name, x in ap.ir.initial_locals:
                val = compile_vec(x, scope, codes)(None, loc, self.caps[ap.index], None)
                loc[name] = np.broadcast_to(np.asarray(val, dtype=np.float64), (self.n,)).copy()

    # ------------------------------------------------------------------ outcomes
    def _finish(self, rows: np.ndarray, outcome: str, messages: Sequence[str] | str = "") -> None:
        idx = np.flatnonzero(rows & self.alive)
        hot = self.bp.HOT[self.bp.auto_col, self.C[:, idx]] if idx.size else None      # (automata, rows)
        for j, i in enumerate(idx):
            r = self.results[i]
            r.outcome = outcome
            r.message = messages if isinstance(messages, str) else messages[j]
            assert hot is not None
            if hot[:, j].any():
                autos = [self.plan.autos[a] for a in np.flatnonzero(hot[:, j]).tolist()]
                r.hot = [ap.name for ap in autos]
                if outcome == "terminal":
                    for ap in autos:
                        self.viol_counts[i, self.bp.auto_src[ap.index]] += 1
                    if not r.message:
                        r.message = f"terminated while hot: {', '.join(r.hot)}"
        self.alive[idx] = False

    def _final(self, i: int) -> EpisodeResult:
        srcs = self.bp.sources
        r = self.results[i]
        r.events = int(self.events[i])
        r.env_steps = int(self.env_steps[i])
        r.reward = float(self.reward[i])
        r.overrides = {srcs[k]: int(c) for k, c in enumerate(self.credit_counts[i]) if c}
        r.violations = {srcs[k]: int(c) for k, c in enumerate(self.viol_counts[i]) if c}
        if self.domain_counts[i]:
            r.violations[INPUT_DOMAIN] = int(self.domain_counts[i])
        return r

    def finalize(self) -> list[EpisodeResult]:
        return [self._final(i) for i in range(self.n)]

    # ------------------------------------------------------------------ the outside world
    def provide_inputs(self, rows: np.ndarray, obs: dict[str, dict[str, np.ndarray]]) -> None:
        """Observations for the rows listed (``rows`` are indices; arrays have one entry per listed row)."""
        for name, fields in obs.items():
            if name not in self.env_obs:
                continue
            spec = self.plan.specs[name]
            view = self.env_obs[name]
            mask = np.zeros(self.n, dtype=bool)
            mask[rows] = True
            for f in spec.fields:
                if f.name not in fields:
                    self._finish(mask, "error", f"the environment's `{name}` has no field `{f.name}`")
                    return
                arr = np.asarray(fields[f.name])
                if f.kind == "vec" and (arr.ndim != 2 or arr.shape[1] != f.size):
                    self._finish(mask, "error", f"the environment's `{name}.{f.name}` has shape {arr.shape[1:]}, "
                                 f"the program declares {f.size} values")
                    return
                if f.kind == "enum" and arr.dtype.kind not in "iu":
                    arr = np.array([f.member_index(x) for x in arr], dtype=np.int64)
                view[f.name][rows] = arr
                if f.kind in ("real", "vec") and (f.lo is not None or f.hi is not None) and len(rows) \
                        and ((f.lo is not None and arr.min() < f.lo) or (f.hi is not None and arr.max() > f.hi)):
                    a2 = arr.reshape(len(rows), -1) if arr.ndim else np.full((len(rows), 1), float(arr))
                    out = np.zeros(a2.shape, dtype=bool)
                    if f.lo is not None:
                        out |= a2 < f.lo
                    if f.hi is not None:
                        out |= a2 > f.hi
                    self.domain_counts[rows] += out.any(axis=1)
            self.env_has[name][rows] = True

    def _run_dnns(self) -> None:
        for d, dp in enumerate(self.plan.dnns):
            rows = self.need_dnn[d] & self.alive
            self.need_dnn[d][:] = False
            if not rows.any():
                continue
            model = self.models[d] if d < len(self.models) else None
            if model is None:
                self._finish(rows, "error", f"dnn `{dp.name}` has no model")
                continue
            try:
                y = np.asarray(model(self.dnn_x[d]), dtype=np.float64)   # the whole batch: see the docstring
            except Exception as exc:  # the model's own code raised: every row that asked ends alike
                self._finish(rows, "model-error", model_raised_message(dp, exc))
                continue
            if y.ndim != 2 or y.shape[0] != self.model_rows or y.shape[1] != dp.n_out:
                self._finish(rows, "error", f"dnn `{dp.name}` returned shape {tuple(y.shape)}, expected "
                             f"({self.model_rows}, {dp.n_out}) ({dp.out_layout})")
                continue
            y = y[: self.n]
            if np.isnan(y).any():
                bad = rows & np.isnan(y).any(axis=1)
                if bad.any():
                    self._finish(bad, "nan", f"dnn `{dp.name}` returned NaN")
                    rows = rows & ~bad
            out = bad_outputs(dp, self._bounds[d], y, rows)    # outside the declared domain (§12)
            if out.any():
                self._finish(out, "model-error", [model_error_message(dp, self._bounds[d], y[i])
                                                  for i in np.flatnonzero(out)])
            if rows.all():
                self.scores[d][:] = y
            else:
                self.scores[d][rows] = y[rows]
            self.dnn_has[d] |= rows & self.alive

    def run(self, env: Any, obs: dict[str, dict[str, np.ndarray]] | None = None,
            on_done: Callable[[list[EpisodeResult]], None] | None = None) -> list[EpisodeResult]:
        """Run every episode to its end on a VecEnvironment already reset (``obs``: its observation).

        ``on_done(results)`` is called with the results of the episodes that just ended.
        """
        if obs is not None:
            self.provide_inputs(np.arange(self.n), obs)
        reported = np.zeros(self.n, dtype=bool)
        while True:
            ended = ~self.alive & ~reported
            if ended.any() and on_done is not None:
                on_done([self._final(int(i)) for i in np.flatnonzero(ended)])
            reported |= ended
            if not self.alive.any():
                break
            part = self.alive & ~self.waiting
            if part.any():
                # IEEE arithmetic on the rows: an overflow is an inf (caught where a payload is declared),
                # never a warning; partial operations are decided by the program's own branches
                with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                    self.sync_rows(part)
                self._run_dnns()
                continue
            if env is None:
                self._finish(self.waiting, "error", "the program has input events but no environment")
                continue
            self._env_step(env, np.flatnonzero(self.waiting & self.alive))
        return self.finalize()

    def _env_step(self, env: Any, rows: np.ndarray) -> None:
        from .env import OutputBatch

        plan, bp = self.plan, self.bp
        names: list[str | None]
        if len(bp.output_names) == 1:
            names = [bp.output_names[0]] * len(rows)
        elif plan.has_outputs:
            names = [bp.spec_by_code[int(t)].name for t in self.out_rec["@type"][rows]]
        else:
            names = [None] * len(rows)
        every = len(rows) == self.n
        fields = {k: (self.out_rec[k] if every else self.out_rec[k][rows]) for k in bp.output_fields}
        obs, done, info = env.step(rows, OutputBatch(names, fields, bp.enum_members))
        done = np.asarray(done, dtype=bool)
        if every:
            self.env_steps += 1
            self.waiting[:] = False
        else:
            self.env_steps[rows] += 1
            self.waiting[rows] = False
        if self.max_per_step is not None:
            self.step_base[rows] = self.events[rows]
            if self._recent:
                for i in rows.tolist():
                    self._recent.pop(i, None)
        info = info if isinstance(info, dict) else {}
        rw = info.get("reward")
        if rw is not None:
            self.reward[rows] += np.asarray(rw, dtype=np.float64)
        if done.any():
            outs, msgs = info.get("outcome"), info.get("message")
            for j in np.flatnonzero(done):
                m = np.zeros(self.n, dtype=bool)
                m[rows[j]] = True
                self._finish(m, str(outs[j]) if outs is not None else "done",
                             str(msgs[j]) if msgs is not None and msgs[j] is not None else "")
        keep = ~done
        if keep.all() and obs:
            self.provide_inputs(rows, obs)
        elif keep.any() and obs:
            sub = {name: {k: np.asarray(v)[keep] for k, v in fs.items()} for name, fs in obs.items()}
            self.provide_inputs(rows[keep], sub)

    # ------------------------------------------------------------------ one sync for the rows `part`
    def sync_rows(self, part: np.ndarray) -> None:
        """One synchronization of the rows of ``part`` (the others wait for the environment or have
        ended), in the order of :mod:`.sync`: requests and blocks, the selection, the modifiers, the
        override credits, then every automaton's move and the counts the event adds to."""
        self._sc: dict[int, np.ndarray] = {}
        self._mod_slot: np.ndarray | None = None
        self._nonfinite = np.zeros(self.n, dtype=bool)     # rows a computed payload ended (expression-error)
        rows = _Rows(part, self.cur)
        views = list(self.bp.static_views)
        req, prio = self._requests(rows, views)
        if self._nonfinite.any():           # those rows ended here, before any event (as in the scalar engine)
            rows.restrict(part & ~self._nonfinite)
        blocked = self._blocks(rows, req, views)
        picked = self._select(rows.part, req, blocked, prio, views)
        if picked is None:
            return
        E, live, chosen, raw, deciding = picked
        present_slots = self._write_selected(live, chosen, views)
        order, diff = self._modify(rows, live, E, views, present_slots)
        live = self._blocked_modifications(rows, live, diff, order)
        if diff is None or self._mod_slot is None:
            slot_of, eventless = chosen, False
        else:
            slot_of = np.where(diff, self._mod_slot, chosen)
            eventless = self.bp.mod_eventless and bool((slot_of[live] == self.bp.S).any())
        credit_order = self._credit_overrides(rows, live, chosen, raw, deciding, diff, slot_of, order,
                                              present_slots, views)
        self._trigger(live, chosen, raw, deciding, views, slot_of, eventless, credit_order)

    def _requests(self, rows: _Rows, views: list[dict[str, Any] | None]) -> tuple[np.ndarray, np.ndarray | None]:
        """Every request site's slots on the rows whose automaton is in its state (and the highest
        priority of each), and the payload views of the slots they request."""
        bp, n, S = self.bp, self.n, self.bp.S
        req = np.empty((S, n), dtype=bool)
        prio = np.empty((S, n), dtype=np.int64) if self.plan.strategy == "priority" else None
        site_any = np.empty(len(bp.sites), dtype=bool)
        kernels.requests(self.C, rows.part, bp.site_auto, bp.site_state, bp.site_flag, bp.site_prio, bp.site_ptr,
                         bp.site_slots, self.flags, prio is not None, req, self._no_prio if prio is None else prio,
                         site_any)
        for vs, hit in zip(bp.sites, site_any.tolist(), strict=True):
            if vs.kind == "env":
                views[int(vs.slots[0])] = self.env_obs[vs.site.spec.name]
            elif vs.kind == "replay":
                views[int(vs.slots[0])] = self.last_in[vs.site.spec.name]
            elif vs.kind == "dnn":
                if hit:                    # no row requests these slots: their views are never read
                    self._dnn_views(vs.site, views)
            elif vs.kind == "computed":
                self._computed_views(vs, views, rows.at(vs.auto, vs.state))
        return req, prio

    def _blocks(self, rows: _Rows, req: np.ndarray, views: list[dict[str, Any] | None]) -> np.ndarray:
        """``blocked[slot, row]``: every always-block by table at once, guarded ones one by one."""
        bp, n, S = self.bp, self.n, self.bp.S
        if bp.BT is not None:
            blocked = np.empty((S, n), dtype=bool)
            kernels.table_blocks(bp.BT, self.C, bp.block_autos, blocked)
            loop_blocks = bp.guarded_blocks
        else:
            blocked = np.zeros((S, n), dtype=bool)
            loop_blocks = bp.live_blocks
        for b in loop_blocks:
            act = rows.at(b.auto, b.state)
            if not act.any():
                continue
            if bp.BT is None:
                if b.always.size == 1:
                    blocked[int(b.always[0])] |= act
                elif b.always.size:
                    blocked[b.always] |= act
            for j, vm in b.guarded:
                v = views[j]
                if v is not None and req[j].any():
                    blocked[j] |= act & _as_bool(vm(v, self.loc[b.auto], self.caps[b.auto], None), n)
        return blocked

    def _select(self, part: np.ndarray, req: np.ndarray, blocked: np.ndarray, prio: np.ndarray | None,
                views: list[dict[str, Any] | None]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """The selection of :func:`.sync.select`, then the outcomes of the rows that cannot go on:
        (enabled, live, chosen, raw, deciding), None if no row is live."""
        bp, n, S = self.bp, self.n, self.bp.S
        E = np.empty((S, n), dtype=bool)
        if bp.dup_pairs:                     # slots that carry the same event are one candidate
            np.logical_and(req, ~blocked, out=E)
            self._dedup(E, req, views, prio)
            blocked = ~E                     # what the selection then finds enabled: E (E <= req)
        out = SyncOut(E, np.empty(n, dtype=bool), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                      np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.zeros(4, dtype=np.int64))
        rows = SyncRows(part, req, blocked, self._no_prio if prio is None else prio, self._sync_scores(), self.C,
                        self._no_forced)
        draws = Draws(self.unif.buf, self.unif.pos)
        while not select(bp.sync, rows, out, draws):
            self.unif.refill(part)
        counts = out.counts
        if counts[Outcome.STALL]:
            self._finish(out.outcome == Outcome.STALL, Outcome.STALL.label, STALL_MESSAGE)
        if counts[Outcome.TERMINAL]:
            self._finish(out.outcome == Outcome.TERMINAL, Outcome.TERMINAL.label)
        if counts[Outcome.DEADLOCK]:
            dead = out.outcome == Outcome.DEADLOCK
            self._finish(dead, Outcome.DEADLOCK.label,
                         [self._deadlock_message(int(i), req, views) for i in np.flatnonzero(dead)])
        if not counts[Outcome.LIVE]:
            return None
        return E, out.live, out.chosen, out.raw, out.deciding

    def _sync_scores(self) -> np.ndarray:
        """The classifier scores the selection reads, in :attr:`.sync.SyncProgram.dnn_slots` order
        (each DNN's also kept in ``_sc`` for the modifiers of this sync)."""
        bp = self.bp
        blocks = []
        for d, dp in enumerate(self.plan.dnns):
            if dp.classifier is not None:
                blocks.append(self._sc.setdefault(d, self.scores[d][:, bp.dnn_out[d]].T))
            else:
                blocks.append(self._zero_sc[d])
        if len(blocks) == 1:
            return blocks[0]
        return np.concatenate(blocks) if blocks else self._no_sc

    def _write_selected(self, live: np.ndarray, chosen: np.ndarray, views: list[dict[str, Any] | None]
                        ) -> np.ndarray:
        """The selected events into the triggered record; returns the slots some row selected.

        Written on every row: a row that is not live now is never read from it (it is written again
        before it is), and whole-array writes cost a mask less than partial ones."""
        rec = self.rec
        present_slots = np.flatnonzero(np.bincount(chosen[live], minlength=self.bp.S))
        if present_slots.size == 1:
            j0 = int(present_slots[0])
            self._write(rec, self.all_rows, views[j0], self.plan.slots[j0].spec)
        else:
            self._write_many(rec, self.all_rows, chosen, present_slots, views)
        rec.masks = None
        return present_slots

    def _modify(self, rows: _Rows, live: np.ndarray, E: np.ndarray, views: list[dict[str, Any] | None],
                present_slots: np.ndarray) -> tuple[list[tuple[str, np.ndarray]], np.ndarray | None]:
        """Every modifier in declaration order maps the triggered record: (who changed which rows, in
        order; the rows whose event changed, None when no clause applied)."""
        plan, bp, n = self.plan, self.bp, self.n
        rec = self.rec
        order: list[tuple[str, np.ndarray]] = []
        present_types = set(bp.slot_type[present_slots].tolist())
        snap: dict[str, np.ndarray] | None = None
        applied = 0
        last_changed: np.ndarray | None = None
        single = bp.n_clauses == 1          # then the one clause's own `changed` is the whole diff
        if bp.mod_states and len(present_types) == 1:
            rec.masks = {next(iter(present_types)): live}     # the type test of every match, for free
        for mi, states in bp.mod_states:
            one_state = len(plan.autos[mi].states) == 1
            for si, rules in states:
                rows_s = live if one_state else live & rows.at(mi, si)
                if not one_state and not rows_s.any():
                    continue
                done_r: np.ndarray | None = None
                for vms, repl, types in rules:
                    if types is not None and types.isdisjoint(present_types):
                        continue                          # no row triggered an event this rule matches
                    hit = _as_bool(vms[0](rec, self.loc[mi], self.caps[mi], None), n)
                    if not (one_state and rec.masks is not None and types == present_types and len(types) == 1):
                        hit = hit & rows_s               # (else the match's type mask was `live` already)
                    for vm in vms[1:]:
                        hit |= _as_bool(vm(rec, self.loc[mi], self.caps[mi], None), n) & rows_s
                    if done_r is not None:
                        hit &= ~done_r
                    if not hit.any():
                        continue
                    rec.masks = None
                    if single and repl.fast is not None and (changed := self._pick_fast(repl, hit, E, mi)) is not None:
                        applied += 1
                        last_changed = changed
                        snap = {}
                        if changed.any():
                            order.append((plan.autos[mi].source, changed))
                        continue
                    done_r = hit.copy() if done_r is None else done_r | hit
                    if snap is None:
                        snap = {k: rec[k].copy() for k in bp.mod_fields}
                        before = snap
                    else:
                        before = {k: rec[k].copy() for k in ("@type", *repl.fields)}
                    self._apply(repl, hit, mi, E, views)
                    rec.masks = None
                    changed = hit & self._differs(rec, before)
                    applied += 1
                    last_changed = changed
                    if changed.any():
                        order.append((plan.autos[mi].source, changed))
                        present_types |= repl.types        # what later clauses may now see
        rec.masks = None
        if snap is None:
            return order, None
        if applied == 1 and last_changed is not None:
            return order, last_changed & live
        return order, self._differs(rec, snap) & live

    def _blocked_modifications(self, rows: _Rows, live: np.ndarray, diff: np.ndarray | None,
                               order: list[tuple[str, np.ndarray]]) -> np.ndarray:
        """Rows whose modified event is blocked end as ``blocked-modification``; returns the rows still
        live.  Only an event no slot made is checked: a `pick` takes enabled slots only."""
        plan, bp, n, rec = self.plan, self.bp, self.n, self.rec
        if not bp.mod_eventless:
            return live
        check = diff if diff is None or self._mod_slot is None else diff & (self._mod_slot == bp.S)
        if check is None or not check.any():
            return live
        bad = np.zeros(n, dtype=bool)
        who = np.full(n, -1, dtype=np.int64)
        for b in bp.blocks:
            act = rows.at(b.auto, b.state)
            m = check & act & _as_bool(b.vmatch(rec, self.loc[b.auto], self.caps[b.auto], None), n)
            who = np.where(m & (who < 0), b.auto, who)
            bad |= m
        if not bad.any():
            return live
        msgs = []
        for i in np.flatnonzero(bad):
            by = [s for s, msk in order if msk[i]]
            ev = self._row_event(rec, int(i))
            msgs.append(f"modifier {', '.join(by)} produced {show_event(ev.name, ev.p)}, blocked by "
                        f"{plan.autos[int(who[i])].name}")
        self._finish(bad, "blocked-modification", msgs)
        return live & ~bad

    def _credit_overrides(self, rows: _Rows, live: np.ndarray, chosen: np.ndarray, raw: np.ndarray,
                          deciding: np.ndarray, diff: np.ndarray | None, slot_of: np.ndarray,
                          order: list[tuple[str, np.ndarray]], present_slots: np.ndarray,
                          views: list[dict[str, Any] | None]) -> list[tuple[str, np.ndarray]]:
        """Overrides, counted per source: the blocks of a DNN's own choice, the modifiers that changed
        the event, the replays.  Returns them in order (the trace names them), except the block
        credits counted straight from the table when there is no trace."""
        plan, bp, n = self.plan, self.bp, self.n
        credit_order: list[tuple[str, np.ndarray]] = []
        credit: np.ndarray | None = None
        if plan.dnns:
            dec = live & (deciding >= 0)
            if bp.fast_override:             # every final event is a slot's: identity by table
                over = dec & ~bp.same_id(np.maximum(raw, 0), slot_of)
                if over.any():
                    if not bp.live_blocks:
                        pass                 # nothing blocks a slot: the DNN's choice is never blocked away
                    elif self.trace or bp.guarded_blocks or bp.BT is None:
                        credit_order = self._block_credits(over, raw, rows.at, views)
                    else:                    # no trace to name them in: straight into the counts
                        credit = np.zeros((len(bp.sources), n), dtype=bool)
                        kernels.table_block_credits_into(bp.BT, self.C, bp.block_autos, bp.block_src, raw, over,
                                                         credit)
            else:
                maybe = dec & ((chosen != raw) | (diff if diff is not None else False))
                if maybe.any():
                    over = maybe & ~self._same_identity(self.rec, raw, chosen, diff, maybe, views)
                    if over.any():
                        credit_order = self._block_credits(over, raw, rows.at, views)
        credit_order.extend((s, m & live) for s, m in order)
        for jr in present_slots.tolist():
            if bp.slot_kind[jr] == "replay":
                credit_order.append((plan.autos[plan.slots[jr].site_auto].source, live & (chosen == jr)))
        if credit_order or credit is not None:
            if credit is None:
                credit = np.zeros((len(bp.sources), n), dtype=bool)
            for s, m in credit_order:
                credit[bp.src_index[s]] |= m
            self.credit_counts += credit.T
        return credit_order

    def _trigger(self, live: np.ndarray, proposed: np.ndarray, raw: np.ndarray, deciding: np.ndarray,
                 views: list[dict[str, Any] | None], slot_of: np.ndarray, eventless: bool,
                 credit_order: list[tuple[str, np.ndarray]]) -> None:
        """The event happens on the live rows: traced and recorded, every automaton moves, and the
        bounds on events (``max-events``, the livelock bound) are checked."""
        pre = self._trace_pre(np.flatnonzero(live), proposed, raw, deciding, views) if self.trace else None
        if self.record:
            for pos, row in enumerate(np.flatnonzero(live).tolist()):
                got = self.results[row].triggered
                assert got is not None
                got.append(pre[pos][1] if pre is not None else self._row_event(self.rec, row))
        viol: list[tuple[int, np.ndarray, int]] = []
        self._transitions(live, viol, slot_of, eventless)
        self.events += live
        if pre is not None:
            self._trace_post(np.flatnonzero(live), pre, credit_order, viol)
        if self.max_events is not None:
            over_m = live & (self.events >= self.max_events) & self.alive
            if over_m.any():
                self._finish(over_m, "max-events", [f"stopped after {int(self.events[i])} events"
                                                    for i in np.flatnonzero(over_m)])
        if self.max_per_step is not None:
            self._syncs += 1
            if self._syncs >= self._ll_next:
                self._livelock(live)

    def _livelock(self, live: np.ndarray) -> None:
        """Rows past the per-step event bound end as ``livelock``; the last events name the cycle.

        A sync adds at most one event per row, so no row can come near the bound before the slack of
        the row nearest to it is used up: the check runs only then (``_ll_next``), not every sync.
        """
        bound = self.max_per_step
        assert bound is not None
        since = self.events - self.step_base
        lo = bound - LIVELOCK_WINDOW
        near = live & (since > lo)
        if near.any():
            codes = self.rec["@type"]
            names = self.bp.spec_by_code
            for i in np.flatnonzero(near).tolist():
                self._recent.setdefault(i, []).append(names[int(codes[i])].name)
            over = near & (since > bound) & self.alive
            if over.any():
                self._finish(over, "livelock", [livelock_message(self._recent[i], bound)
                                                for i in np.flatnonzero(over).tolist()])
        alive_since = since[self.alive]
        slack = lo + 1 - int(alive_since.max()) if alive_since.size else 1
        self._ll_next = self._syncs + max(slack, 1)

    # ------------------------------------------------------------------ helpers of a sync
    def _dnn_views(self, site: DnnSite, views: list[dict[str, Any] | None]) -> None:
        d = site.dnn
        dp = self.plan.dnns[d]
        spec = site.spec
        sc = self.scores[d]
        for sid, fixed, k in site.entries:
            v: dict[str, Any] = {"@type": spec.code}
            for f in spec.fields:
                x = fixed.get(f.name)
                if x is not None:
                    v[f.name] = f.member_index(x) if f.kind == "enum" else x
            if k >= 0 and dp.classifier is not None:
                v[dp.score] = sc[:, k]
            elif k < 0:
                j = 0
                for f in spec.fields:
                    if f.kind == "real":
                        v[f.name] = sc[:, j]
                        j += 1
                    elif f.kind == "vec":
                        v[f.name] = sc[:, j:j + f.size]
                        j += f.size
            views[sid] = v

    def _check_finite(self, vs: VSite, k: str, val: np.ndarray, act: np.ndarray, vec: bool) -> None:
        """Rows of ``act`` whose computed field ``k`` is not a finite number end with ``expression-error``
        here, before the sync selects anything (the scalar engine raises while collecting requests)."""
        n = self.n
        fin = np.isfinite(val)
        if vec and fin.ndim >= 1:
            fin = fin.all(axis=-1)
        bad = act & ~np.broadcast_to(fin, (n,)) & self.alive & ~self._nonfinite
        if not bad.any():
            return
        site = vs.site
        assert isinstance(site, ComputedSite)
        per_row = val.ndim == (2 if vec else 1)
        msgs = []
        for i in np.flatnonzero(bad).tolist():
            row = val[i] if per_row else val
            v = first_nonfinite(tuple(float(x) for x in np.ravel(row)))
            msgs.append(nonfinite_message(self.plan.autos[vs.auto].name, site, k, v))
        self._finish(bad, "expression-error", msgs)
        self._nonfinite |= bad

    def _computed_views(self, vs: VSite, views: list[dict[str, Any] | None], act: np.ndarray) -> None:
        site = vs.site
        assert isinstance(site, ComputedSite)
        vals: dict[str, Any] = {}
        live = bool(act.any())
        for k, fn, f in vs.computed:
            if not live:
                vals[k] = f.default() if f.kind in ("real", "vec") else 0
                continue
            x = fn(None, self.loc[vs.auto], self.caps[vs.auto], None)
            vals[k] = x if f.kind == "enum" else np.asarray(x, dtype=bool if f.kind == "bool" else np.float64)
            if f.kind in ("real", "vec"):       # not a finite number: an expression error (as the scalar engine)
                self._check_finite(vs, k, vals[k], act, f.kind == "vec")
        comp = set(vals)
        for sid, fixed in site.combos:
            v = self.bp.view_of_payload(site.spec, {f.name: (f.default() if f.name in comp else fixed[f.name])
                                                    for f in site.spec.fields})
            v.update(vals)
            views[sid] = v

    def _dedup(self, E: np.ndarray, req: np.ndarray, views: list[dict[str, Any] | None],
               prio: np.ndarray | None) -> None:
        """Two slots with the same concrete event are one candidate (the lower slot keeps it)."""
        n = self.n
        for j, k in self.bp.dup_pairs:
            both = req[j] & req[k]
            if not both.any():
                continue
            vj, vk = views[j], views[k]
            if vj is None or vk is None:
                continue
            eqm = both.copy()
            for f in self.plan.slots[j].spec.fields:
                a, b = np.asarray(vj[f.name]), np.asarray(vk[f.name])
                if f.kind == "vec":
                    eqm &= np.all(np.broadcast_to(a, (n, f.size)) == np.broadcast_to(b, (n, f.size)), axis=1)
                else:
                    eqm &= np.broadcast_to(a == b, (n,))
            if eqm.any():
                E[j] |= eqm & E[k]
                E[k] &= ~eqm
                if prio is not None:
                    prio[j] = np.where(eqm, np.maximum(prio[j], prio[k]), prio[j])

    def _write(self, rec: dict[str, Any], rows: np.ndarray, view: dict[str, Any] | None, spec: EventSpec) -> None:
        if view is None:
            return
        n = self.n
        every = bool(rows.all())                 # then plain copies, no mask on either side
        if every:
            rec["@type"].fill(spec.code)
        else:
            rec["@type"][rows] = spec.code
        for f in spec.fields:
            x = view[f.name]
            if isinstance(x, np.ndarray) and x.shape[:1] == (n,):
                if every:
                    np.copyto(rec[f.name], x)
                else:
                    rec[f.name][rows] = x[rows]
            else:
                rec[f.name][rows] = x

    def _write_many(self, rec: dict[str, Any], live: np.ndarray, chosen: np.ndarray, present: np.ndarray,
                    views: list[dict[str, Any] | None]) -> None:
        """Write the chosen slots' events: static values by table, DNN scores by one gather."""
        bp, slots = self.bp, self.plan.slots
        pl = present.tolist()
        every: Any = slice(None) if live.all() else live        # all rows: plain gathers, no masks
        rec["@type"][every] = bp.slot_type[chosen[every]]
        names = list(dict.fromkeys(f for j in pl for f in bp.type_fields[int(bp.slot_type[j])]))
        for f in names:
            with_f = [j for j in pl if f in bp.type_fields[int(bp.slot_type[j])]]
            static_js = [j for j in with_f if bp.static_has[f][j]]
            dyn = [j for j in with_f if not bp.static_has[f][j]]
            if not dyn:
                rows_f = every if len(with_f) == len(pl) else live & _member(chosen, with_f, bp.S)
                rec[f][rows_f] = bp.static_val[f][chosen[rows_f]]
                continue
            if static_js:
                rows_s = live & _member(chosen, static_js, bp.S)
                rec[f][rows_s] = bp.static_val[f][chosen[rows_s]]
            while dyn:
                j = dyn[0]
                d = slots[j].dnn
                group = [x for x in dyn if bp.score_field.get(x) == f and slots[x].dnn == d] if d >= 0 else []
                if group and len(group) == len(pl) and isinstance(every, slice):
                    rec[f][:] = self.scores[d][np.arange(self.n), bp.score_of[chosen]]
                    dyn = []
                    continue
                if group:
                    rows = live & _member(chosen, group, bp.S)
                    k = bp.score_of[chosen[rows]]
                    rec[f][rows] = self.scores[d][np.flatnonzero(rows), k]
                    dyn = [x for x in dyn if x not in group]
                    continue
                dyn = dyn[1:]
                v = views[j]
                if v is None:
                    continue
                x = v[f]
                rows = live & (chosen == j)
                if isinstance(x, np.ndarray) and x.shape[:1] == (self.n,):
                    rec[f][rows] = x[rows]
                else:
                    rec[f][rows] = x

    def _differs(self, rec: dict[str, Any], other: dict[str, np.ndarray]) -> np.ndarray:
        """Rows where ``rec`` differs from ``other`` on the fields ``other`` holds."""
        out = rec["@type"] != other["@type"]
        for k, o in other.items():
            if k == "@type":
                continue
            v = rec[k]
            out |= np.any(v != o, axis=1) if v.ndim == 2 else (v != o)
        return out

    def _apply(self, r: VRepl, rows: np.ndarray, mi: int, E: np.ndarray, views: list[dict[str, Any] | None]
               ) -> None:
        rec = self.rec
        loc, caps = self.loc[mi], self.caps[mi]
        if r.kind == "self" or not rows.any():
            return
        n, S = self.n, self.bp.S
        if r.kind == "event":
            spec = r.spec
            assert spec is not None
            vals = [(name, x(None, loc, caps, rec) if is_fn else x) for name, x, is_fn in r.values]
            self._made(rows, S)
            rec["@type"][rows] = spec.code
            for name, x in vals:
                arr = np.asarray(x)
                rec[name][rows] = arr[rows] if arr.shape[:1] == (n,) else arr
            return
        if r.group is not None and self._apply_group(r, rows, mi, E, views):
            return
        PM = np.zeros((S, n), dtype=bool)
        for j in range(S):
            col = E[j] & rows
            if views[j] is None or not col.any():
                continue
            m = np.zeros(n, dtype=bool)
            vj = views[j]
            assert vj is not None
            for vm in r.picks:
                m |= _as_bool(vm(vj, loc, caps, rec), n)
            PM[j] = col & m
        cnt = PM.sum(axis=0)
        none = rows & (cnt == 0)
        many = rows & (cnt >= 2)
        one = rows & (cnt == 1)
        k = np.argmax(PM, axis=0)
        if many.any():
            u = self.unif.draw(many)
            all_score = ~np.any(PM & ~self.bp.has_score[:, None], axis=0)
            W = np.zeros((S, n))
            for j in range(S):
                vj2 = views[j]
                if self.bp.has_score[j] and PM[j].any() and vj2 is not None:
                    W[j] = np.where(PM[j], np.asarray(vj2[PICK_WEIGHT], dtype=np.float64), 0.0)
            ks = np.zeros(n, dtype=np.int64)
            kernels.sample_columns(u, W, PM, True, np.ones(n, dtype=bool), many, ks)
            kk = np.minimum((u * cnt).astype(np.int64), np.maximum(cnt - 1, 0))
            k = np.where(many, np.where(all_score, ks, _kth_true(PM, kk)), k)
        if none.any() and r.orelse is not None:
            self._apply(r.orelse, none, mi, E, views)
        sel = one | many
        if sel.any():
            for j in np.unique(k[sel]):
                rows_j = sel & (k == j)
                self._write(rec, rows_j, views[int(j)], self.plan.slots[int(j)].spec)
                self._made(rows_j, int(j))

    def _pick_fast(self, r: VRepl, rows: np.ndarray, E: np.ndarray, mi: int) -> np.ndarray | None:
        """A group `pick` (else the event itself) by one kernel: candidates, choice, the record's
        new fields, the slot it came from, and the rows whose event changed.  ``None``: a pick
        expression that does not broadcast over the candidates (the general path then runs)."""
        assert r.group is not None and r.fast is not None
        d, ds = r.group
        bp, n, rec = self.bp, self.n, self.rec
        score, enum, vals = r.fast
        Sc = self._sc.get(d)
        if Sc is None:
            Sc = self._sc[d] = self.scores[d][:, bp.dnn_out[d]].T
        spec = self.plan.slots[int(ds[0])].spec
        view = dict(bp.group_view(spec, d, ds, score))
        view[score] = Sc
        loc, caps = self.loc[mi], self.caps[mi]
        K = len(ds)
        try:
            if r.bare is not None and r.bare[0] == spec.name:       # the candidates' type is the pick's
                if any(g is None for g in r.bare[1]):
                    P = self._all_true(K)
                else:
                    pm = [np.asarray(g(view, loc, caps, rec), dtype=bool) for g in r.bare[1] if g is not None]
                    P = pm[0] if len(pm) == 1 else np.logical_or.reduce(np.broadcast_arrays(*pm))
            else:
                pm = [np.asarray(vm(view, loc, caps, rec), dtype=bool) for vm in r.picks]
                P = pm[0] if len(pm) == 1 else np.logical_or.reduce(np.broadcast_arrays(*pm))
            if P.shape != (K, n):
                P = np.broadcast_to(P, (K, n))
        except ValueError:
            return None
        M = np.empty((K, n), dtype=bool)
        if self._mod_slot is None:
            self._mod_slot = self._mod_slot_buf
            self._mod_slot.fill(bp.S)
        changed, none = np.empty(n, dtype=bool), self._none_buf     # the kernel writes every row
        ev = rec[enum] if enum is not None else self._no_enum
        while not kernels.group_pick_write(self.unif.buf, self.unif.pos, rows, Sc, E, ds, P, M, spec.code,
                                           rec["@type"], rec[score], vals, ev, self._mod_slot, changed, none):
            self.unif.refill(rows)
        return changed

    def _all_true(self, k: int) -> np.ndarray:
        got = self._ones.get(k)
        if got is None:
            got = self._ones[k] = np.ones((k, self.n), dtype=bool)
        return got

    def _made(self, rows: np.ndarray, slot: int | np.ndarray) -> None:
        """Note which slot's event a modifier made on ``rows`` (``S``: an event of no slot), so that
        transitions read the static table for it instead of evaluating every edge."""
        if self._mod_slot is None:
            self._mod_slot = np.full(self.n, self.bp.S, dtype=np.int64)
        self._mod_slot[rows] = slot if isinstance(slot, int) else slot[rows]

    def _apply_group(self, r: VRepl, rows: np.ndarray, mi: int, E: np.ndarray,
                     views: list[dict[str, Any] | None]) -> bool:
        """`pick` among one classifier DNN's outputs: all K candidates at once, as a (K, rows) block."""
        assert r.group is not None
        d, ds = r.group
        bp = self.bp
        dp = self.plan.dnns[d]
        assert dp.classifier is not None
        spec = self.plan.slots[int(ds[0])].spec
        Sc = self._sc.get(d)
        if Sc is None:
            Sc = self._sc[d] = self.scores[d][:, bp.dnn_out[d]].T
        view = dict(bp.group_view(spec, d, ds, dp.score))
        view[dp.score] = Sc
        loc, caps = self.loc[mi], self.caps[mi]
        M = E[ds] & rows[None, :]
        try:
            picks = [np.broadcast_to(np.asarray(vm(view, loc, caps, self.rec), dtype=bool), M.shape)
                     for vm in r.picks]
            M &= picks[0] if len(picks) == 1 else np.logical_or.reduce(picks)
        except ValueError:          # an expression that does not broadcast: the slot-by-slot way
            return False
        n = self.n
        k, sel, none = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        while not kernels.group_pick(self.unif.buf, self.unif.pos, rows, Sc, M, k, sel, none):
            self.unif.refill(rows)
        if r.orelse is not None and none.any():
            self._apply(r.orelse, none, mi, E, views)
        if sel.any():
            rec = self.rec
            rec["@type"][sel] = spec.code
            chosen = ds[k]
            self._made(sel, chosen)
            for f in spec.fields:
                if f.name == dp.score:
                    rec[f.name][sel] = Sc[k, self.row_index][sel]
                else:
                    rec[f.name][sel] = bp.static_val[f.name][chosen][sel]
        return True

    def _same_identity(self, rec: dict[str, Any], raw: np.ndarray, chosen: np.ndarray, diff: np.ndarray | None,
                       rows: np.ndarray, views: list[dict[str, Any] | None]) -> np.ndarray:
        """Whether the final event is the DNN's own choice but for its score (rows not modified: by slot)."""
        bp = self.bp
        out = bp.same_id(np.maximum(raw, 0), chosen) & rows
        if diff is None or not (diff & rows).any():
            return out
        mod = rows & diff
        out &= ~mod
        if bp.id_fields is not None:         # classifiers: type and every static field but the score
            r0 = np.maximum(raw, 0)
            same = rec["@type"] == bp.slot_type[r0]
            for fname in bp.id_fields:
                same &= rec[fname] == bp.static_val[fname][r0]
            return out | (mod & same)
        for j in np.unique(raw[mod]):
            rj = mod & (raw == j)
            slot = self.plan.slots[int(j)]
            dp = self.plan.dnns[slot.dnn]
            v = views[int(j)]
            assert v is not None
            same = rec["@type"] == slot.spec.code
            for f in slot.spec.fields:
                if dp.classifier is not None and f.name == dp.score:
                    continue
                x = np.asarray(v[f.name])
                same = same & (np.all(rec[f.name] == x, axis=1) if f.kind == "vec" else rec[f.name] == x)
            out |= rj & same
        return out

    def _block_credits(self, over: np.ndarray, raw: np.ndarray, eq: Callable[[int, int], np.ndarray],
                       views: list[dict[str, Any] | None]) -> list[tuple[str, np.ndarray]]:
        """Which rules' blocks took the DNN's own choice away, per automaton in index order (the order
        the scalar engine names them in)."""
        bp, n = self.bp, self.n
        r0 = np.maximum(raw, 0)
        per: dict[int, np.ndarray] = {}
        if bp.BT is not None:
            hit = np.empty((len(bp.block_autos), n), dtype=bool)                  # (automata, rows)
            if kernels.table_block_credits(bp.BT, self.C, bp.block_autos, raw, over, hit):
                for ai in np.flatnonzero(hit.any(axis=1)).tolist():
                    per[int(bp.block_autos[ai])] = hit[ai]
        for b in bp.guarded_blocks if bp.BT is not None else bp.live_blocks:
            rows_b = over & eq(b.auto, b.state)
            if not rows_b.any():
                continue
            m = np.zeros(n, dtype=bool)
            if bp.BT is None:
                m |= rows_b & b.always_mask[r0]
            for gj, vm in b.guarded:
                rj = rows_b & (raw == gj)
                v = views[gj]
                if v is not None and rj.any():
                    m |= rj & _as_bool(vm(v, self.loc[b.auto], self.caps[b.auto], None), n)
            if m.any():
                per[b.auto] = per[b.auto] | m if b.auto in per else m
        return [(self.plan.autos[a].source, per[a]) for a in sorted(per)]

    # ------------------------------------------------------------------ transitions
    def _transitions(self, live: np.ndarray, viol: list[tuple[int, np.ndarray, int]], slot_of: np.ndarray,
                     eventless: bool = True) -> None:
        """Move every automaton by the triggered event (``slot_of``: whose slot's event it is per row,
        ``S`` for an event a modifier made that no slot has; ``eventless``: whether any row has one)."""
        plan, bp = self.plan, self.bp
        rec = self.rec
        etype = rec["@type"]
        counts = np.bincount(etype[live], minlength=len(plan.specs))
        present = set(np.flatnonzero(counts).tolist())
        if len(present) == 1:
            (only,) = present
            rec.masks = {only: live.copy() if counts[only] == live.sum() else live & (etype == only)}
        else:
            rec.masks = {c: live & (etype == c) for c in present}
        for name in bp.replayed:                     # kept only for the `replay` requests that read them
            spec = plan.specs[name]
            if spec.code in present:
                rows = rec.masks[spec.code]
                dst = self.last_in[name]
                for f in spec.fields:
                    dst[f.name][rows] = rec[f.name][rows]
                self.last_has[name] |= rows
        C = self.C
        if bp.any_edges and bp.TT is not None:
            A = C.shape[0]
            NEW, dyn = np.empty_like(C), np.empty(C.shape, dtype=bool)
            dyn_any, moved = np.empty(A, dtype=bool), np.empty(A, dtype=bool)
            kernels.advance(bp.TT, C, slot_of, live, NEW, dyn, dyn_any, moved)
            for a in np.flatnonzero(dyn_any).tolist():
                simple = None if eventless else bp.simple[a]
                if simple is not None:       # the edge's type is the slot's (else no -2): the guard decides
                    g = simple.guard(rec, self.loc[a], self.caps[a], None)
                    np.copyto(NEW[a], simple.target, where=dyn[a] & g)
                else:
                    self._dynamic_edges(a, dyn[a], present, NEW[a], eventless)
                if bp.special[a] and not moved[a]:      # only side effects need to know
                    moved[a] = bool((NEW[a] != C[a]).any())
            for a in np.flatnonzero(moved & bp.special).tolist():
                self._after_moves(a, C[a], NEW[a], live, viol)
            C[...] = NEW
        elif bp.any_edges:
            if bp.TT is not None:
                tgt = bp.TT[bp.auto_col, C, slot_of[None, :]]
            else:
                tgt = np.stack([C[a] if T is None else T[C[a], slot_of] for a, T in enumerate(bp.trans)])
            ch = (tgt != C) & live[None, :]
            if ch.any():
                dyn = ch & (tgt == -2)
                NEW = np.where(ch & ~dyn, tgt, C)
                for a in np.flatnonzero(dyn.any(axis=1)).tolist():
                    self._dynamic_edges(a, dyn[a], present, NEW[a], eventless)
                moved = (NEW != C).any(axis=1)
                for a in np.flatnonzero(moved & bp.special).tolist():
                    self._after_moves(a, C[a], NEW[a], live, viol)
                C[...] = NEW
        if plan.env is not None and not plan.has_outputs:
            for name in plan.inputs:
                spec = plan.specs[name]
                if spec.code not in present:
                    continue
                rows = rec.masks[spec.code] & self.env_has[name]
                if not rows.any():
                    continue
                view = self.env_obs[name]
                same = rows.copy()
                for f in spec.fields:
                    same &= np.all(view[f.name] == rec[f.name], axis=1) if f.kind == "vec" else \
                        (view[f.name] == rec[f.name])
                if same.any():
                    self.env_has[name] &= ~same
                    self.waiting |= same
        rec.masks = None
        if self._range_msg:
            rows_r = self._range_rows & self.alive
            for outcome in sorted({o for o, _ in self._range_msg.values()}):
                part = rows_r & np.isin(self.row_index, [i for i, (o, _) in self._range_msg.items() if o == outcome])
                self._finish(part, outcome, [self._range_msg[i][1] for i in np.flatnonzero(part).tolist()])
            self._range_rows = np.zeros(self.n, dtype=bool)
            self._range_msg = {}

    def _dynamic_edges(self, a: int, dyn: np.ndarray, present: set[int], new: np.ndarray,
                       eventless: bool = True) -> None:
        """Rows of automaton ``a`` whose move depends on the payload: its edges in order, first match."""
        rec, col = self.rec, self.C[a]
        states = self.bp.dyn_states[a] if eventless else self.bp.dyn_states_slots[a]
        for si in states:
            edges = self.bp.edges[a][si]
            if len(states) == 1:
                rows = dyn                          # only this state has payload-dependent edges
            else:
                rows = dyn & (col == si)
                if not rows.any():
                    continue
            taken: np.ndarray | None = None
            for e in edges:
                if e.type_code is not None and e.type_code not in present:
                    continue
                cand = rows & _as_bool(e.vmatch(rec, self.loc[a], self.caps[a], None), self.n)
                if taken is not None:
                    cand &= ~taken
                plain = e.bind is None and len(e.branches) == 1 and not e.branches[0][1]
                if plain and len(edges) == 1:
                    new[cand] = e.branches[0][0]      # the only edge, one plain target: no test needed
                    continue
                if not cand.any():
                    continue
                taken = cand if taken is None else taken | cand
                if plain:
                    new[cand] = e.branches[0][0]      # one plain target: no locals, no capture
                    continue
                target, moved = self._branches(a, e, cand)
                if not moved.any():
                    continue
                new[moved] = target[moved]
                if e.bind is not None:
                    cv = self.caps[a][e.bind]
                    cv["@type"][moved] = rec["@type"][moved]
                    for fname in e.bind_fields:
                        cv[fname][moved] = rec[fname][moved]

    def _branches(self, a: int, e: VEdge, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(e.branches) == 1 and not e.branches[0][1]:
            return np.full(self.n, e.branches[0][0], dtype=np.int64), cand
        target = np.full(self.n, -1, dtype=np.int64)
        remaining = cand.copy()
        loc = self.loc[a]
        for t, steps in e.branches:
            if not remaining.any():
                break
            if not steps:
                target[remaining] = t
                remaining[:] = False
                break
            ok = remaining.copy()
            tmp = dict(loc)
            for st in steps:
                v = st.fn(self.rec, tmp, self.caps[a], None)
                if st.kind == "require":
                    ok &= _as_bool(v, self.n) == st.expect
                else:
                    tmp[st.name] = np.where(ok, np.asarray(v, dtype=np.float64), tmp[st.name])
            if ok.any():
                for name in loc:
                    if tmp[name] is not loc[name]:
                        loc[name] = np.where(ok, tmp[name], loc[name])
                target[ok] = t
                remaining &= ~ok
        return target, cand & (target >= 0)

    def _after_moves(self, a: int, old: np.ndarray, new: np.ndarray, live: np.ndarray,
                     viol: list[tuple[int, np.ndarray, int]]) -> None:
        plan, bp = self.plan, self.bp
        n = self.n
        if a == plan.env:
            back = np.empty(n, dtype=bool)
            nb = kernels.env_moves(old, new, live, bp.sync.env_sense, self.flags, len(plan.inputs), self.waiting,
                                   back)
            if nb:                                   # what the environment gets: the output just triggered
                for k in ("@type", *bp.output_fields):
                    if nb == n:
                        self.out_rec[k][...] = self.rec[k]
                    else:
                        self.out_rec[k][back] = self.rec[k][back]
        choice = bp.choice[a]
        if choice is not None:
            d = plan.dnn_by_auto[a]
            enter = np.empty(n, dtype=bool)
            if kernels.dnn_moves(old, new, live, choice, self.flags, 2 * len(plan.inputs) + d, self.need_dnn[d],
                                 enter):
                self._flatten_input(d, enter)
        for si in bp.errors[a]:
            rows = live & (new == si) & (old != si)
            if rows.any():
                viol.append((a, rows, si))
                if si in bp.range_states[a]:          # the episode ends once every automaton moved
                    msg = (bp.range_states[a][si], f"{plan.autos[a].name}: {plan.autos[a].states[si].error}")
                    for i in np.flatnonzero(rows & ~self._range_rows).tolist():
                        self._range_msg[i] = msg
                    self._range_rows |= rows
                    continue
                self.viol_counts[rows, bp.auto_src[a]] += 1
                restart = plan.autos[a].restart
                if restart is not None and si != restart.state:   # a monitor starts over
                    self._restart_rows(a, rows, new, restart)

    def _restart_rows(self, a: int, rows: np.ndarray, new: np.ndarray, restart: Restart) -> None:
        """What the scalar engine's ``_restart`` does, on the rows ``rows`` (:class:`.plan.Restart`)."""
        ap = self.plan.autos[a]
        new[rows] = restart.state
        if restart.locals_reset and ap.locals:
            scope = Scope(ap.captures, frozenset(ap.locals))
            fresh: dict[str, np.ndarray] = {name: np.zeros(self.n) for name in ap.locals}
            for name, x in ap.ir.initial_locals:
                val = compile_vec(x, scope, self.bp.codes)(None, fresh, self.caps[a], None)
                fresh[name] = np.broadcast_to(np.asarray(val, dtype=np.float64), (self.n,)).copy()
            for name in ap.locals:
                self.loc[a][name] = np.where(rows, fresh[name], self.loc[a][name])
        if restart.captures_cleared:
            for view in self.caps[a].values():     # as a fresh view holds (_new_view)
                for arr in view.values():
                    arr[rows] = 0

    def _flatten_input(self, d: int, rows: np.ndarray) -> None:
        dp = self.plan.dnns[d]
        cols = []
        for name in dp.input_fields or tuple(f.name for f in dp.input.fields):
            x = self.rec[name]
            cols.append(x if x.ndim == 2 else x[:, None])
        if len(cols) > 1 and rows.all():
            np.concatenate(cols, axis=1, out=self.dnn_x[d][: self.n])
        else:
            self.dnn_x[d][: self.n][rows] = np.concatenate(cols, axis=1)[rows]

    # ------------------------------------------------------------------ diagnostics and traces
    def _row_event(self, view: dict[str, Any], i: int, slot: int = -1) -> Event:
        n = self.n
        t = view["@type"]
        code = int(t[i]) if isinstance(t, np.ndarray) else int(t)
        spec = self.bp.spec_by_code[code]
        p: dict[str, Any] = {}
        for f in spec.fields:
            x = view[f.name]
            if isinstance(x, np.ndarray) and x.ndim >= 1:
                v = (x[i] if x.shape[0] == n else x[0]) if f.kind == "vec" else (x[i] if x.shape[0] == n else x)
            else:
                v = x
            if f.kind == "enum":
                p[f.name] = f.members[int(v)]
            elif f.kind == "vec":
                p[f.name] = tuple(float(z) for z in np.asarray(v).reshape(-1))
            elif f.kind == "bool":
                p[f.name] = bool(v)
            elif f.kind == "int":
                fv = float(v)
                p[f.name] = int(fv) if fv.is_integer() else fv
            else:
                p[f.name] = float(v)
        return make_event(spec, p, slot)

    def _deadlock_message(self, i: int, req: np.ndarray, views: list[dict[str, Any] | None]) -> str:
        plan = self.plan
        cands: dict[Any, tuple[Event, set[str]]] = {}
        for vs in self.bp.sites:
            if self.cur[vs.auto][i] != vs.state:
                continue
            for j in vs.slots:
                v = views[int(j)]
                if not req[int(j), i] or v is None:
                    continue
                ev = self._row_event(v, i, int(j))
                c = cands.get(ev.key)
                if c is None:
                    cands[ev.key] = (ev, {plan.autos[vs.auto].name})
                else:
                    if ev.slot < c[0].slot:
                        cands[ev.key] = (ev, c[1])
                    c[1].add(plan.autos[vs.auto].name)
        parts = []
        for ev, by in sorted(cands.values(), key=lambda c: c[0].slot):
            bl = {plan.autos[b.auto].name for b in self.bp.blocks if self.cur[b.auto][i] == b.state
                  and b.plan.smatch(ev, self._row_locals(b.auto, i), self._row_caps(b.auto, i), None)}
            parts.append(f"{show_event(ev.name, ev.p)} requested by {', '.join(sorted(by))}, blocked by "
                         f"{', '.join(sorted(bl))}")
        return "; ".join(parts)

    def _row_locals(self, a: int, i: int) -> dict[str, Any]:
        return {k: float(v[i]) for k, v in self.loc[a].items()}

    def _row_caps(self, a: int, i: int) -> dict[str, Event]:
        return {k: self._row_event(v, i) for k, v in self.caps[a].items()}

    def _trace_pre(self, rows: np.ndarray, proposed: np.ndarray, raw: np.ndarray, deciding: np.ndarray,
                   views: list[dict[str, Any] | None]) -> list[tuple[Event, Event, Event | None, int]]:
        out = []
        for i in rows:
            i = int(i)
            pv = views[int(proposed[i])]
            prop = self._row_event(pv, i, int(proposed[i])) if pv is not None else self._row_event(self.rec, i)
            fin = self._row_event(self.rec, i)
            d = int(deciding[i])
            rv = views[int(raw[i])] if raw[i] >= 0 else None
            rw = self._row_event(rv, i, int(raw[i])) if d >= 0 and rv is not None else None
            out.append((prop, fin, rw, d))
        return out

    def _trace_post(self, rows: np.ndarray, pre: list[tuple[Event, Event, Event | None, int]],
                    credit_order: list[tuple[str, np.ndarray]], viol: list[tuple[int, np.ndarray, int]]) -> None:
        for (prop, ev, rw, d), i in zip(pre, rows, strict=True):
            res = self.results[i]
            credit = list(dict.fromkeys(s for s, m in credit_order if m[i]))
            vs = [f"{self.plan.autos[a].name}: {self.plan.autos[a].states[si].error}"
                  for a, m, si in viol if m[i]]
            assert res.trace is not None
            res.trace.append(trace_line(res.episode, int(self.events[i]) - 1, ev,
                                        self.plan.dnns[d].name if d >= 0 else None, rw, prop, credit, vs))


__all__ = ["BatchExecutor", "BatchProgram", "Unsupported"]
