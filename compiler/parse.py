"""Parse `.bp` source into the AST: the lark tree reshaped (long chains balanced, depth bounded) and
transformed node by node; syntax errors become diagnostics (compiler/syntax_errors.py)."""

from __future__ import annotations

from fractions import Fraction
from typing import Any, NamedTuple

from lark import Token, Transformer, Tree, v_args
from lark.exceptions import UnexpectedInput, VisitError
from lark.tree import Meta

from ..grammar import parse_tree
from . import ast as A
from .diagnostics import CompileError, Diagnostic, Label, Span, error
from .syntax_errors import more_syntax_errors, syntax_diagnostic


def _span(file: str, meta: Any) -> Span:
    if getattr(meta, "empty", True):
        return Span(file, 0, 0, 0, 0)
    return Span(file, meta.line, meta.column, meta.end_line, meta.end_column)


def _tspan(file: str, tok: Token) -> Span:
    return Span(file, tok.line or 0, tok.column or 0, tok.end_line or tok.line or 0,
                tok.end_column or ((tok.column or 0) + len(str(tok))))


@v_args(meta=True)
class _ToAst(Transformer):
    """Builds AST nodes bottom-up; one method per grammar rule."""

    def __init__(self, file: str):
        super().__init__()
        self.file = file
        self.diags: list[Diagnostic] = []   # structural errors found while building (e.g. two `as`)

    def sp(self, meta: Any) -> Span:
        return _span(self.file, meta)

    def tsp(self, tok: Token) -> Span:
        return _tspan(self.file, tok)

    # -- module
    def start(self, meta: Any, children: list[Any]) -> A.Module:
        return A.Module(self.file, tuple(c for c in children if c is not None))

    def import_decl(self, meta: Any, ch: list[Any]) -> A.Import:
        return A.Import(_unquote(ch[0]), self.sp(meta), self.tsp(ch[0]))

    def environment_decl(self, meta: Any, ch: list[Any]) -> A.Environment:
        return A.Environment(str(ch[0]), self.sp(meta))

    def const_decl(self, meta: Any, ch: list[Any]) -> A.Const:
        return A.Const(str(ch[0]), ch[1], self.sp(meta), self.tsp(ch[0]))

    def strategy_decl(self, meta: Any, ch: list[Any]) -> A.Strategy:
        return A.Strategy(str(ch[0]), self.sp(meta))

    def enum_decl(self, meta: Any, ch: list[Any]) -> A.EnumDecl:
        names = [c for c in ch if isinstance(c, Token) and c.type == "NAME"]
        return A.EnumDecl(str(names[0]), tuple(str(n) for n in names[1:]),
                          tuple(self.tsp(n) for n in names[1:]), self.sp(meta), self.tsp(names[0]))

    def event_decl(self, meta: Any, ch: list[Any]) -> A.EventDecl:
        direction = "internal"
        if ch and isinstance(ch[0], Token) and ch[0].type in ("INPUT", "OUTPUT"):
            direction = str(ch[0])
            ch = ch[1:]
        elif ch and ch[0] is None:
            ch = ch[1:]
        name = ch[0]
        fields = tuple(f for f in ch[1:] if isinstance(f, A.FieldDecl))
        return A.EventDecl(str(name), direction, fields, self.sp(meta), self.tsp(name))

    def field_decl(self, meta: Any, ch: list[Any]) -> A.FieldDecl:
        return A.FieldDecl(str(ch[0]), ch[1], self.sp(meta))

    def set_decl(self, meta: Any, ch: list[Any]) -> A.SetDecl:
        return A.SetDecl(str(ch[0]), ch[1], self.sp(meta), self.tsp(ch[0]))

    # -- types
    def bool_type(self, meta: Any, ch: list[Any]) -> A.BoolType:
        return A.BoolType(self.sp(meta))

    def int_type(self, meta: Any, ch: list[Any]) -> A.IntType:
        return A.IntType(ch[1], ch[2], self.sp(meta))

    def range_type(self, meta: Any, ch: list[Any]) -> A.IntType:
        return A.IntType(ch[0], ch[1], self.sp(meta))

    def real_type(self, meta: Any, ch: list[Any]) -> A.RealType:
        _, size, lo, hi = ch
        return A.RealType(size, lo, hi, self.sp(meta))

    def named_type(self, meta: Any, ch: list[Any]) -> A.NamedType:
        return A.NamedType(str(ch[0]), self.sp(meta))

    # -- scenarios
    def _scenario(self, kind: str, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        name = ch[0]
        params: tuple[A.Param, ...] = ch[1] or ()
        items: list[Any] = ch[2]
        states = tuple(i for i in items if isinstance(i, A.State))
        body = tuple(i for i in items if not isinstance(i, A.State))
        return A.ScenarioDecl(kind, str(name), params, body, states, self.sp(meta), self.tsp(name))

    def scenario_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("scenario", meta, ch)

    def property_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("property", meta, ch)

    def modifier_decl(self, meta: Any, ch: list[Any]) -> A.ScenarioDecl:
        return self._scenario("modifier", meta, ch)

    def params(self, meta: Any, ch: list[Any]) -> tuple[A.Param, ...]:
        return tuple(ch)

    def param(self, meta: Any, ch: list[Any]) -> A.Param:
        return A.Param(str(ch[0]), ch[1], self.sp(meta))

    def body(self, meta: Any, ch: list[Any]) -> list[Any]:
        return [c for c in ch if c is not None]

    def block(self, meta: Any, ch: list[Any]) -> tuple[Any, ...]:
        return tuple(c for c in ch if c is not None)

    def state_decl(self, meta: Any, ch: list[Any]) -> A.State:
        name = ch[0]
        items = [c for c in ch[1:] if c is not None]
        return A.State(
            str(name),
            tuple(i.point for i in items if isinstance(i, A.Sync)),
            tuple(i for i in items if isinstance(i, A.On)),
            tuple(i for i in items if isinstance(i, A.Modify)),
            tuple(i for i in items if isinstance(i, A.Assert)),
            self.sp(meta), self.tsp(name))

    def on_clause(self, meta: Any, ch: list[Any]) -> A.On:
        pats, binder, guard, updates, target = ch
        return A.On(pats, _name(binder), guard, updates or (), str(target), self.tsp(target), self.sp(meta))

    def do_clause(self, meta: Any, ch: list[Any]) -> tuple[A.Assign, ...]:
        return tuple(ch)

    def modify_clause(self, meta: Any, ch: list[Any]) -> A.Modify:
        pats, binder, guard, repl = ch
        return A.Modify(pats, _name(binder), guard, repl, self.sp(meta))

    def pick(self, meta: Any, ch: list[Any]) -> A.Pick:
        pats, binder, guard, orelse = ch
        return A.Pick(pats, _name(binder), guard, orelse, self.sp(meta))

    def replace(self, meta: Any, ch: list[Any]) -> A.Replace:
        return A.Replace(ch[0], self.sp(meta))

    def as_clause(self, meta: Any, ch: list[Any]) -> _Binder:
        return _Binder(str(ch[0]), self.sp(meta))

    def guard(self, meta: Any, ch: list[Any]) -> Any:
        return ch[0]

    # -- statements
    def sync(self, meta: Any, ch: list[Any]) -> A.Sync:
        requests: list[A.EventPattern] = []
        request_guards: list[A.Expr | None] = []
        waits: list[A.WaitClause] = []
        blocks: list[A.Pattern] = []
        block_guards: list[A.Expr | None] = []
        replay = False
        binder: _Binder | None = None
        priority: tuple[A.Expr, Span] | None = None
        hot = False
        req_span = blk_span = None
        # the clause a following `if` restricts: ("wait", index in waits) or ("request"/"block", first, end)
        last: tuple[str, int, int] | None = None
        guard_spans: dict[tuple[str, int, int], Span] = {}
        after_block = False                 # an `until` may follow (the block's guard may come between)
        for c in ch:
            if isinstance(c, _Binder):
                if binder is not None:
                    self.duplicate_binder(binder, c)
                binder = c
                continue                    # `wait P as x if g`: the guard still restricts the wait
            kind, value, span = c
            if kind == "guard":
                self.attach_guard(last, value, span, waits, request_guards, block_guards, guard_spans)
                continue
            last = None
            follows_block, after_block = after_block, False
            if kind == "request":
                last = ("request", len(requests), len(requests) + len(value[0]))
                requests.extend(value[0])
                request_guards.extend(None for _ in value[0])
                replay = replay or value[1]
                req_span = req_span or span
            elif kind == "wait":
                waits.append(value)
                last = ("wait", len(waits) - 1, 0)
            elif kind == "block":
                last = ("block", len(blocks), len(blocks) + len(value[0]))
                blocks.extend(value[0])
                block_guards.extend(None for _ in value[0])
                blk_span = blk_span or span
                after_block = True
                continue
            elif kind == "until":           # `block P [as x if g] until Q [if h]`: `wait Q [if h] block P`
                if not follows_block:
                    self.diags.append(error(
                        "until-position", "`until` must follow the `block` it ends", span,
                        label="not after a `block`", help="write `block P until Q`: P is blocked until Q happens"))
                waits.append(A.WaitClause(value, None, span))
                last = ("wait", len(waits) - 1, 0)
            elif kind == "priority":
                if priority is not None:
                    self.diags.append(error(
                        "duplicate-clause", "this sync point already has a `priority`", span,
                        label="second `priority`", labels=[Label(priority[1], "first `priority`")],
                        help="give one `priority K`"))
                priority = (value, span)
            elif kind == "hot":
                hot = True
        point = A.SyncPoint(tuple(requests), replay, tuple(waits), tuple(blocks),
                            binder.name if binder else None, priority[0] if priority else None, hot,
                            self.sp(meta), req_span, blk_span,
                            tuple(request_guards) if any(g is not None for g in request_guards) else (),
                            tuple(block_guards) if any(g is not None for g in block_guards) else ())
        return A.Sync(point, self.sp(meta))

    def attach_guard(self, last: tuple[str, int, int] | None, value: A.Expr, span: Span, waits: list[A.WaitClause],
                     request_guards: list[A.Expr | None], block_guards: list[A.Expr | None],
                     guard_spans: dict[tuple[str, int, int], Span]) -> None:
        """An `if g` clause of a sync point: the guard of the clause before it (``last``: ("wait", index)
        or ("request"/"block", first, end)), or a diagnostic when there is none or it has one already."""
        if last is None:
            self.diags.append(error(
                "guard-position", "a guard `if ...` must follow the `request`, `wait` or `block` it "
                "restricts", span, label="not after a `request`, `wait` or `block`",
                help="write `wait E if condition` (or `block E as e if condition`); to branch, start a "
                "new statement with `if c { ... }`"))
        elif last in guard_spans or (last[0] == "wait" and waits[last[1]].guard is not None):
            first = guard_spans.get(last) or _expr_span(waits[last[1]].guard)
            self.diags.append(error(
                "duplicate-clause", f"this `{last[0]}` already has a guard", span,
                labels=[Label(first, "first guard")], help="combine the conditions with `and`"))
        elif last[0] == "wait":
            w = waits[last[1]]
            waits[last[1]] = A.WaitClause(w.patterns, value, _join(w.span, span))
            guard_spans[last] = _expr_span(value)
        else:
            target = request_guards if last[0] == "request" else block_guards
            for i in range(last[1], last[2]):
                target[i] = value
            guard_spans[last] = _expr_span(value)

    def duplicate_binder(self, first: _Binder, again: _Binder) -> None:
        self.diags.append(error(
            "duplicate-clause", f"this sync point already binds its event to `{first.name}`", again.span,
            label="second binding", labels=[Label(first.span, "first bound here")],
            help="a sync point binds the triggered event once: keep one `as x` (or `x = ...`)"))

    def bound_sync(self, meta: Any, ch: list[Any]) -> A.Sync:
        name, sync = ch
        p = sync.point
        if p.binder is not None:
            self.diags.append(error(
                "duplicate-clause", f"this sync point binds its event both to `{name}` and to `{p.binder}`",
                self.tsp(name), label="bound here",
                help=f"keep one: `{name} = wait ...` or `wait ... as {p.binder}`"))
        point = A.SyncPoint(p.requests, p.replay, p.waits, p.blocks, str(name), p.priority, p.hot, p.span,
                            p.request_span, p.block_span, p.request_guards, p.block_guards)
        return A.Sync(point, self.sp(meta))

    def guard_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("guard", ch[0], self.sp(meta))

    def request_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        replay = bool(ch and isinstance(ch[-1], Token) and ch[-1].type == "REPLAY")
        events = tuple(c for c in ch if isinstance(c, A.EventPattern))
        return ("request", (events, replay), self.sp(meta))

    def wait_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("wait", A.WaitClause(ch[0], None, self.sp(meta)), self.sp(meta))

    def block_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("block", (ch[0], None), self.sp(meta))

    def until_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("until", ch[0], self.sp(meta))

    def priority_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("priority", ch[1], self.sp(meta))

    def hot_clause(self, meta: Any, ch: list[Any]) -> tuple[str, Any, Span]:
        return ("hot", True, self.sp(meta))

    def assign(self, meta: Any, ch: list[Any]) -> A.Assign:
        return A.Assign(str(ch[0]), ch[1], self.sp(meta))

    def var_decl(self, meta: Any, ch: list[Any]) -> A.VarDecl:
        return A.VarDecl(str(ch[0]), ch[1], ch[2], self.sp(meta))

    def loop_stmt(self, meta: Any, ch: list[Any]) -> A.Loop:
        return A.Loop(ch[0], self.sp(meta))

    def repeat_stmt(self, meta: Any, ch: list[Any]) -> A.Repeat:
        return A.Repeat(ch[0], ch[1], self.sp(meta))

    def if_stmt(self, meta: Any, ch: list[Any]) -> A.If:
        test, then, orelse = ch
        if isinstance(orelse, A.If):
            orelse = (orelse,)
        return A.If(test, then, orelse or (), self.sp(meta))

    def break_stmt(self, meta: Any, ch: list[Any]) -> A.Break:
        return A.Break(self.sp(meta))

    def assert_stmt(self, meta: Any, ch: list[Any]) -> A.Assert:
        msg = _unquote(ch[1]) if ch[1] is not None else None
        return A.Assert(ch[0], msg, self.sp(meta))

    # -- rules and dnn
    def rule_decl(self, meta: Any, ch: list[Any]) -> A.RuleDecl:
        name = ch[0]
        params = ch[1] or ()
        when = None
        blocks: list[A.Pattern] = []
        modifies: list[A.Modify] = []
        for item in ch[2:]:
            if isinstance(item, A.When):
                when = item
            elif isinstance(item, A.Modify):
                modifies.append(item)
            elif isinstance(item, tuple) and item and item[0] == "block":
                blocks.extend(item[1][0])
        return A.RuleDecl(str(name), params, when, tuple(blocks), tuple(modifies), self.sp(meta), self.tsp(name))

    def when_clause(self, meta: Any, ch: list[Any]) -> A.When:
        return A.When(ch[0], _name(ch[1]), ch[2], self.sp(meta))

    def dnn_decl(self, meta: Any, ch: list[Any]) -> A.DnnDecl:
        name, inp, *rest = ch
        outs = [r for r in rest if isinstance(r, Token)]
        body = [r for r in rest if isinstance(r, tuple)]
        options = body[0] if body else ()
        return A.DnnDecl(str(name), str(inp), tuple(str(o) for o in outs), options, self.sp(meta),
                         self.tsp(name), self.tsp(inp), tuple(self.tsp(o) for o in outs))

    def dnn_body(self, meta: Any, ch: list[Any]) -> tuple[A.DnnOption, ...]:
        return tuple(ch)

    def dnn_opt(self, meta: Any, ch: list[Any]) -> A.DnnOption:
        return A.DnnOption(str(ch[0]), tuple(ch[1:]), self.sp(meta))

    # -- patterns
    def pattern_list(self, meta: Any, ch: list[Any]) -> tuple[A.Pattern, ...]:
        out: list[A.Pattern] = []
        for item in ch:
            last = out[-1] if out else None
            if isinstance(last, A.AnyPattern) and last.excepts and isinstance(item, A.EventPattern):
                # `any except P, Q`: the rest of the list belongs to the exceptions
                out[-1] = A.AnyPattern(last.excepts + (item,), last.span)
            else:
                out.append(item)
        return tuple(out)

    def any_pat(self, meta: Any, ch: list[Any]) -> A.AnyPattern:
        return A.AnyPattern((), self.sp(meta))

    def any_except(self, meta: Any, ch: list[Any]) -> A.AnyPattern:
        return A.AnyPattern((ch[1],), self.sp(meta))

    def event_pat(self, meta: Any, ch: list[Any]) -> A.EventPattern:
        name = ch[0]
        args = tuple(a for a in ch[1:] if a is not None)
        has_args = len(ch) > 1 and (bool(args) or self._has_parens(meta, name))
        return A.EventPattern(str(name), args, has_args, self.sp(meta), self.tsp(name))

    event_expr = event_pat

    def _has_parens(self, meta: Any, name: Token) -> bool:
        return bool(not getattr(meta, "empty", True) and meta.end_column > (name.end_column or 0))  # noqa: E501

    def pos_arg(self, meta: Any, ch: list[Any]) -> A.PatArg:
        value = ch[0]
        if isinstance(value, A.Name) and value.id == "_":
            return A.PatArg(None, None, self.sp(meta))
        return A.PatArg(None, value, self.sp(meta))

    def kw_arg(self, meta: Any, ch: list[Any]) -> A.PatArg:
        value = ch[1]
        if isinstance(value, A.Name) and value.id == "_":
            value = None
        return A.PatArg(str(ch[0]), value, self.sp(meta))

    # -- expressions
    def cond(self, meta: Any, ch: list[Any]) -> A.Cond:
        return A.Cond(ch[0], ch[1], ch[2], self.sp(meta))

    def or_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("or", ch[0], ch[1], self.sp(meta))

    def and_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("and", ch[0], ch[1], self.sp(meta))

    def not_(self, meta: Any, ch: list[Any]) -> A.Unary:
        return A.Unary("not", ch[0], self.sp(meta))

    def compare(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp(str(ch[1]), ch[0], ch[2], self.sp(meta))

    def is_(self, meta: Any, ch: list[Any]) -> A.Is:
        return A.Is(ch[0], ch[1], self.sp(meta))

    def binop(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp(str(ch[1]), ch[0], ch[2], self.sp(meta))

    def neg(self, meta: Any, ch: list[Any]) -> A.Expr:
        operand = ch[1]
        if isinstance(operand, A.Num) and not operand.text.startswith("-"):
            return A.Num(-operand.value, "-" + operand.text, self.sp(meta))
        return A.Unary("-", operand, self.sp(meta))

    def pow_(self, meta: Any, ch: list[Any]) -> A.BinOp:
        return A.BinOp("**", ch[0], ch[1], self.sp(meta))

    def getattr(self, meta: Any, ch: list[Any]) -> A.Attr:
        return A.Attr(ch[0], str(ch[1]), self.sp(meta))

    def getitem(self, meta: Any, ch: list[Any]) -> A.Index:
        return A.Index(ch[0], ch[1], self.sp(meta))

    def call(self, meta: Any, ch: list[Any]) -> A.Call:
        args = tuple(a for a in ch[1:] if a is not None)
        return A.Call(str(ch[0]), args, self.sp(meta))

    def number(self, meta: Any, ch: list[Any]) -> A.Num:
        text = str(ch[0])
        mantissa, _, exponent = text.lower().partition("e")
        if len(mantissa) > MAX_DIGITS or (exponent and abs(int(exponent)) > MAX_DIGITS):
            self.diags.append(error("number", f"the number `{text[:20]}{'...' if len(text) > 20 else ''}` is too "
                                    "large to be useful", self.sp(meta), label="too large",
                                    help=f"numbers have at most {MAX_DIGITS} digits and exponents within "
                                    f"±{MAX_DIGITS}"))
            return A.Num(Fraction(0), "0", self.sp(meta))
        return A.Num(Fraction(text), text, self.sp(meta))

    def string(self, meta: Any, ch: list[Any]) -> A.Str:
        return A.Str(_unquote(ch[0]), self.sp(meta))

    def true(self, meta: Any, ch: list[Any]) -> A.Bool:
        return A.Bool(True, self.sp(meta))

    def false(self, meta: Any, ch: list[Any]) -> A.Bool:
        return A.Bool(False, self.sp(meta))

    def name(self, meta: Any, ch: list[Any]) -> A.Name:
        return A.Name(str(ch[0]), self.sp(meta))


class _Binder(NamedTuple):
    """An `as x` clause: the name and where it was written."""

    name: str
    span: Span


def _name(b: _Binder | None) -> str | None:
    return b.name if b is not None else None


def _expr_span(e: Any) -> Span:
    return e.span


def _join(a: Span, b: Span) -> Span:
    return Span(a.file, a.line, a.column, b.end_line, b.end_column)


def _unquote(tok: Any) -> str:
    s = str(tok)[1:-1]
    return s.replace('\\"', '"').replace("\\n", "\n").replace("\\\\", "\\")


#: deeper trees than this are refused (the checker and the lowering recurse over them)
MAX_DEPTH = 100
#: the most digits, and the largest exponent, a number literal may have
MAX_DIGITS = 300


#: chains of one associative operator longer than this are rebuilt as balanced trees
CHAIN_MIN = 16


def _chain_class(node: Any) -> str | None:
    """Which flat chain a tree node continues: `and`, `or`, `sum` (+ and -), `mul` (*), else None."""
    if not isinstance(node, Tree):
        return None
    if node.data in ("and_", "or_"):
        return str(node.data)
    if node.data == "binop" and len(node.children) == 3:
        op = str(node.children[1])
        return "sum" if op in ("+", "-") else "mul" if op == "*" else None
    return None


def _meta(first: Any, last: Any) -> Meta:
    m = Meta()
    a, b = first.meta, last.meta
    m.line, m.column, m.start_pos = a.line, a.column, a.start_pos
    m.end_line, m.end_column, m.end_pos = b.end_line, b.end_column, b.end_pos
    m.empty = False
    return m


def _balanced(data: str, terms: list[Any], op: Token | None) -> Any:
    """``terms`` joined by one associative operator as a tree of depth log2(len(terms)) (recursion depth
    is that logarithm too)."""
    if len(terms) == 1:
        return terms[0]
    mid = len(terms) // 2
    left, right = _balanced(data, terms[:mid], op), _balanced(data, terms[mid:], op)
    children = [left, op, right] if op is not None else [left, right]
    return Tree(data, children, _meta(terms[0], terms[-1]))


def _flatten_chains(tree: Tree) -> None:
    """Rebuild long left-nested chains (`1 + 1 + ... + 1`, `a and b and ...`) as balanced trees, in place.

    A flat chain is not nesting: `a + b + c` is one level to the user, but LALR builds it left-nested,
    and every later pass recurses over it.  `and`, `or`, `+` and `*` are associative over exact numbers,
    and `a - b` is `a + (-b)`, so the balanced tree means the same.  Chains with `/` or `%` stay as
    written (they are not associative) and count as nesting.  Iterative: never recurses on the input.
    """
    stack: list[Tree] = [tree]
    while stack:
        node = stack.pop()
        cls = _chain_class(node)
        if cls is not None and isinstance(node.meta, Meta) and not getattr(node.meta, "empty", True):
            terms: list[Any] = []
            ops: list[str] = []
            n: Any = node
            while _chain_class(n) == cls:
                if cls in ("and_", "or_"):
                    terms.append(n.children[1])
                    ops.append("")
                else:
                    terms.append(n.children[2])
                    ops.append(str(n.children[1]))
                n = n.children[0]
            terms.append(n)
            ops.append("+")
            terms.reverse()
            ops.reverse()
            if len(terms) > CHAIN_MIN and all(isinstance(t, Tree) for t in terms):
                op_tok: Token | None = None
                if cls == "sum":      # ops[i] is the operator before terms[i] (ops[0] stands for the first term)
                    terms = [terms[0]] + [t if o != "-" else Tree("neg", [Token("MINUS", "-"), t], t.meta)
                                          for t, o in zip(terms[1:], ops[1:], strict=True)]
                    op_tok = Token("PLUS", "+")
                elif cls == "mul":
                    op_tok = Token("STAR", "*")
                new = _balanced("binop" if cls in ("sum", "mul") else cls, terms, op_tok)
                node.data, node.children = new.data, new.children
        stack.extend(c for c in node.children if isinstance(c, Tree))


def _too_deep(tree: Tree, file: str) -> Diagnostic | None:
    """A diagnostic at the first node nested deeper than MAX_DEPTH, found without recursion."""
    stack: list[tuple[Tree, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            span = _span(file, node.meta)
            span = Span(file, span.line, span.column, span.line, span.column + 1)
            return error("too-deep", f"this is nested too deeply (more than {MAX_DEPTH} levels)", span,
                         label="too deep", help="split the expression or the nested blocks, e.g. with constants "
                         "or separate scenarios")
        stack.extend((c, depth + 1) for c in node.children if isinstance(c, Tree))
    return None


def parse(text: str, file: str = "<input>") -> A.Module:
    """Parse source text; raises CompileError with the syntax diagnostics of bad input (the first
    error, then one for each later top-level declaration that does not parse either)."""
    text = text.removeprefix("\ufeff")             # a UTF-8 byte order mark is not part of the program
    try:
        tree: Tree = parse_tree(text)
    except UnexpectedInput as exc:
        diag = syntax_diagnostic(exc, text, file)
        raise CompileError([diag, *more_syntax_errors(text, file, exc, diag)]) from None
    _flatten_chains(tree)
    deep = _too_deep(tree, file)
    if deep is not None:
        raise CompileError([deep])
    builder = _ToAst(file)
    try:
        module = builder.transform(tree)
    except VisitError as exc:  # a bug in the builder, not the user's fault: let it surface
        raise exc.orig_exc from exc
    if builder.diags:
        raise CompileError(builder.diags)
    assert isinstance(module, A.Module)
    return module
