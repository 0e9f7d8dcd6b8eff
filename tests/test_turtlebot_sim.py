"""Turtlebot simulator, env and training pipeline: geometry, episode rules, seeding, a tiny PPO run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from bpc.casestudies.turtlebot.env import TurtlebotEnv, TurtlebotVecEnv, register_envs
from bpc.casestudies.turtlebot.policy import PolicyNet, load_policy
from bpc.casestudies.turtlebot.train import PPOConfig, evaluate, sample_actions, select_ladder, train
from bpc.casestudies.turtlebot.world import (
    COLLISION,
    FORWARD,
    GOAL,
    LEFT,
    RIGHT,
    RUNNING,
    World,
    cast_rays,
)

# Robot at (2.5, 0.8) facing +x: the right wall's inner face (x = 2.9) is 0.4 ahead, nothing else near.
OPEN_POS, OPEN_THETA = (2.5, 0.8), 0.0
S30 = 0.4 / np.cos(np.deg2rad(30))
EXPECTED_LIDAR = np.array([1.0, 0.8, S30, 0.4, S30, 0.8, 1.0])


def world_at(pos: tuple[float, float], theta: float, target: tuple[float, float] = (-2.0, -2.0)) -> World:
    w = World(1)
    w.set_state(np.array([pos]), np.array([theta]), np.array([target]))
    return w


def test_cast_rays_single_box() -> None:
    box = np.array([[1.0, -1.0, 2.0, 1.0]])
    origins = np.array([[0.0, 0.0], [1.5, 0.0]])
    angles = np.array([[0.0, np.pi, np.pi / 4], [0.0, np.pi, np.pi / 2]])
    d = cast_rays(origins, angles, box, max_range=5.0)
    np.testing.assert_allclose(d[0], [1.0, 5.0, np.sqrt(2.0)])  # hit, miss (capped), corner
    np.testing.assert_allclose(d[1], [0.0, 0.0, 0.0])  # origin inside the box


def test_lidar_reads_known_wall_distance() -> None:
    obs = world_at(OPEN_POS, OPEN_THETA).observe()[0]
    np.testing.assert_allclose(obs[:7], EXPECTED_LIDAR, atol=1e-12)


def test_turn_shifts_lidar_by_one_index() -> None:
    w = world_at(OPEN_POS, OPEN_THETA)
    before = w.lidar()[0]
    after_left = w.step([LEFT]).obs[0, :7]
    np.testing.assert_allclose(after_left[1:], before[:-1], atol=1e-12)  # LEFT = counter-clockwise
    w = world_at(OPEN_POS, OPEN_THETA)
    after_right = w.step([RIGHT]).obs[0, :7]
    np.testing.assert_allclose(after_right[:-1], before[1:], atol=1e-12)


def test_heading_feature() -> None:
    for target, expected in [((2.8, 0.8), 0.5), ((2.5, 2.0), 0.25), ((2.5, -0.5), 0.75)]:
        assert world_at(OPEN_POS, OPEN_THETA, target).observe()[0, 7] == pytest.approx(expected)
    assert world_at(OPEN_POS, OPEN_THETA, (2.5, 2.8)).observe()[0, 8] == pytest.approx(2.0 / 5.0)


def test_collision_when_driving_into_wall() -> None:
    w = world_at(OPEN_POS, OPEN_THETA)
    for _ in range(6):  # front distance 0.4 -> 0.1 after six steps: still clear of the 0.08 radius
        r = w.step([FORWARD])
        assert r.outcome[0] == RUNNING
    assert r.obs[0, 3] == pytest.approx(0.1)
    r = w.step([FORWARD])
    assert r.outcome[0] == COLLISION and r.terminated[0]
    assert r.reward[0] < -0.9
    frozen = w.step([FORWARD])  # a finished world no longer moves nor reports
    assert frozen.outcome[0] == RUNNING and frozen.reward[0] == 0.0


def test_ray_reading_at_contact_means_collision() -> None:
    w = World(2000)
    rng = np.random.default_rng(3)
    pos = rng.uniform(-2.95, 2.95, size=(2000, 2))
    w.set_state(pos, rng.uniform(-np.pi, np.pi, 2000), np.zeros((2000, 2)))
    touching = w.lidar().min(axis=1) <= 0.08
    assert touching.any()
    assert np.all(w.clearance()[touching] <= 0.08 + 1e-12)


def test_goal_detection() -> None:
    w = world_at((2.0, 0.8), 0.0, target=(2.3, 0.8))
    assert w.step([FORWARD]).outcome[0] == RUNNING  # 0.25 away: not yet touching (< 0.23)
    r = w.step([FORWARD])
    assert r.outcome[0] == GOAL and r.terminated[0]
    assert r.reward[0] == pytest.approx(3 * 0.05 - 1e-4 + 1.0)


def test_spawn_rules() -> None:
    w = World(300)
    w.reset(seed=11)
    assert np.all(np.abs(w.pos) <= 2.5) and np.all(np.abs(w.target) <= 2.5)
    assert np.all(w.clearance() >= 0.2)
    assert np.all(np.hypot(*(w.pos - w.target).T) >= 0.5)


def _rollout(world: World, actions: np.ndarray) -> list[np.ndarray]:
    return [world.step(a).obs.copy() for a in actions]


def test_determinism_with_seed() -> None:
    acts = np.random.default_rng(0).integers(0, 3, size=(200, 4))
    runs = []
    for _ in range(2):
        w = World(4, auto_reset=True)
        runs.append([w.reset(seed=7)] + _rollout(w, acts))
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)
    w = World(4)
    assert not np.array_equal(w.reset(seed=8), runs[0][0])


def test_batched_equals_single() -> None:
    n, seed = 3, 5
    acts = np.random.default_rng(1).integers(0, 3, size=(120, n))
    vec = TurtlebotVecEnv(n, auto_reset=False)
    vobs, _ = vec.reset(seed=seed)
    singles = [TurtlebotEnv() for _ in range(n)]
    sobs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    done = [False] * n
    for i in range(n):
        np.testing.assert_array_equal(vobs[i], sobs[i])
    for t in range(len(acts)):
        vobs, vrew, vterm, vtrunc, _ = vec.step(acts[t])
        for i, env in enumerate(singles):
            if done[i]:
                continue
            o, r, term, trunc, _ = env.step(int(acts[t, i]))
            np.testing.assert_array_equal(vobs[i], o)
            assert vrew[i] == r and vterm[i] == term and vtrunc[i] == trunc
            done[i] = term or trunc


def test_gym_env_passes_checker() -> None:
    env = TurtlebotEnv()
    check_env(env, skip_render_check=True)
    register_envs()
    register_envs()  # idempotent


def test_sample_actions_inverse_cdf() -> None:
    probs = np.array([[0.2, 0.5, 0.3]] * 4)
    u = np.array([0.1, 0.3, 0.75, 0.999])
    np.testing.assert_array_equal(sample_actions(probs, u), [0, 1, 2, 2])


def test_evaluate_is_batch_independent() -> None:
    torch.manual_seed(0)
    model = PolicyNet()
    a = evaluate(model, n_episodes=6, seed=3, step_limit=60)
    b = evaluate(model, n_episodes=6, seed=3, step_limit=60, batch=4)
    assert a.outcomes == b.outcomes and a.steps == b.steps
    assert a.success_rate + a.collision_rate + a.timeout_rate == pytest.approx(1.0)


def test_tiny_ppo_run_writes_loadable_checkpoints(tmp_path: Path) -> None:
    cfg = PPOConfig(n_envs=4, rollout_len=32, minibatch=64, epochs=2)
    paths = train(tmp_path, total_steps=256, seed=0, checkpoint_every=128, ppo=cfg, log=None)
    assert [p.name for p in paths] == ["ckpt-000000000.pt", "ckpt-000000128.pt", "ckpt-000000256.pt"]
    state = torch.load(paths[-1], weights_only=True)
    assert set(state) == {
        "net.0.weight",
        "net.0.bias",
        "net.2.weight",
        "net.2.bias",
        "net.4.weight",
        "net.4.bias",
    }
    first, last = load_policy(paths[0]), load_policy(paths[-1])
    assert not torch.equal(first.net[0].weight, last.net[0].weight)  # the update changed the policy
    probs = last(torch.rand(5, 9))
    assert probs.shape == (5, 3) and torch.allclose(probs.sum(1), torch.ones(5))
    assert (tmp_path / "train_log.json").exists()


def test_select_ladder_distinct_and_sorted() -> None:
    rates = [0.01, 0.05, 0.3, 0.31, 0.6, 0.9, 0.97]
    picked = select_ladder(rates, [4, 30, 60, 96, 97])
    assert len(picked) == len(set(picked)) == 5
    assert [rates[i] for i in picked] == sorted(rates[i] for i in picked)
