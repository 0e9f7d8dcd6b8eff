"""Aurora simulators, env, PCC-IXP and training pipeline: link rules, MI rules, features, agreement, PPO."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from bpc.casestudies.aurora.env import AuroraEnv, AuroraVecEnv
from bpc.casestudies.aurora.fluid import FluidNetwork
from bpc.casestudies.aurora.packet import (
    MAX_RATE,
    MIN_RATE,
    OBS_DIM,
    PAD_FEATURES,
    ActionController,
    LinkParams,
    MonitorInterval,
    PacketNetwork,
    Sender,
    apply_action,
    apply_action_array,
    draw_link,
    mi_reward,
    single_sender_network,
)
from bpc.casestudies.aurora.pcc_ixp import PccIxp, ixp_utility, pcc_ixp_sender
from bpc.casestudies.aurora.policy import PolicyNet, ValueNet, act_fn, load_policy
from bpc.casestudies.aurora.train import (
    PPOConfig,
    collect,
    ppo_update,
    teacher_actions,
    train,
)

LINK = LinkParams(bandwidth=300.0, delay=0.1, queue=200, loss=0.0)


def run_constant(
    link: LinkParams, rate: float, n_mis: int, seed: int = 0, trace: bool = False
) -> tuple[PacketNetwork, list[MonitorInterval]]:
    """A single sender at a constant rate; returns the network and its MI log (warm-up MIs included)."""
    net = PacketNetwork(link, [Sender(rate=rate)], seed=seed, trace=trace)
    for _ in range(n_mis):
        net.run_mi(0)
    return net, net.senders[0].log


# ------------------------------------------------------------------------------------- link rules
def test_rate_below_bandwidth_never_queues_or_drops() -> None:
    net, log = run_constant(LINK, 0.9 * LINK.bandwidth, 60, trace=True)
    assert net.trace is not None
    assert all(ok for *_, ok in net.trace)
    assert sum(m.lost for m in log) == 0
    assert all(rtt == pytest.approx(LINK.base_rtt, abs=1e-12) for _, _, rtt, _ in net.trace)


def test_rate_above_bandwidth_fills_queue_then_drops() -> None:
    rate = 2.0 * LINK.bandwidth
    net, log = run_constant(LINK, rate, 80, trace=True)
    assert net.trace is not None
    rtts = np.array([rtt for _, _, rtt, _ in net.trace])
    ok = np.array([a for *_, a in net.trace])
    # Queue delay at entry of packet n grows by 1/bw - 1/rate until the queue is full ...
    n = np.arange(20)
    np.testing.assert_allclose(rtts[:20], LINK.base_rtt + n * (1 / LINK.bandwidth - 1 / rate), atol=1e-9)
    # ... then accepted packets see at most (queue - 1) / bw and about half the packets are dropped.
    assert rtts[ok].max() <= LINK.base_rtt + (LINK.queue - 1) / LINK.bandwidth + 1e-9
    assert rtts.max() == pytest.approx(LINK.base_rtt + LINK.max_queue_delay, abs=2 / rate)
    late = log[-20:]
    assert sum(m.lost for m in late) > 0
    loss = sum(m.lost for m in late) / sum(m.lost + m.acked for m in late)
    assert loss == pytest.approx(0.5, abs=0.05)
    assert np.mean([m.throughput for m in late]) == pytest.approx(LINK.bandwidth, rel=0.02)


def test_random_loss_rate_and_learned_one_rtt_later() -> None:
    link = LinkParams(300.0, 0.1, 200, 0.05)
    net, log = run_constant(link, 200.0, 200, seed=3, trace=True)
    assert net.trace is not None
    frac = 1 - np.mean([a for *_, a in net.trace])
    assert frac == pytest.approx(0.05, abs=0.01)
    # The first MI (0.3 s) learns exactly the packets, lost or not, whose send time + RTT falls in it.
    first = log[0]
    learned = [ok for _, t, rtt, ok in net.trace if t + rtt < first.end]
    assert (first.acked, first.lost) == (sum(learned), len(learned) - sum(learned))
    assert first.lost > 0 and len(learned) == pytest.approx(first.duration / 3 * 200, abs=1)


def test_queue_drains_at_one_second_per_second() -> None:
    net = PacketNetwork(LINK, [Sender(rate=600.0, stop_time=0.5)], seed=0)
    net.run_until(0.5)
    q = net.queue_delay_at(0.5)
    assert q > 0.4
    assert net.queue_delay_at(0.5 + 0.25) == pytest.approx(q - 0.25)
    assert net.queue_delay_at(0.5 + q + 1.0) == 0.0


# --------------------------------------------------------------------------------------- MI rules
def test_mi_length_rule() -> None:
    _, log = run_constant(LINK, 250.0, 12)
    assert log[0].duration == pytest.approx(3 * LINK.delay)
    for prev, mi in zip(log, log[1:], strict=False):
        assert mi.duration == pytest.approx(0.5 * prev.mean_rtt)
    assert [m.warmup for m in log[:3]] == [True, True, False]


def test_feature_padding_and_order() -> None:
    env = AuroraEnv("packet")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, np.tile(np.array(PAD_FEATURES, dtype=np.float32), 10))
    feats = []
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.0], dtype=np.float32))
        feats.append(info["features"])
    rows = obs.reshape(10, 3)
    np.testing.assert_array_equal(rows[:7], np.tile(PAD_FEATURES, (7, 1)))
    np.testing.assert_allclose(rows[7:], np.array(feats), rtol=1e-6)  # oldest first


def test_features_definitions_on_a_filling_queue() -> None:
    # Rate 1.5 bw on an empty queue: RTT rises at slope (r/bw - 1) per second of sending, i.e.
    # 0.5 / 1.5 per second of arrival; the second half of an MI's samples is half an MI later.
    _, log = run_constant(LINK, 1.5 * LINK.bandwidth, 8)
    mi = log[5]
    assert mi.latency_inflation == pytest.approx(0.5 / 1.5 / 2, rel=0.05)
    assert mi.send_ratio == pytest.approx(1.5, rel=0.03)
    assert mi.latency_ratio == pytest.approx(mi.mean_rtt / min(m.mean_rtt for m in log[:6]))
    assert mi.reward == pytest.approx(mi_reward(mi.throughput, mi.mean_rtt, mi.loss))


def test_action_rule_and_clipping() -> None:
    assert apply_action(100.0, 4.0) == pytest.approx(110.0)
    assert apply_action(apply_action(100.0, 4.0), -4.0) == pytest.approx(100.0)
    assert apply_action(MAX_RATE, 10.0) == MAX_RATE
    assert apply_action(MIN_RATE, -10.0) == MIN_RATE
    rates, acts = np.array([100.0, 100.0, 900.0]), np.array([4.0, -4.0, 10.0])
    np.testing.assert_allclose(
        apply_action_array(rates, acts), [apply_action(r, a) for r, a in zip(rates, acts, strict=True)]
    )


def test_link_draws_in_documented_ranges() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        link, start = draw_link(rng)
        assert 100 <= link.bandwidth <= 500 and 0.05 <= link.delay <= 0.5
        assert 2 <= link.queue <= 2981 and 0 <= link.loss <= 0.05
        assert 0.3 * link.bandwidth <= start <= 1.5 * link.bandwidth


def test_determinism() -> None:
    link = LinkParams(300.0, 0.1, 50, 0.03)
    a = [m.features for m in run_constant(link, 350.0, 30, seed=7)[1]]
    b = [m.features for m in run_constant(link, 350.0, 30, seed=7)[1]]
    c = [m.features for m in run_constant(link, 350.0, 30, seed=8)[1]]
    assert a == b and a != c
    e1, e2 = AuroraEnv("packet"), AuroraEnv("packet")
    o1, _ = e1.reset(seed=5)
    o2, _ = e2.reset(seed=5)
    for k in range(20):
        act = np.array([math.sin(k)], dtype=np.float32)
        o1, r1, *_ = e1.step(act)
        o2, r2, *_ = e2.step(act)
        assert r1 == r2
        np.testing.assert_array_equal(o1, o2)


# ------------------------------------------------------------------------------- packet vs fluid
def _both(
    link: LinkParams, schedule: list[float], seed: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    net = single_sender_network(link, schedule[0], seed=seed)
    fl = FluidNetwork(1)
    fl.reset([link], [schedule[0]])
    for _ in range(2):
        net.run_mi(0)
    pf, ff, acked = [], [], []
    for rate in schedule:
        net.senders[0].rate = rate
        mi = net.run_mi(0)
        m = fl.step([rate])
        pf.append((*mi.features, mi.throughput, mi.duration))
        ff.append((*m.features[0], m.throughput[0], m.duration[0]))
        acked.append(mi.acked)
    assert fl.coverage_misses == 0
    return np.array(pf), np.array(ff), np.array(acked)


def test_packet_and_fluid_agree_on_features_without_random_loss() -> None:
    """Lossless link, constant rates per phase (below, above, well below, at bandwidth).

    Tolerance: latency ratio within 1 % and latency inflation within 0.01 (the packet queue moves in
    steps of 1/bw that the fluid smooths); send ratio within 1.5 / acked + 0.005, i.e. one packet in the
    sent and one in the received count (integer packets vs flows).
    """
    bw = LINK.bandwidth
    schedule = [0.8 * bw] * 20 + [1.5 * bw] * 30 + [0.6 * bw] * 40 + [1.0 * bw] * 10
    pf, ff, acked = _both(LINK, schedule)
    np.testing.assert_allclose(pf[:, 0], ff[:, 0], atol=0.01)
    np.testing.assert_allclose(pf[:, 1], ff[:, 1], rtol=0.01)
    assert np.all(np.abs(pf[:, 2] - ff[:, 2]) <= 1.5 / acked + 0.005)
    np.testing.assert_allclose(pf[:, 4], ff[:, 4], rtol=0.01)  # MI lengths stay in step


def test_packet_and_fluid_agree_on_average_with_random_loss() -> None:
    """With random loss the packet counts fluctuate binomially: compare run means, not single MIs.

    Tolerance: mean |difference| over 200 MIs below 0.01 (inflation), 2 % (latency ratio), 0.03 (send
    ratio), and mean throughput within 2 %.
    """
    rng = np.random.default_rng(5)
    for _ in range(3):
        link, start = draw_link(rng)
        link = LinkParams(link.bandwidth, link.delay, max(link.queue, 20), link.loss)
        schedule = list(rng.uniform(0.5, 1.6, 10).repeat(20) * link.bandwidth)
        pf, ff, _ = _both(link, schedule)
        d = np.abs(pf - ff).mean(axis=0)
        assert d[0] < 0.01 and d[1] / ff[:, 1].mean() < 0.02 and d[2] < 0.03
        assert pf[:, 3].mean() == pytest.approx(ff[:, 3].mean(), rel=0.02)


def test_fluid_integer_counts_mode() -> None:
    links = [LinkParams(300.0, 0.1, 50, 0.03)] * 64
    exact, noisy = FluidNetwork(64), FluidNetwork(64, count_rng=np.random.default_rng(0))
    exact.reset(links, [250.0] * 64)
    noisy.reset(links, [250.0] * 64)
    for _ in range(30):
        a, b = exact.step([250.0] * 64), noisy.step([250.0] * 64)
    for counts in (b.acked, b.lost, b.sent):
        np.testing.assert_array_equal(counts, np.round(counts))
    assert b.loss.mean() == pytest.approx(a.loss.mean(), abs=0.01)
    assert b.send_ratio.std() > 0 and a.send_ratio.std() == 0
    np.testing.assert_allclose(b.mean_rtt, a.mean_rtt)  # RTT means stay the fluid's


# -------------------------------------------------------------------------------------------- env
def test_gym_env_passes_check_env() -> None:
    for sim in ("packet", "fluid"):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
            check_env(AuroraEnv(sim), skip_render_check=True)


def test_vec_env_replays_single_env_and_truncates() -> None:
    v = AuroraVecEnv(3, sim="packet", episode_len=15, auto_reset=False)
    v.reset(seed=10)
    e = AuroraEnv("packet", episode_len=15)
    e.reset(seed=12)
    acts = np.random.default_rng(0).normal(size=(15, 3))
    for t in range(15):
        _, rew, term, trunc, _ = v.step(acts[t])
        _, r1, _, tr1, _ = e.step(acts[t, 2:3].astype(np.float32))
        assert rew[2] == pytest.approx(r1)
        assert not term.any()
    assert trunc.all() and tr1
    fv = AuroraVecEnv(4, sim="fluid", episode_len=5)
    fv.reset(seed=0)
    for _ in range(5):
        obs, *_, info = fv.step(np.zeros(4))
    np.testing.assert_array_equal(obs, np.tile(np.array(PAD_FEATURES, dtype=np.float32), (4, 10)))
    assert not np.array_equal(info["final_obs"], obs)


# ---------------------------------------------------------------------------- sharing and PCC-IXP
def test_two_senders_share_a_link() -> None:
    link = LinkParams(300.0, 0.05, 100, 0.01)
    aurora = Sender(rate=200.0, controller=ActionController(lambda o: teacher_actions(o)[0]), name="aurora")
    ixp = pcc_ixp_sender(200.0)
    net = PacketNetwork(link, [aurora, ixp], seed=0)
    net.run_until(40.0)
    thpts = [sum(m.acked for m in s.log) / (s.log[-1].end - s.log[0].start) for s in net.senders]
    assert sum(thpts) <= link.bandwidth * 1.01
    assert min(thpts) > 0
    assert sum(m.lost for m in aurora.log) > 0  # the shared queue overflows at 400 packets/s offered
    # Each sender keeps its own MI clock: its lengths follow its own RTT samples.
    for s in net.senders:
        assert all(
            b.duration == pytest.approx(0.5 * a.mean_rtt) for a, b in zip(s.log, s.log[1:], strict=False)
        )


def test_pcc_ixp_increases_rate_on_idle_link() -> None:
    link = LinkParams(500.0, 0.05, 100, 0.0)
    s = pcc_ixp_sender(60.0)
    net = PacketNetwork(link, [s], seed=0)
    net.run_until(20.0)
    assert s.rate > 2 * 60.0
    ctrl = s.controller
    assert isinstance(ctrl, PccIxp)
    assert all(g >= 0 for g, _, _ in ctrl.decisions)
    assert ctrl.step == pytest.approx(0.08)


def test_pcc_ixp_step_rules() -> None:
    c = PccIxp(hold_mis=1, skip_mis=0)
    s = Sender(rate=100.0)

    def feed(utility_thpt: float) -> None:
        s.rate = c.on_monitor_interval(s, _mi(utility_thpt))

    feed(50.0)  # one sample: gradient 0 -> up
    assert c.direction == 1 and s.rate == pytest.approx(108.0)
    feed(10.0)  # utility fell while the rate rose: reverse, halve
    assert c.direction == -1 and c.step == pytest.approx(0.04)
    feed(20.0)  # rate fell and utility rose: keep going down, step + 0.01
    assert c.direction == -1 and c.step == pytest.approx(0.05)
    assert ixp_utility(_mi(10.0, rtt=0.03, loss_frac=0.0)) == pytest.approx(10.0 * 12000 / math.e)


def _mi(thpt: float, rtt: float = 0.0, loss_frac: float = 0.0) -> MonitorInterval:
    acked = int(thpt)
    lost = int(round(loss_frac * acked / (1 - loss_frac))) if loss_frac else 0
    return MonitorInterval(5, 0.0, 1.0, 100.0, 100, acked, lost, rtt, 0.0, 1.0, 1.0, False)


# ----------------------------------------------------------------------------------------- agent
def test_teacher_rule() -> None:
    obs = np.tile(np.array(PAD_FEATURES), (5, 10))
    obs[1, -2] = 1.3  # latency ratio
    obs[2, -1] = 1.2  # send ratio
    obs[3, -3] = 0.05  # latency inflation
    obs[4, 0] = 0.05  # an old MI: ignored
    np.testing.assert_array_equal(teacher_actions(obs), [1.0, -2.0, -2.0, -2.0, 1.0])


def test_tiny_ppo_update_runs(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = PPOConfig(n_envs=4, rollout_len=16, minibatch=32, epochs=1)
    policy, value = PolicyNet(), ValueNet()
    log_std = torch.nn.Parameter(torch.tensor(cfg.init_log_std))
    opt_pi = torch.optim.Adam([*policy.parameters(), log_std], lr=cfg.lr)
    opt_v = torch.optim.Adam(value.parameters(), lr=cfg.lr)
    env = AuroraVecEnv(4, sim="fluid", episode_len=10)
    obs = torch.as_tensor(env.reset(seed=0)[0])
    before = [p.detach().clone() for p in policy.parameters()]
    returns: list[float] = []
    batch, _ = collect(env, obs, policy, log_std, value, cfg, returns, np.zeros(4))
    assert batch["obs"].shape == (64, OBS_DIM) and len(returns) == 4  # episodes of 10 MIs ended
    stats = ppo_update(policy, log_std, value, opt_pi, opt_v, batch, cfg, torch.Generator().manual_seed(0))
    assert all(np.isfinite(v) for v in stats.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))
    path = tmp_path / "p.pt"
    torch.save(policy.state_dict(), path)
    loaded = load_policy(path)
    x = np.tile(np.array(PAD_FEATURES, dtype=np.float32), 10)
    assert act_fn(loaded)(x[None])[0] == pytest.approx(
        float(policy(torch.as_tensor(x[None])).detach()[0]), abs=1e-6
    )


def test_train_end_to_end_tiny(tmp_path: Path) -> None:
    cfg = PPOConfig(n_envs=4, rollout_len=32, minibatch=64, epochs=1, value_warmup_batches=1)
    card = train(tmp_path, total_steps=256, ppo=cfg, bc_rounds=0, select_links=2, final_eval=False, log=None)
    assert card["steps_total"] == 256
    assert (tmp_path / "aurora.pt").exists() and (tmp_path / "aurora.json").exists()


def test_shipped_model_loads(root: Path) -> None:
    pt, card = root / "models" / "aurora" / "aurora.pt", root / "models" / "aurora" / "aurora.json"
    if not pt.exists():
        pytest.skip("no shipped Aurora model")
    sd = torch.load(pt, weights_only=True)
    assert set(sd) == {
        "net.0.weight",
        "net.0.bias",
        "net.2.weight",
        "net.2.bias",
        "net.4.weight",
        "net.4.bias",
    }
    meta = json.loads(card.read_text())
    assert {"steps_total", "seed", "evaluation"} <= set(meta)
    model = load_policy(pt)
    assert np.isfinite(act_fn(model)(np.tile(np.array(PAD_FEATURES, dtype=np.float32), (2, 10)))).all()


def test_rate_model_is_the_raw_agent_plus_the_rate_update() -> None:
    """The shipped TorchScript model = policy (float32) + PCC-RL's rate update (float64), bit for bit."""
    from pathlib import Path

    import torch

    from bpc.casestudies.aurora.packet import apply_action
    from bpc.casestudies.aurora.policy import load_policy

    root = Path(__file__).resolve().parent.parent / "models" / "aurora"
    model = torch.jit.load(str(root / "aurora-rate.pt"))
    policy = load_policy(root / "aurora.pt")
    g = torch.Generator().manual_seed(0)
    x = torch.rand(64, 31, generator=g, dtype=torch.float64) * 2
    x[:, 30] = torch.linspace(40, 1000, 64, dtype=torch.float64) + 1e-9    # not float32-representable
    with torch.no_grad():
        got = model(x)[:, 0]
        act = policy(x[:, :30].float()).double()
    assert got.dtype == torch.float64
    want = [apply_action(float(r), float(a)) for r, a in zip(x[:, 30], act, strict=True)]
    assert got.tolist() == want
