"""Aurora rules: both scavenger versions check clean, plain.bp is the raw agent, proxy == modifier.

Thresholds are scaled down (warm-up and yield 20 MIs instead of 1000) so every run and every check
takes a fraction of a second; the rules' meaning does not depend on the scale.
"""

from __future__ import annotations

import csv
import itertools
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpc.casestudies.aurora.env import draw_episode
from bpc.casestudies.aurora.experiment import make_setup, run_rules
from bpc.casestudies.aurora.packet import PacketNetwork, Sender, apply_action
from bpc.casestudies.aurora.policy import act_fn, load_policy
from bpc.casestudies.aurora.runtime_env import AuroraRuntimeEnv
from bpc.cli import main
from bpc.compiler.frontend import load
from bpc.runtime.compile import compile_plan
from bpc.runtime.env import EnvEntry, get_env
from bpc.runtime.runner import RunOptions, load_models, run_episodes
from bpc.verify.report import check_program, to_json

ROOT = Path(__file__).resolve().parent.parent
RULES = ROOT / "rules" / "aurora"
MODELS = ROOT / "models" / "aurora"
SCALED: dict[str, Any] = {"WARMUP_MIS": 20, "YIELD_MIS": 20, "WINDOW_MIS": 100, "DOUBLE_MIS": 10,
                          "STEP_MIS": 5, "DECAY": Fraction(1, 20)}
POLICIES = list(itertools.product((1, 2, 3), (1, 2)))
VERSIONS = ("scavenger_modifier.bp", "scavenger_proxy.bp")


def _sets(reduce: int, restore: int) -> dict[str, Any]:
    return {**SCALED, "REDUCE": reduce, "RESTORE": restore}


# ------------------------------------------------------------------------------------ bpc check
@pytest.mark.parametrize("reduce,restore", POLICIES)
@pytest.mark.parametrize("version", VERSIONS)
def test_scavenger_rules_check_clean(version: str, reduce: int, restore: int) -> None:
    """No deadlock, no dead rule, no warning; abstract events listed for every event type."""
    rep = check_program(load(RULES / version, _sets(reduce, restore))[1])
    assert rep.result.complete and rep.exit_code == 0
    assert rep.violations == [] and rep.warnings == []
    assert rep.result.deadlock_states == 0
    counts = to_json(rep)["stats"]["abstract_events"]
    want = {"MonitorInterval", "UpdateSendingRate", "EnterYield", "EnterRestore", "EnterNormal"}
    if "proxy" in version:
        want |= {"UpdateSendingRateReduce", "UpdateSendingRateRestore"}
    assert set(counts) == want and all(n >= 1 for n in counts.values())
    assert counts["MonitorInterval"] == 2     # the loss-utility test splits the input in two classes


@pytest.mark.parametrize("version", VERSIONS)
def test_bpc_check_cli_lists_abstract_events(version: str, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["check", str(RULES / version), "-q"]
    for k, v in SCALED.items():
        args += ["--set", f"{k}={float(v) if isinstance(v, Fraction) else v}"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "no violations found" in out
    line = next(ln for ln in out.splitlines() if "abstract events per data-carrying event" in ln)
    for name in ("MonitorInterval", "UpdateSendingRate") + (
            ("UpdateSendingRateReduce", "UpdateSendingRateRestore") if "proxy" in version else ()):
        assert f"{name} " in line


def test_plain_checks_clean() -> None:
    rep = check_program(load(RULES / "plain.bp")[1])
    assert rep.exit_code == 0 and not rep.violations


# ------------------------------------------------------------------------------------ plain == raw agent
def _bpc_run(path: Path, sets: dict[str, Any], seeds: range, env_options: dict[str, str] | None = None,
             trace: bool = False) -> tuple[list[AuroraRuntimeEnv], list[Any]]:
    plan = compile_plan(path, sets)
    envs: list[AuroraRuntimeEnv] = []

    def factory(program: Any, options: Any) -> AuroraRuntimeEnv:
        envs.append(AuroraRuntimeEnv(program, options))
        return envs[-1]

    opts = RunOptions(episodes=len(seeds), seed=seeds.start, engine="scalar", trace=trace,
                      env_options=env_options or {})
    results = run_episodes(plan, EnvEntry("aurora", factory, None), load_models(plan), opts)
    assert all(r.outcome == "done" and not r.failed for r in results)
    return envs, results


def _raw_rates(seed: int, mis: int, decide: Any) -> list[float]:
    """The packet simulator driven directly: the same link draw, warm-up and MI loop as AuroraEnv."""
    link, start, sim_seed = draw_episode(np.random.default_rng(seed))
    net = PacketNetwork(link, [Sender(rate=start, keep_log=False)], seed=sim_seed)
    net.run_mi(0)
    net.run_mi(0)
    s = net.senders[0]
    out = []
    for _ in range(mis):
        s.rate = decide(s.observation(), s.rate)
        out.append(net.run_mi(0).rate)
    return out


def test_plain_actuates_the_raw_agents_rates() -> None:
    """O_DNN with no rules = the raw agent (float32 policy + the simulator's float64 rate update), bit for
    bit in closed loop on the same links and seeds, and at every MI on the state bpc delivered."""
    seeds = range(0, 4)
    envs, results = _bpc_run(RULES / "plain.bp", {}, seeds, trace=True)
    act = act_fn(load_policy(MODELS / "aurora.pt"))

    def raw(obs: np.ndarray, rate: float) -> float:
        return apply_action(rate, float(act(np.asarray(obs, dtype=np.float32))))

    for seed, env, res in zip(seeds, envs, results, strict=True):
        got = [row.rate for row in env.series[1:]]
        assert len(got) == 400
        assert got == _raw_rates(seed, 400, raw)                 # identical, closed loop
        mis = [ln["payload"] for ln in res.trace if ln["event"] == "MonitorInterval"]
        outs = [ln["payload"]["rate"] for ln in res.trace if ln["event"] == "UpdateSendingRate"]
        assert outs == [raw(np.asarray(m["history"]), m["rate"]) for m in mis]


# ------------------------------------------------------------------------------------ proxy == modifier
def test_proxy_and_modifier_actuate_identical_rates() -> None:
    """Every reduce x restore policy, two links shared with PCC-IXP: the same actuated rate every MI."""
    seeds = range(0, 2)
    opts = {"competitor": "pcc-ixp", "mis": "300"}
    for reduce, restore in POLICIES:
        series = {}
        for version in VERSIONS:
            envs, results = _bpc_run(RULES / version, _sets(reduce, restore), seeds, opts, trace=True)
            series[version] = [[row.rate for row in e.series] for e in envs]
            yields = [sum(ln["event"] == "EnterYield" for ln in r.trace) for r in results]
            assert min(yields) >= 2, (version, reduce, restore, yields)
            assert all(sum(ln["event"] == "EnterNormal" for ln in r.trace) >= 1 for r in results)
        assert series[VERSIONS[0]] == series[VERSIONS[1]], (reduce, restore)


def test_reduce_policies_do_what_they_say() -> None:
    """During a yield: fixed = YIELD_RATE; step = r0·0.9^k; exponential = r0·exp(−DECAY·t)."""
    for reduce in (1, 2, 3):
        run = run_rules(RULES / "scavenger_modifier.bp", {k: Fraction(v) for k, v in _sets(reduce, 1).items()},
                        0, 200, {"competitor": "pcc-ixp"})
        modes = np.array(run.mode)
        first = int(np.argmax(modes == "yield"))
        n = int(SCALED["YIELD_MIS"])
        assert (modes[first:first + n] == "yield").all() and modes[first + n] == "restore"
        got = run.rate[first:first + n]
        t = np.arange(n)
        r0 = run.dnn_rate[first]
        want = {1: np.full(n, 100.0), 2: r0 * 0.9 ** (t // SCALED["STEP_MIS"]),
                3: r0 * np.exp(-float(SCALED["DECAY"]) * t)}[reduce]
        np.testing.assert_allclose(got, np.clip(want, 40, 1000), rtol=1e-9)
        # slow start: doubling every DOUBLE_MIS from the last actuated rate of the yield
        k = np.arange(int(SCALED["DOUBLE_MIS"]) * 2)
        restore = run.rate[first + n:first + n + len(k)]
        np.testing.assert_allclose(restore, np.clip(got[-1] * 2.0 ** (k // SCALED["DOUBLE_MIS"]), 40, 1000),
                                   rtol=1e-9)


# ------------------------------------------------------------------------------------ the environment
def test_environment_is_registered_and_competitors_share_the_link() -> None:
    entry = get_env("aurora")
    assert entry.single is not None
    env = AuroraRuntimeEnv(None, {"competitor": "pcc-ixp", "competitor_start": "5", "mis": "60"})
    obs = env.reset(3)
    assert set(obs["MonitorInterval"]) == {"history", "rate", "throughput", "loss"}
    assert len(obs["MonitorInterval"]["history"]) == 30
    done = False

    class Out:
        p = {"rate": 150.0}

    while not done:
        _, done, info = env.step(Out())
    rows = env.series
    assert len(rows) == 61 and all(r.rate == 150.0 for r in rows[1:])
    assert all(r.competitors[0] == 0 for r in rows if r.end <= 5.0)
    assert any(r.competitors[0] > 0 for r in rows if r.start > 6.0)
    ixp = env._net().senders[1]
    total = sum(m.acked for m in ixp.log) + ixp._acked
    assert round(sum(r.competitors[0] * (r.end - r.start) for r in rows)) == total


def test_environment_rejects_unknown_competitor() -> None:
    with pytest.raises(ValueError, match="competitor"):
        AuroraRuntimeEnv(None, {"competitor": "cubic"})


# ------------------------------------------------------------------------------------ the experiment
def test_quick_experiment_writes_figures_csv_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`bpc experiment aurora --quick`: every CSV and figure, the scale printed, the claim measured."""
    assert main(["experiment", "aurora", "--quick", "--episodes", "1", "--out", str(tmp_path)]) == 0
    assert "thresholds / 50" in capsys.readouterr().out
    for name in ("rates", "competition", "policies", "summary", "links"):
        assert (tmp_path / f"{name}.csv").stat().st_size > 100
    for name in ("rates", "competition", "policies"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    with (tmp_path / "rates.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 600 and {r["mode"] for r in rows} == {"normal", "yield", "restore"}
    assert all(r["dnn_rate_pps"] == r["actuated_rate_pps"] for r in rows if r["mode"] == "normal")
    assert any(float(r["dnn_rate_pps"]) != float(r["actuated_rate_pps"]) for r in rows)
    with (tmp_path / "summary.csv").open() as fh:
        summary = {(r["run"], r["window"]): r for r in csv.DictReader(fh)}
    assert int(summary[("plain", "all")]["yields"]) == 0 and int(summary[("reduce1", "all")]["yields"]) >= 2
    text = (tmp_path / "report.md").read_text()
    assert "thresholds / 50 (quick)" in text and "during yield" in text and "## Survey" in text


def test_setup_scales_every_threshold() -> None:
    full, quick = make_setup(RULES), make_setup(RULES, quick=True)
    assert full.consts["WARMUP_MIS"] == 1000 and quick.consts["WARMUP_MIS"] == 20
    assert quick.consts["DECAY"] == 50 * full.consts["DECAY"] and full.consts["STEP_MIS"] == 200
    assert "paper-time thresholds" in full.label() and "thresholds / 50" in quick.label()
