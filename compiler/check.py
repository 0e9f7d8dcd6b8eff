"""Name resolution, types and the paper's conventions: AST -> checked program.

The checker reports every problem it can find in one pass (it does not stop at the first), then
raises :class:`CompileError` if any was an error.  It never evaluates user text: constants are
folded by :func:`bpc.compiler.semantics.fold`, a small interpreter over the AST; the records it
produces are in :mod:`bpc.compiler.program`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from difflib import get_close_matches
from fractions import Fraction

from . import ast as A
from .diagnostics import CompileError, Diagnostic, Label, Span, did_you_mean, error, warning
from .program import (
    SCORE_FIELD,
    Binding,
    BindingKind,
    Checked,
    CheckMode,
    Classifier,
    Direction,
    DnnInfo,
    EventInfo,
    FieldInfo,
    Scope,
    Select,
    Strategy,
)
from .semantics import BUILTINS, FoldError, FoldErrorKind, as_value, fold, show
from .types import (
    BoolT,
    EnumT,
    EnumVal,
    EventT,
    IntT,
    RealT,
    StrT,
    Type,
    Value,
    VecT,
    contains,
    is_finite,
    is_numeric,
)

DNN_OPTIONS = {"model": "a model path string", "select": "`sample` or `argmax`",
               "layers": "layer widths, e.g. `layers 9, 32, 32, 3`",
               "activation": "`relu` or `tanh`", "output": "`softmax`, `tanh` or `linear`",
               "inputs": "the input event's fields the model reads, in order (default: all of them)",
               "check": "how `bpc check` treats it: `network` (DNN-aware by default) or `blackbox`"}
STRATEGIES = tuple(Strategy)

VECTOR_LIMIT = 1 << 16   # elements of one `real[K]` field: each is a model input and a z3 variable



# ---------------------------------------------------------------- checked program

class Checker:
    def __init__(self, module: A.Module, overrides: Mapping[str, Value]):
        self.module = module
        self.overrides = {k: as_value(v) for k, v in overrides.items()}
        self.diags: list[Diagnostic] = []
        self.consts: dict[str, Value] = {}
        self.const_types: dict[str, Type] = {}
        self.enums: dict[str, EnumT] = {}
        self.events: dict[str, EventInfo] = {}
        self.sets: dict[str, tuple[A.Pattern, ...]] = {}
        self.dnn_outputs: dict[str, str] = {}
        self.dnn_output_spans: dict[str, Span] = {}
        self.globals: dict[str, Span] = {}
        self.scenario_kind = "scenario"
        self.strategy = Strategy.UNIFORM
        self.priority_warned = False
        self.loop_depth = 0
        self.bad_consts: set[str] = set()          # constants whose value is in error (reported once)
        self.reported_set_cycles: set[str] = set()

    # -- helpers
    def err(self, code: str, msg: str, span: Span, **kw: object) -> None:
        self.diags.append(error(code, msg, span, **kw))  # type: ignore[arg-type]

    def warn(self, code: str, msg: str, span: Span, **kw: object) -> None:
        self.diags.append(warning(code, msg, span, **kw))  # type: ignore[arg-type]

    def declare_global(self, name: str, span: Span, what: str) -> bool:
        if name in self.globals:
            self.err("duplicate", f"{what} `{name}` is already declared", span, label="declared again here",
                     labels=[Label(self.globals[name], "first declared here")],
                     help="names are global: rename one of them")
            return False
        self.globals[name] = span
        return True

    def const_env(self) -> dict[str, Value]:
        return dict(self.consts)

    def fold_in(self, e: A.Expr, env: Mapping[str, Value], what: str) -> Value | None:
        """The value of a constant expression, or None after reporting why it has none."""
        try:
            return fold(e, env, self.enums)
        except FoldError as exc:
            if exc.name is not None and exc.name in self.bad_consts:
                return None                         # already reported at the constant
            if exc.kind == FoldErrorKind.ARITH:
                problem = "too large to compute" if "too large" in str(exc) else f"undefined: {exc}"
                self.err("arith", f"{what} is {problem}", exc.span, label=str(exc))
                return None
            before = len(self.diags)
            if exc.kind == FoldErrorKind.TYPE or (exc.name is not None and exc.name not in self.events):
                self.expr_type(e, Scope())          # explains unknown names, functions, arity
            if len(self.diags) == before:
                self.err("not-constant", f"{what} must be a constant: {exc}", exc.span,
                         help="use numbers, `const` names, enum members and arithmetic; "
                         "events and local variables have no value at compile time")
        except TypeError:
            before = len(self.diags)
            self.expr_type(e, Scope())
            if len(self.diags) == before:
                self.err("type", f"{what} is not a valid constant expression", e.span)
        return None

    def fold_int(self, e: A.Expr, env: Mapping[str, Value], what: str) -> int | None:
        v = self.fold_in(e, env, what)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            self.err("type", f"{what} must be an integer, found `{show(v)}`", e.span)
            return None
        return v

    def fold_num(self, e: A.Expr, env: Mapping[str, Value], what: str) -> Fraction | None:
        v = self.fold_in(e, env, what)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | Fraction):
            self.err("type", f"{what} must be a number, found `{show(v)}`", e.span)
            return None
        return Fraction(v)

    # -- declarations
    def run(self) -> Checked:
        decls = self.module.decls
        strategy = Strategy.UNIFORM
        environment: str | None = None
        for d in decls:
            if isinstance(d, A.EnumDecl):
                self.check_enum(d)
        for d in decls:
            if isinstance(d, A.Const):
                self.declare_global(d.name, d.name_span, "constant")
        consts = [d for d in decls if isinstance(d, A.Const)]
        failed = self.fold_consts(consts)
        known = {d.name: d for d in consts}
        for name in self.overrides:
            if name not in known:
                labels = [Label(known[c].name_span, "a constant with a similar name")
                          for c in get_close_matches(name, sorted(known), n=1, cutoff=0.6)]
                listing = ("its constants are " + ", ".join(f"`{k}`" for k in sorted(known))) if known else \
                    "it declares no constants (`const NAME = VALUE`)"
                self.err("unknown-const", f"`--set {name}=...`: this program has no constant `{name}`",
                         _file_span(self.module.file), labels=labels,
                         help=did_you_mean(name, known) or [listing])
        for d in decls:
            if isinstance(d, A.EventDecl):
                self.check_event(d)
        self.check_const_types(consts, failed)
        for d in decls:
            if isinstance(d, A.Strategy):
                if d.name not in STRATEGIES:
                    self.err("unknown-strategy", f"unknown strategy `{d.name}`", _tail_span(d.span, d.name),
                             help=did_you_mean(d.name, STRATEGIES) or ["use `strategy uniform` or `strategy priority`"])
                strategy = Strategy(d.name) if d.name in STRATEGIES else Strategy.UNIFORM
                self.strategy = strategy
            elif isinstance(d, A.Environment):
                environment = d.name
        for d in decls:
            if isinstance(d, A.SetDecl) and self.declare_global(d.name, d.name_span, "set"):
                self.sets[d.name] = d.patterns
        for d in decls:
            if isinstance(d, A.SetDecl):
                self.check_patterns(d.patterns, Scope(), "set", seen_sets=(d.name,))
        dnns = [self.check_dnn(d) for d in decls if isinstance(d, A.DnnDecl)]
        scenarios: list[A.ScenarioDecl] = []
        rules: list[A.RuleDecl] = []
        for d in decls:
            if isinstance(d, A.ScenarioDecl):
                if self.declare_global(d.name, d.name_span, d.kind):
                    self.check_scenario(d)
                    scenarios.append(d)
            elif isinstance(d, A.RuleDecl):
                if self.declare_global(d.name, d.name_span, "rule"):
                    self.check_rule(d)
                    rules.append(d)
        errors = [d for d in self.diags if d.severity == "error"]
        if errors:
            raise CompileError(self.diags)
        return Checked(self.module, dict(self.consts), dict(self.enums), dict(self.events), dict(self.sets),
                       tuple(scenarios), tuple(rules), tuple(x for x in dnns if x is not None), strategy,
                       environment, tuple(self.diags), dict(self.overrides))

    def fold_consts(self, consts: list[A.Const]) -> dict[str, FoldError | None]:
        """Fold the constants, in any order (until no progress); returns those that failed, and why."""
        failed: dict[str, FoldError | None] = {}      # name -> why it could not be folded
        pending = list(consts)
        while pending:
            progress = False
            for d in list(pending):
                if d.name in self.overrides:
                    self.consts[d.name] = self.overrides[d.name]
                    pending.remove(d)
                    progress = True
                    continue
                try:
                    self.consts[d.name] = fold(d.value, self.consts, self.enums)
                except FoldError as exc:
                    if exc.kind == FoldErrorKind.NOT_CONSTANT and exc.name is not None and \
                            any(p.name == exc.name for p in pending):
                        continue                    # it needs a constant not folded yet
                    failed[d.name] = exc
                except TypeError:
                    failed[d.name] = None           # the type check below explains it
                else:
                    pending.remove(d)
                    progress = True
                    continue
                pending.remove(d)
                progress = True
            if not progress:
                self.report_const_cycles(pending)
                for d in pending:
                    failed.setdefault(d.name, FoldError("cycle", d.value.span, FoldErrorKind.CYCLE))
                break
        for d in consts:
            if d.name in failed:
                self.bad_consts.add(d.name)
                self.consts.setdefault(d.name, 0)
        for name, v in self.consts.items():
            if name not in self.bad_consts:
                self.const_types[name] = _type_of_value(v, self.enums)
        return failed

    def check_const_types(self, consts: list[A.Const], failed: dict[str, FoldError | None]) -> None:
        """Type-check every constant's value; explain the ones that could not be folded."""
        by_name = {d.name: d for d in consts}
        for d in consts:
            before = len(self.diags)
            if d.name in self.overrides:
                self.check_override(d)
                continue
            t = self.expr_type(d.value, Scope())
            reported = len(self.diags) > before
            why = failed.get(d.name)
            if d.name in failed and not reported and why is not None and why.kind != FoldErrorKind.CYCLE:
                if why.kind == FoldErrorKind.ARITH:
                    what = "too large to compute" if "too large" in str(why) else f"undefined: {why}"
                    self.err("arith", f"the value of constant `{d.name}` is {what}", why.span, label=str(why))
                elif why.name is not None and why.name in self.bad_consts and why.name in by_name:
                    pass                            # the constant it uses is already reported
                else:
                    self.err("not-constant", f"the value of constant `{d.name}` is not a constant: {why}",
                             why.span, help="a constant is built from numbers, `true`/`false`, enum members, "
                             "other constants, arithmetic and `min max abs exp log clip`")
                self.bad_consts.add(d.name)
            elif t is not None and isinstance(t, StrT | EventT | VecT):
                self.err("type", f"a constant is a number, a bool or an enum member; `{d.name}` is `{t}`",
                         d.value.span)

    def report_const_cycles(self, pending: list[A.Const]) -> None:
        """Constants that (directly or not) are defined in terms of themselves."""
        names = {d.name: d for d in pending}
        deps = {d.name: [n for n in _names_in(d.value) if n in names] for d in pending}
        reported: set[str] = set()
        for start in names:
            if start in reported:
                continue
            path = [start]
            seen = {start}
            while deps[path[-1]]:
                nxt = deps[path[-1]][0]
                if nxt in seen:
                    cycle = path[path.index(nxt):]
                    if not reported & set(cycle):
                        first = names[cycle[0]]
                        chain = " -> ".join(f"`{n}`" for n in cycle + [cycle[0]])
                        labels = [Label(names[n].name_span, f"`{n}` is defined here") for n in cycle[1:]]
                        self.err("const-cycle", f"constant `{first.name}` is defined in terms of itself: {chain}",
                                 first.name_span, label="defined in terms of itself", labels=labels,
                                 help="give one of them a value that does not use the others")
                    reported |= set(cycle)
                    break
                path.append(nxt)
                seen.add(nxt)

    def check_override(self, d: A.Const) -> None:
        """`--set NAME=VALUE` must keep the constant's kind (a number stays a number)."""
        v = self.overrides[d.name]
        try:
            declared = fold(d.value, {k: x for k, x in self.consts.items() if k != d.name}, self.enums)
        except (FoldError, TypeError):
            return
        if isinstance(declared, bool) != isinstance(v, bool):
            want = "`true` or `false`" if isinstance(declared, bool) else "a number"
            self.err("override", f"`--set {d.name}={show(v)}`: constant `{d.name}` is {want}", _file_span(self.module.file),
                     labels=[Label(d.name_span, f"declared as `{show(declared)}` here")],
                     help=f"give {want}, e.g. `--set {d.name}={show(declared)}`")

    def check_enum(self, d: A.EnumDecl) -> None:
        if not self.declare_global(d.name, d.name_span, "enum"):
            return
        seen: dict[str, Span] = {}
        for m, sp in zip(d.members, d.member_spans, strict=True):
            if m in seen:
                self.err("duplicate", f"enum `{d.name}` lists `{m}` twice", sp,
                         labels=[Label(seen[m], "first listed here")])
            seen[m] = sp
        self.enums[d.name] = EnumT(d.name, tuple(dict.fromkeys(d.members)))

    def resolve_type(self, t: A.TypeExpr, what: str) -> Type | None:
        env = self.const_env()
        if isinstance(t, A.BoolType):
            return BoolT()
        if isinstance(t, A.IntType):
            lo = self.fold_int(t.lo, env, f"the lower bound of {what}")
            hi = self.fold_int(t.hi, env, f"the upper bound of {what}")
            if lo is None or hi is None:
                return None
            if lo > hi:
                self.err("empty-range", f"the range {lo}..{hi} of {what} is empty", t.span,
                         help="write the lower bound first: `int LO..HI`")
                return None
            return IntT(lo, hi)
        if isinstance(t, A.RealType):
            rlo = self.fold_num(t.lo, env, f"the lower bound of {what}") if t.lo is not None else None
            rhi = self.fold_num(t.hi, env, f"the upper bound of {what}") if t.hi is not None else None
            if rlo is not None and rhi is not None and rlo > rhi:
                self.err("empty-range", f"the range {show(rlo)}..{show(rhi)} of {what} is empty", t.span,
                         help="write the lower bound first: `real LO..HI`")
                return None
            if t.size is not None:
                size = self.fold_int(t.size, env, f"the length of {what}")
                if size is None:
                    return None
                if size < 1:
                    self.err("empty-range", f"{what} is a vector of length {size}; a vector needs at least one element",
                             t.size.span, help="write `real[K]` with K >= 1")
                    return None
                if size > VECTOR_LIMIT:
                    self.err("too-large", f"{what} is a vector of length {size:,}; bpc takes at most "
                             f"{VECTOR_LIMIT:,} elements", t.size.span,
                             help="flatten fewer values into one event, or split them over several fields")
                    return None
                return VecT(size, rlo, rhi)
            return RealT(rlo, rhi)
        if isinstance(t, A.NamedType):
            if t.name in self.enums:
                return self.enums[t.name]
            if t.name in ("float", "number", "double"):
                self.err("unknown-type", f"unknown type `{t.name}`", t.span, help="use `real` (exact rationals)")
                return None
            if t.name in ("integer",):
                self.err("unknown-type", f"unknown type `{t.name}`", t.span, help="use `int LO..HI`")
                return None
            self.err("unknown-type", f"unknown type `{t.name}`", t.span,
                     help=did_you_mean(t.name, list(self.enums)) or
                     ["field types are `bool`, `int LO..HI`, an enum name, `real`, `real LO..HI`, `real[K]`"])
        return None

    def check_event(self, d: A.EventDecl) -> None:
        if not self.declare_global(d.name, d.name_span, "event"):
            return
        fields: list[FieldInfo] = []
        seen: dict[str, Span] = {}
        for f in d.fields:
            if f.name in seen:
                self.err("duplicate", f"event `{d.name}` has two fields named `{f.name}`", f.span,
                         labels=[Label(seen[f.name], "first declared here")])
                continue
            seen[f.name] = f.span
            t = self.resolve_type(f.type, f"field `{d.name}.{f.name}`")
            if t is None:
                t = RealT()
            if isinstance(t, IntT) and t.lo is None:
                t = IntT(0, 0)
            fields.append(FieldInfo(f.name, t, f.span))
        self.events[d.name] = EventInfo(d.name, Direction(d.direction), tuple(fields), d.span)

    def check_dnn(self, d: A.DnnDecl) -> DnnInfo | None:
        if not self.declare_global(d.name, d.name_span, "dnn"):
            return None
        inp, input_ok = self._dnn_input(d)
        classifier, outputs_ok = self._dnn_outputs(d)
        opts, opt_spans = self._dnn_options(d)
        model_opt = opts.get("model", (None,))
        model = model_opt[0] if model_opt else None
        if model is not None and not isinstance(model, str):
            model = None
        select_opt = opts.get("select", ("argmax",))
        select = str(select_opt[0]) if select_opt else Select.ARGMAX
        if select not in tuple(Select):
            self.err("dnn-option", f"`select {select}` is not a selection", opt_spans["select"],
                     help=did_you_mean(select, ("sample", "argmax")) or ["use `select sample` or `select argmax`"])
        if inp is not None and "inputs" in opts:
            names = [f.name for f in inp.fields]
            for item in opts["inputs"]:
                if not isinstance(item, str) or item not in names:
                    self.err("dnn-option", f"`inputs`: `{item}` is not a field of `{inp.name}`", opt_spans["inputs"],
                             help=did_you_mean(str(item), names) or [f"fields of `{inp.name}`: " + ", ".join(names)])
        check = self._dnn_check(d, opts, opt_spans, classifier is None and outputs_ok)
        if not (input_ok and outputs_ok):
            return None
        return DnnInfo(d, d.input, d.outputs, model, Select(select) if select in tuple(Select) else Select.ARGMAX,
                       opts, classifier, check, opt_spans.get("check"))

    def _dnn_check(self, d: A.DnnDecl, opts: dict[str, tuple[Value, ...]], spans: dict[str, Span],
                   no_classifier: bool) -> CheckMode | None:
        """The binding's `check network|blackbox`, or None when not given (or wrong: reported)."""
        if "check" not in opts:
            return None
        given = opts["check"]
        modes = tuple(m.value for m in CheckMode)
        if len(given) == 1 and given[0] in modes:
            mode = CheckMode(str(given[0]))
            if mode is CheckMode.NETWORK and no_classifier:
                self.err("dnn-option", f"`check network`: dnn `{d.name}`'s output is not a classifier, so its "
                         "network cannot decide it", spans["check"],
                         help="only a classifier output (an enum field and a `score`) is checked against the "
                         "network; write `check blackbox` or drop the option")
            return mode
        text = ", ".join(str(v) for v in given)
        self.err("dnn-option", f"`check {text}` is not a check mode", spans["check"],
                 help=did_you_mean(text, modes) or ["use `check network` (DNN-aware by default) or `check blackbox`"])
        return None

    def _dnn_input(self, d: A.DnnDecl) -> tuple[EventInfo | None, bool]:
        """The dnn's input event, and whether it is a declared `input event`."""
        ok = True
        inp = self.events.get(d.input)
        if inp is None:
            self.err("unknown-event", f"unknown event `{d.input}`", d.input_span,
                     help=did_you_mean(d.input, self.events) or ["declare it: `input event NAME(...)`"])
            ok = False
        elif inp.direction != Direction.INPUT:
            self.err("dnn-input", f"the input of dnn `{d.name}` must be an `input event`; `{d.input}` is "
                     f"{'an output' if inp.direction == Direction.OUTPUT else 'an internal'} event", d.input_span,
                     labels=[Label(inp.span, "declared here")], help=f"declare it as `input event {d.input}(...)`")
            ok = False
        return inp, ok

    def _dnn_outputs(self, d: A.DnnDecl) -> tuple[Classifier | None, bool]:
        """Check the dnn's output events (each declared, not an input, of one dnn only); whether the
        output is a classifier (one enum field and a real ``score``)."""
        ok = True
        classifier: Classifier | None = None
        for o, sp in zip(d.outputs, d.output_spans, strict=True):
            ev = self.events.get(o)
            if ev is None:
                self.err("unknown-event", f"unknown event `{o}`", sp,
                         help=did_you_mean(o, self.events) or ["declare it: `output event NAME(...)`"])
                ok = False
                continue
            if ev.direction == Direction.INPUT:  # an internal output is a proxy (paper §4.2): scenarios pass it on
                self.err("dnn-output", f"dnn `{d.name}` cannot output the input event `{o}`", sp,
                         labels=[Label(ev.span, "declared here")],
                         help=f"declare it as `output event {o}(...)` (actuated) or `event {o}(...)` (a proxy)")
                ok = False
            if o in self.dnn_outputs:
                self.err("dnn-output", f"`{o}` is already the output of dnn `{self.dnn_outputs[o]}`", sp,
                         labels=[Label(self.dnn_output_spans[o], f"bound to `{self.dnn_outputs[o]}` here")],
                         help="an output event belongs to one dnn; declare another output event for this one")
                ok = False
            else:
                self.dnn_outputs[o] = d.name
                self.dnn_output_spans[o] = sp
            enum_fields = [f for f in ev.fields if isinstance(f.type, EnumT)]
            score = ev.field(SCORE_FIELD)
            if len(enum_fields) == 1 and score is not None and isinstance(score.type, RealT):
                classifier = Classifier(enum_fields[0].name, SCORE_FIELD)
        return classifier, ok

    def _dnn_options(self, d: A.DnnDecl) -> tuple[dict[str, tuple[Value, ...]], dict[str, Span]]:
        """The dnn's options folded to values (names stay names), and where each option's name stands."""
        opts: dict[str, tuple[Value, ...]] = {}
        opt_spans: dict[str, Span] = {}
        for opt in d.options:
            name_span = _head_span(opt.span, opt.name)
            if opt.name not in DNN_OPTIONS:
                self.err("dnn-option", f"unknown dnn option `{opt.name}`", name_span,
                         help=did_you_mean(opt.name, DNN_OPTIONS) or
                         ["options are " + ", ".join(f"`{k}` ({v})" for k, v in DNN_OPTIONS.items())])
                continue
            if opt.name in opts:
                self.err("dnn-option", f"dnn option `{opt.name}` is given twice", name_span,
                         labels=[Label(opt_spans[opt.name], "first given here")])
                continue
            opt_spans[opt.name] = name_span
            values: list[Value] = []
            for v in opt.values:
                if opt.name == "model" and not isinstance(v, A.Str):
                    self.err("dnn-option", "`model` takes a path in double quotes", v.span,
                             label="not a string", help=f'write `model "models/{d.name.lower()}.pt"`')
                elif isinstance(v, A.Name) and opt.name != "layers":
                    values.append(v.id)
                else:
                    fv = self.fold_in(v, self.const_env(), f"dnn option `{opt.name}`")
                    if fv is not None:
                        values.append(fv)
            opts[opt.name] = tuple(values)
        return opts, opt_spans

    # -- patterns
    def event_or_set(self, name: str, span: Span) -> str | None:
        if name in self.events or name in self.sets:
            return name
        cands = list(self.events) + list(self.sets) + ["any"]
        self.err("unknown-event", f"unknown event `{name}`", span, label="not an event or a set",
                 help=did_you_mean(name, cands) or [f"declare it: `event {name}`"])
        return None

    def names_of(self, p: A.EventPattern, seen: tuple[str, ...] = ()) -> list[str]:
        """The events an (already checked) event pattern names, without reporting anything."""
        if p.name in self.events:
            return [p.name]
        out: list[str] = []
        for q in self.sets.get(p.name, ()):
            if isinstance(q, A.EventPattern) and q.name not in seen:
                out.extend(self.names_of(q, seen + (p.name,)))
        return out

    def check_patterns(self, pats: Iterable[A.Pattern], scope: Scope, role: str,
                       seen_sets: tuple[str, ...] = ()) -> list[str]:
        """Check a pattern list; returns the event names it can match (empty list = any)."""
        names: list[str] = []
        for p in pats:
            if isinstance(p, A.AnyPattern):
                for ex in p.excepts:
                    self.check_event_pattern(ex, scope, "except", seen_sets)
                return []
            names.extend(self.check_event_pattern(p, scope, role, seen_sets))
        return names

    def check_event_pattern(self, p: A.EventPattern, scope: Scope, role: str,
                            seen_sets: tuple[str, ...] = ()) -> list[str]:
        name = self.event_or_set(p.name, p.name_span)
        if name is None:
            return []
        if name in self.sets:
            if p.has_args:
                self.err("set-args", f"`{name}` is a set of events and takes no arguments", p.span,
                         help=f"write `{name}` alone, or name the event itself")
            if name in seen_sets:
                self.err("set-cycle", f"set `{name}` contains itself", p.span)
                return []
            out: list[str] = []
            for q in self.sets[name]:
                if isinstance(q, A.EventPattern):
                    chain = seen_sets + (name,)
                    if q.name in self.sets and q.name in chain:
                        cycle = chain[chain.index(q.name):]
                        if role == "set" and not self.reported_set_cycles & set(cycle):
                            self.reported_set_cycles |= set(cycle)
                            path = " -> ".join(f"`{n}`" for n in cycle + (q.name,))
                            self.err("set-cycle", f"set `{q.name}` contains itself: {path}", q.span,
                                     label="this closes the cycle", help="a set lists events, or sets that do "
                                     "not contain it; remove one of the references")
                    elif q.name in self.sets:
                        out.extend(self.check_event_pattern(q, Scope(), role, chain))
                    elif q.name in self.events:
                        out.append(q.name)
            return out
        ev = self.events[name]
        self.check_args(ev, p.args, p.span, scope, role)
        return [name]

    def check_args(self, ev: EventInfo, args: tuple[A.PatArg, ...], span: Span, scope: Scope, role: str) -> None:
        if len([a for a in args if a.field is None]) > len(ev.fields):
            n = len(ev.fields)
            have = "has no fields" if n == 0 else f"has {n} field{'s' if n != 1 else ''}"
            self.err("arity", f"event `{ev.name}` {have}, but {len(args)} value{'s are' if len(args) != 1 else ' is'} "
                     "given", span, label=f"{len(args)} value{'s' if len(args) != 1 else ''}",
                     labels=[Label(ev.span, "declared here")], help=_fields_help(ev))
            return
        seen_kw = False
        used: dict[str, Span] = {}
        for i, a in enumerate(args):
            if a.field is None:
                if seen_kw:
                    self.err("arity", "a positional argument cannot follow a keyword argument", a.span,
                             help="put positional arguments first")
                    continue
                f = ev.fields[i]
            else:
                seen_kw = True
                found = ev.field(a.field)
                if found is None:
                    self.err("unknown-field", f"event `{ev.name}` has no field `{a.field}`", a.span,
                             labels=[Label(ev.span, "declared here")],
                             help=did_you_mean(a.field, [x.name for x in ev.fields]) or [_fields_help(ev)])
                    continue
                f = found
            if f.name in used:
                order = ", ".join(f"`{x.name}`" for x in ev.fields)
                self.err("arity", f"field `{ev.name}.{f.name}` is given twice", a.span, label="given again",
                         labels=[Label(used[f.name], "first given here")],
                         help=f"positional values fill the fields in order ({order}); give each field once")
                continue
            used[f.name] = a.span
            if a.value is None:
                continue
            t = self.expr_type(a.value, scope, f.type)
            if t is not None and not _assignable(f.type, t):
                self.err("type", f"field `{ev.name}.{f.name}` is `{f.type}`, this is `{t}`", a.value.span,
                         help=_type_help(f.type, self.enums))
                continue
            if role != "except":
                try:
                    v = fold(a.value, self.const_env(), self.enums)
                except (FoldError, TypeError):
                    continue
                if not isinstance(v, str) and not contains(f.type, v) and not isinstance(f.type, VecT):
                    self.err("domain", f"`{show(v)}` is outside the domain `{f.type}` of `{ev.name}.{f.name}`",
                             a.value.span, labels=[Label(f.span, "declared here")],
                             help="no event of this program can carry that value")

    # -- expressions
    def expr_type(self, e: A.Expr, scope: Scope, expected: Type | None = None) -> Type | None:
        """The type of an expression, or None after reporting an error."""
        if isinstance(e, A.Num):
            return IntT() if e.value.denominator == 1 else RealT()
        if isinstance(e, A.Bool):
            return BoolT()
        if isinstance(e, A.Str):
            return StrT()
        if isinstance(e, A.Name):
            return self.name_type(e, scope, expected)
        if isinstance(e, A.Attr):
            return self.attr_type(e, scope)
        if isinstance(e, A.Index):
            base = self.expr_type(e.obj, scope)
            it = self.expr_type(e.index, scope)
            if base is None:
                return None
            if not isinstance(base, VecT):
                self.err("type", f"only vectors can be indexed; this is `{base}`", e.obj.span)
                return None
            if it is not None and not isinstance(it, IntT):
                self.err("type", f"a vector index must be an integer, this is `{it}`", e.index.span)
                return None
            try:
                idx = fold(e.index, self._scope_consts(scope), self.enums)
            except (FoldError, TypeError):
                return base.element
            if not isinstance(idx, int) or isinstance(idx, bool) or not 0 <= idx < base.size:
                self.err("index-range", f"index {show(idx)} is out of range for `{base}`", e.index.span,
                         help=f"valid indices are 0..{base.size - 1}")
                return None
            return base.element
        if isinstance(e, A.Call):
            return self.call_type(e, scope)
        if isinstance(e, A.Unary):
            t = self.expr_type(e.operand, scope)
            if t is None:
                return None
            if e.op == "not":
                if not isinstance(t, BoolT):
                    self.err("type", f"`not` needs a bool, this is `{t}`", e.operand.span)
                    return None
                return BoolT()
            if not is_numeric(t):
                self.err("type", f"`-` needs a number, this is `{t}`", e.operand.span)
                return None
            return IntT() if isinstance(t, IntT) else RealT()
        if isinstance(e, A.BinOp):
            return self.binop_type(e, scope)
        if isinstance(e, A.Cond):
            tt = self.expr_type(e.test, scope)
            if tt is not None and not isinstance(tt, BoolT):
                self.err("type", f"the condition of `if ... then ... else` must be a bool, this is `{tt}`", e.test.span)
            a = self.expr_type(e.then, scope, expected)
            b = self.expr_type(e.orelse, scope, expected)
            if a is None or b is None:
                return None
            if is_numeric(a) and is_numeric(b):
                return IntT() if isinstance(a, IntT) and isinstance(b, IntT) else RealT()
            if type(a) is not type(b) or (isinstance(a, EnumT) and a != b):
                self.err("type", f"the branches of `if ... then ... else` differ: `{a}` and `{b}`", e.span)
                return None
            return a
        if isinstance(e, A.Is):
            vt = self.expr_type(e.value, scope)
            if vt is not None and not isinstance(vt, EventT):
                self.err("type", f"`is` tests a bound event against a pattern; this is `{vt}`", e.value.span,
                         help="bind the event first: `x = wait E` or `wait E as x`")
            if isinstance(e.pattern, A.EventPattern):
                self.check_event_pattern(e.pattern, scope, "is")
            return BoolT()
        return None

    def _scope_consts(self, scope: Scope) -> dict[str, Value]:
        env = self.const_env()
        s: Scope | None = scope
        chain: list[Scope] = []
        while s is not None:
            chain.append(s)
            s = s.parent
        for sc in reversed(chain):
            for n, b in sc.names.items():
                if b.kind == BindingKind.CONST and b.value is not None:
                    env[n] = b.value
                elif n in env:
                    del env[n]
        return env

    def name_type(self, e: A.Name, scope: Scope, expected: Type | None) -> Type | None:
        b = scope.get(e.id)
        if b is not None:
            return b.type
        if e.id in self.bad_consts:
            return None                             # its error is reported at the constant
        if e.id in self.consts:
            return self.const_types[e.id]
        owners = [t for t in self.enums.values() if e.id in t.members]
        if isinstance(expected, EnumT) and expected in owners:
            return expected
        if len(owners) == 1:
            return owners[0]
        if len(owners) > 1:
            self.err("ambiguous", f"`{e.id}` is a member of several enums: "
                     + ", ".join(f"`{o.name}`" for o in owners), e.span,
                     help=f"write `{owners[0].name}.{e.id}`")
            return None
        if e.id in self.events:
            self.err("type", f"`{e.id}` is an event, not a value", e.span,
                     help=f"bind it to test it: `x = wait {e.id}` then `x is {e.id}(...)`")
            return None
        cands = scope.all_names() | set(self.consts) | {m for t in self.enums.values() for m in t.members}
        run_on = [f"{k} {e.id[len(k):]}" for k in ("request", "wait", "block") if e.id.startswith(k)
                  and (e.id[len(k):] in self.events or e.id[len(k):] in self.sets)]
        self.err("unknown-name", f"unknown name `{e.id}`", e.span, label="not declared",
                 help=[f"did you mean `{run_on[0]}`?"] if run_on else did_you_mean(e.id, cands)
                 or ["declare it with `const`, `var`, or bind an event with `as`"])
        return None

    def attr_type(self, e: A.Attr, scope: Scope) -> Type | None:
        if isinstance(e.obj, A.Name) and e.obj.id in self.enums and scope.get(e.obj.id) is None:
            enum = self.enums[e.obj.id]
            if e.name not in enum.members:
                self.err("unknown-member", f"enum `{enum.name}` has no member `{e.name}`", e.span,
                         help=did_you_mean(e.name, enum.members) or
                         [f"the members of `{enum.name}` are " + ", ".join(f"`{m}`" for m in enum.members)])
                return None
            return enum
        base = self.expr_type(e.obj, scope)
        if base is None:
            return None
        if not isinstance(base, EventT):
            self.err("type", f"`{base}` has no fields", e.obj.span)
            return None
        if not base.names:
            self.err("unknown-field", f"`{_src_name(e.obj)}` may be any event, so it has no field `{e.name}`",
                     e.span, help="bind a specific event: `wait E as x`")
            return None
        types: list[Type] = []
        for n in base.names:
            f = self.events[n].field(e.name)
            if f is None:
                ev = self.events[n]
                self.err("unknown-field", f"event `{n}` has no field `{e.name}`", e.span,
                         labels=[Label(ev.span, "declared here")],
                         help=did_you_mean(e.name, [x.name for x in ev.fields]) or [_fields_help(ev)])
                return None
            types.append(f.type)
        if any(t != types[0] for t in types):
            self.err("type", f"field `{e.name}` has different types in " + ", ".join(base.names), e.span)
            return None
        return types[0]

    def call_type(self, e: A.Call, scope: Scope) -> Type | None:
        if e.func not in BUILTINS:
            self.err("unknown-function", f"unknown function `{e.func}`", e.span,
                     help=did_you_mean(e.func, BUILTINS) or
                     ["the functions are " + ", ".join(f"`{f}`" for f in sorted(BUILTINS))])
            return None
        lo, hi = BUILTINS[e.func]
        if len(e.args) < lo or (hi is not None and len(e.args) > hi):
            want = f"{lo}" if lo == hi else f"at least {lo}"
            self.err("arity", f"`{e.func}` takes {want} argument{'s' if lo != 1 else ''}, {len(e.args)} given",
                     e.span)
            return None
        ts = [self.expr_type(a, scope) for a in e.args]
        if any(t is None for t in ts):
            return None
        if e.func == "len":
            if not isinstance(ts[0], VecT):
                self.err("type", f"`len` needs a vector, this is `{ts[0]}`", e.args[0].span)
                return None
            return IntT()
        for a, t in zip(e.args, ts, strict=True):
            if not (t is not None and is_numeric(t)):
                self.err("type", f"`{e.func}` needs numbers, this is `{t}`", a.span)
                return None
        if e.func in ("exp", "log"):
            return RealT()
        return IntT() if all(isinstance(t, IntT) for t in ts) else RealT()

    def binop_type(self, e: A.BinOp, scope: Scope) -> Type | None:
        if e.op in ("and", "or"):
            for side in (e.left, e.right):
                t = self.expr_type(side, scope)
                if t is not None and not isinstance(t, BoolT):
                    self.err("type", f"`{e.op}` needs bools, this is `{t}`", side.span)
            return BoolT()
        a = self.expr_type(e.left, scope)
        b = self.expr_type(e.right, scope, a if isinstance(a, EnumT) else None)
        if isinstance(b, EnumT) and a is None and isinstance(e.left, A.Name):
            a = self.expr_type(e.left, scope, b)
        if a is None or b is None:
            return None
        if e.op in ("==", "!="):
            if is_numeric(a) and is_numeric(b):
                return BoolT()
            if type(a) is not type(b) or (isinstance(a, EnumT) and a != b):
                self.err("type", f"cannot compare `{a}` with `{b}`", e.span)
                return None
            if isinstance(a, EventT | VecT):
                what = "events" if isinstance(a, EventT) else "vectors"
                self.err("type", f"`{e.op}` does not compare {what}", e.span,
                         help="test an event with `x is Pattern`" if isinstance(a, EventT) else "compare elements")
                return None
            return BoolT()
        for side, t in ((e.left, a), (e.right, b)):
            if not is_numeric(t):
                self.err("type", f"`{e.op}` needs numbers, this is `{t}`", side.span)
                return None
        if e.op in ("<", "<=", ">", ">="):
            return BoolT()
        if e.op in ("+", "-", "*", "%") and isinstance(a, IntT) and isinstance(b, IntT):
            return IntT()
        if e.op == "**" and isinstance(a, IntT) and isinstance(b, IntT):
            return IntT()
        return RealT()

    def check_bool(self, e: A.Expr | None, scope: Scope, what: str) -> None:
        if e is None:
            return
        t = self.expr_type(e, scope)
        if t is not None and not isinstance(t, BoolT):
            self.err("type", f"{what} must be a bool, this is `{t}`", e.span,
                     help="compare it: `x > 0`, `x == Left`")

    # -- scenarios
    def param_scope(self, params: tuple[A.Param, ...], owner: str) -> Scope:
        scope = Scope()
        for p in params:
            t = self.resolve_type(p.type, f"parameter `{p.name}` of `{owner}`")
            if t is None:
                t = IntT(0, 0)
            if not is_finite(t):
                self.err("param-type", f"parameter `{p.name}` must have a finite type (a range, an enum or bool)",
                         p.span, help=f"write `{p.name}: 0..N-1`")
                t = IntT(0, 0)
            first = scope.names.get(p.name)
            if first is not None:
                self.err("duplicate", f"parameter `{p.name}` is declared twice", p.span,
                         labels=[Label(first.span, "first declared here")], help="rename one of them")
            scope.names[p.name] = Binding(BindingKind.PARAM, t, p.span)
        return scope

    def check_scenario(self, d: A.ScenarioDecl) -> None:
        self.scenario_kind = d.kind
        self.loop_depth = 0
        scope = self.param_scope(d.params, d.name)
        if d.states:
            self.check_state_form(d, scope)
        else:
            if d.kind == "modifier":
                self.err("modifier-form", f"modifier `{d.name}` must be written in state form", d.name_span,
                         help="write `state NAME { modify P -> R; on E -> NEXT }` blocks")
                return
            self.check_block(d.body, scope)

    def check_block(self, body: tuple[A.Stmt, ...], scope: Scope) -> None:
        for s in body:
            self.check_stmt(s, scope)

    def check_stmt(self, s: A.Stmt, scope: Scope) -> None:
        if isinstance(s, A.Sync):
            self.check_sync(s.point, scope, state_form=False)
        elif isinstance(s, A.VarDecl):
            self._check_var(s, scope)
        elif isinstance(s, A.Assign):
            self._check_assign(s, scope)
        elif isinstance(s, A.Loop):
            self.loop_depth += 1
            self.check_block(s.body, scope)
            self.loop_depth -= 1
        elif isinstance(s, A.Repeat):
            self._check_repeat(s, scope)
        elif isinstance(s, A.If):
            self.check_bool(s.test, scope, "the condition of `if`")
            self.check_block(s.then, scope)
            self.check_block(s.orelse, scope)
        elif isinstance(s, A.Break):
            if self.loop_depth == 0:
                self.err("break", "`break` outside a loop", s.span, help="`break` leaves the innermost `loop` or `repeat`")
        elif isinstance(s, A.Assert):
            self.check_bool(s.test, scope, "an assertion")

    def _check_var(self, s: A.VarDecl, scope: Scope) -> None:
        """A local declaration: its type, that the name is new, the initial value in the domain."""
        t = self.resolve_type(s.type, f"local `{s.name}`")
        if t is None:
            return
        if isinstance(t, VecT):
            self.err("local-type", f"local `{s.name}`: vector locals are not supported", s.type.span,
                     help="keep the event bound instead (`o = wait E`, then `o.v[i]`), or use scalar locals")
            return
        first = scope.get(s.name)
        if first is not None and first.kind != BindingKind.CONST:
            first_what = {"param": "a parameter", "event": "a bound event"}.get(first.kind, "a local")
            self.err("duplicate", f"`{s.name}` is already declared in this scenario, as {first_what}", s.span,
                     labels=[Label(first.span, "first declared here")],
                     help=f"assign it instead: `{s.name} = ...`" if first.kind == BindingKind.LOCAL else "rename one of them")
        it = self.expr_type(s.init, scope, t)
        if it is not None and not _assignable(t, it):
            self.err("type", f"local `{s.name}` is `{t}`, its initial value is `{it}`", s.init.span)
        try:
            v = fold(s.init, self._scope_consts(scope), self.enums)
            if not contains(t, v):
                self.err("domain", f"initial value `{show(v)}` is outside the domain `{t}` of `{s.name}`",
                         s.init.span, label="outside the domain",
                         help="start inside the domain, or widen the type after `:`")
        except (FoldError, TypeError):
            pass
        scope.names[s.name] = Binding(BindingKind.LOCAL, t, s.span)

    def _check_assign(self, s: A.Assign, scope: Scope) -> None:
        """An assignment: to a declared local, of a value of its type."""
        b = scope.get(s.name)
        if b is None or b.kind != BindingKind.LOCAL:
            kinds = {"param": "a parameter", "event": "a bound event", "const": "a constant"}
            what = kinds.get(b.kind) if b is not None else None
            if what is None and s.name in self.consts:
                what = "a constant"
            if what is None:
                locals_ = [n for n in scope.all_names() if getattr(scope.get(n), "kind", "") == BindingKind.LOCAL]
                self.err("assign", f"`{s.name}` is not declared", s.span, label="assigned here",
                         help=did_you_mean(s.name, locals_)
                         or [f"declare it first, with its type: `var {s.name}: int 0..9 = 0`"])
            else:
                fixed = {"a constant": "constants are fixed; to change a value, declare a local: "
                         f"`var x: int 0..9 = {s.name}`",
                         "a parameter": "parameters are fixed for each instance; copy it into a local to change it",
                         "a bound event": "a bound event cannot change; copy the field you need into a local"}
                self.err("assign", f"cannot assign to `{s.name}`: it is {what}", s.span, help=fixed[what])
            self.expr_type(s.value, scope)
            return
        t = self.expr_type(s.value, scope, b.type)
        if t is not None and not _assignable(b.type, t):
            self.err("type", f"`{s.name}` is `{b.type}`, this is `{t}`", s.value.span)

    def _check_repeat(self, s: A.Repeat, scope: Scope) -> None:
        """`repeat N { ... }`: an integer count known at compile time, not negative."""
        t = self.expr_type(s.count, scope)
        if t is not None and not isinstance(t, IntT):
            self.err("type", f"`repeat` needs an integer count, this is `{t}`", s.count.span)
        else:
            try:
                n = fold(s.count, self._scope_consts(scope), self.enums)
                if isinstance(n, int) and n < 0:
                    self.err("domain", f"`repeat {n}`: the count cannot be negative", s.count.span)
            except (FoldError, TypeError):
                if not _depends_only_on(s.count, scope, ("param", "const")):
                    self.err("not-constant", "`repeat` count must be known at compile time", s.count.span,
                             help="use a `const` or a parameter; for a data-dependent loop use `loop` with `if`/`break`")
        self.loop_depth += 1
        self.check_block(s.body, scope)
        self.loop_depth -= 1

    def check_sync(self, p: A.SyncPoint, scope: Scope, *, state_form: bool) -> None:
        kind = self.scenario_kind
        if not p.requests and not p.waits and not p.blocks and not state_form:
            self.err("empty-sync", "this sync point requests, waits for and blocks nothing", p.span,
                     help="add `request E`, `wait E` or `block E`")
        if kind in ("modifier", "property") and (p.requests or p.blocks):
            what = "request" if p.requests else "block"
            self.err(f"{kind}-sync", f"a {kind} cannot {what} events", p.request_span or p.block_span or p.span,
                     help="a modifier only changes events with `modify`; requesting and blocking belong in a "
                     "`scenario` or a `rule`" if kind == "modifier" else "use a `scenario` to request or block; a property only waits and asserts")
        if state_form and p.waits:
            self.err("state-wait", "`wait` is not allowed in a state; waits are the `on` clauses", p.waits[0].span,
                     help="write `on E -> next` (or `on E -> <this state>` to stay)")
        names: list[str] = []
        inner = scope
        if p.binder is not None:
            inner = scope.child()
        requested: list[list[str]] = []
        for r in p.requests:
            requested.append(self.check_request(r, scope, p.replay))
            names.extend(requested[-1])
        for w in p.waits:
            names.extend(self.check_patterns(w.patterns, scope, "wait") or ["*"])
        # a request's or a block's guard names the candidate event (of that clause) by the `as` name
        for i in range(len(p.requests)):
            g = p.request_guard(i)
            if g is not None:
                self.check_bool(g, self._guard_scope(scope, p, requested[i]), "a `request` guard")
        for i, b in enumerate(p.blocks):
            g = p.block_guard(i)
            if g is not None:
                blocked = self.names_of(b) if isinstance(b, A.EventPattern) else []
                self.check_bool(g, self._guard_scope(scope, p, blocked), "a `block` guard")
        if p.binder is not None:
            evs = tuple(dict.fromkeys(n for n in names if n != "*")) if "*" not in names else ()
            inner.names[p.binder] = Binding(BindingKind.EVENT, EventT(evs), p.span)
            scope.names[p.binder] = Binding(BindingKind.EVENT, EventT(evs), p.span)
        for w in p.waits:
            self.check_bool(w.guard, inner, "a `wait` guard")
        self.check_blocks(p.blocks, scope)
        if p.priority is not None:
            self.fold_int(p.priority, self._scope_consts(scope), "`priority`")
            if self.strategy != Strategy.PRIORITY and not self.priority_warned:
                self.priority_warned = True
                self.warn("priority-ignored", "`priority` has no effect: the program's strategy is `uniform`",
                          _expr_span(p.priority), label="ignored",
                          notes=["with `strategy uniform` every enabled event is a candidate, whatever its priority"],
                          help="add `strategy priority` at the top of the file to choose by priority, or remove "
                          "the `priority` clauses")
        if p.replay and not p.requests:
            self.err("replay", "`replay` only follows `request`", p.span)

    def _guard_scope(self, scope: Scope, p: A.SyncPoint, names: Iterable[str]) -> Scope:
        inner = scope.child()
        if p.binder is not None:
            inner.names[p.binder] = Binding(BindingKind.EVENT, EventT(tuple(dict.fromkeys(names))), p.span)
        return inner

    def check_request(self, r: A.EventPattern, scope: Scope, replay: bool) -> list[str]:
        names = self.check_event_pattern(r, scope, "request")
        for n in names:
            ev = self.events.get(n)
            if ev is None:
                continue
            if n in self.dnn_outputs and not replay:
                self.err("request-dnn-output", f"only dnn `{self.dnn_outputs[n]}` may request its output `{n}`",
                         r.span, label="requested by a scenario",
                         notes=["the DNN decides its outputs (O_DNN); scenarios may wait for or block them"],
                         help="block the outputs you want to forbid, or change them with a `modify` rule")
            if ev.direction == Direction.INPUT and not replay:
                self.err("request-input", f"`{n}` is an input event; only the environment produces it", r.span,
                         help=f"to re-query the environment with the last input, write `request {n} replay`")
            if ev.direction != Direction.INPUT and replay:
                inputs = [e for e, x in self.events.items() if x.direction == Direction.INPUT]
                self.err("replay", f"`replay` re-issues an input event; `{n}` is {_direction(ev.direction)}", r.span,
                         label="not an input", help=f"`replay` puts the last input back in play: `request {inputs[0]} replay`"
                         if inputs else "this program has no input events to replay; remove `replay`")
        return names

    def check_blocks(self, pats: tuple[A.Pattern, ...], scope: Scope) -> None:
        for b in pats:
            names = self.check_patterns((b,), scope, "block")
            for n in names:
                ev = self.events.get(n)
                if ev is not None and ev.direction == Direction.INPUT:
                    self.err("block-input", f"`{n}` is an input event and cannot be blocked", b.span,
                             label="blocks an input", labels=[Label(ev.span, "declared as input here")],
                             notes=["inputs come from the environment (the sensor); a scenario may wait for them"],
                             help="block the outputs that should not follow this input instead")

    def check_state_form(self, d: A.ScenarioDecl, scope: Scope) -> None:
        for s in d.body:
            if isinstance(s, A.VarDecl):
                self.check_stmt(s, scope)
            else:
                self.err("mixed-form", "a scenario in state form holds only `var` declarations and `state` blocks",
                         s.span, help="move this into a state, or write the whole scenario in sequential form")
        names: dict[str, Span] = {}
        for st in d.states:
            if st.name in names:
                self.err("duplicate", f"state `{st.name}` is declared twice", st.name_span,
                         labels=[Label(names[st.name], "first declared here")])
            names[st.name] = st.name_span
        for st in d.states:
            requested: list[tuple[str, A.EventPattern]] = []
            for p in st.points:
                self.check_sync(p, scope, state_form=True)
                for r in p.requests:
                    requested.extend((n, r) for n in self.names_of(r))
            handled: list[str] = []
            any_on = False
            for on in st.ons:
                ons = self.check_patterns(on.patterns, scope, "wait")
                if not ons:
                    any_on = True
                handled.extend(ons)
                inner = scope.child()
                if on.binder is not None:
                    inner.names[on.binder] = Binding(BindingKind.EVENT, EventT(tuple(dict.fromkeys(ons))), on.span)
                self.check_bool(on.guard, inner, "an `on` guard")
                for u in on.updates:
                    self.check_stmt(u, inner)
                if on.target not in names:
                    self.err("unknown-state", f"unknown state `{on.target}`", on.target_span,
                             help=did_you_mean(on.target, names) or
                             [f"the states of `{d.name}` are " + ", ".join(f"`{n}`" for n in names)])
            if d.kind != "modifier":
                for n, r in requested:
                    if not any_on and n not in handled:
                        self.err("request-without-on", f"state `{st.name}` requests `{n}` but has no `on` clause for it",
                                 r.span, labels=[Label(st.name_span, "in this state")],
                                 notes=["in state form the scenario must say where it goes when its request is granted"],
                                 help=f"add `on {n} -> <next state>`")
            for m in st.modifies:
                if d.kind != "modifier":
                    self.err("modify-outside-modifier", "`modify` is only allowed in a `modifier` or a `rule`", m.span,
                             help=f"declare `modifier {d.name}` instead of `{d.kind} {d.name}`")
                self.check_modify(m, scope)
            for a in st.asserts:
                self.check_stmt(a, scope)

    def check_modify(self, m: A.Modify, scope: Scope) -> None:
        names = self.check_patterns(m.patterns, scope, "wait")
        inner = scope.child()
        if m.binder is not None:
            inner.names[m.binder] = Binding(BindingKind.EVENT, EventT(tuple(dict.fromkeys(names))), m.span)
        self.check_bool(m.guard, inner, "a `modify` condition")
        self.check_replacement(m.replacement, inner)

    def check_replacement(self, r: A.Replacement, scope: Scope) -> None:
        if isinstance(r, A.Replace):
            ev = r.event
            b = scope.get(ev.name)
            if b is not None and b.kind == BindingKind.EVENT and not ev.has_args:
                return  # the bound event itself: `else a`
            names = self.check_event_pattern(ev, scope, "replace")
            for n in names:
                e = self.events.get(n)
                if e is not None and e.direction == Direction.INPUT:
                    self.err("modify-input", f"a modification cannot produce the input event `{n}`", ev.span,
                             label="an input", notes=["inputs come only from the environment"],
                             help="replace the event by an output or an internal event")
            return
        names = self.check_patterns(r.patterns, scope, "wait")
        inner = scope.child()
        if r.binder is not None:
            inner.names[r.binder] = Binding(BindingKind.EVENT, EventT(tuple(dict.fromkeys(names))), r.span)
        self.check_bool(r.guard, inner, "a `pick` condition")
        if r.orelse is not None:
            self.check_replacement(r.orelse, scope)

    def check_rule(self, d: A.RuleDecl) -> None:
        self.scenario_kind = "rule"
        scope = self.param_scope(d.params, d.name)
        inner = scope
        if d.when is not None:
            names = self.check_patterns(d.when.patterns, scope, "wait")
            inner = scope.child()
            if d.when.binder is not None:
                inner.names[d.when.binder] = Binding(BindingKind.EVENT, EventT(tuple(dict.fromkeys(names))), d.when.span)
            self.check_bool(d.when.guard, inner, "the condition of `when`")
        if not d.blocks and not d.modifies:
            self.err("empty-rule", f"rule `{d.name}` neither blocks nor modifies anything", d.name_span,
                     help="add `block E` to forbid events once the rule is armed, or `modify E -> R` to change them")
        if d.blocks and d.modifies:
            self.err("rule-form", f"rule `{d.name}` both blocks and modifies", d.name_span,
                     labels=[Label(d.blocks[0].span, "blocks here"), Label(d.modifies[0].span, "modifies here")],
                     help="split it into two rules: one that blocks, one that modifies")
        self.check_blocks(d.blocks, inner)
        for m in d.modifies:
            self.check_modify(m, inner)


# ---------------------------------------------------------------- helpers
def _direction(direction: str) -> str:
    return {"input": "an input event", "output": "an output event"}.get(direction, "an internal event")


def _expr_span(e: A.Expr) -> Span:
    return e.span


def _tail_span(span: Span, text: str) -> Span:
    """The last ``len(text)`` columns of a one-line span (a name at the end of a declaration)."""
    return Span(span.file, span.end_line, max(1, span.end_column - len(text)), span.end_line, span.end_column)


def _head_span(span: Span, text: str) -> Span:
    """The first ``len(text)`` columns of a span (a name at its start)."""
    return Span(span.file, span.line, span.column, span.line, span.column + len(text))


def _file_span(file: str) -> Span:
    """The whole file: for problems with no place in it (a command-line option)."""
    return Span(file, 0, 0, 0, 0)


def _names_in(e: A.Expr) -> list[str]:
    return [x.id for x in A.walk(e) if isinstance(x, A.Name)]


def _type_of_value(v: Value, enums: Mapping[str, EnumT]) -> Type:
    if isinstance(v, bool):
        return BoolT()
    if isinstance(v, int):
        return IntT()
    if isinstance(v, Fraction):
        return RealT()
    if isinstance(v, EnumVal):
        return enums[v.enum]
    return StrT()


def _assignable(target: Type, source: Type) -> bool:
    if isinstance(target, RealT | VecT):
        return is_numeric(source) if isinstance(target, RealT) else isinstance(source, VecT)
    if isinstance(target, IntT):
        return isinstance(source, IntT)
    if isinstance(target, EnumT):
        return source == target
    return type(target) is type(source)


def _type_help(t: Type, enums: Mapping[str, EnumT]) -> str:
    if isinstance(t, EnumT):
        return f"the members of `{t.name}` are " + ", ".join(f"`{m}`" for m in t.members)
    return f"give a value of type `{t}`"


def _fields_help(ev: EventInfo) -> str:
    if not ev.fields:
        return f"`{ev.name}` carries nothing: write `{ev.name}` without parentheses"
    return f"the fields of `{ev.name}` are " + ", ".join(f"`{f.name}: {f.type}`" for f in ev.fields)


def _src_name(e: A.Expr) -> str:
    return e.id if isinstance(e, A.Name) else "this"


def _depends_only_on(e: A.Expr, scope: Scope, kinds: tuple[str, ...]) -> bool:
    return all((b := scope.get(x.id)) is None or b.kind in kinds for x in A.walk(e) if isinstance(x, A.Name))


def check(module: A.Module, overrides: Mapping[str, Value] | None = None) -> Checked:
    """Resolve and type-check a module; raises CompileError listing every error found."""
    return Checker(module, overrides or {}).run()
