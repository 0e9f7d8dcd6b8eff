"""Hostile programs for `bpc check`: wide domains, many instances, non-linear guards, long chains, huge
`repeat`s, missing imports, extreme `--set` values, each then mutated a little.

The property (issue 13): `bpc check` under small bounds (``--timeout``, ``--max-states``,
``--max-memory`` where the checker has it, and an address-space limit like ``ulimit -v``) exits 0, 1, 2
or 3, never 70, never prints a Python traceback, is never killed, and stops within its time bound
(plus a fixed slack for compiling and reporting).

tests/test_fuzz.py runs a few of these in the suite; this module runs many offline::

    nice .venv/bin/python -m tests.fuzz_offline --n 10000 --out /tmp/bpc-fuzz

printing a tally of outcomes and saving every failing input (program, options, stderr) under ``--out``.
Each program runs in a child forked from a warm parent (z3 and the kernels already imported), so the
cost per program is its check alone.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing
import multiprocessing.connection
import random
import re
import resource
import shutil
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OK_EXITS = (0, 1, 2, 3)


@dataclass(frozen=True)
class Case:
    """One hostile input: the program, `bpc check` options, other files it may import, the family."""

    text: str
    args: tuple[str, ...] = ()
    files: tuple[tuple[str, str], ...] = ()
    family: str = ""
    path: str | None = None          # check this path instead of the written program (/dev/zero)


# -- the families ---------------------------------------------------------------------------------------

BIG = ["10", "1000", "1000000", "10**9", "10**12", "2**63", "2**64 + 1", "10**300", "10**1000", "10 ** 10 ** 10"]


def wide_domain(rng: random.Random) -> Case:
    hi = rng.choice(BIG)
    lo = rng.choice(["0", "0", f"-({hi})", "-1"])
    a, b = rng.randrange(10), rng.randrange(10)
    parts = [f"event Pick(i: int {lo}..{hi})", "event Done",
             f"scenario Req {{ request Pick({a}) }}", f"scenario Wai {{ wait Pick({b}); request Done }}"]
    if rng.random() < 0.5:
        parts.append(f"scenario Gua {{ loop {{ wait Pick as p if p.i > {rng.choice(BIG)} or p.i * p.i == {b}\n"
                     "  request Done } }")
    if rng.random() < 0.5:
        step = rng.choice(["1", "2", hi, f"x * {rng.randrange(2, 10)}"])
        parts.append(f"scenario Cnt {{ var x: int {lo}..{hi} = 0\n  loop {{ wait Pick; x = x + {step} }} }}")
    if rng.random() < 0.3:
        parts.append(f"input event Obs(n: int 0..{hi}, r: real 0..1)\noutput event Out(k: int 0..{hi})\n"
                     f"dnn Net: Obs -> Out\nrule Rb {{ when Obs as o if o.n > {a} and o.r < 0.5 block Out({b}) }}")
    return Case("\n".join(parts) + "\n", family="wide-domain")


def many_instances(rng: random.Random) -> Case:
    n = rng.choice([31, 64, 100, 200, 300, 1000])
    k = rng.choice([1, 2, 3])
    shape = rng.choice(["watchers", "counters", "ring", "mixed"])
    parts = [f"const N = {n}", "event Go", "event E(i: int 0..N-1)"]
    if shape in ("watchers", "mixed"):
        parts += [f"scenario W(i: 0..N-1) {{ {'wait Go; ' * k}request E(i) }}", "scenario G { loop { request Go } }"]
    if shape in ("counters", "mixed"):
        parts.append(f"event F(i: int 0..N-1)\nscenario C(i: 0..N-1) {{ repeat {k + 1} {{ request F(i) }} }}")
    if shape == "ring":
        parts.append("scenario R(i: 0..N-1) { loop { wait E(i); request E((i + 1) % N) } }\n"
                     "scenario Start { request E(0) }")
    return Case("\n".join(parts) + "\n", family="many-instances")


NONLINEAR = ["o.x ** 2 > 4", "exp(o.x) > 100", "log(o.x + 1) < 0.5", "o.x * o.y > 0.3", "o.x ** 3 + o.y ** 2 < 0.1",
             "exp(exp(o.x)) > 10", "o.x ** 0.5 > 0.2", "o.x / (o.y + 0.001) > 2", "min(o.x, o.y) ** 2 >= 0.25",
             "abs(o.x - o.y) ** 2 < 0.01", "o.x ** (10 ** 10) > 0.5", "log(o.x) > 0", "o.x / o.y > 1",
             "exp(1000 * o.x) > 1", "o.x * o.x * o.x * o.y * o.y > 0.001", "clip(o.x ** 2, 0, 1) == 0.5",
             "o.x ** -1 > 3", "log(0) < o.x", "exp(o.x) * exp(o.y) > exp(1)", "o.v[0] * o.v[1] > o.v[2] ** 2"]


def nonlinear(rng: random.Random) -> Case:
    v = rng.choice([3, 5, 20, 50, 60])
    parts = [f"enum A {{ L, R, S }}\ninput event Obs(x: real 0..1, y: real 0..1, v: real[{v}] 0..1)",
             "output event Act(a: A, score: real 0..1)", "dnn P: Obs -> Act"]
    for n in range(rng.randrange(1, 4)):
        parts.append(f"rule N{n} {{ when Obs as o if {rng.choice(NONLINEAR)} block Act({rng.choice('LRS')}) }}")
    style = rng.random()
    if style < 0.25:                      # one guard over many independent predicates
        m = rng.randrange(min(5, v), v + 1)
        guard = " or ".join(f"o.v[{i}] > 0.5" for i in range(m))
        parts.append(f"rule Wide {{ when Obs as o if {guard} block Act(L) }}")
    elif style < 0.5:                     # many rules, each on its own predicate
        for i in range(min(v, rng.randrange(5, 25))):
            parts.append(f"rule P{i} {{ when Obs as o if o.v[{i}] > 0.{rng.randrange(1, 10)} block Act(S) }}")
    elif style < 0.75:                    # a real local accumulating a payload
        parts.append("scenario Acc {\n  var total: real = 0\n  loop {\n    s = wait Obs\n"
                     f"    total = total + {rng.choice(['s.x', 's.x * s.y', 'exp(s.x)', 's.x ** 2'])}\n"
                     "    if total > 1 { assert false, \"too much\" }\n  }\n}")
    else:                                 # a guarded wait that check and run must agree on
        parts.append(f"scenario S {{ loop {{ wait Obs as o if {rng.choice(NONLINEAR)}\n  request Act }} }}")
    return Case("\n".join(parts) + "\n", family="nonlinear")


def chains(rng: random.Random) -> Case:
    n = rng.choice([100, 150, 300, 1000, 3000])
    kind = rng.choice(["sum", "paren", "and", "not", "neg", "ifelse", "product"])
    if kind == "sum":
        expr = "+".join(["1"] * n)
    elif kind == "paren":
        expr = "(" * n + "1" + ")" * n
    elif kind == "and":
        expr = " and ".join(["true"] * n)
    elif kind == "not":
        expr = "not " * n + "true"
    elif kind == "neg":
        expr = "-" * n + "1"
    elif kind == "ifelse":
        expr = "".join(f"if {i} > 0 then {i} else " for i in range(n)) + "0"
    else:
        expr = "*".join(["2"] * n)
    if kind in ("and", "not"):
        text = f"const C = {expr}\nevent A\nscenario S {{ if C {{ request A }} }}\n"
    else:
        text = f"const C = {expr}\nevent A(i: int 0..3)\nscenario S {{ request A(C % 4) }}\n"
    if rng.random() < 0.5:
        guard = " and ".join(["o.x > 0.1"] * min(n, 400))
        text += ("input event Obs(x: real 0..1)\noutput event Act\ndnn D: Obs -> Act\n"
                 f"rule Long {{ when Obs as o if {guard} block Act }}\n")
    return Case(text, family="chains")


def huge_repeat(rng: random.Random) -> Case:
    k = rng.choice(["1000000", "10**9", "10**12", "10**100", "N", "N * N"])
    nested = rng.random() < 0.3
    body = f"repeat {k} {{ repeat {k} {{ request A }} }}" if nested else f"repeat {k} {{ request A }}"
    text = f"const N = 1000\nevent A\nevent B\nscenario R {{ {body} }}\nscenario T {{ loop {{ wait A; request B }} }}\n"
    args: tuple[str, ...] = ()
    if rng.random() < 0.4:
        args = ("--set", f"N={rng.choice(['1e400', '10**9', '-1', '1e9', 'nan', 'inf', '0.5', '99999999999999999999'])}")
    return Case(text, args=args, family="huge-repeat")


def imports(rng: random.Random) -> Case:
    target = rng.choice(['"missing.bp"', '"/dev/zero"', '"."', '""', '"fuzz.bp"', '"lib/a.bp"', '"../../etc/passwd"',
                         '"a.bp"', '"b.bp"'])
    text = f"import {target}\nevent A\nscenario S {{ request A }}\n"
    files = (("a.bp", 'import "b.bp"\nevent FromA\n'), ("b.bp", 'import "a.bp"\nevent FromB\n'),
             ("lib/a.bp", "event A\nscenario T { wait A }\n"))
    return Case(text, files=files, family="imports")


def hostile_paths(rng: random.Random) -> Case:
    path = rng.choice(["/dev/zero", "/dev/null", "/nonexistent/x.bp", "."])
    return Case("", family="paths", path=path)


FAMILIES = [wide_domain, many_instances, nonlinear, chains, huge_repeat, imports]

TOKEN = re.compile(r'"(?:[^"\\\n]|\\.)*"|#[^\n]*|[A-Za-z_][A-Za-z0-9_]*|\d+(?:\.\d+)?(?:[eE][+-]?\d+)?|'
                   r"\.\.|->|\*\*|[<>=!]=|\s+|.", re.S)
HOSTILE_VOCAB = ["10**1000", "10**9", "2**63", "0..10**12", "1e400", "-1e400", "exp(1000)", "**", "*", "/ 0", "%",
                 "0", "-1", "300", "N", "i", "o.x", "and", "or", "not", "if", "repeat 99999999", "loop", "{", "}",
                 "(", ")", "..", ",", "hot", "wait any", "block any", "request", "var q: int 0..10**9 = 0", "\n"]


def mutate(text: str, rng: random.Random, times: int) -> str:
    """A few token-level changes: delete, duplicate, swap, replace or insert (hostile words)."""
    for _ in range(times):
        toks = TOKEN.findall(text) or [""]
        i = rng.randrange(len(toks))
        op = rng.choice(["delete", "duplicate", "swap", "replace", "insert", "number"])
        if op == "delete":
            del toks[i]
        elif op == "duplicate":
            toks.insert(i, toks[i])
        elif op == "swap" and i + 1 < len(toks):
            toks[i], toks[i + 1] = toks[i + 1], toks[i]
        elif op == "replace":
            toks[i] = rng.choice(HOSTILE_VOCAB + toks)
        elif op == "number":                 # grow a number in place
            nums = [j for j, t in enumerate(toks) if t.isdigit()]
            if nums:
                toks[rng.choice(nums)] = rng.choice(BIG)
        else:
            toks.insert(i, " " + rng.choice(HOSTILE_VOCAB) + " ")
        text = "".join(toks)
    return text


def hostile_case(rng: random.Random) -> Case:
    """One hostile program: a family's program, mutated 0-2 times (half of them untouched)."""
    if rng.random() < 0.02:
        return hostile_paths(rng)
    case = rng.choice(FAMILIES)(rng)
    times = rng.choice([0, 0, 0, 1, 2])
    if times:
        case = Case(mutate(case.text, rng, times), case.args, case.files, case.family + "+mutated")
    return case


# -- running one case -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Bounds:
    """The bounds a run is given and the slack allowed over ``timeout`` before it counts as exceeded."""

    timeout: float = 2.0
    max_states: int = 2000
    max_memory: str = "512M"
    address_space: int = 1 << 30       # bytes on top of the parent's current size (like `ulimit -v`)
    slack: float = 10.0


@dataclass
class Outcome:
    code: int                          # the exit code; -1 crashed, -2 over time, -3 killed
    seconds: float
    stderr: str = ""
    stdout: str = ""
    problems: list[str] = field(default_factory=list)


def supports(option: str) -> bool:
    """Whether this checkout's `bpc check` has ``option`` (``--max-memory`` is being added in issue 13)."""
    from bpc.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()), contextlib.suppress(SystemExit):
        main(["check", "--help"])
    return option in out.getvalue()


def _vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def _child(conn: Connection, argv: list[str], limit: int, cwd: str) -> None:
    import os

    os.chdir(cwd)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    out, err = io.StringIO(), io.StringIO()
    try:
        from bpc.cli import main

        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except BaseException:  # noqa: BLE001 (the parent reports it)
        code = -1
        err.write(traceback.format_exc())
    try:
        conn.send((code, out.getvalue(), err.getvalue()[-20000:]))   # the whole report: it must parse
    except Exception:  # noqa: BLE001 (an unpicklable or huge result: say so)
        conn.send((-1, "", "could not send the result back"))
    conn.close()


class Run:
    """`bpc check --json` on one case, running in a forked child under ``bounds`` (started at once)."""

    def __init__(self, case: Case, bounds: Bounds, max_memory: bool) -> None:
        self.case, self.bounds = case, bounds
        self.tmp = tempfile.TemporaryDirectory(prefix="bpc-fuzz-")
        tmp = Path(self.tmp.name)
        for name, text in case.files:
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text, encoding="utf-8")
        path = case.path or "fuzz.bp"
        if case.path is None:
            (tmp / "fuzz.bp").write_text(case.text, encoding="utf-8", errors="surrogatepass")
        argv = ["check", path, "--json", "-q", "--timeout", str(bounds.timeout), "--max-states", str(bounds.max_states),
                *(["--max-memory", bounds.max_memory] if max_memory else []), *case.args]
        ctx = multiprocessing.get_context("fork")
        self.conn, child = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_child, args=(child, argv, _vm_size() + bounds.address_space, str(tmp)))
        self.t0 = time.monotonic()
        self.proc.start()
        child.close()

    @property
    def deadline(self) -> float:
        return self.t0 + self.bounds.timeout + self.bounds.slack

    def finish(self) -> Outcome:
        """Collect the result (waiting until the deadline at most), stop the child, judge the property."""
        try:
            if self.conn.poll(max(0.0, self.deadline - time.monotonic())):
                code, out, err = self.conn.recv()
            else:
                code, out, err = -2, "", (f"still running after {self.bounds.timeout + self.bounds.slack:.0f} s "
                                          f"(--timeout {self.bounds.timeout})")
        except EOFError:
            code, out, err = -3, "", "the child died without a result"
        finally:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join()
            self.conn.close()
            self.tmp.cleanup()
        outcome = Outcome(code, time.monotonic() - self.t0, err, out)
        if code == -3:
            outcome.problems.append(f"killed (exit status {self.proc.exitcode})")
        elif code == -2:
            outcome.problems.append(err)
        elif code not in OK_EXITS:
            outcome.problems.append(f"exit {code}")
        if "Traceback (most recent call last)" in outcome.stderr:
            outcome.problems.append("a Python traceback on stderr")
        if code in OK_EXITS and code != 2:
            try:
                json.loads(out)
            except json.JSONDecodeError:
                outcome.problems.append("no JSON report on stdout")
        return outcome


def run_case(case: Case, bounds: Bounds, max_memory: bool) -> Outcome:
    """One case, start to finish."""
    return Run(case, bounds, max_memory).finish()


def signature(outcome: Outcome) -> str:
    """A short name for a failure, to group them: the internal error's first line, or the problem."""
    m = re.search(r"internal error: (\w+): ?(.{0,60})", outcome.stderr)
    if m:
        return f"exit 70 {m.group(1)}: {re.sub(r'[0-9]{6,}', 'N', m.group(2))}"
    return outcome.problems[0][:60] if outcome.problems else "ok"


def warm_up() -> None:
    """One check in this process, so that every forked child starts with the lazy imports done."""
    from bpc.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main(["check", str(ROOT / "rules" / "examples" / "hot_cold.bp"), "--json", "-q"])


def _save(out_dir: Path, n: int, case: Case, outcome: Outcome) -> Path:
    d = out_dir / f"{n:05d}-{case.family}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "fuzz.bp").write_text(case.text, encoding="utf-8", errors="surrogatepass")
    for name, text in case.files:
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_text(text, encoding="utf-8")
    (d / "args.json").write_text(json.dumps({"path": case.path, "args": list(case.args), "code": outcome.code,
                                             "seconds": round(outcome.seconds, 2), "problems": outcome.problems}),
                                 encoding="utf-8")
    (d / "stderr.txt").write_text(outcome.stderr, encoding="utf-8")
    return d


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="how many hostile programs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/bpc-fuzz"), help="failing inputs go here")
    ap.add_argument("--timeout", type=float, default=1.0, help="--timeout given to bpc check")
    ap.add_argument("--max-states", type=int, default=2000)
    ap.add_argument("--address-space", type=int, default=1024, help="MiB over the parent's size (ulimit -v)")
    ap.add_argument("--slack", type=float, default=5.0, help="seconds allowed over --timeout")
    ap.add_argument("--jobs", type=int, default=2, help="children running at once")
    args = ap.parse_args(argv)
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    bounds = Bounds(timeout=args.timeout, max_states=args.max_states, address_space=args.address_space << 20,
                    slack=args.slack)
    warm_up()
    max_memory = supports("--max-memory")
    rng = random.Random(args.seed)
    codes: Counter[str] = Counter()
    families: Counter[str] = Counter()
    failing: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    t0 = time.monotonic()
    running: list[tuple[int, Run]] = []
    started = done = 0
    while done < args.n:
        while started < args.n and len(running) < args.jobs:
            running.append((started, Run(hostile_case(rng), bounds, max_memory)))
            started += 1
        # the first to finish: whichever has a result, else the earliest deadline
        ready = multiprocessing.connection.wait([r.conn for _, r in running],
                                                timeout=max(0.0, min(r.deadline for _, r in running) - time.monotonic()))
        pick = next((x for x in running if x[1].conn in ready), min(running, key=lambda x: x[1].deadline))
        running.remove(pick)
        n, run = pick
        outcome = run.finish()
        done += 1
        label = {-1: "crash", -2: "over-time", -3: "killed"}.get(outcome.code, str(outcome.code))
        codes[label] += 1
        family = run.case.family.split("+")[0]
        families[family] += 1
        if outcome.problems:
            failing[family] += 1
            kinds[signature(outcome)] += 1
            _save(args.out, n, run.case, outcome)
        if done % 100 == 0 or done == args.n:
            summary = {"done": done, "seconds": round(time.monotonic() - t0), "exit_codes": dict(sorted(codes.items())),
                       "failing": sum(failing.values()), "failing_by_family": dict(failing),
                       "failures": dict(kinds.most_common()), "families": dict(families),
                       "max_memory_option": max_memory, "bounds": vars(args) | {"out": str(args.out)}}
            (args.out / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
            print(json.dumps({k: summary[k] for k in ("done", "seconds", "exit_codes", "failing")}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
