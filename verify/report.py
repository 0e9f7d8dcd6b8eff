"""The verifier's report: lower, abstract, explore, and report (text, JSON, SARIF) with the CLI's exit codes
(`bpc check`'s options and the writing of its outputs: bpc/commands/check.py)."""

from __future__ import annotations

import functools
import inspect
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..compiler.budget import Budget, Exhausted, human_bytes, memory_error
from ..compiler.diagnostics import (
    CompileError,
    Diagnostic,
    Label,
    Sources,
    Span,
    check_document,
    check_envelope,
    render,
    render_all,
    warning,
)
from ..compiler.errors import EXIT_INCOMPLETE, EXIT_INPUT, EXIT_OK, EXIT_VIOLATION, IncompleteError
from ..compiler.gcpause import without_gc
from ..compiler.lower import lower
from ..compiler.program import Checked
from ..compiler.safeio import atomic_write_text, make_dir, printable
from .abstraction import Abstraction, abstract
from .dnnaware import DEFAULT_QUERY_SECONDS, NetworkOracle, QueryClock
from .explore import explore
from .replay import DnnScores, Replay, replay_violation
from .results import ExploreResult, FingerprintStats, Violation
from .spill import SpillError
from .tables import members

if TYPE_CHECKING:       # the cache module stays unimported unless a network is asked (tests/test_startup.py)
    from .distributed import Cluster
    from .nn.cache import QueryCache


@dataclass
class Report:
    file: str
    abstraction: Abstraction
    result: ExploreResult
    violations: list[dict[str, Any]]
    warnings: list[Diagnostic]
    seconds: float
    reduced: bool = False
    budget: Budget | None = None
    imprecision: list[str] = field(default_factory=list)   # abstraction notes plus the report's own
    dnn: NetworkOracle | None = None  # `--dnn`: what the networks were asked and answered

    @property
    def exit_code(self) -> int:
        if self.violations and all(v.get("possibly_spurious") for v in self.violations):
            return EXIT_INCOMPLETE  # z3 could not decide the classes these traces rest on
        if self.violations:
            return EXIT_VIOLATION
        if not self.result.complete:
            return EXIT_INCOMPLETE
        return EXIT_OK


def _json_value(v: object) -> object:
    if isinstance(v, Fraction):
        return int(v) if v.denominator == 1 else float(v)
    if isinstance(v, bool | int | float | str) or v is None:
        return v
    if isinstance(v, list | tuple):
        return [_json_value(x) for x in v]
    return str(v)


def _span_json(span: Span | None) -> dict[str, object] | None:
    if span is None:
        return None
    return {"file": span.file, "line": span.line, "column": span.column, "end_line": span.end_line,
            "end_column": span.end_column}


def _state_dict(ab: Abstraction, res: ExploreResult, state: tuple[int, ...]) -> dict[str, str]:
    names = [t.name for t in ab.tables.threads] + [m.name for m in ab.tables.modifiers]
    labels = [t.state_names for t in ab.tables.threads] + [m.state_names for m in ab.tables.modifiers]
    return {n: lab[s] for n, lab, s in zip(names, labels, state, strict=True)}


def _clean_label(label: str) -> str:
    """An abstract event's label as the report shows it: each predicate once, `**(x, 2)` as `x ** 2`."""
    label = re.sub(r"\*\*\(([^(),]+), ([^(),]+)\)", r"\1 ** \2", label)
    if "(" not in label or not label.endswith(")"):
        return label
    head, _, inner = label.partition("(")
    inner = inner[:-1]
    groups = []
    for group in inner.split("; "):
        parts: list[str] = []
        depth = 0
        cur = ""
        for ch in group:
            depth += ch in "([" and 1 or (-1 if ch in ")]" else 0)
            if ch == "," and depth == 0:
                parts.append(cur.strip())
                cur = ""
            else:
                cur += ch
        parts.append(cur.strip())
        keep = [x for x in parts if x and not _tautology(x)]
        groups.append(", ".join(dict.fromkeys(keep)))
    return f"{head}({'; '.join(groups)})"


def _tautology(pred: str) -> bool:
    """`score == score`: a predicate a computed payload adds that says nothing about the class."""
    m = re.fullmatch(r"(.+?) (==|<=|>=) (.+)", pred)
    return m is not None and m.group(1) == m.group(3)


def _label(ab: Abstraction, e: int) -> str:
    return _clean_label(ab.events[e].label) if 0 <= e < len(ab.events) else f"#{e}"


def _trace_json(ab: Abstraction, steps: list[Any]) -> list[dict[str, object]]:
    out = []
    for st in steps:
        ev = ab.events[st.event]
        payload = {k: _json_value(v) for k, v in ev.witness.items()} if ev.cube >= 0 else {}
        item: dict[str, object] = {"event": _label(ab, st.event), "name": ev.event, "payload": payload}
        if st.selected != st.event:
            item["selected"] = _label(ab, st.selected)
        out.append(item)
    return out


def _events_phrase(n: int) -> str:
    return f" after {n} event{'s' if n != 1 else ''}" if n else " in the initial state"


def _thread_span(ab: Abstraction, v: Violation, i: int) -> Span | None:
    st = ab.state_of[i][v.state[i]]
    return st.span


def _fired_modify(ab: Abstraction, v: Violation) -> Span | None:
    """The span of the `modify` clause that turned the selected event into the blocked one."""
    if v.event is None or v.event < 0:
        return None
    from .replay import _Env, _matches, make_event

    ev = ab.events[v.event]
    wit = {k: (tuple(x) if isinstance(x, list) else x) for k, x in ev.witness.items()}
    info = ab.program.events.get(ev.event)
    if info is not None:
        for f in info.fields:
            wit.setdefault(f.name, dict(ev.finite).get(f.name))
    concrete = make_event(ev.event, wit)
    N = len(ab.tables.threads)
    for j, m in enumerate(ab.modifiers):
        if N + j >= len(v.state):
            break
        st = m.states[v.state[N + j]]
        for mr in st.modifies:
            try:
                hit = any(_matches(x, concrete, _Env({}, {}, None, True)) for x in mr.matches)
            except Exception:  # noqa: BLE001 - a guard on a local or a kept event: fall back to the event name
                hit = any(x.event in (None, ev.event) for x in mr.matches)
            if hit:
                return mr.span
    return None


def _describe(ab: Abstraction, res: ExploreResult, v: Violation) -> dict[str, Any]:
    threads = ab.tables.threads
    steps = res.trace(v)
    n = len(steps)
    after = _events_phrase(n)
    message = v.message.split(" [state:")[0]
    entry: dict[str, Any] = {"kind": v.kind, "message": message, "span": None,
                             "trace": _trace_json(ab, steps), "state": _state_dict(ab, res, v.state)}
    entry["possibly_spurious"] = any(ab.events[st.event].unknown for st in steps)
    first = v.threads[0] if v.threads and v.threads[0] < len(threads) else None
    if first is not None:
        entry["span"] = _span_json(_thread_span(ab, v, first))
        entry["scenario"] = threads[first].name
    who = threads[first].name if first is not None else "the program"
    cycle = list(v.cycle or ())
    if cycle:
        entry["cycle"] = [_label(ab, c.event) for c in cycle]
    if v.kind == "deadlock":
        blocked: list[dict[str, Any]] = []
        for b in v.blocked:
            req = [(threads[i].name, ab.state_of[i][v.state[i]].request_span or ab.state_of[i][v.state[i]].span)
                   for i in b.requesters]
            blk = [(threads[i].name, ab.state_of[i][v.state[i]].block_span or ab.state_of[i][v.state[i]].span)
                   for i in b.blockers]
            blocked.append({"event": _label(ab, b.event),
                            "requested_by": [{"scenario": n, "span": _span_json(s)} for n, s in req],
                            "blocked_by": [{"scenario": n, "span": _span_json(s)} for n, s in blk]})
        entry["blocked"] = blocked
        entry["message"] = f"deadlock{after}: every requested event is blocked"
        if blocked and blocked[0]["blocked_by"]:
            entry["span"] = blocked[0]["blocked_by"][0]["span"]
    elif v.kind in ("assertion", "range", "expression-error") and first is not None:
        st = ab.state_of[first][v.state[first]]
        if v.kind == "assertion":
            entry["message"] = f"assertion failed in {who}{after}: {st.error}"
        elif v.kind == "expression-error":
            entry["message"] = f"expression error in {who}{after}: {st.error}"
        else:
            entry["message"] = f"value out of range in {who}{after}: {st.error}"
    elif v.kind == "range":
        entry["message"] = f"value out of range{after}: {message}"
    elif v.kind == "hot-termination" and first is not None:
        entry["message"] = f"the program ends{after} while {who} is hot"
    elif v.kind == "hot-cycle" and first is not None:
        entry["message"] = f"{who} can stay hot forever{after}"
    elif v.kind == "hot-system":
        entry["message"] = (f"the program can run forever{after} with some scenario hot in every state "
                            "(a hot system: the hot scenario changes along the cycle)")
    elif v.kind == "stall":
        entry["message"] = (f"the program stalls{after}: the environment waits for an output event, "
                            "but nothing is requested")
        if entry["span"] is None:
            env = next((i for i, t in enumerate(threads) if t.kind == "environment"), None)
            spans = [ab.state_of[i][v.state[i]].span for i in range(len(threads)) if i != env]
            entry["span"] = _span_json(next((sp for sp in spans if sp is not None), None))
    elif v.kind == "livelock":
        entry["message"] = (f"livelock{after}: a cycle of internal events repeats forever without an "
                            "environment step")
        if entry["span"] is None and cycle:
            for i in range(len(threads)):
                sp = ab.state_of[i][v.state[i]].span
                if sp is not None and threads[i].kind not in ("environment", "dnn"):
                    entry["span"] = _span_json(sp)
                    entry["scenario"] = threads[i].name
                    break
    elif v.kind == "blocked-modification" and v.event is not None and v.final_event is not None:
        entry["message"] = (f"a modifier turned {_label(ab, v.event)} into {_label(ab, v.final_event)}, "
                            f"which is blocked{after}")
        sp = None
        try:
            sp = _fired_modify(ab, v)
        except Exception:  # noqa: BLE001 - the span is a convenience; the violation stands without it
            sp = None
        if sp is None and ab.modifiers:
            sp = ab.modifiers[0].span
        entry["span"] = _span_json(sp)
    return entry


REPLAY_LIMIT = 200   # violations replayed concretely (with --all there may be thousands)


def _dnn_steps(ab: Abstraction, oracle: NetworkOracle, steps: list[Any], entry: dict[str, Any]
               ) -> tuple[dict[int, dict[str, Any]], dict[int, dict[str, DnnScores]]]:
    """Under `--dnn`: the replay's payloads for the trace's DNN input steps (the input a sat answer
    found) and, for the output steps after them, the torch model's scores there per label, noted in
    ``entry["dnn"]``; a step whose output choice rests on an answer that is not sat (unknown, or not
    asked) makes the entry possibly spurious."""
    fills: dict[int, dict[str, Any]] = {}
    scored: dict[int, dict[str, DnnScores]] = {}
    notes: list[dict[str, Any]] = []
    for t, a in enumerate(ab.automata):
        if a.kind != "dnn" or not oracle.covers(a.source):
            continue
        use = oracle.use_of(a.source)
        d = next(x for x in ab.program.dnns if x.name == a.source)
        assert use is not None and d.classifier is not None
        pending: tuple[int, list[float]] | None = None
        for k, st in enumerate(steps, 1):
            ev = ab.events[st.selected]
            if ev.event == d.input and st.state[t] >= 1:
                combo = st.state[t] - 1
                got = oracle.witness(a.source, st.selected, combo)
                if got is None:
                    pending = None
                    if use.unsure(st.selected, combo):
                        entry["possibly_spurious"] = True
                        notes.append({"step": k, "dnn": a.source, "proved": False,
                                      "reason": use.why_kept.get((st.selected, combo), "not decided")})
                    continue
                payload, scores = got
                fills[k] = {**{x: y for x, y in ev.witness.items()}, **payload}
                pending = (k, scores)
                notes.append({"step": k, "dnn": a.source, "proved": True, "input": {x: [float(z) for z in y] if isinstance(y, tuple) else float(y)
                                                                for x, y in payload.items()},
                              "scores": [round(y, 6) for y in scores]})
            elif pending is not None and ev.event in d.outputs:
                per_label = {lab: Fraction(y) for lab, y in zip(oracle.labels_of(a.source), pending[1], strict=True)}
                scored.setdefault(k, {})[a.source] = (d.classifier.label, d.classifier.score, per_label)
                pending = None
    if notes:
        entry["dnn"] = notes
    return fills, scored


def _apply_replay(ab: Abstraction, res: ExploreResult, v: Violation, entry: dict[str, Any], k: int,
                  late: bool = False, oracle: NetworkOracle | None = None) -> None:
    """Replay one violation concretely and mark the entry (see replay.py)."""
    fills, scores = _dnn_steps(ab, oracle, res.trace(v), entry) if oracle is not None else ({}, {})
    unsure = oracle is not None and entry.get("possibly_spurious", False) and any(
        not n["proved"] for n in entry.get("dnn", []))
    if k >= REPLAY_LIMIT:
        rp = Replay(False, None, f"not replayed (only the first {REPLAY_LIMIT} violations are)", True)
    elif late:
        rp = Replay(False, None, "not replayed (the time limit was reached first)", True)
    else:
        try:
            rp = replay_violation(ab, v, res.trace(v), fills=fills, scores=scores) if fills else \
                replay_violation(ab, v, res.trace(v))
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - never let the second opinion crash the first
            rp = Replay(False, None, f"cannot decide: the replay failed ({type(exc).__name__}: {exc})", True)
    entry["replay"] = rp.to_json()
    if rp.reproduced:
        entry["possibly_spurious"] = unsure   # a DNN step the network was not proved to take stays unsure
        for item, p in zip(entry["trace"], rp.payloads, strict=False):
            concrete = {a: _json_value(b) for a, b in p.items()}
            if item["payload"] and concrete != item["payload"]:
                item["payload"] = concrete
    else:
        entry["possibly_spurious"] = True


def _dead_rules(ab: Abstraction, res: ExploreResult) -> list[dict[str, Any]]:
    """Rules whose arming transition (or modification) never happens in any reachable state."""
    out = []
    for i, a in enumerate(ab.automata):
        if a.kind == "rule" and len(a.states) > 1 and not res.reached_thread_states[i][1:].any():
            out.append({"kind": "dead-rule", "message": f"rule `{a.source}` can never fire",
                        "span": _span_json(a.span), "trace": [], "state": {}, "rule": a.source})
    for j, m in enumerate(ab.modifiers):
        if not res.applied_modifications[j].any() and any(s.modifies for s in m.states):
            out.append({"kind": "dead-rule", "message": f"`{m.source}` never modifies an event",
                        "span": _span_json(m.span), "trace": [], "state": {}, "rule": m.source})
    return out


def _unreached_warnings(ab: Abstraction, res: ExploreResult) -> list[Diagnostic]:
    """States of written scenarios that no reachable product state visits (usually a bug)."""
    out: list[Diagnostic] = []
    seen: set[tuple[str, str]] = set()
    for i, a in enumerate(ab.automata):
        if a.kind not in ("scenario", "property"):
            continue
        reached = res.reached_thread_states[i]
        for s, st in enumerate(ab.state_of[i]):
            idle = not (st.requests or st.blocks or st.edges)  # the end of a scenario: never finishing is normal
            if not reached[s] and st.span is not None and st.error is None and not idle:
                key = (a.source, st.name)
                if key in seen:
                    continue
                seen.add(key)
                out.append(warning("unreached-state", f"`{a.name}` never reaches its state `{st.name}`", st.span,
                                   label="never reached", help="no reachable run gets here: check the events it waits "
                                   "for, or remove it"))
    return out


CUTTING = ("assertion", "range", "expression-error", "blocked-modification")   # violations whose state the search does not expand


def _exhaustive(res: ExploreResult) -> bool:
    """Whether every reachable state was expanded: no bound hit, no early stop, no branch cut at an error."""
    if not res.complete or getattr(res, "exhaustive", True) is False:
        return False
    return not any(v.kind in CUTTING for v in res.violations)


class BoundHit(IncompleteError):
    """A bound (time, memory, states, classes) was hit in some phase: exit 3 with what was gathered."""

    def __init__(self, exc: Exhausted, stats: dict[str, Any], file: str) -> None:
        super().__init__(exc.message)
        self.exhausted = exc
        self.stats = stats
        self.file = file


def _call(fn: Callable[..., Any], *args: Any, budget: Budget, **kw: Any) -> Any:
    """Call a phase with the budget when it takes one (the phases gain the parameter one by one)."""
    try:
        params = dict(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        params = {}
    open_kw = any(p.kind == inspect.Parameter.VAR_KEYWORD for p in params.values())
    if "budget" in params or open_kw:
        kw["budget"] = budget
    elif "max_memory" in params and "max_memory" not in kw:
        kw["max_memory"] = budget.max_memory
    return fn(*args, **{k: v for k, v in kw.items() if open_kw or k in params})


def _real_local_notes(program: Any) -> list[str]:
    out = []
    for a in tuple(program.automata) + tuple(program.modifiers):
        if a.locals:
            names = ", ".join(f"`{x}`" for x in a.locals)
            out.append(f"real local{'s' if len(a.locals) > 1 else ''} {names} of `{a.name}` "
                       f"{'are' if len(a.locals) > 1 else 'is'} not tracked by the search: a trace that rests on "
                       f"{'them' if len(a.locals) > 1 else 'it'} is replayed concretely and marked possibly "
                       "spurious when the replay diverges")
    return out


@without_gc
def check_program(checked: Checked, *, max_states: int | None = None, timeout: float | None = None,
                  collect_all: bool = False, progress: bool = False, reduce: bool = False,
                  dot_dir: str | None = None, budget: Budget | None = None, replay: bool = True,
                  dnn: bool = False, dnn_timeout: float = DEFAULT_QUERY_SECONDS, dnn_cache: str | None = None,
                  dnn_models: Mapping[str, str] | None = None, dnn_query_cache: QueryCache | None = None,
                  cluster: Cluster | None = None,
                  dnn_off: bool = False, dnn_clock: QueryClock | None = None, dnn_progress: bool = False,
                  interrupt_stops: bool = False, fingerprint: bool = False, spill_dir: str | None = None
                  ) -> Report:
    """Lower, abstract and explore one checked program; every violation is replayed concretely.

    With ``dnn`` the networks decide which outputs each classifier DNN can produce per input class
    (verify/dnnaware.py; ``dnn_timeout`` seconds per query; ``dnn_models`` replaces the model file of
    the dnns it names, ``dnn_query_cache`` is an answer cache shared with other checks, ``dnn_clock`` the
    overall query seconds shared with them, ``dnn_progress`` progress lines for the queries even without
    ``progress``; ``interrupt_stops``: SIGINT is a bound like the others, for `--models`' partial table).
    With ``fingerprint`` the search keeps 64-bit fingerprints in memory and its tree on disk under
    ``spill_dir`` (docs/check.md, "Fingerprint mode").  Raises :class:`BoundHit` when a bound of
    ``budget`` (built from ``max_states``/``timeout`` when not given) is hit in any phase, with the
    statistics gathered so far.  ``cluster``: explore over Ray actors (verify/distributed.py), same report."""
    t0 = time.perf_counter()
    if budget is None:
        budget = Budget(timeout=timeout, max_states=max_states)
    stats: dict[str, Any] = {}
    file = checked.module.file
    phase = "lowering the program to automata"
    tty = sys.stderr.isatty()
    last: dict[str, float] = {}

    def tick(info: dict[str, float]) -> None:
        last.update(info)
        if not progress:
            return
        line = (f"bpc: depth {int(info.get('depth', 0))}, {int(info.get('states', 0)):,} states, "
                f"{int(info.get('frontier', 0)):,} in frontier, {int(info.get('transitions', 0)):,} transitions, "
                f"{int(info.get('states_per_s', 0)):,} states/s")
        sys.stderr.write(("\r" + line + "\x1b[K") if tty else line + "\n")
        sys.stderr.flush()

    oracle: NetworkOracle | None = None
    try:
        program = _call(lower, checked, budget=budget)
        stats["automata"] = len(program.automata) + len(program.modifiers)
        if reduce:
            from ..compiler.reduce import reduce_program

            phase = "reducing the automata"
            program = reduce_program(program)
        forced, dnn = dnn, NetworkOracle.wanted(program, on=dnn, off=dnn_off)   # --dnn, or `check network`
        if dnn:
            phase = "loading the networks (--dnn)"
            oracle = NetworkOracle(program, query_seconds=dnn_timeout, budget=budget,
                                   progress=progress or dnn_progress, cache_dir=dnn_cache, models=dnn_models,
                                   cache=dnn_query_cache, force=forced, clock=dnn_clock)
        phase = "abstracting event payloads (cube enumeration)"
        ab = _call(abstract, program, budget=budget, oracle=oracle) if oracle else _call(abstract, program,
                                                                                          budget=budget)
        if oracle is not None:
            oracle.save()
        stats["abstract_events"] = len(ab.events)
        phase = "exploring the state space"
        search: Callable[..., Any] = functools.partial(explore, fingerprint=fingerprint, spill_dir=spill_dir)
        if cluster is not None:
            from .distributed import explore_distributed

            search = functools.partial(explore_distributed, cluster=cluster)
        res = _call(search, ab.tables, budget=budget, max_states=budget.max_states, timeout=budget.remaining(),
                    collect_all=collect_all, progress=tick, store_edges=True if dot_dir else None)
        if progress and tty:
            sys.stderr.write("\r\x1b[K")
        phase = "replaying the counterexamples"
        violations = []
        for k, v in enumerate(res.violations):
            entry = _describe(ab, res, v)
            if replay:
                _apply_replay(ab, res, v, entry, k, late=budget.expired(), oracle=oracle)
            violations.append(entry)
    except (Exhausted, KeyboardInterrupt) as caught:
        if isinstance(caught, KeyboardInterrupt) and not interrupt_stops:
            raise
        exc = caught if isinstance(caught, Exhausted) else Exhausted(
            "interrupted", phase, f"interrupted (SIGINT) while {phase}",
            "run it again to finish; with --dnn-cache DIR the answers found so far are kept")
        _clear_progress(progress, tty)
        if dnn and oracle is not None:      # what the networks decided before the bound stopped the check
            stats["dnn"] = oracle.to_json()
            oracle.save()
        raise BoundHit(exc, _partial(stats, last, exc, t0), file) from None
    except MemoryError:
        _clear_progress(progress, tty)
        mem = memory_error(phase, budget)
        raise BoundHit(mem, _partial(stats, last, mem, t0), file) from None
    except SpillError as exc:      # fingerprint mode could not create its folder on disk
        _clear_progress(progress, tty)
        disk = Exhausted("disk", phase, f"{exc} while {phase}", STOP_HELP["disk"][1])
        raise BoundHit(disk, _partial(stats, last, disk, t0), file) from None
    exhaustive = _exhaustive(res)
    if exhaustive:
        violations += _dead_rules(ab, res)
    warnings = [d for d in program.warnings if d.severity == "warning"]
    if exhaustive:
        warnings += _unreached_warnings(ab, res)
    imprecision = sorted(set(ab.imprecise) | set(_real_local_notes(program)))
    rep = Report(file, ab, res, violations, warnings, time.perf_counter() - t0, reduce, budget, imprecision, oracle)
    if dot_dir:
        write_product_dot(rep, Path(dot_dir))
    return rep


def _clear_progress(progress: bool, tty: bool) -> None:
    if progress and tty:
        sys.stderr.write("\r\x1b[K")


def _partial(stats: dict[str, Any], last: dict[str, float], exc: Exhausted, t0: float) -> dict[str, Any]:
    out = dict(stats)
    extra = getattr(exc, "stats", None)
    if isinstance(extra, dict):
        out.update(extra)
    for k in ("states", "transitions", "depth"):
        if k in last and k not in out:
            out[k] = int(last[k])
    out["seconds"] = round(time.perf_counter() - t0, 4)
    return out


DOT_CAP = 2000


def write_product_dot(rep: Report, out: Path) -> Path | None:
    """The product graph as DOT, when it has at most DOT_CAP states; the violating states are coloured."""
    r = rep.result
    if r.states > DOT_CAP:
        sys.stderr.write(f"bpc: the product has {r.states:,} states; --dot draws at most {DOT_CAP:,} "
                         f"(nothing written to {printable(str(out))})\n")
        return None
    make_dir(out)
    ab = rep.abstraction
    bad = {v.code for v in r.violations}
    lines = ["digraph product {", "  node [shape=box, style=rounded, fontname=Helvetica, fontsize=10];",
             "  edge [fontname=Helvetica, fontsize=9];"]
    for k, code in enumerate(r.codes.tolist()):
        label = "\\n".join(_dot_text(f"{n}={s}") for n, s in _state_dict(ab, r, r.decode(code)).items())
        style = ", style=\"rounded,filled\", fillcolor=mistyrose" if code in bad else ""
        style += ", peripheries=2" if k == 0 else ""
        lines.append(f"  n{k} [label=\"{label}\"{style}];")
    if r.edges is None:  # no transition at all (e.g. a deadlock in the initial state): the states alone
        src = dst = fin = np.zeros(0, dtype=np.int64)
    else:
        src, dst, _, fin = r.edges
    for a, b, e in zip(src.tolist(), dst.tolist(), fin.tolist(), strict=True):  # state ids
        lines.append(f"  n{a} -> n{b} [label=\"{_dot_text(_label(ab, e))}\"];")
    lines.append("}")
    path = out / "product.dot"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _dot_text(text: str) -> str:
    """Text inside a DOT string: a quote or backslash from the program cannot end it early."""
    return text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


STOP_HELP = {
    "max_states": ("the state bound (--max-states)", "raise --max-states, or shrink the program"),
    "timeout": ("the time limit (--timeout)", "raise --timeout (seconds), or shrink the program"),
    "memory": ("the memory bound (--max-memory)", "raise --max-memory (e.g. --max-memory 16G), or shrink the program"),
    "max_classes": ("the bound on abstract events per event type (--max-classes)",
                    "raise --max-classes, or simplify the guards on that event"),
    "disk": ("the disk space for the spilled states (--fingerprint)",
             "free space where the states are spilled, or name another folder with --spill-dir"),
}


def _stop_json(rep: Report) -> dict[str, Any] | None:
    r = rep.result
    if r.complete or r.stop_reason is None:
        return None
    what, hint = STOP_HELP.get(r.stop_reason, (r.stop_reason, ""))
    b = rep.budget
    if b is not None:
        if r.stop_reason == "memory" and b.max_memory:
            what = f"the memory bound of {human_bytes(b.max_memory)} ({b.memory_source or '--max-memory'})"
        elif r.stop_reason == "max_states" and b.max_states:
            what = f"the state bound of {b.max_states:,} (--max-states)"
        elif r.stop_reason == "timeout" and b.timeout:
            what = f"the time limit of {b.timeout:g} s (--timeout)"
    return {"reason": r.stop_reason, "phase": "exploring the state space",
            "message": f"{what} was reached while exploring the state space after {r.states:,} states",
            "help": hint}


def _result_word(rep: Report) -> str:
    if rep.violations and not all(v.get("possibly_spurious") for v in rep.violations):
        return "violation"
    if rep.violations:
        return "possibly-spurious"
    return "ok" if rep.result.complete else "incomplete"


def to_json(rep: Report) -> dict[str, Any]:
    r = rep.result
    stats: dict[str, Any] = {
        "states": r.states, "transitions": r.transitions, "terminal_states": r.terminal_states,
        "deadlock_states": r.deadlock_states, "depth": r.depth, "seconds": round(rep.seconds, 4),
        "explore_seconds": round(r.seconds, 4),
        "states_per_s": round(r.states / r.seconds) if r.seconds > 0 else None,
        "engine": r.engine, "abstract_events": rep.abstraction.counts(),
        "automata": {t.name: t.n_states for t in rep.abstraction.tables.threads}}
    stats["bytes_per_state"] = round(r.bytes_per_state, 2)
    if hasattr(r, "memory_bytes"):
        stats["memory_bytes"] = r.memory_bytes
    fp = r.fingerprint
    if fp is not None:
        stats["fingerprint"] = {"bits": fp.bits, "exact": fp.exact, "miss_probability": fp.miss_probability,
                                "table_bytes": fp.table_bytes, "disk_bytes": fp.disk_bytes, "spill_dir": fp.spill_dir}
    if hasattr(r, "distributed"):
        stats["distributed"] = r.distributed
    return check_document(
        rep.file, "violation" if rep.violations else ("ok" if r.complete else "incomplete"), rep.exit_code,
        verdict=_result_word(rep), complete=r.complete, stop_reason=r.stop_reason,
        possibly_spurious=rep.abstraction.possibly_spurious, stats=stats, violations=rep.violations,
        warnings=rep.warnings,
        imprecision=rep.imprecision if rep.imprecision or not rep.abstraction.imprecise else rep.abstraction.imprecise,
        bound=_stop_json(rep))


def bound_json(hit: BoundHit) -> dict[str, Any]:
    e = hit.exhausted
    return {"reason": e.reason, "phase": e.phase, "message": e.message, "help": e.hint}


def bound_text(hit: BoundHit) -> str:
    """`bpc check`'s text when a bound was hit before a report existed: which bound, where, how to raise it."""
    e = hit.exhausted
    lines = [f"{printable(hit.file)}: INCOMPLETE: {printable(e.message)}"]
    st = hit.stats
    bits = []
    if "automata" in st:
        bits.append(f"{st['automata']} automata")
    if "abstract_events" in st:
        bits.append(f"{st['abstract_events']:,} abstract events")
    if "states" in st:
        bits.append(f"{st['states']:,} states explored")
    if "transitions" in st:
        bits.append(f"{st['transitions']:,} transitions")
    if bits:
        lines.append("  so far: " + ", ".join(bits) + f" in {st.get('seconds', 0):.2f} s")
    if e.hint:
        lines.append(f"  help: {printable(e.hint)}")
    return "\n".join(lines)


def _span_of(d: dict[str, object] | None, fallback: str) -> Span:
    if not d:
        return Span(fallback, 0, 0, 0, 0)
    line, col = int(d["line"]), int(d["column"])  # type: ignore[call-overload]
    end_line = int(d.get("end_line", line))  # type: ignore[call-overload]
    end_col = int(d.get("end_column", col + 1))  # type: ignore[call-overload]
    return Span(str(d["file"]), line, col, end_line, end_col)


def violation_diagnostic(v: dict[str, Any], file: str) -> Diagnostic:
    """A violation as a diagnostic: the primary span is the blocker (deadlock) or the scenario's state."""
    labels: list[Label] = []
    notes: list[str] = []
    label = ""
    if v["kind"] == "deadlock":
        requested: dict[tuple[str, Span], list[str]] = {}
        blocking: dict[tuple[str, Span], list[str]] = {}
        for b in v.get("blocked", []):
            for r in b["requested_by"]:
                if r["span"]:
                    requested.setdefault((r["scenario"], _span_of(r["span"], file)), []).append(b["event"])
            for x in b["blocked_by"]:
                if x["span"]:
                    blocking.setdefault((x["scenario"], _span_of(x["span"], file)), []).append(b["event"])
            blockers = ", ".join(x["scenario"] for x in b["blocked_by"])
            reqs = ", ".join(x["scenario"] for x in b["requested_by"])
            notes.append(f"{b['event']} is requested by {reqs} but blocked by {blockers}")
        primary = _span_of(v.get("span"), file)
        here = [f"{who} blocks {', '.join(evs)}" for (who, sp), evs in blocking.items() if sp == primary]
        label = "; ".join(here)
        for (who, sp), evs in blocking.items():
            if sp != primary:
                labels.append(Label(sp, f"{who} blocks {', '.join(evs)}"))
        for (who, sp), evs in requested.items():
            labels.append(Label(sp, f"{who} requests {', '.join(evs)}"))
        helps = ["relax one of the blocking scenarios in this state, or let another event be requested"]
    elif v["kind"] == "assertion":
        helps = ["the trace below reaches the failing `assert`"]
    elif v["kind"] == "range":
        helps = ["an assignment gives a local a value outside its declared domain: widen the domain, or guard "
                 "the assignment"]
    elif v["kind"] == "expression-error":
        helps = ["the operation has no value for the operands the trace below gives it (at run time the episode "
                 "ends as `expression-error`): guard it (`x != 0 and 1 / x > 2`) or keep its operands in range"]
    elif v["kind"] == "hot-termination":
        who = v.get("scenario", "a scenario")
        helps = [f"the program ends while {who} is in a `hot` state: nothing is requested any more, so it can "
                 "never leave it; request an event it waits for, or make the state cold"]
    elif v["kind"] == "hot-cycle":
        who = v.get("scenario", "a scenario")
        helps = [f"events keep happening on the cycle below, but none of them takes {who} out of its `hot` "
                 "state: let an event on the cycle lead out of it, or make the state cold"]
    elif v["kind"] == "hot-system":
        helps = ["on the cycle below each step leaves some scenario `hot`, so the obligations are handed round "
                 "forever and never all met: let an event on the cycle leave every scenario cold"]
    elif v["kind"] == "blocked-modification":
        helps = ["a modifier's result must not be blocked: restrict the `modify` or the blocking rule"]
    elif v["kind"] == "dead-rule":
        helps = ["its condition is never met in any reachable state: check the thresholds and guards"]
    elif v["kind"] == "stall":
        helps = ["the environment waits for an output event in this state; request one (at run time the episode "
                 "ends as `stalled`)"]
    elif v["kind"] == "livelock":
        helps = ["the cycle below repeats internal events forever and the environment never gets a step (at run "
                 "time the episode ends as `livelock`): let some event on the cycle wait for an input"]
    else:
        helps = []
    rp = v.get("replay")
    if isinstance(rp, dict) and not rp.get("reproduced", True):
        step = rp.get("step")
        where = f" at step {step}" if step is not None else ""
        if rp.get("undecided"):
            notes.append(f"replay could not decide{where}: {rp.get('reason', '')}; this trace may be spurious")
        else:
            notes.append(f"replay diverged{where}: {rp.get('reason', '')}; this trace may be spurious")
    elif v.get("possibly_spurious"):
        notes.append("this trace rests on a z3 `unknown` answer and may be spurious")
    proved = [n for n in v.get("dnn", []) if n["proved"]]
    for n in v.get("dnn", []):
        if n["proved"]:
            notes.append(f"--dnn: step {n['step']}'s input was run through dnn `{n['dnn']}`'s model, which "
                         f"scores it {n['scores']}; the next output step uses those scores")
        else:
            notes.append(f"--dnn: step {n['step']} rests on an output choice of dnn `{n['dnn']}` the network was not "
                         f"shown to make ({n['reason']}); this trace may be spurious")
    if isinstance(rp, dict) and not proved:
        for a in rp.get("assumptions", [])[:3]:
            notes.append(f"the trace assumes: {a}")
    return Diagnostic(v["kind"], "error", v["message"], _span_of(v.get("span"), file), tuple(labels), tuple(notes),
                      tuple(helps), label)


def fingerprint_text(states: int, fp: FingerprintStats, bytes_per_state: float) -> str:
    """The text report's line on what fingerprint mode traded (docs/check.md, "Fingerprint mode")."""
    head = (f"fingerprint mode: {states:,} states kept as {fp.bits}-bit fingerprints ({bytes_per_state:.1f} bytes/state "
            f"in memory; {human_bytes(fp.disk_bytes)} spilled under {printable(fp.spill_dir)}, removed); ")
    if fp.exact:
        return head + "no state can have been missed (each fingerprint is a bijection of a one-word state)"
    return head + f"probability that a state was missed: at most {fp.miss_probability:.2g} (n(n-1)/2^{fp.bits + 1})"


def to_text(rep: Report, sources: Sources) -> str:
    r = rep.result
    ab = rep.abstraction
    blocks: list[str] = []
    for d in rep.warnings:
        blocks.append(render(d, sources, color=False))
    for v in rep.violations:
        lines = [render(violation_diagnostic(v, rep.file), sources, color=False)]
        if v["trace"]:
            lines.append(f"  shortest trace ({len(v['trace'])} event{'s' if len(v['trace']) != 1 else ''}):")
            for k, st in enumerate(v["trace"], 1):
                payload = ", ".join(f"{a}={_fmt(b)}" for a, b in st["payload"].items())
                extra = f"   (a modifier turned {st['selected']} into this)" if "selected" in st else ""
                lines.append(printable(f"    {k:>3}. {st['event']}") + (
                    f"\n           witness: {printable(payload)}" if payload else "") + printable(extra))
        if v.get("cycle"):
            lines.append("  cycle: " + printable(", ".join(v["cycle"])) + " (repeats forever)")
        if v.get("state"):
            lines.append("  state: " + printable(", ".join(f"{k}={s}" for k, s in v["state"].items())))
        blocks.append("\n".join(lines))
    counts = ab.counts()
    data = {k: n for k, n in counts.items() if ab.per_event[k].cubes is not None}
    status = "complete" if r.complete else f"INCOMPLETE (stopped: {r.stop_reason})"
    bound = _stop_json(rep)
    # the rate and the memory per state only once they measure the search, not its start-up
    rate = f", {r.states / r.seconds:,.0f} states/s" if r.seconds > 0 and r.states >= 10_000 else ""
    if r.states >= 10_000:
        rate += f", {r.bytes_per_state:.1f} bytes/state"
    summary = [f"{printable(rep.file)}: {r.states:,} states, {r.transitions:,} transitions, {r.terminal_states} terminal, "
               f"{len(ab.events)} abstract events; {status} in {rep.seconds:.2f} s{rate}"]
    dist = getattr(r, "distributed", None)
    if dist:
        summary += distributed_lines(dist)
    if r.fingerprint is not None:
        summary.append("  " + fingerprint_text(r.states, r.fingerprint, r.bytes_per_state))
    if data:
        summary.append("  abstract events per data-carrying event: "
                       + printable(", ".join(f"{k} {n}" for k, n in data.items())))
    if ab.possibly_spurious:
        summary.append("  note: some z3 queries answered `unknown`; violations may be spurious")
    for msg in (rep.imprecision or ab.imprecise)[:5]:
        summary.append(f"  note: {printable(msg)}")
    if rep.reduced:
        summary.append("  note: counts are of the reduced automata (--reduce), not of the program as written")
    if bound is not None:
        summary.append(f"  note: {printable(bound['message'])}")
        summary.append(f"  help: {printable(bound['help'])}")
    if not rep.violations:
        summary.append("  no violations found" if r.complete else "  no violations in the explored part")
    else:
        kinds: dict[str, int] = {}
        for v in rep.violations:
            kinds[v["kind"]] = kinds.get(v["kind"], 0) + 1
        summary.append("  violations: " + ", ".join(f"{k} {n}" for k, n in kinds.items()))
        spurious = sum(1 for v in rep.violations if v.get("possibly_spurious"))
        if spurious:
            summary.append(f"  note: {spurious} of them possibly spurious (see the notes above); "
                           + ("none is definite" if spurious == len(rep.violations) else "the others are definite"))
    blocks.append("\n".join(summary))
    return "\n\n".join(blocks)


def distributed_lines(dist: dict[str, Any]) -> list[str]:
    """The text report's lines on a distributed search (``stats.distributed``): the exchange, per level
    (the first 20) and in all, and each worker's share, memory and rate."""
    levels = dist["levels"]
    lines = [f"  distributed over {dist['workers']} Ray workers ({printable(dist['ray'])}): "
             f"{human_bytes(dist['exchanged_bytes'])} exchanged in {len(levels)} levels "
             f"({dist['exchanged_bytes_per_state']:g} bytes per state)"]
    shown = ", ".join(human_bytes(lv["routed_bytes"] + lv["distributed_bytes"] + lv["coordinator_bytes"])
                      for lv in levels[:20])
    lines.append(f"    exchanged per level: {shown}" + (f", ... ({len(levels) - 20} more)" if len(levels) > 20 else ""))
    for w in dist["per_worker"]:
        rate = f", {w['states_per_s']:,} states/s" if w.get("states_per_s") else ""
        lines.append(f"    worker {w['worker']} ({printable(str(w['host']))}): {w['states_owned']:,} states owned, "
                     f"{w['states_expanded']:,} expanded{rate}, peak memory {human_bytes(w['peak_rss_bytes'])}")
    return lines


def _fmt(v: object) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def to_sarif(rep: Report) -> dict[str, Any]:
    results = []
    helps: dict[str, str] = {}
    for v in rep.violations:
        sp = v.get("span") or {"file": rep.file, "line": 1, "column": 1}
        loc = {"physicalLocation": {"artifactLocation": {"uri": sp["file"]},
                                    "region": {"startLine": max(1, int(sp["line"])),
                                               "startColumn": max(1, int(sp["column"]))}}}
        d = violation_diagnostic(v, rep.file)
        if d.help:
            helps.setdefault(v["kind"], d.help[0])
        res: dict[str, Any] = {"ruleId": v["kind"], "level": "warning" if v.get("possibly_spurious") else "error",
                               "message": {"text": v["message"] + "".join(f" (note: {n})" for n in d.notes
                                                                         if n.startswith("replay"))},
                               "locations": [loc],
                               "properties": {"possibly_spurious": bool(v.get("possibly_spurious")),
                                              **({"replay": v["replay"]} if "replay" in v else {})}}
        flows = []
        if v["trace"]:
            flows.append({"locations": [{"location": {**loc, "message": {"text": f"step {k}: {st['event']}"}}}
                                        for k, st in enumerate(v["trace"], 1)]})
        if v.get("cycle"):
            flows.append({"locations": [{"location": {**loc, "message": {"text": f"cycle {k}: {ev}"}}}
                                        for k, ev in enumerate(v["cycle"], 1)]})
        if flows:
            res["codeFlows"] = [{"threadFlows": flows}]
        results.append(res)
    kinds = sorted({v["kind"] for v in rep.violations})
    rules = [{"id": k, **({"help": {"text": helps[k]}} if k in helps else {})} for k in kinds]
    bound = _stop_json(rep)
    return sarif_document(results, exit_code=rep.exit_code, success=True, rules=rules,
                          notes=[("warning", bound["message"])] if bound else None)


@dataclass(frozen=True)
class CheckOptions:
    """What the verifier is asked besides the program and its bounds (`bpc check`'s --all, -q, --reduce
    and --dot; the CLI builds it from its command line, a Python caller directly)."""

    collect_all: bool = False         # every violating state, not the first of each kind
    progress: bool = True             # progress lines on stderr
    reduce: bool = False              # merge states with identical behaviour first
    dot_dir: str | None = None        # write the product graph (small programs) as DOT here
    dnn: bool = False                 # --dnn: the networks decide the DNNs' outputs (verify/dnnaware.py)
    dnn_timeout: float = DEFAULT_QUERY_SECONDS   # --dnn-timeout: seconds per network query
    dnn_cache: str | None = None      # --dnn-cache: the folder of the answers kept between checks
    dnn_models: tuple[tuple[str, str], ...] = ()   # --models: (dnn, model file) replacing the binding's model
    dnn_query_cache: QueryCache | None = None      # --models: one answer cache for every model's check
    html: bool = False                # --html: also compute the page's views (verify/html_report.py)
    cluster: Cluster | None = None    # --workers/--ray: the search over Ray actors (verify/distributed.py)
    dnn_off: bool = False             # --no-dnn: black box even where a binding says `check network`
    dnn_clock: QueryClock | None = None   # --dnn-timeout S,TOTAL: the overall query seconds (shared by --models)
    dnn_progress: bool = False        # progress lines for the network queries even without ``progress``
    interrupt_stops: bool = False     # SIGINT ends the check as a bound (exit 3 with what was decided)
    fingerprint: bool = False         # --fingerprint: 64-bit fingerprints in memory, the BFS tree on disk
    spill_dir: str | None = None      # --spill-dir: where fingerprint mode's temporary folder goes


@dataclass
class Outcome:
    """Everything `bpc check` has to say, before any of it is shown or written.

    The CLI writes the SARIF first and prints after, so an output that cannot be written is an exit 2
    before a report was shown, and `--json` prints exactly one document whatever happens."""

    exit_code: int
    doc: dict[str, Any]               # the --json document
    text: str = ""                    # stdout without --json
    errors: str = ""                  # stderr without --json (rendered diagnostics)
    sarif: dict[str, Any] | None = None
    rules: tuple[str, ...] = ()       # the rules and modifiers a dead-rule report could name (`--models`)
    views: dict[str, Any] | None = None   # --html: per-step positions and drawn automata (verify/html_report.py)


def run_check(checked: Checked, sources: Sources, options: CheckOptions, budget: Budget) -> Outcome:
    """The body of `bpc check` after the front end succeeded: the report in every form, nothing printed."""
    file = checked.module.file
    try:
        rep = check_program(checked, collect_all=options.collect_all, progress=options.progress,
                            reduce=options.reduce, dot_dir=options.dot_dir, budget=budget, dnn=options.dnn,
                            dnn_timeout=options.dnn_timeout, dnn_cache=options.dnn_cache,
                            dnn_models=dict(options.dnn_models), dnn_query_cache=options.dnn_query_cache,
                            cluster=options.cluster,
                            dnn_off=options.dnn_off, dnn_clock=options.dnn_clock,
                            dnn_progress=options.dnn_progress, interrupt_stops=options.interrupt_stops,
                            fingerprint=options.fingerprint, spill_dir=options.spill_dir)
    except CompileError as exc:
        return diagnostics_outcome(file, exc.diagnostics, sources)
    except BoundHit as hit:
        return incomplete_outcome(hit)
    doc, text = to_json(rep), to_text(rep, sources)
    if rep.dnn is not None:   # only under --dnn, so every black-box report stays as it was
        doc["dnn"] = rep.dnn.to_json()
        text += "\n\n" + dnn_text(rep.dnn)
    views = None
    if options.html:
        from .html_report import page_views

        views = page_views(rep)
    return Outcome(rep.exit_code, doc, text, sarif=to_sarif(rep), rules=_rule_names(rep.abstraction), views=views)


def _rule_names(ab: Abstraction) -> tuple[str, ...]:
    """The rules and modifiers the dead-rule report looks at (so: those that can be reported dead)."""
    return tuple([a.source for a in ab.automata if a.kind == "rule" and len(a.states) > 1]
                 + [m.source for m in ab.modifiers if any(s.modifies for s in m.states)])


def dnn_text(oracle: NetworkOracle) -> str:
    """The `--dnn` section of the text report: per dnn the model, the queries, and input class ->
    the output choices the network can produce there."""
    lines = ["DNN-aware check (--dnn): the networks decided which outputs each dnn can produce"]
    for u in oracle.uses:
        if not u.used:
            lines.append(f"  dnn `{u.name}`: black box ({printable(u.reason)})")
            continue
        c = u.counts
        lines.append(f"  dnn `{u.name}`: model {printable(str(u.model))} (sha256 {u.sha256}), "
                     f"{sum(c.values())} queries: {c['sat']} sat, {c['unsat']} unsat, {c['unknown']} unknown"
                     + (f", {c['not-asked']} not asked" if c["not-asked"] else "")
                     + (f", {u.cached} from the cache" if u.cached else "")
                     + (f", {u.reused} from cached answers of the same class" if u.reused else "")
                     + f", {u.seconds:.2f} s"
                     + ("" if u.exact else "; tanh network: bounds only, unknowns kept"))
        rows: dict[int, list[str]] = {}
        for (i, k), ans in sorted(u.answers.items()):
            if ans is None or ans.verdict != "unsat":
                mark = "" if ans is not None and ans.verdict == "sat" else " (kept: not decided)"
                rows.setdefault(i, []).append(u.words[(i, k)] + mark)
            else:
                rows.setdefault(i, [])
        for i, outs in sorted(rows.items()):      # one output choice per line: a class may have dozens
            lines.append(f"    {printable(u.labels.get(i, str(i)))}")
            lines.extend("      -> " + printable(o) for o in outs)
            if not outs:
                lines.append("      -> (no output: the class is empty)")
    return "\n".join(lines)


def incomplete_outcome(hit: BoundHit) -> Outcome:
    """A bound hit before a report existed (in the front end, the lowering, the abstraction or the
    search): exit 3 with which bound, where, how to raise it, and the statistics gathered so far; the
    one place its JSON envelope, text and SARIF are made (the CLI wraps a front end's bound in a
    :class:`BoundHit` with no statistics)."""
    bound = bound_json(hit)
    doc = check_envelope(hit.file, "incomplete", EXIT_INCOMPLETE, bound=bound, stats=hit.stats)
    return Outcome(EXIT_INCOMPLETE, doc, bound_text(hit),
                   sarif=sarif_document([], exit_code=EXIT_INCOMPLETE, success=True,
                                        notes=[("warning", bound["message"])]))


def diagnostics_outcome(file: str, diags: Any, sources: Sources) -> Outcome:
    """A program with errors: exit 2, the diagnostics in every form (SARIF results included)."""
    ordered = sorted(diags, key=lambda d: (d.span.file, d.span.line, d.span.column))
    errors = [d for d in ordered if d.severity == "error"]
    code = EXIT_INPUT if errors else EXIT_OK
    doc = check_envelope(file, "error" if errors else "ok", code, diagnostics=errors,
                         warnings=[d for d in ordered if d.severity != "error"])
    text = render_all(ordered, sources) + "\n" if ordered else ""
    return Outcome(code, doc, errors=text, sarif=sarif_from_diagnostics(ordered, code))


_LEVELS = {"error": "error", "warning": "warning", "note": "note"}


def _sarif_location(span: Span) -> dict[str, Any]:
    loc: dict[str, Any] = {"artifactLocation": {"uri": span.file}}
    if span.line > 0:
        region = {"startLine": span.line, "startColumn": max(1, span.column)}
        if span.end_line >= span.line:
            region["endLine"] = span.end_line
            if span.end_column > 0:
                region["endColumn"] = max(1, span.end_column)
        loc["region"] = region
    return {"physicalLocation": loc}


def sarif_from_diagnostics(diags: Any, exit_code: int, *, success: bool = True,
                           message: str | None = None) -> dict[str, Any]:
    """SARIF whose results are diagnostics (a program that does not compile, a usage error): one result
    per diagnostic with its location; a run that could not do its work has `executionSuccessful: false`
    and the reason as a tool notification."""
    results = []
    for d in diags:
        text = d.message + "".join(f" (help: {h})" for h in d.help)
        res: dict[str, Any] = {"ruleId": d.code, "level": _LEVELS.get(d.severity, "error"),
                               "message": {"text": text}, "locations": [_sarif_location(d.span)]}
        related = [{**_sarif_location(lb.span), "message": {"text": lb.message}} for lb in d.labels]
        if related:
            res["relatedLocations"] = [{"id": k, **r} for k, r in enumerate(related)]
        results.append(res)
    return sarif_document(results, exit_code=exit_code, success=success,
                          notes=[("error", message)] if message else [])


def sarif_document(results: list[dict[str, Any]], *, exit_code: int, success: bool,
                   rules: list[dict[str, Any]] | None = None,
                   notes: list[tuple[str, str]] | None = None) -> dict[str, Any]:
    """The SARIF 2.1.0 frame: the tool, one invocation (did it run to the end, its exit code), results."""
    if rules is None:
        rules = [{"id": k} for k in sorted({r["ruleId"] for r in results})]
    invocation: dict[str, Any] = {"executionSuccessful": success, "exitCode": exit_code}
    if notes:
        invocation["toolExecutionNotifications"] = [{"level": lvl, "message": {"text": msg}} for lvl, msg in notes]
    return {"$schema": "https://json.schemastore.org/sarif-2.1.0.json", "version": "2.1.0",
            "runs": [{"tool": {"driver": {"name": "bpc", "rules": rules}}, "invocations": [invocation],
                      "results": results}]}


__all__ = ["BoundHit", "CheckOptions", "Outcome", "check_program", "diagnostics_outcome", "incomplete_outcome",
           "run_check", "sarif_document", "sarif_from_diagnostics", "to_json", "to_text", "to_sarif", "members"]


# ---------------------------------------------------------------- --models: one table over many models


@dataclass(frozen=True)
class ModelRow:
    """One model's line of the `--models` table, read off its single-model report (so the table says
    nothing the per-model JSON does not)."""

    model: str
    outcome: Outcome
    dnn: str                          # the dnn binding the model replaced

    def use(self) -> dict[str, Any] | None:
        """The dnn's part of the report: of the finished check, or what was decided before a bound."""
        doc = self.outcome.doc
        dnns = (doc.get("dnn") or doc.get("stats", {}).get("dnn") or {}).get("dnns", [])
        return next((u for u in dnns if u.get("name") == self.dnn), None)

    def verdict(self) -> str:
        doc = self.outcome.doc
        kinds = sorted({v["kind"] for v in doc.get("violations", [])})   # dead-rule too: it is exit 1
        if doc.get("result") == "error":
            return "error"
        if kinds:
            spurious = all(v.get("possibly_spurious") for v in doc["violations"])
            return "+".join(kinds) + (" (possibly spurious)" if spurious else "")
        if doc.get("result") == "incomplete" and doc.get("bound"):
            return f"incomplete ({doc['bound']['reason']})"
        return "ok" if doc.get("complete") else "incomplete"

    def matters(self) -> str:
        """The rules and modifiers that change this network's decision somewhere: every candidate the
        dead-rule report does not name; "-" when there is none to ask about, "?" when the search was not exhaustive (no dead-rule report)."""
        doc = self.outcome.doc
        if doc.get("result") == "incomplete":
            return "?"                # stopped by a bound: no dead-rule report
        if not self.outcome.rules:
            return "-"                # the program has no rule or modifier to ask about
        if not doc.get("complete") or doc.get("result") == "error":
            return "?"
        dead = {v.get("rule") for v in doc.get("violations", []) if v["kind"] == "dead-rule"}
        live = [r for r in self.outcome.rules if r not in dead]
        return ", ".join(live) if live else "none"

    def witness(self) -> str:
        """The first violation's network input (replayed on the torch model), in short."""
        for v in self.outcome.doc.get("violations", []):
            for n in v.get("dnn", []):
                if n.get("proved") and n.get("dnn") == self.dnn:
                    return " ".join(f"{k}={_short(x)}" for k, x in n["input"].items())
        return ""


def _short(x: Any) -> str:
    if isinstance(x, list):
        return "[" + ",".join(f"{y:.2f}" for y in x) + "]"
    return f"{x:.2f}"


RUN_BOUNDS = ("dnn_total", "interrupted")   # bounds that stop a `--models` run, not only one model's check


def models_exit_code(codes: list[int]) -> int:
    """The worst exit code over the models: usage/input error, then violation, then incomplete."""
    for code in (EXIT_INPUT, EXIT_VIOLATION, EXIT_INCOMPLETE):
        if code in codes:
            return code
    return EXIT_OK


def models_outcome(file: str, rows: list[ModelRow], not_checked: Sequence[str] = ()) -> Outcome:
    """`bpc check --dnn --models GLOB`: the per-model reports in one JSON document and one table.

    ``not_checked``: the models a bound of the whole run (the overall query seconds, SIGINT) left out;
    the last row is then the model it stopped, marked incomplete, and the exit code at least 3."""
    code = models_exit_code([r.outcome.exit_code for r in rows])
    header = ("model", "sha256", "verdict", "sat", "unsat", "unknown", "s", "rules that change its decision",
              "witness input")
    table: list[tuple[str, ...]] = []
    for r in rows:
        u = r.use() or {}
        sha = (u.get("sha256") or "")[:12]
        table.append((printable(Path(r.model).name), sha, r.verdict(), str(u.get("sat", "-")),
                      str(u.get("unsat", "-")), str(u.get("unknown", "-")),
                      f"{u['seconds']:.1f}" if "seconds" in u else "-", printable(r.matters()),
                      printable(r.witness())))
    widths = [max(len(h), *(len(t[k]) for t in table)) for k, h in enumerate(header)] if table else []
    lines = [f"{printable(file)}: {len(rows) + len(not_checked)} models for dnn `{printable(rows[0].dnn)}` "
             "(--models)" if rows
             else f"{printable(file)}: no models"]
    for t in (header, *table):
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(t, widths, strict=True)).rstrip())
    doc: dict[str, Any] = {"file": file, "exit_code": code, "models": [r.outcome.doc for r in rows]}
    if not_checked or (rows and rows[-1].outcome.doc.get("bound", {}).get("reason") in RUN_BOUNDS):
        bound = rows[-1].outcome.doc.get("bound", {}) if rows else {}
        code = code if code in (EXIT_INPUT, EXIT_VIOLATION) else EXIT_INCOMPLETE
        doc["exit_code"] = code
        doc["stopped"] = {"model": rows[-1].model if rows else None, "reason": bound.get("reason"),
                          "message": bound.get("message"), "not_checked": list(not_checked)}
        lines.append(f"  stopped: {printable(str(bound.get('message', 'a bound of the run')))}"
                     + (f" ({printable(Path(rows[-1].model).name)} marked incomplete)" if rows else ""))
        if not_checked:
            lines.append(f"  not checked ({len(not_checked)}): "
                         + ", ".join(printable(Path(p).name) for p in not_checked))
        if bound.get("help"):
            lines.append(f"  help: {printable(bound['help'])}")
    errors = "".join(r.outcome.errors for r in rows)
    return Outcome(code, doc, "\n".join(lines), errors=errors)
