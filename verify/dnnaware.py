"""`bpc check --dnn`: the network itself decides which abstract outputs a DNN can produce per input class.

Why its own module: the black-box check (verify/abstraction.py) lets a classifier DNN, after any
input, take every jointly feasible choice of score classes (one *combination* per table state).  With
``--dnn`` the tables ask :class:`NetworkOracle` instead, once per (input class, combination): the
input class becomes a union of regions over the model's inputs (verify/nn/region.py), the
combination a :class:`~bpc.verify.nn.query.Condition` on the softmax scores, and the query engine
(verify/nn/solve.py) answers.  A combination is dropped only on ``unsat``; ``unknown`` keeps it and
marks it, so a violation resting on it is "possibly spurious"; ``sat`` carries an input replayed on
the torch model, which the report puts into the trace (verify/report.py).

What is covered: classifier DNNs whose model file loads as an MLP (verify/nn/network.py) and whose
score predicates are thresholds (``a.score < 0.2``).  Everything else (a regression output, another
network shape, a class with terms outside linear arithmetic) stays a black box, and the report says
why.  ``select argmax`` is covered only through the score classes: which action the argmax picks
among the enabled ones is still the checker's free choice (see docs/check.md).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..compiler.budget import Budget, Exhausted
from ..compiler.diagnostics import CompileError, error
from ..compiler.errors import InputError, UsageError
from ..compiler.ir import Program
from ..compiler.program import CheckMode
from ..compiler.types import VecT
from .abstraction import ComboLiterals, _box
from .nn.query import Condition, Op, Region, Threshold

if TYPE_CHECKING:     # the solver loads the model reader (bpc.runtime.dnn): only when a network is asked
    from .nn.cache import QueryCache
    from .nn.solve import Answer

DEFAULT_QUERY_SECONDS = 10.0
HARD_SECONDS = 1.0          # a query that takes longer is "hard" in the progress lines and the report
PROGRESS_SECONDS = 2.0      # at most one progress line this often, as the search does


@dataclass
class QueryClock:
    """The overall seconds the network queries may take (`--dnn-timeout S,TOTAL`), shared by every check
    of one command (`--models` hands one clock to each model's check, so TOTAL bounds the whole run).

    Why its own bound: `--timeout` bounds one check, the per-query seconds one query; a long run over
    many models needs a bound on the expensive part that stops cleanly with what was decided."""

    total: float | None = None
    spent: float = 0.0

    def left(self) -> float | None:
        return None if self.total is None else self.total - self.spent


def total_exhausted(clock: QueryClock, dnn: str) -> Exhausted:
    """The bound hit when the overall query seconds are spent (exit 3, with what was decided)."""
    return Exhausted("dnn_total", f"deciding the outputs of dnn `{dnn}` (--dnn)",
                     f"the overall network query time of {clock.total:g} s (--dnn-timeout S,TOTAL) was spent "
                     f"while deciding the outputs of dnn `{dnn}`",
                     "raise TOTAL in --dnn-timeout S,TOTAL, or keep the answers with --dnn-cache DIR and run again")


class NoNetworkError(UsageError):
    """`--dnn` was asked for, but no dnn of the program has a network the checker can read (exit 2:
    the user asked for a check that cannot be made, so a black-box verdict would answer another question)."""


@dataclass
class DnnUse:
    """One dnn binding under `--dnn`: the model it used (or why it stayed a black box), what was asked
    and answered, and the table input class -> producible combinations."""

    name: str
    model: str | None
    sha256: str | None = None
    reason: str = ""                  # why it stays a black box ("" when the network is used)
    exact: bool = True                # False for tanh networks: bounds only
    seconds: float = 0.0
    counts: dict[str, int] = field(default_factory=lambda: {"sat": 0, "unsat": 0, "unknown": 0, "not-asked": 0})
    # (input class id, combination index) -> the answer (None: not asked, kept)
    answers: dict[tuple[int, int], Answer | None] = field(default_factory=dict)
    words: dict[tuple[int, int], str] = field(default_factory=dict)     # the combination, in words
    why_kept: dict[tuple[int, int], str] = field(default_factory=dict)
    input_fields: tuple[tuple[str, int | None], ...] = ()               # model input order: (field, index)
    labels: dict[int, str] = field(default_factory=dict)                # input class id -> its words
    cached: int = 0                   # answers taken from --dnn-cache
    solved: int = 0                   # answers the engine computed (not from the cache)
    reused: int = 0                   # answered from other cached answers of the class (nn/reuse.py)
    hard: int = 0                     # queries that took over HARD_SECONDS

    @property
    def used(self) -> bool:
        return not self.reason

    def unsure(self, input_id: int, combo: int) -> bool:
        """Whether the combination is kept without a proof that the network produces it."""
        ans = self.answers.get((input_id, combo))
        return (input_id, combo) in self.answers and (ans is None or ans.verdict != "sat")

    def to_json(self) -> dict[str, Any]:
        rows: dict[int, list[dict[str, Any]]] = {}
        for (i, c), ans in sorted(self.answers.items()):
            rows.setdefault(i, []).append({
                "outputs": self.words[(i, c)], "verdict": ans.verdict if ans is not None else "not-asked",
                "producible": ans is None or ans.verdict != "unsat",
                **({"witness": list(ans.witness)} if ans is not None and ans.witness else {}),
                **({"reason": self.why_kept[(i, c)]} if (i, c) in self.why_kept else {})})
        return {"name": self.name, "model": self.model, "sha256": self.sha256, "used": self.used,
                "reason": self.reason or None, "exact": self.exact, "queries": sum(self.counts.values()),
                **self.counts, "cached": self.cached, "reused": self.reused, "solved": self.solved, "hard": self.hard, "seconds": round(self.seconds, 3),
                "classes": [{"input": self.labels.get(i, str(i)), "outputs": r} for i, r in sorted(rows.items())]}


@dataclass
class _Net:
    """A loaded network and what the queries need of its binding."""

    use: DnnUse
    solver: Any
    inputs: tuple[str, ...]           # the class variables' keys in model input order ("lidar[0]", "heading")
    labels: tuple[Any, ...]           # the classifier's enum values in output order
    regions: dict[int, list[Region] | str] = field(default_factory=dict)   # per input class (str: why none)


class NetworkOracle:
    """The :class:`~bpc.verify.abstraction.DnnOracle` of `bpc check --dnn` (see the module docstring)."""

    def __init__(self, program: Program, *, query_seconds: float = DEFAULT_QUERY_SECONDS,
                 budget: Budget | None = None, progress: bool = False, cache_dir: str | None = None,
                 models: Mapping[str, str] | None = None, cache: QueryCache | None = None,
                 force: bool = True, clock: QueryClock | None = None) -> None:
        """``models`` replaces the model file of the dnns it names (`--models`); ``cache``, when given, is
        shared with other checks (`--models` shares one across the models: its keys start with the model's
        sha256, so two models share an answer only when their files are the same).

        ``force`` (`--dnn`): every dnn but those whose binding says `check blackbox` is checked against
        its network, and none readable is an error; without it only the bindings that say `check
        network` are, and such a binding whose network cannot be read is an error at its `check`.
        ``clock``: the overall query seconds, shared with other checks (a fresh unbounded one if None)."""
        from ..runtime.plan import build_plan
        from .nn.cache import QueryCache

        self.cache = cache if cache is not None else QueryCache(Path(cache_dir) if cache_dir else None)

        self.cache_warnings: list[str] = []     # what this check's cache dropped, in the JSON report
        self._warn_cache()
        self.clock = clock if clock is not None else QueryClock()
        self.program = program
        self.query_seconds = query_seconds
        self.budget = budget
        self.progress = progress
        self.uses: list[DnnUse] = []
        self._next_progress = 0.0
        self._asking: tuple[str, str, str, float] | None = None     # the query being solved, for progress
        self._nets: dict[str, _Net] = {}
        plans = {d.name: d for d in build_plan(program).dnns}
        models = models or {}
        refused = []
        for d in program.dnns:
            model = models.get(d.name, d.model)
            use = DnnUse(d.name, model)
            self.uses.append(use)
            if d.check is CheckMode.BLACKBOX:
                use.reason = "its binding says `check blackbox`"
                continue
            if not force and d.check is not CheckMode.NETWORK:
                use.reason = "no `check network` in its binding and no --dnn"
                continue
            try:
                self._nets[d.name] = self._load(d, model, plans[d.name], use)
            except InputError as exc:
                use.reason = str(exc)
                if not force and d.check_span is not None:
                    refused.append(error(
                        "dnn-check", f"dnn `{d.name}` says `check network`, but its network cannot be checked: "
                        f"{exc}", d.check_span, label="DNN-aware by default",
                        help="give it a classifier MLP of Linear and ReLU/tanh layers, write `check blackbox`, "
                        "or run `bpc check --no-dnn` for the black-box check"))
        if refused:
            raise CompileError(refused)
        if not self._nets:
            why = "; ".join(f"`{u.name}`: {u.reason}" for u in self.uses) or "the program has no dnn binding"
            raise NoNetworkError(f"--dnn: no dnn of this program can be checked against its network ({why})",
                                 help="DNN-aware checking needs a classifier dnn whose model is an MLP of Linear "
                                 "and ReLU/tanh layers; drop --dnn for the black-box check")

    def _load(self, d: Any, model: str | None, plan: Any, use: DnnUse) -> _Net:
        from ..runtime.dnn import resolve_model_path
        from .nn.network import load_mlp
        from .nn.solve import Solver

        if d.classifier is None:
            raise InputError("its output is not a classifier (only classifier outputs are checked "
                             "against the network)")
        if not model:
            raise InputError("it names no model file")
        path = resolve_model_path(model, self.program.file)
        net = load_mlp(path, plan)
        use.sha256 = net.sha256
        use.exact = net.activation == "relu"
        info = self.program.events[d.input]
        types = {f.name: f.type for f in info.fields}
        keys: list[str] = []
        order: list[tuple[str, int | None]] = []
        for name in plan.input_fields:
            t = types[name]
            if isinstance(t, VecT):
                keys += [f"{name}[{k}]" for k in range(t.size)]
                order += [(name, k) for k in range(t.size)]
            else:
                keys.append(name)
                order.append((name, None))
        use.input_fields = tuple(order)
        out_info = self.program.events[d.outputs[0]]
        label_t = next(f.type for f in out_info.fields if f.name == d.classifier.label)
        from ..compiler.types import EnumVal
        labels = tuple(EnumVal(label_t.name, m) for m in label_t.members)
        return _Net(use, Solver(net, on_batch=self._on_box), tuple(keys), labels)

    # ---------------------------------------------------------------- DnnOracle

    @staticmethod
    def wanted(program: Program, *, on: bool, off: bool) -> bool:
        """Whether `bpc check` runs DNN-aware: `--dnn` (``on``), or a binding that says `check network`
        unless `--no-dnn` (``off``)."""
        return on or (not off and any(d.check is CheckMode.NETWORK for d in program.dnns))

    def covers(self, dnn: str) -> bool:
        return dnn in self._nets

    def producible(self, alpha: Any, dnn: str, input_id: int, combo: int, ids: tuple[int, ...],
                   literals: ComboLiterals) -> bool:
        net = self._nets[dnn]
        use = net.use
        key = (input_id, combo)
        use.labels[input_id] = alpha.events[input_id].label
        use.words[key] = ", ".join(alpha.events[i].label for i in ids)
        regions = self._regions(alpha, net, input_id)
        cond = _condition(net.labels, literals)
        if isinstance(regions, str) or cond is None:
            use.answers[key] = None
            use.counts["not-asked"] += 1
            use.why_kept[key] = regions if isinstance(regions, str) else \
                "a score predicate is not a threshold `score op constant`"
            return True
        if self.budget is not None:
            self.budget.check(f"deciding the outputs of dnn `{dnn}` (--dnn)")
        total_left = self.clock.left()
        if total_left is not None and total_left <= 0:
            raise total_exhausted(self.clock, dnn)
        seconds = self.query_seconds
        for left in (self.budget.remaining() if self.budget is not None else None, total_left):
            if left is not None:
                seconds = max(0.01, min(seconds, left))
        t0 = time.perf_counter()
        assert use.sha256 is not None
        parts: list[Region] = regions
        got = self.cache.get(use.sha256, parts, cond, check=lambda a: net.solver.replay(parts, cond, a))
        self._warn_cache()
        if got is None and (got := self._reuse(net, parts, cond)) is not None:
            use.reused += 1
            self.cache.put(use.sha256, parts, cond, got)
            ans = got
        elif got is not None:
            use.cached += 1
            ans = got
        else:
            from .nn.solve import Budget as QueryBudget

            self._asking = (dnn, use.labels[input_id], use.words[key], time.monotonic())
            try:
                ans = net.solver.decide_any(regions, cond, QueryBudget(seconds=seconds, leaf_seconds=min(5.0, seconds)))
            finally:
                self._asking = None
            self.cache.put(use.sha256, regions, cond, ans)
        took = time.perf_counter() - t0
        self.clock.spent += took
        use.seconds += took
        use.solved += got is None
        use.hard += took > HARD_SECONDS
        use.answers[key] = ans
        use.counts[ans.verdict] += 1
        if ans.verdict == "unknown":
            use.why_kept[key] = ans.reason or "undecided within --dnn-timeout"
        self._progress_line(use)
        return ans.verdict != "unsat"

    def _reuse(self, net: _Net, parts: list[Region], cond: Condition) -> Answer | None:
        """The query answered from the cache's answers of the same model and class (verify/nn/reuse.py):
        a cached witness whose torch scores satisfy ``cond``, or the cached unsat conditions covering it."""
        from .nn.reuse import covered, parse_condition
        from .nn.solve import Answer

        assert net.use.sha256 is not None
        pool = self.cache.of_class(net.use.sha256, parts)
        if not pool:
            return None
        for _, a in pool:
            if a.verdict == "sat" and (w := net.solver.replay(parts, cond, a)) is not None:
                return replace(w, reason="a witness cached for this class", boxes=0, leaves=0, seconds=0.0)
        unsat = [c for text, a in pool if a.verdict == "unsat" and (c := parse_condition(text)) is not None]
        # conditions of one threshold are disjoint cells: only another threshold's cells can cover this one
        if any(_thresholds(c) != _thresholds(cond) for c in unsat) and net.solver.net.output == "softmax" \
                and covered(cond, unsat, net.solver.net.n_out):
            return Answer("unsat", reason="covered by unsat answers cached for this class")
        return None

    def _progress_line(self, use: DnnUse, open_query: str = "") -> None:
        """At most every ~2 s on stderr: the queries done, how many were hard (over 1 s) and are still
        open (unknown), the mean time per query, and the query being solved when it is a long one."""
        if not self.progress or time.monotonic() < self._next_progress:
            return
        self._next_progress = time.monotonic() + PROGRESS_SECONDS
        c = use.counts
        done = sum(c.values())
        per = use.seconds / done if done else 0.0
        total = f" of {self.clock.total:g}" if self.clock.total is not None else ""
        sys.stderr.write(f"bpc: dnn `{use.name}`: {done} queries ({c['sat']} sat, {c['unsat']} unsat, "
                         f"{c['unknown']} unknown, {use.cached} cached), {use.hard} hard (> {HARD_SECONDS:g} s), "
                         f"{per:.2f} s per query, {self.clock.spent:.1f}{total} s{open_query}\n")
        sys.stderr.flush()

    def _on_box(self, boxes: int) -> None:
        """Called by the solver between batches: a progress line naming a query open for long."""
        if self._asking is None or not self.progress:
            return
        dnn, label, words, since = self._asking
        if time.monotonic() - since < PROGRESS_SECONDS:
            return
        from ..compiler.safeio import printable

        use = self.use_of(dnn)
        if use is not None:
            self._progress_line(use, f"; open: {printable(label)} -> {printable(words)} "
                                     f"({time.monotonic() - since:.0f} s, {boxes:,} boxes)")

    def _warn_cache(self) -> None:
        """The cache's new warnings (entries dropped, a file not read) on stderr, each once: a dropped
        entry is solved again, so this is never an error, but the user should know the folder changed."""
        from ..compiler.safeio import printable

        while self.cache.shown < len(self.cache.warnings):
            text = self.cache.warnings[self.cache.shown]
            self.cache.shown += 1
            self.cache_warnings.append(text)
            sys.stderr.write(f"bpc: warning: --dnn-cache: {printable(text)}\n")
            sys.stderr.flush()

    def _regions(self, alpha: Any, net: _Net, input_id: int) -> list[Region] | str:
        if input_id in net.regions:
            return net.regions[input_id]
        from .nn.region import RegionError, regions_of

        ev = alpha.events[input_id]
        formula, fresh, finite = alpha.class_formula(input_id, prefix=f"nn{input_id}")
        box = _box(alpha.per_event[ev.event].info)
        lo: list[float] = []
        hi: list[float] = []
        xs = []
        out: list[Region] | str
        for key in net.inputs:
            if key in finite:       # a finite field the model reads: its value in this class
                v = finite[key]
                if not isinstance(v, bool | int | Fraction):
                    net.regions[input_id] = out = f"the model reads the non-numeric field `{key}`"
                    return out
                lo.append(float(v))
                hi.append(float(v))
                xs.append(fresh.get(key))
                continue
            b = box.get(key)
            if b is None or b[0] is None or b[1] is None or key not in fresh:
                net.regions[input_id] = out = f"the model input `{key}` has no bounded declared domain"
                return out
            lo.append(float(b[0]))
            hi.append(float(b[1]))
            xs.append(fresh[key])
        import z3

        xs = [x if x is not None else z3.Real(f"nn{input_id}:#unused{k}") for k, x in enumerate(xs)]
        try:
            out = regions_of(formula, xs, lo, hi)
        except RegionError as exc:
            out = f"the class has no exact linear form ({exc})"
        net.regions[input_id] = out
        return out

    # ---------------------------------------------------------------- traces

    def use_of(self, dnn: str) -> DnnUse | None:
        return next((u for u in self.uses if u.name == dnn), None)

    def witness(self, dnn: str, input_id: int, combo: int) -> tuple[dict[str, Any], list[float]] | None:
        """The payload fields a sat answer's input gives the dnn's input event, and the torch scores."""
        use = self.use_of(dnn)
        if use is None:
            return None
        ans = use.answers.get((input_id, combo))
        if ans is None or ans.verdict != "sat" or ans.witness is None or ans.outputs is None:
            return None
        payload: dict[str, Any] = {}
        for (name, k), x in zip(use.input_fields, ans.witness, strict=True):
            value = Fraction(float(x))
            if k is None:
                payload[name] = value
            else:
                payload.setdefault(name, []).append(value)
        return {n: tuple(v) if isinstance(v, list) else v for n, v in payload.items()}, list(ans.outputs)

    def labels_of(self, dnn: str) -> tuple[Any, ...]:
        return self._nets[dnn].labels if dnn in self._nets else ()

    def save(self) -> None:
        """Write the answers to ``--dnn-cache`` (when given; ``OutputError`` when it cannot be written)."""
        self.cache.save()

    def to_json(self) -> dict[str, Any]:
        return {"mode": "dnn-aware", "query_seconds": self.query_seconds, "dnns": [u.to_json() for u in self.uses],
                **({"cache_warnings": list(self.cache_warnings)} if self.cache_warnings else {})}


_FLIP: dict[str, Op] = {"<": ">=", "<=": ">", ">": "<=", ">=": "<"}
_MIRROR: dict[str, Op] = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}


def _thresholds(cond: Condition) -> frozenset[float]:
    return frozenset(a.t for a in cond.atoms if isinstance(a, Threshold))


def _condition(labels: tuple[Any, ...], literals: ComboLiterals) -> Condition | None:
    """The combination as a condition on the scores (``y_k op t`` per literal), or None when a literal
    is not a threshold on one score."""
    import z3

    atoms: list[Threshold] = []
    for value, var, lits in literals:
        if value not in labels:
            return None
        k = labels.index(value)
        for pred, sign in lits:
            if z3.is_lt(pred):
                op: Op = "<"
            elif z3.is_le(pred):
                op = "<="
            elif z3.is_gt(pred):
                op = ">"
            elif z3.is_ge(pred):
                op = ">="
            else:
                return None
            lhs, rhs = pred.arg(0), pred.arg(1)
            if lhs.eq(var) and z3.is_rational_value(rhs):
                t = rhs
            elif rhs.eq(var) and z3.is_rational_value(lhs):
                t, op = lhs, _MIRROR[op]
            else:
                return None
            if not sign:
                op = _FLIP[op]
            atoms.append(Threshold(k, op, float(Fraction(t.as_fraction()))))
    return Condition(tuple(atoms))


__all__ = ["DEFAULT_QUERY_SECONDS", "DnnUse", "NetworkOracle", "NoNetworkError"]
