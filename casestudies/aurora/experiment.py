"""`bpc experiment aurora`: the paper's Aurora figures on the packet simulator.

One link drawn per docs/casestudies.md §A (the seed), the Aurora sender driven by `bpc run`'s engine with a
rules file, and a PCC-IXP sender started with it on the same link:

1. ``rates``: the DNN's rate and the actuated rate over time with scavenger mode on (reduce policy 1,
   fixed rate; restore policy 1, slow start), yield and restore windows marked (the paper's
   yield/restore figure);
2. ``competition``: the throughput of PCC-IXP and of the Aurora sender, without rules (plain O_DNN)
   and as PCC-SBM (scavenger rules), over time (the competition figure);
3. ``policies``: the PCC-SBM competition once per reduce policy (fixed, step, exponential).

Each has a CSV and a PNG; ``summary.csv`` and ``report.md`` give the numbers: the mean throughput of
each sender during yield windows and outside them (time-weighted).  A survey (``links.csv``) repeats
the plain and the fixed-rate runs on links 0 .. N-1, so the figures' link is not the only evidence.  The rules' thresholds are paper
time (1000-MI warm-up and yield ...) unless ``scale`` divides them (``--quick``: by 50); every figure
states the scale.  The DNN's rate comes from the run's trace (the ``proposed`` payload of a modified
``UpdateSendingRate``, or the proxy event itself), modes from the trace's EnterYield / EnterRestore /
EnterNormal, throughputs from the environment's per-MI record.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from ...compiler.safeio import atomic_open, atomic_save, atomic_write_text, make_dir
from .packet import PACKET_BYTES, LinkParams
from .runtime_env import AuroraRuntimeEnv

MODE_EVENTS = {"EnterYield": "yield", "EnterRestore": "restore", "EnterNormal": "normal"}
MODES = ("normal", "yield", "restore")
DURATION_CONSTS = ("WARMUP_MIS", "WINDOW_MIS", "YIELD_MIS", "STEP_MIS", "DOUBLE_MIS")
POLICY_NAMES = {1: "fixed rate", 2: "step", 3: "exponential"}
MBYTES = PACKET_BYTES / 1e6            # packets/s -> MB/s
# The paper-time STEP_MIS (2000) exceeds the 1000-MI yield, so the step policy would never step; the
# experiment steps every 200 updates (5 steps per yield).  Every other constant is the file's.
EXPERIMENT_STEP_MIS = 200


# ------------------------------------------------------------------------------------ the settings
@dataclass(frozen=True)
class Setup:
    """What one experiment runs: the link seed, the MIs per run and the rules' constants."""

    seed: int = 0
    mis: int = 20_000
    scale: int = 1                                   # MI-count thresholds divided by this (DECAY times it)
    consts: dict[str, Fraction] = field(default_factory=dict)  # the scaled constants every run gets
    quick: bool = False
    links: int = 8                                   # the survey: links 0 .. links - 1 (whatever the seed)
    link_mis: int = 8_000                            # MIs per survey run

    def label(self) -> str:
        """The scale as printed on every figure."""
        shown = ", ".join(f"{k}={_num(v)}" for k, v in sorted(self.consts.items()))
        what = "paper-time thresholds" if self.scale == 1 else f"thresholds / {self.scale} (quick)"
        return f"scale: {what}; {shown}"


def _num(v: Fraction | int | float) -> str:
    f = Fraction(v)
    return str(f.numerator) if f.denominator == 1 else f"{float(f):g}"


def default_consts(rules_file: Path) -> dict[str, Fraction]:
    """The thresholds as the rules file declares them (paper time)."""
    from bpc.compiler.frontend import load

    consts = load(rules_file)[1].consts
    return {k: Fraction(v) for k, v in consts.items() if not isinstance(v, bool)}


def make_setup(rules_dir: Path, *, quick: bool = False, seed: int = 0, mis: int | None = None,
               step_mis: int | None = EXPERIMENT_STEP_MIS, links: int | None = None) -> Setup:
    """Paper-time constants (or divided by 50 with ``quick``); ``step_mis`` overrides STEP_MIS (see report)."""
    base = default_consts(rules_dir / "scavenger_modifier.bp")
    scale = 50 if quick else 1
    consts: dict[str, Fraction] = {}
    for k in DURATION_CONSTS:
        consts[k] = Fraction(max(1, round(base[k] / scale)))
    consts["DECAY"] = base["DECAY"] * scale
    if step_mis is not None:
        consts["STEP_MIS"] = Fraction(max(1, round(Fraction(step_mis) / scale)))
    return Setup(seed=seed, mis=mis or (600 if quick else 20_000), scale=scale, consts=consts, quick=quick,
                 links=links if links is not None else (2 if quick else 8), link_mis=300 if quick else 8_000)


# ------------------------------------------------------------------------------------------ a run
@dataclass
class Run:
    """One episode's per-MI series (index j = the j-th MI after the warm-up, rate decided before it)."""

    label: str
    rules: str
    consts: dict[str, Fraction]
    link: LinkParams
    start: np.ndarray          # MI start time (s)
    end: np.ndarray
    dnn_rate: np.ndarray       # the DNN's proposal for this MI (packets/s)
    rate: np.ndarray           # the actuated rate
    throughput: np.ndarray     # the Aurora sender's ACKs/s in this MI
    competitor: np.ndarray     # PCC-IXP's ACKs/s over the same window (NaN without one)
    competitor_rate: np.ndarray
    mode: list[str]            # normal | yield | restore while this MI's rate was decided
    events: list[tuple[int, str]]   # (MI index, mode event) - the mode holds from MI index + 1
    seconds: float = 0.0
    outcome: str = ""

    @property
    def duration(self) -> np.ndarray:
        return self.end - self.start

    def windows(self, mode: str) -> list[tuple[float, float]]:
        """The time spans spent in ``mode``."""
        spans: list[tuple[float, float]] = []
        cur: float | None = None
        for j, m in enumerate(self.mode):
            if m == mode and cur is None:
                cur = float(self.start[j])
            elif m != mode and cur is not None:
                spans.append((cur, float(self.start[j])))
                cur = None
        if cur is not None:
            spans.append((cur, float(self.end[-1])))
        return spans


Runner = Callable[[Path, dict[str, Fraction], int, int, dict[str, str]], Run]


def run_rules(rules: Path, consts: dict[str, Fraction], seed: int, mis: int,
              env_options: dict[str, str]) -> Run:
    """Run one episode of ``rules`` on the aurora environment (scalar engine, traced) and align the series."""
    from bpc.runtime.env import EnvEntry
    from bpc.runtime.runner import RunOptions, run_episodes

    plan, models = compiled(rules, consts)
    envs: list[AuroraRuntimeEnv] = []

    def factory(program: Any, options: Any) -> AuroraRuntimeEnv:
        env = AuroraRuntimeEnv(program, options)
        envs.append(env)
        return env

    opts = RunOptions(episodes=1, seed=seed, engine="scalar", trace=True,
                      env_options={"mis": str(mis), **env_options})
    t0 = time.perf_counter()
    result = run_episodes(plan, EnvEntry("aurora", factory, None), models, opts)[0]
    seconds = time.perf_counter() - t0
    outputs = {n for n, s in plan.specs.items() if s.direction == "output"}
    run = align(result.trace or [], envs[0], outputs, rules.name, consts)
    run.seconds, run.outcome = seconds, result.outcome
    return run


_COMPILED: dict[tuple[str, tuple[tuple[str, Fraction], ...]], tuple[Any, list[Any]]] = {}


def compiled(rules: Path, consts: dict[str, Fraction]) -> tuple[Any, list[Any]]:
    """The run plan and models of ``rules`` with ``consts``, built once per process: at paper-time
    thresholds the finite counters unroll into ~17,000 automaton states, ~20 s to lower and plan."""
    from bpc.runtime.compile import compile_plan
    from bpc.runtime.runner import load_models

    declared = _declared(rules)
    sets = {k: v for k, v in consts.items() if k in declared}
    key = (str(rules.resolve()), tuple(sorted(sets.items())))
    hit = _COMPILED.pop(key, None)
    if hit is None:
        plan = compile_plan(rules, {k: int(v) if v.denominator == 1 else v for k, v in sets.items()})
        hit = (plan, load_models(plan))
    _COMPILED[key] = hit                   # most recent last; keep two (a plan is ~100s of MB at paper time)
    while len(_COMPILED) > 2:
        del _COMPILED[next(iter(_COMPILED))]
    return hit


def _declared(rules: Path) -> set[str]:
    text = rules.read_text(encoding="utf-8")
    return {line.split()[1] for line in text.splitlines() if line.startswith("const ")}


def align(trace: Sequence[dict[str, Any]], env: AuroraRuntimeEnv, outputs: set[str], rules: str,
          consts: dict[str, Fraction]) -> Run:
    """Per-MI series from a trace (decisions, modes) and the environment's record (times, throughputs)."""
    k = -1
    dnn: dict[int, float] = {}
    act: dict[int, float] = {}
    events: list[tuple[int, str]] = []
    for line in trace:
        name = line.get("event")
        if name is None:
            continue
        if name == env.input:
            k += 1
        elif "dnn" in line:
            dnn[k] = float(line.get("proposed", line)["payload"]["rate"])
        if name in outputs:
            act[k] = float(line["payload"]["rate"])
        if name in MODE_EVENTS:
            events.append((k, name))
    rows = env.series[1:]
    n = len(rows)
    modes: list[str] = []
    cur, ei = "normal", 0
    for j in range(n):          # MI j+1 of the record ran at the rate decided after input j
        while ei < len(events) and events[ei][0] < j:
            cur = MODE_EVENTS[events[ei][1]]
            ei += 1
        modes.append(cur)
    rate = np.array([r.rate for r in rows])
    acted = np.array([act.get(j, np.nan) for j in range(n)])
    if n and not np.allclose(rate, acted, rtol=0, atol=0, equal_nan=True):
        raise AssertionError("the trace's actuated rates differ from the rates the environment ran")
    none = np.full(n, np.nan)
    return Run(
        label=rules, rules=rules, consts=consts, link=env.link,
        start=np.array([r.start for r in rows]), end=np.array([r.end for r in rows]),
        dnn_rate=np.array([dnn.get(j, np.nan) for j in range(n)]), rate=rate,
        throughput=np.array([r.throughput for r in rows]),
        competitor=np.array([r.competitors[0] for r in rows]) if rows and rows[0].competitors else none,
        competitor_rate=np.array([r.competitor_rates[0] for r in rows]) if rows and rows[0].competitors else none,
        mode=modes, events=events,
    )


# ---------------------------------------------------------------------------------------- numbers
@dataclass
class Stats:
    """Time-weighted mean throughputs (packets/s) per mode; ``outside`` = normal and restore."""

    label: str
    shares: dict[str, float]
    ixp: dict[str, float]
    sbm: dict[str, float]
    yields: int
    seconds: float
    sim_time: float


def mode_stats(run: Run, label: str) -> Stats:
    """Means over the MIs of each mode, weighted by MI length (so they are ACKs per second of that mode)."""
    dur = run.duration
    total = float(dur.sum()) or 1.0
    modes = np.array(run.mode)
    groups = {m: modes == m for m in MODES}
    groups["outside"] = modes != "yield"
    groups["all"] = np.ones(len(modes), dtype=bool)

    def mean(x: np.ndarray, sel: np.ndarray) -> float:
        w = dur[sel]
        return float((x[sel] * w).sum() / w.sum()) if w.sum() > 0 else float("nan")

    return Stats(
        label=label,
        shares={m: float(dur[sel].sum()) / total for m, sel in groups.items()},
        ixp={m: mean(run.competitor, sel) for m, sel in groups.items()},
        sbm={m: mean(run.throughput, sel) for m, sel in groups.items()},
        yields=sum(1 for _, e in run.events if e == "EnterYield"),
        seconds=run.seconds,
        sim_time=float(run.end[-1] - run.start[0]) if len(run.start) else 0.0,
    )


# ---------------------------------------------------------------------------------------- the experiment
@dataclass
class LinkRow:
    """One link of the survey: PCC-SBM (reduce 1, restore 1) and the plain O_DNN, each against PCC-IXP."""

    seed: int
    link: LinkParams
    sbm: Stats
    plain: Stats


@dataclass
class Result:
    setup: Setup
    runs: dict[str, Run]
    stats: dict[str, Stats]
    survey: list[LinkRow]
    seconds: float
    files: list[Path]


CONFIGS: tuple[tuple[str, str, int, int], ...] = (
    # key, rules file, REDUCE, RESTORE
    ("plain", "plain.bp", 0, 0),
    ("reduce1", "scavenger_modifier.bp", 1, 1),
    ("reduce2", "scavenger_modifier.bp", 2, 1),
    ("reduce3", "scavenger_modifier.bp", 3, 1),
)
ENV_OPTIONS = {"competitor": "pcc-ixp"}


def _label(reduce: int) -> str:
    return "plain O_DNN (no rules)" if not reduce else f"PCC-SBM, reduce {reduce} ({POLICY_NAMES[reduce]})"


def _consts(setup: Setup, reduce: int, restore: int) -> dict[str, Fraction]:
    consts = dict(setup.consts)
    if reduce:
        consts.update(REDUCE=Fraction(reduce), RESTORE=Fraction(restore))
    return consts


def run_experiment(out: Path, setup: Setup, *, rules_dir: Path, runner: Runner = run_rules,
                   progress: Callable[[str], None] | None = None, backend: Any = None) -> Result:
    """All runs on the figures' link with PCC-IXP, the survey of other links, then CSVs, figures, report.

    ``backend`` (a :class:`bpc.runtime.sweep.backend.Backend`, `bpc experiment --ray`): the runs go to
    its workers and come back in any order; the files are made from them in this order, so they are the
    in-process run's (but for the times the report states).
    Every file is replaced atomically (`safeio`): on a full disk the previous file stays whole and the
    error is an `OutputError` (exit 2)."""
    make_dir(out)
    t0 = time.perf_counter()
    # (key, rules, consts, seed, MIs): the survey right after the runs with its two programs, so that
    # in one process at most two compiled plans are alive
    jobs: list[tuple[str, str, dict[str, Fraction], int, int]] = []
    for key, rules, reduce, restore in CONFIGS[:2]:
        jobs.append((key, rules, _consts(setup, reduce, restore), setup.seed, setup.mis))
    for seed in range(setup.links):
        jobs.append((f"sbm{seed}", "scavenger_modifier.bp", _consts(setup, 1, 1), seed, setup.link_mis))
        jobs.append((f"plain{seed}", "plain.bp", _consts(setup, 0, 0), seed, setup.link_mis))
    for key, rules, reduce, restore in CONFIGS[2:]:
        jobs.append((key, rules, _consts(setup, reduce, restore), setup.seed, setup.mis))
    got: dict[str, Run] = {}
    reduces = {key: reduce for key, _rules, reduce, _restore in CONFIGS}

    def arrived(k: int, run: Run) -> None:
        key = jobs[k][0]
        got[key] = run
        if not progress:
            return
        if key in reduces:
            st = mode_stats(run, _label(reduces[key]))
            progress(f"{key}: {setup.mis} MIs, {st.sim_time:.0f} s simulated, {st.yields} yields, {run.seconds:.1f} s")
        elif key.startswith("plain") and f"sbm{key[5:]}" in got or key.startswith("sbm") and f"plain{key[3:]}" in got:
            seed = key.removeprefix("plain").removeprefix("sbm")
            sbm, plain = got[f"sbm{seed}"], got[f"plain{seed}"]
            progress(f"link {seed}: {setup.link_mis} MIs, {mode_stats(sbm, _label(1)).yields} yields, "
                     f"{sbm.seconds + plain.seconds:.1f} s")

    args = [(runner, rules_dir / rules, consts, seed, mis, ENV_OPTIONS) for _key, rules, consts, seed, mis in jobs]
    if backend is None:
        for k, arg in enumerate(args):
            arrived(k, call_runner(arg))
    else:
        from ...runtime.sweep.backend import Task

        for k, run in backend.run([Task(call_runner, a, j[0]) for a, j in zip(args, jobs, strict=True)],
                                  progress or (lambda _s: None)):
            arrived(k, run)
    runs: dict[str, Run] = {}
    stats: dict[str, Stats] = {}
    for key, _rules, reduce, _restore in CONFIGS:
        run = got[key]
        run.label = _label(reduce)
        runs[key] = run
        stats[key] = mode_stats(run, run.label)
    survey = [LinkRow(seed, got[f"sbm{seed}"].link, mode_stats(got[f"sbm{seed}"], _label(1)),
                      mode_stats(got[f"plain{seed}"], _label(0))) for seed in range(setup.links)]
    files = write_csvs(out, setup, runs, stats, survey)
    files += figures(out, setup, runs)
    seconds = time.perf_counter() - t0
    atomic_write_text(out / "report.md", report(setup, runs, stats, survey, seconds))
    files.append(out / "report.md")
    return Result(setup, runs, stats, survey, seconds, files)


def call_runner(arg: tuple[Any, ...]) -> Run:
    """One run: ``arg`` is (runner, rules, consts, seed, MIs, environment options)."""
    runner, *rest = arg
    result: Run = runner(*rest)
    return result


# ---------------------------------------------------------------------------------------- CSV
def _fmt(x: float) -> str:
    return "" if x != x else f"{x:.6g}"


def write_csvs(out: Path, setup: Setup, runs: dict[str, Run], stats: dict[str, Stats],
               survey: Sequence[LinkRow] = ()) -> list[Path]:
    """rates.csv, competition.csv, policies.csv (per MI), summary.csv (per run and mode), links.csv."""
    paths = []
    r1 = runs["reduce1"]
    p = out / "rates.csv"
    with atomic_open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mi", "start_s", "end_s", "dnn_rate_pps", "actuated_rate_pps", "mode"])
        for j in range(len(r1.mode)):
            w.writerow([j + 1, _fmt(r1.start[j]), _fmt(r1.end[j]), _fmt(r1.dnn_rate[j]), _fmt(r1.rate[j]), r1.mode[j]])
    paths.append(p)
    for name, keys in (("competition", ("plain", "reduce1")), ("policies", ("reduce1", "reduce2", "reduce3"))):
        p = out / f"{name}.csv"
        with atomic_open(p, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["run", "mi", "start_s", "end_s", "aurora_rate_pps", "aurora_throughput_pps",
                        "ixp_rate_pps", "ixp_throughput_pps", "mode"])
            for key in keys:
                r = runs[key]
                for j in range(len(r.mode)):
                    w.writerow([key, j + 1, _fmt(r.start[j]), _fmt(r.end[j]), _fmt(r.rate[j]), _fmt(r.throughput[j]),
                                _fmt(r.competitor_rate[j]), _fmt(r.competitor[j]), r.mode[j]])
        paths.append(p)
    p = out / "summary.csv"
    with atomic_open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "window", "time_share", "ixp_throughput_pps", "aurora_throughput_pps", "yields",
                    "sim_time_s", "wall_s", "scale"])
        for key, s in stats.items():
            for m in (*MODES, "outside", "all"):
                w.writerow([key, m, _fmt(s.shares[m]), _fmt(s.ixp[m]), _fmt(s.sbm[m]), s.yields, _fmt(s.sim_time),
                            _fmt(s.seconds), setup.scale])
    paths.append(p)
    p = out / "links.csv"
    with atomic_open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["seed", "bandwidth_pps", "delay_s", "queue_pkts", "random_loss", "mis", "yields", "yield_share",
                    "ixp_yield_pps", "ixp_outside_pps", "ixp_normal_pps", "ixp_restore_pps", "sbm_yield_pps",
                    "sbm_outside_pps", "sbm_normal_pps", "sbm_restore_pps", "ixp_vs_plain_pps", "plain_pps"])
        for row in survey:
            a, b = row.sbm, row.plain
            w.writerow([row.seed, _fmt(row.link.bandwidth), _fmt(row.link.delay), row.link.queue, _fmt(row.link.loss),
                        setup.link_mis, a.yields, _fmt(a.shares["yield"]),
                        *(_fmt(a.ixp[m]) for m in ("yield", "outside", "normal", "restore")),
                        *(_fmt(a.sbm[m]) for m in ("yield", "outside", "normal", "restore")),
                        _fmt(b.ixp["all"]), _fmt(b.sbm["all"])])
    paths.append(p)
    return paths


# ---------------------------------------------------------------------------------------- figures
def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    """Centered moving average over ``w`` MIs (ends use what there is), NaNs ignored."""
    if w <= 1 or len(x) == 0:
        return x
    ok = np.isfinite(x)
    k = np.ones(w)
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def _shade(ax: Any, run: Run, legend: bool = True) -> None:
    for k, (a, b) in enumerate(run.windows("yield")):
        ax.axvspan(a, b, color="tab:orange", alpha=0.15, lw=0, label="yield" if legend and k == 0 else None)
    for k, (a, b) in enumerate(run.windows("restore")):
        ax.axvspan(a, b, color="tab:green", alpha=0.12, lw=0, label="restore" if legend and k == 0 else None)


def _link_text(link: LinkParams) -> str:
    return (f"link: {link.bandwidth:.0f} pkt/s ({link.bandwidth * MBYTES:.2f} MB/s), delay {link.delay * 1000:.0f} ms, "
            f"queue {link.queue} pkts, random loss {100 * link.loss:.2f}%")


def figures(out: Path, setup: Setup, runs: dict[str, Run]) -> list[Path]:
    """rates.png, competition.png and policies.png, each with the scale and the link printed on it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    w = max(1, setup.mis // 300)
    foot = f"{setup.label()}\n{_link_text(runs['reduce1'].link)}; seed {setup.seed}; curves: mean over {w} MIs"

    # (1) the DNN's rate vs the actuated rate
    r1 = runs["reduce1"]
    fig, ax = plt.subplots(figsize=(13, 4.8))
    _shade(ax, r1)
    ax.plot(r1.start, r1.dnn_rate, lw=0.8, color="tab:blue", label="Aurora O_DNN output (UpdateSendingRate)")
    ax.plot(r1.start, r1.rate, lw=1.0, color="tab:red", label="actuated rate (after ControlThroughput)")
    for j, e in r1.events:
        if e in ("EnterYield", "EnterRestore") and 0 <= j + 1 < len(r1.start):
            ax.axvline(r1.start[j + 1], color="tab:orange" if e == "EnterYield" else "tab:green", lw=0.6, ls="--")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("sending rate (packets/s)")
    ax.set_title("Aurora with scavenger mode: DNN rate vs actuated rate (reduce: fixed rate, restore: slow start)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    ax.grid(alpha=0.3)
    fig.text(0.01, 0.01, foot, fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    paths.append(out / "rates.png")
    _save(fig, paths[-1])

    # (2) competition: plain O_DNN and PCC-SBM, each against PCC-IXP
    fig, axes = plt.subplots(2, 1, figsize=(13, 7.2), sharex=True)
    for ax, key, title in ((axes[0], "plain", "Aurora without rules (plain O_DNN) vs PCC-IXP"),
                           (axes[1], "reduce1", "PCC-SBM (Aurora + scavenger rules) vs PCC-IXP")):
        _throughput_panel(ax, runs[key], w, title, sbm=key != "plain")
    axes[1].set_xlabel("simulated time (s)")
    fig.text(0.01, 0.01, foot, fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    paths.append(out / "competition.png")
    _save(fig, paths[-1])

    # (3) one panel per reduce policy
    fig, axes = plt.subplots(3, 1, figsize=(13, 9.8), sharex=True)
    for ax, key in zip(axes, ("reduce1", "reduce2", "reduce3"), strict=True):
        _throughput_panel(ax, runs[key], w, f"PCC-SBM vs PCC-IXP - {runs[key].label.split(', ', 1)[1]}", sbm=True)
    axes[-1].set_xlabel("simulated time (s)")
    fig.text(0.01, 0.01, foot + "; restore: slow start", fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    paths.append(out / "policies.png")
    _save(fig, paths[-1])
    return paths


def _save(fig: Any, path: Path) -> None:
    """A figure written atomically (a failed write keeps the old PNG), closed either way."""
    import matplotlib.pyplot as plt

    try:
        atomic_save(path, lambda tmp: fig.savefig(tmp, dpi=120))
    finally:
        plt.close(fig)


def _throughput_panel(ax: Any, run: Run, w: int, title: str, sbm: bool) -> None:
    if sbm:
        _shade(ax, run)
    ax.plot(run.start, _smooth(run.competitor, w) * MBYTES, color="tab:purple", lw=1.1, label="PCC-IXP")
    ax.plot(run.start, _smooth(run.throughput, w) * MBYTES, color="tab:red" if sbm else "tab:blue", lw=1.1,
            label="PCC-SBM" if sbm else "Aurora (no rules)")
    ax.axhline(run.link.bandwidth * MBYTES, color="gray", lw=0.7, ls=":", label="link bandwidth")
    ax.set_ylim(0, 1.12 * max(run.link.bandwidth, float(np.nanmax(run.competitor)), float(np.nanmax(run.throughput)))
                * MBYTES)
    ax.set_ylabel("throughput (MB/s)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    ax.grid(alpha=0.3)


# ---------------------------------------------------------------------------------------- report
def _mb(x: float) -> str:
    return "-" if x != x else f"{x * MBYTES:.3f}"


def report(setup: Setup, runs: dict[str, Run], stats: dict[str, Stats], survey: Sequence[LinkRow],
           seconds: float) -> str:
    """Markdown: the setting, the per-mode means, what they say about the paper's claim, the survey."""
    link = runs["reduce1"].link
    lines = ["# Aurora experiment", "",
             f"- figures' {_link_text(link)} (seed {setup.seed}); PCC-IXP starts with the Aurora sender.",
             f"- {setup.mis} Aurora MIs per run; {setup.label()}.",
             f"- wall time {seconds:.1f} s for {len(runs) + 2 * len(survey)} runs.", "",
             "Mean throughput (MB/s, time-weighted) by the Aurora sender's mode; *outside* = normal + restore.", "",
             "| run | yields | time in yield | IXP yield | IXP outside | IXP normal | IXP restore | "
             "SBM yield | SBM outside | SBM normal | SBM restore |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for st in stats.values():
        lines.append(f"| {st.label} | {st.yields} | {100 * st.shares['yield']:.0f}% | "
                     + " | ".join(_mb(st.ixp[m]) for m in ("yield", "outside", "normal", "restore")) + " | "
                     + " | ".join(_mb(st.sbm[m]) for m in ("yield", "outside", "normal", "restore")) + " |")
    lines.append("")
    plain = stats["plain"]
    lines += [f"Without rules the two senders share the link at IXP {_mb(plain.ixp['all'])} / Aurora "
              f"{_mb(plain.sbm['all'])} MB/s (link {_mb(link.bandwidth)} MB/s).", ""]
    for key in ("reduce1", "reduce2", "reduce3"):
        lines.append("- " + _claim(stats[key], setup.mis))
    lines.append("")
    if survey:
        lines += [f"## Survey: the same competition on {len(survey)} links (seeds {survey[0].seed}..{survey[-1].seed}, "
                  f"{setup.link_mis} MIs each, reduce 1 + restore 1)", "",
                  "| seed | bandwidth | queue | random loss | yields | IXP yield | IXP outside | SBM yield | "
                  "SBM outside | IXP vs plain Aurora |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for row in survey:
            a = row.sbm
            lines.append(f"| {row.seed} | {row.link.bandwidth:.0f} pkt/s | {row.link.queue} | "
                         f"{100 * row.link.loss:.2f}% | {a.yields} | {_mb(a.ixp['yield'])} | {_mb(a.ixp['outside'])} | "
                         f"{_mb(a.sbm['yield'])} | {_mb(a.sbm['outside'])} | {_mb(row.plain.ixp['all'])} |")
        yielded = [r for r in survey if r.sbm.yields]
        up = sum(r.sbm.ixp["yield"] > r.sbm.ixp["outside"] for r in yielded)
        down = sum(r.sbm.sbm["yield"] < r.sbm.sbm["outside"] for r in yielded)
        lines += ["", f"PCC-SBM yielded on {len(yielded)} of {len(survey)} links; on those, PCC-IXP's throughput "
                  f"was higher during yield than outside on {up} and PCC-SBM's lower on {down}.", ""]
    return "\n".join(lines) + "\n"


def _claim(st: Stats, mis: int) -> str:
    """The issue's claim for one run, stated as measured."""
    if not st.yields:
        return f"{st.label}: never yielded in {mis} MIs."
    ixp_ok = st.ixp["yield"] > st.ixp["outside"]
    sbm_ok = st.sbm["yield"] < st.sbm["outside"]
    return (f"{st.label}: PCC-IXP {_mb(st.ixp['yield'])} MB/s during yield vs {_mb(st.ixp['outside'])} outside "
            f"({'higher' if ixp_ok else 'NOT higher'} during yield, {_pct(st.ixp['yield'], st.ixp['outside'])}); "
            f"PCC-SBM {_mb(st.sbm['yield'])} vs {_mb(st.sbm['outside'])} "
            f"({'lower' if sbm_ok else 'NOT lower'} during yield, {_pct(st.sbm['yield'], st.sbm['outside'])}).")


def _pct(a: float, b: float) -> str:
    return f"{100 * (a / b - 1):+.0f}%" if b and a == a and b == b else "n/a"
