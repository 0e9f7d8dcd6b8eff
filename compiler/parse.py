"""Parse `.bp` source into the AST, turning lark's errors into diagnostics a person can act on."""

from __future__ import annotations

from fractions import Fraction
from typing import Any, NamedTuple

from lark import Token, Transformer, Tree, v_args
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken, VisitError

from ..grammar import parse_tree
from . import ast as A
from .diagnostics import CompileError, Diagnostic, Label, Span, error

# ---------------------------------------------------------------- syntax errors in words

_WORDS = {
    "NAME": "a name", "NUMBER": "a number", "STRING": "a string", "_NL": "a new line",
    "SEMICOLON": "`;`", "$END": "the end of the file", "COMP_OP": "a comparison",
    "LBRACE": "`{`", "RBRACE": "`}`", "LPAR": "`(`", "RPAR": "`)`", "LSQB": "`[`", "RSQB": "`]`",
    "COMMA": "`,`", "COLON": "`:`", "EQUAL": "`=`", "DOT": "`.`", "DOTDOT": "`..`", "ARROW": "`->`",
    "PLUS": "`+`", "MINUS": "`-`", "STAR": "`*`", "SLASH": "`/`", "PERCENT": "`%`",
}
_DECL_KEYWORDS = ("ENVIRONMENT", "CONST", "STRATEGY", "ENUM", "EVENT", "INPUT", "OUTPUT", "SET", "SCENARIO",
                  "RULE", "MODIFIER", "DNN", "PROPERTY")
_EXPR_START = {"NAME", "NUMBER", "STRING", "TRUE", "FALSE", "LPAR", "MINUS", "NOT", "IF"}


def _word(term: str) -> str:
    if term in _WORDS:
        return _WORDS[term]
    if term.startswith("__ANON"):
        return "an operator"
    return f"`{term.lower()}`"


def _expected_words(expected: set[str]) -> list[str]:
    exp = set(expected)
    words: list[str] = []
    if _EXPR_START <= exp:
        exp -= _EXPR_START
        words.append("an expression")
    if len(exp & set(_DECL_KEYWORDS)) >= 5:
        exp -= set(_DECL_KEYWORDS)
        words.append("a declaration (`scenario`, `event`, `rule`, `const`, ...)")
    if {"_NL", "SEMICOLON"} <= exp:
        exp -= {"_NL", "SEMICOLON"}
        words.append("the end of the statement")
    words.extend(sorted(_word(t) for t in exp if t != "WS"))
    return words


def _tok_text(tok: Token) -> str:
    if tok.type == "_NL":
        return "a new line"
    if tok.type == "$END":
        return "the end of the file"
    return f"`{tok}`"


def _unclosed_brace(text: str) -> tuple[int, int] | None:
    """Line and column of the innermost `{` that is never closed, ignoring comments and strings."""
    stack: list[tuple[int, int]] = []
    line, col, i = 1, 1, 0
    in_str = False
    while i < len(text):
        ch = text[i]
        if in_str:
            if ch == "\\":
                i += 1
                col += 1
            elif ch == '"' or ch == "\n":
                in_str = False
        elif ch == "#":
            while i < len(text) and text[i] != "\n":
                i += 1
            continue
        elif ch == '"':
            in_str = True
        elif ch == "{":
            stack.append((line, col))
        elif ch == "}" and stack:
            stack.pop()
        if ch == "\n":
            line, col = line + 1, 1
        else:
            col += 1
        i += 1
    return stack[-1] if stack else None


def syntax_diagnostic(exc: UnexpectedInput, text: str, file: str) -> Diagnostic:
    """One diagnostic for a lark syntax error, with the expected input named in words."""
    if isinstance(exc, UnexpectedCharacters):
        pos = exc.pos_in_stream or 0
        ch = text[pos] if pos < len(text) else "?"
        span = Span(file, exc.line, exc.column, exc.line, exc.column + 1)
        char_hints: list[str] = []
        if ch == "'":
            char_hints.append('strings use double quotes: "..."')
        elif ch in "&|":
            char_hints.append("write `and` / `or` for logical operators")
        elif ch == "!":
            char_hints.append("write `not` for negation, `!=` for inequality")
        else:
            char_hints.append("remove it; comments start with `#`")
        return error("syntax", f"unexpected character `{ch}`", span, label="not valid here", help=char_hints)
    assert isinstance(exc, UnexpectedToken | UnexpectedEOF)
    tok: Token = exc.token if isinstance(exc, UnexpectedToken) else Token("$END", "")
    expected = set(getattr(exc, "expected", None) or getattr(exc, "accepts", None) or ())
    if isinstance(exc, UnexpectedToken) and exc.accepts:
        expected = set(exc.accepts)
    words = _expected_words(expected)
    if tok.type == "$END" or getattr(tok, "line", None) is None:
        lines = text.splitlines() or [""]
        line = len(lines)
        col = len(lines[-1]) + 1
        span = Span(file, line, col, line, col + 1)
    else:
        line0, col0 = tok.line or 1, tok.column or 1
        end_col = tok.end_column or (col0 + len(str(tok)))
        span = Span(file, line0, col0, tok.end_line or line0, end_col)
    found = _tok_text(tok)
    msg = f"unexpected {found}"
    if words:
        msg += "; expected " + (words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1])
    hints: list[str] = []
    labels: list[Label] = []
    if tok.type in ("$END", "RBRACE") and "RBRACE" in expected or tok.type == "$END":
        where = _unclosed_brace(text)
        if where is not None:
            labels.append(Label(Span(file, where[0], where[1], where[0], where[1] + 1), "this `{` is not closed"))
            hints.append("add the missing `}`")
    if tok.type == "NAME" and ({"_NL", "SEMICOLON"} & expected):
        hints.append("put each statement on its own line, or separate them with `;`")
    if tok.type == "EQUAL" and "COMP_OP" in expected:
        hints.append("compare with `==`; `=` assigns")
    if tok.type == "LBRACE" and "ARROW" in expected:
        hints.append("an `on` clause names its target state: `on E -> next`")
    kw = str(tok).lower()
    if tok.type not in ("NAME", "$END") and kw.isalpha() and "NAME" in expected:
        hints.append(f"`{kw}` is a keyword and cannot be used as a name")
    return error("syntax", msg, span, label="unexpected here", labels=labels, help=hints)


# ---------------------------------------------------------------- tree -> AST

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
        waits: list[A.WaitClause] = []
        blocks: list[A.Pattern] = []
        replay = False
        binder: _Binder | None = None
        priority: tuple[A.Expr, Span] | None = None
        hot = False
        req_span = blk_span = None
        last_wait: int | None = None       # index in `waits` of a wait a following `if` may restrict
        for c in ch:
            if isinstance(c, _Binder):
                if binder is not None:
                    self.duplicate_binder(binder, c)
                binder = c
                continue                    # `wait P as x if g`: the guard still restricts the wait
            kind, value, span = c
            if kind == "guard":
                if last_wait is None:
                    self.diags.append(error(
                        "guard-position", "a guard `if ...` must follow the `wait` it restricts", span,
                        label="not after a `wait`",
                        help="write `wait E if condition`; to branch, start a new statement with `if c { ... }`"))
                elif waits[last_wait].guard is not None:
                    self.diags.append(error(
                        "duplicate-clause", "this `wait` already has a guard", span,
                        labels=[Label(_expr_span(waits[last_wait].guard), "first guard")],
                        help="combine the conditions with `and`"))
                else:
                    w = waits[last_wait]
                    waits[last_wait] = A.WaitClause(w.patterns, value, _join(w.span, span))
                last_wait = None
                continue
            last_wait = None
            if kind == "request":
                requests.extend(value[0])
                replay = replay or value[1]
                req_span = req_span or span
            elif kind == "wait":
                waits.append(value)
                last_wait = len(waits) - 1
            elif kind == "block":
                blocks.extend(value[0])
                blk_span = blk_span or span
                if value[1] is not None:
                    waits.append(A.WaitClause(value[1], None, span))
                    last_wait = len(waits) - 1
            elif kind == "priority":
                if priority is not None:
                    self.diags.append(error(
                        "duplicate-clause", "this sync point already has a `priority`", span,
                        labels=[Label(priority[1], "first `priority`")], help="give one `priority K`"))
                priority = (value, span)
            elif kind == "hot":
                hot = True
        point = A.SyncPoint(tuple(requests), replay, tuple(waits), tuple(blocks),
                            binder.name if binder else None, priority[0] if priority else None, hot,
                            self.sp(meta), req_span, blk_span)
        return A.Sync(point, self.sp(meta))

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
                            p.request_span, p.block_span)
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
        return ("block", (ch[0], ch[1]), self.sp(meta))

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
        return A.Num(Fraction(str(ch[0])), str(ch[0]), self.sp(meta))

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


def parse(text: str, file: str = "<input>") -> A.Module:
    """Parse source text; raises CompileError with one syntax diagnostic on bad input."""
    try:
        tree: Tree = parse_tree(text)
    except UnexpectedInput as exc:
        raise CompileError([syntax_diagnostic(exc, text, file)]) from None
    builder = _ToAst(file)
    try:
        module = builder.transform(tree)
    except VisitError as exc:  # a bug in the builder, not the user's fault: let it surface
        raise exc.orig_exc from exc
    if builder.diags:
        raise CompileError(builder.diags)
    assert isinstance(module, A.Module)
    return module
