"""The corpus's peer numbers that no BPjs/BPpy test states, computed with BPpy 1.0.4.

Each function below writes one corpus program (tests/corpus/*.bp) again as BPpy b-threads and explores
it with ``bppy.utils.dfs.DFSBProgram`` (event-list mode: BPpy explores each b-thread, then their
product).  In that mode an assertion cannot raise (each b-thread is explored alone, on every event),
so an asserting b-thread sets a local ``failed`` and waits forever; ``failed_assertion_states`` counts the
reachable states where one did.  BPpy identifies a b-thread state by its sync statement together with the generator's local
variables, so the encodings reset locals that would carry history, as the .bp programs do not keep it.

Run ``python -m tests.corpus.bppy_answers [NAME...]``: one line per program with states, transitions,
terminal states, deadlock states and the length of the shortest deadlock.  The .bp headers cite these
lines.  Not a test (pytest does not collect it): BPpy takes seconds to minutes on the larger programs.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Generator
from typing import Any


def _bp() -> Any:
    import bppy

    return bppy


def explore(threads: Callable[[], list[Any]], events: list[Any] | None, priority: bool = False) -> dict[str, int]:
    """States, transitions, terminal and deadlock states, shortest deadlock of the b-program.

    ``events=None`` uses BPpy's replay mode (every prefix re-run on the whole program), needed where a
    b-thread alone has infinitely many states (a counter) that the product keeps finite."""
    bp = _bp()
    from bppy.utils.dfs import DFSBProgram

    def gen() -> Any:
        ess = (bp.PriorityBasedEventSelectionStrategy(default_priority=0) if priority
               else bp.SimpleEventSelectionStrategy())
        return bp.BProgram(bthreads=threads(), event_selection_strategy=ess)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        init, visited = DFSBProgram(gen, event_list=events, max_trace_length=100_000).run()
    index = {s: i for i, s in enumerate(visited)}
    transitions = terminal = deadlocks = failed = 0
    dead: set[int] = set()
    for i, s in enumerate(visited):
        transitions += len(s.transitions)
        failed += any(_data(n) is not None and _data(n).get("locals", {}).get("failed") for n in s.nodes)
        if not s.transitions:
            requested = any(_data(n) is not None and _data(n).get("request") not in (None, [], ())
                            for n in s.nodes)
            if requested:
                deadlocks += 1
                dead.add(i)
            else:
                terminal += 1
    shortest = -1
    dist = {index[init]: 0}
    queue = deque([index[init]])
    while queue:
        i = queue.popleft()
        if i in dead:
            shortest = dist[i]
            break
        for t in visited[i].transitions.values():
            j = index[t]
            if j not in dist:
                dist[j] = dist[i] + 1
                queue.append(j)
    return {"states": len(visited), "transitions": transitions, "terminal": terminal,
            "deadlock_states": deadlocks, "shortest_deadlock": shortest, "failed_assertion_states": failed}


def _data(node: Any) -> Any:
    """A b-thread's sync statement in a product node (a dict in replay mode)."""
    return node.data


def _ev(name: str) -> Any:
    return _bp().BEvent(name)


def two_looping() -> dict[str, int]:
    bp = _bp()

    @bp.thread
    def bt(name: str) -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(request=_ev(name))

    return explore(lambda: [bt("STAM1"), bt("STAM2")], [_ev("STAM1"), _ev("STAM2")])


def variables_in_bt() -> dict[str, int]:
    bp = _bp()

    @bp.thread
    def bt1() -> Generator[Any, Any, None]:
        for _i in range(10):
            yield bp.sync(waitFor=_ev("X"))
        yield bp.sync(block=_ev("X"))

    @bp.thread
    def bt2() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(request=_ev("X"))

    return explore(lambda: [bt1(), bt2()], [_ev("X")])


def deadlocking() -> dict[str, int]:
    bp = _bp()

    @bp.thread
    def requester() -> Generator[Any, Any, None]:
        for _i in range(3):
            yield bp.sync(request=_ev("A"))

    @bp.thread
    def deadlocker() -> Generator[Any, Any, None]:
        yield bp.sync(waitFor=_ev("A"))
        yield bp.sync(block=_ev("A"))

    return explore(lambda: [requester(), deadlocker()], [_ev("A")])


def thread_monitor() -> dict[str, int]:
    bp = _bp()

    @bp.thread
    def twice(name: str) -> Generator[Any, Any, None]:
        yield bp.sync(request=_ev(name))
        yield bp.sync(request=_ev(name))

    @bp.thread
    def counter() -> Generator[Any, Any, None]:
        h = c = 0
        while True:
            e = yield bp.sync(waitFor=bp.All())
            if e.name == "hotEvent":
                h += 1
            else:
                c += 1
            del e

    return explore(lambda: [twice("hotEvent"), twice("coldEvent"), counter()], None)


def hot_n_cold() -> dict[str, int]:
    bp = _bp()
    hot, cold = _ev("hotEvent"), _ev("coldEvent")

    @bp.thread
    def three(e: Any) -> Generator[Any, Any, None]:
        for _i in range(3):
            yield bp.sync(request=e)

    @bp.thread
    def alternator() -> Generator[Any, Any, None]:
        for _i in range(3):
            yield bp.sync(waitFor=cold, block=hot)
            yield bp.sync(waitFor=hot, block=cold)
        yield bp.sync(request=_ev("allDone"))

    return explore(lambda: [three(hot), three(cold), alternator()], [hot, cold, _ev("allDone")])


def fruit_ratio() -> dict[str, int]:
    bp = _bp()

    def add(b: int, r: int) -> Any:
        return _ev(f"AddFruit({b},{r})")

    events = [add(b, r) for b in range(3) for r in range(3)]

    @bp.thread
    def adder(sign: int, mine: Any) -> Generator[Any, Any, None]:
        fruit_index = 0
        while True:
            if fruit_index * sign < 0:
                evt = yield bp.sync(request=mine, waitFor=events)
            else:
                evt = yield bp.sync(waitFor=events)
            b, r = (int(x) for x in evt.name[9:-1].split(","))
            fruit_index += b - r
            del evt, b, r

    @bp.thread
    def script() -> Generator[Any, Any, None]:
        yield bp.sync(request=add(0, 1))

    return explore(lambda: [adder(1, add(2, 0)), adder(-1, add(0, 2)), script()], None)


def hot_run() -> dict[str, int]:
    bp = _bp()
    a, b, c = _ev("a"), _ev("b"), _ev("c")

    @bp.thread
    def cold() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(request=a)
            yield bp.sync(request=b)
            yield bp.sync(request=c)

    @bp.thread
    def implies(x: Any, y: Any) -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=x)
            yield bp.sync(waitFor=y)

    return explore(lambda: [cold(), implies(a, b), implies(b, c), implies(c, a)], [a, b, c])


def result_options() -> dict[str, dict[str, int]]:
    bp = _bp()
    a, b, c, z = _ev("A"), _ev("B"), _ev("C"), _ev("Z")

    @bp.thread
    def forward() -> Generator[Any, Any, None]:
        yield bp.sync(request=a)
        yield bp.sync(request=b)
        yield bp.sync(request=c)

    @bp.thread
    def waiter() -> Generator[Any, Any, None]:
        yield bp.sync(waitFor=z)

    @bp.thread
    def deadlocker() -> Generator[Any, Any, None]:
        yield bp.sync(block=b)

    return {"waiting": explore(lambda: [forward(), waiter()], [a, b, c, z]),
            "deadlock": explore(lambda: [forward(), deadlocker()], [a, b, c])}


def dining_phil(n: int = 5) -> dict[str, int]:
    """BPjs's BPJSDiningPhil.js: sticks 1..n, philosopher i picks R (stick i), then L (stick i-1)."""
    bp = _bp()

    @bp.thread
    def stick(i: int) -> Generator[Any, Any, None]:
        j = (i % n) + 1
        pick = [_ev(f"Pick{i}R"), _ev(f"Pick{j}L")]
        rel = [_ev(f"Rel{i}R"), _ev(f"Rel{j}L")]
        while True:
            yield bp.sync(waitFor=pick, block=rel)
            yield bp.sync(waitFor=rel, block=pick)

    @bp.thread
    def phil(i: int) -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(request=_ev(f"Pick{i}R"))
            yield bp.sync(request=_ev(f"Pick{i}L"))
            yield bp.sync(request=_ev(f"Rel{i}L"))
            yield bp.sync(request=_ev(f"Rel{i}R"))

    events = [_ev(f"{k}{i}{s}") for k in ("Pick", "Rel") for i in range(1, n + 1) for s in "RL"]
    return explore(lambda: [t for i in range(1, n + 1) for t in (stick(i), phil(i))], events)


def hello_world() -> dict[str, int]:
    bp = _bp()

    @bp.thread
    def once(name: str) -> Generator[Any, Any, None]:
        yield bp.sync(request=_ev(name))

    return explore(lambda: [once("Hello"), once("World")], [_ev("Hello"), _ev("World")])


def _three(e: Any) -> Any:
    bp = _bp()

    @bp.thread
    def three() -> Generator[Any, Any, None]:
        for _i in range(3):
            yield bp.sync(request=e)

    return three()


def hot_cold() -> dict[str, int]:
    bp = _bp()
    hot, cold = _ev("HOT"), _ev("COLD")

    @bp.thread
    def control() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=hot)
            yield bp.sync(waitFor=bp.All(), block=hot)

    return explore(lambda: [_three(hot), _three(cold), control()], [hot, cold])


def dfs_passed() -> dict[str, int]:
    bp = _bp()
    hot, cold = _ev("HOT"), _ev("COLD")

    @bp.thread
    def control() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=hot)
            yield bp.sync(waitFor=bp.All(), block=hot)

    @bp.thread
    def check() -> Generator[Any, Any, None]:
        for _i in range(4):
            yield bp.sync(waitFor=hot)
        failed = True  # noqa: F841 (BPpy keeps locals in the state: the assertion's failure, see explore)
        yield bp.sync(waitFor=_ev("Never"))

    return explore(lambda: [_three(hot), _three(cold), control(), check()], [hot, cold])


def _control_last() -> Any:
    bp = _bp()

    @bp.thread
    def control_temp() -> Generator[Any, Any, None]:
        e = _ev("Dummy")
        while True:
            e = yield bp.sync(waitFor=bp.All(), block=e)

    return control_temp()


def hot_cold_all() -> dict[str, int]:
    hot, cold = _ev("HOT"), _ev("COLD")
    return explore(lambda: [_three(hot), _three(cold), _control_last()], [hot, cold])


def hot_cold_bath() -> dict[str, int]:
    bp = _bp()
    hot, cold = _ev("HOT"), _ev("COLD")

    @bp.thread
    def control() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=cold, block=hot)
            yield bp.sync(waitFor=hot, block=cold)

    return explore(lambda: [_three(hot), _three(cold), control()], [hot, cold])


def _check_two_colds(raises: bool) -> Any:
    bp = _bp()
    cold = _ev("COLD")

    @bp.thread
    def check() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=cold)
            e = yield bp.sync(waitFor=bp.All())
            if e == cold:
                if raises:                  # for DFSBProgramVerifier (replay mode)
                    raise AssertionError
                failed = True  # noqa: F841
                yield bp.sync(waitFor=_ev("Never"))
            del e

    return check()


def verification() -> dict[str, Any]:
    """The example's DFSBProgramVerifier verdicts: (ok, counterexample) for both programs."""
    bp = _bp()
    from bppy.analysis.dfs_bprogram_verifier import DFSBProgramVerifier

    hot, cold = _ev("HOT"), _ev("COLD")

    @bp.thread
    def control() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=hot)
            yield bp.sync(block=hot, waitFor=cold)

    def first() -> Any:
        return bp.BProgram(bthreads=[_three(hot), _three(cold), control(), _check_two_colds(True)],
                           event_selection_strategy=bp.SimpleEventSelectionStrategy())

    def fixed() -> Any:
        return bp.BProgram(bthreads=[_three(hot), _three(cold), _control_last(), _check_two_colds(True)],
                           event_selection_strategy=bp.SimpleEventSelectionStrategy())

    ok1, cex1 = DFSBProgramVerifier(first, max_trace_length=1000).verify()
    ok2, cex2 = DFSBProgramVerifier(fixed, max_trace_length=1000).verify()
    counts = explore(lambda: [_three(hot), _three(cold), _control_last(), _check_two_colds(False)], [hot, cold])
    return {"first_ok": ok1, "first_cex": [e.name for e in cex1 or ()], "fixed_ok": ok2, "fixed": counts}


def _bppy_dining(n: int, semaphore: bool) -> dict[str, int]:
    bp = _bp()
    any_take = {i: [_ev(f"T{i}R"), _ev(f"T{(i + 1) % n}L")] for i in range(n)}
    any_put = {i: [_ev(f"P{i}R"), _ev(f"P{(i + 1) % n}L")] for i in range(n)}
    ts = [_ev(f"TS{i}") for i in range(n)]
    rs = [_ev(f"RS{i}") for i in range(n)]

    @bp.thread
    def philosopher(i: int) -> Generator[Any, Any, None]:
        while True:
            for _j in range(2):
                yield bp.sync(request=[_ev(f"T{i}R"), _ev(f"T{i}L")])
            for _j in range(2):
                yield bp.sync(request=[_ev(f"P{i}R"), _ev(f"P{i}L")])

    @bp.thread
    def fork(i: int) -> Generator[Any, Any, None]:
        while True:
            e, cannot_put = None, None
            e = yield bp.sync(waitFor=any_take[i], block=any_put[i])
            cannot_put = _ev(f"P{(i + 1) % n}L") if e.name.endswith("R") else _ev(f"P{i}R")
            yield bp.sync(waitFor=any_put[i], block=any_take[i] + [cannot_put])

    @bp.thread
    def sem() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=ts)
            yield bp.sync(waitFor=rs, block=ts)

    @bp.thread
    def take_sem(i: int) -> Generator[Any, Any, None]:
        _j = 1                          # the loop variable, as it is when the loop comes back here
        while True:
            yield bp.sync(request=ts[i], block=[_ev(f"T{i}R"), _ev(f"T{i}L")])
            for _j in range(2):
                yield bp.sync(waitFor=[_ev(f"T{i}R"), _ev(f"T{i}L")])
            yield bp.sync(request=rs[i], block=[_ev(f"P{i}R"), _ev(f"P{i}L")])
            for _j in range(2):
                yield bp.sync(waitFor=[_ev(f"P{i}R"), _ev(f"P{i}L")])

    events = [_ev(f"{k}{i}{s}") for k in "TP" for i in range(n) for s in "RL"] + ts + rs

    def threads() -> list[Any]:
        out = [philosopher(i) for i in range(n)] + [fork(i) for i in range(n)]
        if semaphore:
            out += [sem()] + [take_sem(i) for i in range(n)]
        return out

    return explore(threads, events)


def bppy_dining() -> dict[str, int]:
    return _bppy_dining(3, False)


def bppy_dining_fixed() -> dict[str, int]:
    return _bppy_dining(3, True)


TTT_LINES = ([[(i, j) for j in range(3)] for i in range(3)] + [[(i, j) for i in range(3)] for j in range(3)]
             + [[(i, i) for i in range(3)]] + [[(i, 2 - i) for i in range(3)]])
TTT_FORKS = [
    ([((1, 2), (2, 0)), ((2, 1), (0, 2)), ((1, 2), (2, 1))], [(2, 2), (0, 2), (2, 0)]),
    ([((1, 2), (0, 0)), ((0, 1), (2, 2)), ((1, 2), (0, 1))], [(0, 2), (0, 0), (2, 2)]),
    ([((1, 0), (2, 2)), ((2, 1), (0, 0)), ((2, 1), (1, 0))], [(2, 0), (0, 0), (2, 2)]),
    ([((0, 1), (2, 0)), ((1, 0), (0, 2)), ((0, 1), (1, 0))], [(0, 0), (0, 2), (2, 0)]),
    ([((0, 2), (2, 0)), ((0, 0), (2, 2))], [(0, 1), (1, 0), (1, 2), (2, 1)]),
]


def tic_tac_toe(original: bool = False, replay: bool = False) -> dict[str, int]:
    """BPpy's tic-tac-toe as tests/corpus/bppy_tic_tac_toe.bp ports it: every requesting b-thread also
    waits for the end of the game and then ends; the requirement "X never wins" as an asserting b-thread.
    ``original``: BPpy's example as it is (the requesting b-threads never end), plus the requirement.
    ``replay``: BPpy's replay mode, the one its DFSBProgramVerifier uses (much slower)."""
    bp = _bp()
    end: list[Any] = []

    def x(r: int, c: int) -> Any:
        return _ev(f"X({r}, {c})")

    def o(r: int, c: int) -> Any:
        return _ev(f"O({r}, {c})")

    any_x = [x(r, c) for r in range(3) for c in range(3)]
    any_o = [o(r, c) for r in range(3) for c in range(3)]
    over = [_ev("XWin"), _ev("OWin"), _ev("Draw")]
    until = end if original else over
    xl = [[x(*p) for p in line] for line in TTT_LINES]
    ol = [[o(*p) for p in line] for line in TTT_LINES]

    @bp.thread
    def square(r: int, c: int) -> Generator[Any, Any, None]:
        yield bp.sync(waitFor=[x(r, c), o(r, c)])
        yield bp.sync(block=[x(r, c), o(r, c)])

    @bp.thread
    def turns() -> Generator[Any, Any, None]:
        while True:
            yield bp.sync(waitFor=any_x, block=any_o)
            yield bp.sync(waitFor=any_o, block=any_x)

    @bp.thread
    def end_of_game() -> Generator[Any, Any, None]:
        yield bp.sync(waitFor=over)
        yield bp.sync(block=bp.All())

    @bp.thread
    def draw() -> Generator[Any, Any, None]:
        for _k in range(9):
            yield bp.sync(waitFor=any_x + any_o)
        yield bp.sync(request=over[2], waitFor=until, priority=90)

    @bp.thread
    def win(line: list[Any], ev: Any) -> Generator[Any, Any, None]:
        for _k in range(3):
            yield bp.sync(waitFor=line)
        yield bp.sync(request=ev, waitFor=until, priority=100)

    @bp.thread
    def forever(req: list[Any], p: int) -> Generator[Any, Any, None]:
        while True:
            e = yield bp.sync(request=req, waitFor=until, priority=p)
            if e in over:
                break
            del e

    @bp.thread
    def after(waits: list[Any], k: int, req: list[Any], p: int) -> Generator[Any, Any, None]:
        for _k in range(k):
            yield bp.sync(waitFor=waits)
        yield bp.sync(request=req, waitFor=until, priority=p)

    @bp.thread
    def player_x() -> Generator[Any, Any, None]:
        while True:
            e = yield bp.sync(request=any_x, waitFor=until)
            if e in over:
                break
            del e

    @bp.thread
    def no_x_win() -> Generator[Any, Any, None]:
        yield bp.sync(waitFor=over[0])
        failed = True  # noqa: F841 ("Found a trace where X wins.")
        yield bp.sync(waitFor=_ev("Never"))

    def threads() -> list[Any]:
        out = [square(r, c) for r in range(3) for c in range(3)] + [turns(), end_of_game(), draw()]
        out += [win(line, over[0]) for line in xl] + [win(line, over[1]) for line in ol]
        out += [forever([o(1, 1)], 35), forever([o(0, 0), o(0, 2), o(2, 0), o(2, 2)], 20),
                forever([o(0, 1), o(1, 0), o(1, 2), o(2, 1)], 10)]
        out += [after(line, 2, line, 50) for line in ol]
        out += [after(a, 2, b, 40) for a, b in zip(xl, ol, strict=True)]
        for pairs, answers in TTT_FORKS:
            out += [after([x(*p), x(*q)], 2, [o(*a) for a in answers], 30) for p, q in pairs]
        return out + [player_x(), no_x_win()]

    return explore(threads, None if replay else any_x + any_o + over, priority=True)


PROGRAMS: dict[str, Callable[[], Any]] = {
    f.__name__: f for f in (two_looping, variables_in_bt, deadlocking, thread_monitor, hot_n_cold, fruit_ratio,
                            hot_run, result_options, dining_phil, hello_world, hot_cold, dfs_passed, hot_cold_all,
                            hot_cold_bath, verification, bppy_dining, bppy_dining_fixed, tic_tac_toe)
}


def main(argv: list[str]) -> None:
    for name in argv or list(PROGRAMS):
        t0 = time.perf_counter()
        result = PROGRAMS[name]()
        print(f"{name}: {result}  ({time.perf_counter() - t0:.1f} s)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
