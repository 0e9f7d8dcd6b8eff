"""Runtime benchmark: `bpc run`'s engines against BPpy 1.0.4 and against the raw DNN, in one run.

Part 1 — events per second, our scalar engine (:class:`bpc.runtime.Executor`) against BPpy's
``BProgram.run()`` (uniform ``SimpleEventSelectionStrategy``, a listener that counts and stops) on the
same programs: looping hot/cold, dining philosophers (5, the last one left-handed so it never
deadlocks), and 50 counters of 200 requests each.  The BPpy b-threads are written here, state for state
like the .bp programs.  Lowering time is reported apart (it is paid once per program, not per event).

Part 2 — what the rules cost: 64 Turtlebot episodes stepped together with a 9-32-32-3 torch policy.
``raw`` is the case study's own evaluation loop (:func:`~bpc.casestudies.turtlebot.train.run_episodes`,
world + one forward + action choice per step); ``O_DNN`` is ``rules/turtlebot/plain.bp`` on the batched
engine (the agent wrapped, no rules); the others add rules.  Times are per batched step (one world
step of all 64 episodes).  ``rules overhead`` compares a program with rules to ``O_DNN`` on the same
engine; ``vs raw`` compares it to the raw loop.  Every configuration runs once untimed first, then all
of them in turn ``--repeats`` times; the table shows the best run and, beside it, the medians.  Times
are the working thread's CPU time (torch runs on one thread), so the share of a shared machine that
other processes get does not count; ``--clock wall`` for the wall clock.  As in ``bpc run``, the
garbage collector skips what was built before the episodes.

    python -m bench.runtime_bench [--quick]
"""

from __future__ import annotations

import argparse
import functools
import random
import re
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

HOT_COLD = """event HOT
event COLD
scenario AddHot { loop { request HOT } }
scenario AddCold { loop { request COLD } }
scenario Control { loop {
  wait HOT
  wait any block HOT
} }
"""

PHILOSOPHERS = """const N = 5
enum Side { Left, Right }
event Take(phil: int 0..N-1, side: Side)
event Put(phil: int 0..N-1, side: Side)
scenario Fork(i: 0..N-1) {
  loop {
    e = wait Take(i, Left), Take((i + N - 1) % N, Right)
    if e is Take(_, Left) { wait Put(i, Left) block Take((i + N - 1) % N, Right) }
    else { wait Put((i + N - 1) % N, Right) block Take(i, Left) }
  }
}
scenario Phil(i: 0..N-2) { loop {
  request Take(i, Left)
  request Take(i, Right)
  request Put(i, Left)
  request Put(i, Right)
} }
scenario LastPhil { loop {
  request Take(N-1, Right)
  request Take(N-1, Left)
  request Put(N-1, Right)
  request Put(N-1, Left)
} }
"""

COUNTERS = """const N = 50
const K = 200
event E(i: int 0..N-1)
scenario C(i: 0..N-1) { repeat K { request E(i) } }
"""


# ---------------------------------------------------------------- BPpy side

def _bppy_programs() -> dict[str, Callable[[], list[Any]]]:
    import bppy as bp

    def hot_cold() -> list[Any]:
        hot, cold = bp.BEvent("HOT"), bp.BEvent("COLD")

        @bp.thread
        def add_hot() -> Iterator[Any]:
            while True:
                yield bp.sync(request=hot)

        @bp.thread
        def add_cold() -> Iterator[Any]:
            while True:
                yield bp.sync(request=cold)

        @bp.thread
        def control() -> Iterator[Any]:
            while True:
                yield bp.sync(waitFor=hot)
                yield bp.sync(waitFor=bp.All(), block=hot)

        return [add_hot(), add_cold(), control()]

    def philosophers(n: int = 5) -> list[Any]:
        def take(i: int, side: str) -> Any:
            return bp.BEvent(f"Take({i},{side})")

        def put(i: int, side: str) -> Any:
            return bp.BEvent(f"Put({i},{side})")

        @bp.thread
        def fork(i: int) -> Iterator[Any]:
            left, right = take(i, "L"), take((i + n - 1) % n, "R")
            while True:
                e = yield bp.sync(waitFor=[left, right])
                if e == left:
                    yield bp.sync(waitFor=put(i, "L"), block=right)
                else:
                    yield bp.sync(waitFor=put((i + n - 1) % n, "R"), block=left)

        @bp.thread
        def phil(i: int, first: str, second: str) -> Iterator[Any]:
            while True:
                yield bp.sync(request=take(i, first))
                yield bp.sync(request=take(i, second))
                yield bp.sync(request=put(i, first))
                yield bp.sync(request=put(i, second))

        return [fork(i) for i in range(n)] + [phil(i, "L", "R") for i in range(n - 1)] + [phil(n - 1, "R", "L")]

    def counters(n: int = 50, k: int = 200) -> list[Any]:
        @bp.thread
        def counter(i: int) -> Iterator[Any]:
            e = bp.BEvent(f"E({i})")
            for _ in range(k):
                yield bp.sync(request=e)

        return [counter(i) for i in range(n)]

    return {"hot/cold (looping)": hot_cold, "philosophers (5)": philosophers, "counters (50 x 200)": counters}


def bppy_events_per_second(make: Callable[[], list[Any]], limit: int) -> tuple[int, float]:
    import bppy as bp
    from bppy.execution.listeners.b_program_runner_listener import BProgramRunnerListener

    class Count(BProgramRunnerListener):
        def __init__(self) -> None:
            self.n = 0

        def starting(self, b_program: Any) -> None: ...
        def started(self, b_program: Any) -> None: ...
        def super_step_done(self, b_program: Any) -> None: ...
        def ended(self, b_program: Any) -> None: ...
        def assertion_failed(self, b_program: Any) -> None: ...
        def b_thread_added(self, b_program: Any) -> None: ...
        def b_thread_removed(self, b_program: Any) -> None: ...
        def b_thread_done(self, b_program: Any) -> None: ...
        def halted(self, b_program: Any) -> None: ...

        def event_selected(self, b_program: Any, event: Any) -> bool:
            self.n += 1
            return self.n >= limit

    random.seed(0)
    total, t0 = 0, time.perf_counter()
    while total < limit:
        listener = Count()
        bp.BProgram(bthreads=make(), event_selection_strategy=bp.SimpleEventSelectionStrategy(),
                    listener=listener).run()
        total += listener.n
        if listener.n == 0:
            break
    return total, time.perf_counter() - t0


# ---------------------------------------------------------------- our side

def ours_events_per_second(text: str, limit: int) -> tuple[int, float, float]:
    from bpc.runtime import Executor, UniformStream, episode_generator
    from bpc.runtime.compile import compile_text

    t0 = time.perf_counter()
    plan = compile_text(text, "<bench>")
    lowering = time.perf_counter() - t0
    total, runs, cache = 0, 0, {}  # type: ignore[var-annotated]
    t0 = time.perf_counter()
    while total < limit:
        ex = Executor(plan, stream=UniformStream(episode_generator(runs, 0)), max_events=limit - total, cache=cache)
        r = ex.run()
        total += r.events
        runs += 1
    return total, time.perf_counter() - t0, lowering


# ---------------------------------------------------------------- part 2: rules around a batched DNN

class CountingVec:
    """Counts batched environment steps (the denominator of every per-step time)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.num_envs = inner.num_envs
        self.steps = 0

    def reset(self, seeds: Any) -> Any:
        return self.inner.reset(seeds)

    def selection_generators(self) -> Any:
        return self.inner.selection_generators()

    def step(self, rows: Any, outputs: Any) -> Any:
        self.steps += 1
        return self.inner.step(rows, outputs)


def turtlebot_step_times(episodes: int, step_limit: int, agent: str, repeats: int, clock: str = "cpu"
                         ) -> list[tuple[str, float, int, float]]:
    """(label, best s/step, steps, median s/step) per configuration, round robin over ``repeats`` runs.

    ``clock="cpu"`` times the one thread that does all the work (torch runs on 1 thread), so the time
    the machine gives to other processes does not count; ``"wall"`` is the plain wall clock."""
    now = time.thread_time if clock == "cpu" else time.perf_counter
    import torch

    from bpc.casestudies.turtlebot.policy import load_policy
    from bpc.casestudies.turtlebot.runtime_env import TurtlebotVec
    from bpc.casestudies.turtlebot.train import run_episodes as raw_episodes
    from bpc.casestudies.turtlebot.train import torch_prob_fn
    from bpc.compiler.gcpause import freeze_built
    from bpc.runtime import BatchExecutor, load_models
    from bpc.runtime.compile import compile_text
    from bpc.runtime.selection import episode_generator

    torch.set_num_threads(1)
    policy = load_policy(ROOT / "models/turtlebot" / f"{agent}.pt")
    labels = {"plain": "O_DNN only (plain.bp)", "obstacle_ahead": "+ ObstacleAhead",
              "conflict": "+ 2 blocking rules (conflict.bp)", "conservative_modifier": "+ ConservativeAction modifier",
              "guarded": "+ 3 rules (guarded.bp)"}
    plans = {}
    for name in labels:
        path = ROOT / "rules/turtlebot" / f"{name}.bp"
        text = re.sub(r"agent-\d+", agent, path.read_text())
        text = re.sub(r"select \w+", "select sample", text)     # the raw loop samples, as the paper's agent
        plan = compile_text(text, str(path))
        plans[name] = (plan, load_models(plan))

    freeze_built()              # as `bpc run` does: collections skip what was built before the episodes

    def raw() -> tuple[float, int]:
        t0 = now()
        res = raw_episodes(torch_prob_fn(policy), episodes, 0, step_limit, batch=episodes, greedy=False)
        steps = max(res.steps)
        return (now() - t0) / steps, steps

    def ours(name: str) -> tuple[float, int]:
        plan, models = plans[name]
        env = CountingVec(TurtlebotVec(plan.program, episodes, {"step_limit": str(step_limit)}))
        t0 = now()
        obs = env.reset(list(range(episodes)))
        gens = env.selection_generators() or [episode_generator(0, j) for j in range(episodes)]
        BatchExecutor(plan, list(range(episodes)), 0, gens, models, pad_to=episodes).run(env, obs)
        return (now() - t0) / env.steps, env.steps

    # round robin, best of `repeats` each: a slow moment of the machine hits every configuration alike
    best: dict[str, tuple[float, int]] = {}
    every: dict[str, list[float]] = {}
    runs: list[tuple[str, Callable[[], tuple[float, int]]]] = [("raw", raw)]
    runs += [(n, functools.partial(ours, n)) for n in labels]
    for _, fn in runs:          # warm-up, untimed: compiled kernels load and caches fill before any timing
        fn()
    for _ in range(repeats):
        for key, fn in runs:
            got = fn()
            every.setdefault(key, []).append(got[0])
            if key not in best or got[0] < best[key][0]:
                best[key] = got
    med = {k: statistics.median(v) for k, v in every.items()}
    return [("raw agent loop (no runtime)", *best["raw"], med["raw"]),
            *((labels[n], *best[n], med[n]) for n in labels)]


# ---------------------------------------------------------------- the report

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer events and episodes (a smoke run)")
    ap.add_argument("--agent", default="agent-10")
    ap.add_argument("--plot", metavar="PNG", help="also draw Part 2 as a bar chart into this file")
    ap.add_argument("--repeats", type=int, default=15, help="round-robin runs of Part 2 (best and median shown)")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                    help="Part 2 times the working thread's CPU time (default) or the wall clock")
    args = ap.parse_args(argv)
    ours_limit, bppy_limit = (50_000, 3_000) if args.quick else (300_000, 20_000)
    try:
        bppy = _bppy_programs()
    except ImportError:
        bppy = {}
        print("bppy is not installed (pip install bppy==1.0.4): part 1 shows our numbers only", file=sys.stderr)
    print("Part 1: events per second, bpc's scalar engine vs BPpy 1.0.4 BProgram.run() (same machine, same run)")
    print(f"{'program':24} {'bpc ev/s':>12} {'BPpy ev/s':>11} {'ratio':>8} {'bpc lowering':>13}")
    texts = {"hot/cold (looping)": HOT_COLD, "philosophers (5)": PHILOSOPHERS, "counters (50 x 200)": COUNTERS}
    ratios = []
    for name, text in texts.items():
        n, dt, lowering = ours_events_per_second(text, ours_limit)
        ours = n / dt
        theirs = float("nan")
        if name in bppy:
            m, dt2 = bppy_events_per_second(bppy[name], bppy_limit)
            theirs = m / dt2
            ratios.append(ours / theirs)
        print(f"{name:24} {ours:>12,.0f} {theirs:>11,.0f} {ours / theirs:>7.1f}x {lowering:>12.2f}s")
    if ratios:
        print(f"smallest ratio {min(ratios):.1f}x (target >= 20x)")
    episodes, limit = (16, 100) if args.quick else (64, 300)
    repeats = 1 if args.quick else args.repeats
    print(f"\nPart 2: Turtlebot, {episodes} episodes batched, step limit {limit}, torch 9-32-32-3 {args.agent} "
          f"(1 torch thread), ms per batched step, {args.clock} time, best of {repeats} round-robin runs")
    rows = turtlebot_step_times(episodes, limit, args.agent, repeats, args.clock)
    raw = rows[0][1]
    odnn, odnn_med = rows[1][1], rows[1][3]
    print(f"{'configuration':34} {'ms/step':>9} {'steps':>6} {'vs raw':>8} {'rules overhead':>15} "
          f"{'(medians)':>10}")
    for label, per, steps, med in rows:
        vs_raw = f"{(per / raw - 1) * 100:+.0f}%"
        rule = label.startswith("+")
        over = f"{(per / odnn - 1) * 100:+.1f}%" if rule else ""
        over_med = f"{(med / odnn_med - 1) * 100:+.1f}%" if rule else ""
        print(f"{label:34} {per * 1e3:>9.3f} {steps:>6} {vs_raw:>8} {over:>15} {over_med:>10}")
    print("rules overhead = extra time per step of the rules over the wrapped agent with no rules (target <= 10%);\n"
          "the best of the round-robin runs, and in brackets the same from the medians")
    if args.plot:
        plot_step_times(rows, args.plot, f"Turtlebot, {episodes} episodes batched, {args.agent}")
    return 0


def plot_step_times(rows: list[tuple[str, float, int, float]], path: str, title: str) -> None:
    """Bars of ms per batched step: the raw loop, the wrapped agent, and the rules' extra on top of it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [r[0] for r in rows][::-1]
    per = [r[1] * 1e3 for r in rows][::-1]
    odnn = rows[1][1] * 1e3
    fig, ax = plt.subplots(figsize=(8, 3.6))
    base = [min(p, odnn) if i < len(rows) - 1 else p for i, p in enumerate(per)]
    ax.barh(labels, base, color="#9bb7d4", label="raw loop / wrapped agent")
    extra = [max(p - odnn, 0) if i < len(rows) - 2 else 0 for i, p in enumerate(per)]
    ax.barh(labels, extra, left=base, color="#d95f02", label="rules' own overhead")
    for y, p in enumerate(per):
        note = f"{p:.3f} ms" + (f"  ({round((p / odnn - 1) * 100):+d} %)" if y < len(rows) - 2 else "")
        ax.text(p + 0.01, y, note, va="center", fontsize=8)
    ax.axvline(odnn * 1.1, color="grey", ls=":", lw=1, label="target: wrapped agent + 10 %")
    ax.set_xlabel("ms per batched step (lower is better)")
    ax.set_xlim(0, max(per) * 1.35)
    ax.set_title(title, fontsize=10)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
