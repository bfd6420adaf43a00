"""The gymnasium env on real PyBullet: API, observation, distances, guide, cap, seeding."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.env import INFO_KEYS, UR5DynamicObstacleEnv
from envs.scene import OBSTACLE_HIGH, OBSTACLE_LOW
from envs.sim import MAX_DISTANCE
from envs.ur5 import START_POSE, ur5_urdf_path

ENV_ID = "UR5DynamicObstacle-v0"


@pytest.fixture(scope="module")
def env() -> Iterator[UR5DynamicObstacleEnv]:
    """One default env shared by the read-only tests of this module (each resets it)."""
    e = UR5DynamicObstacleEnv()
    yield e
    e.close()


@pytest.fixture(scope="module")
def free_env() -> Iterator[UR5DynamicObstacleEnv]:
    """The env with the obstacle disabled (guide tests)."""
    e = UR5DynamicObstacleEnv(obstacle_enabled=False)
    yield e
    e.close()


def _rollout(e: gym.Env, n: int, seed: int | None, options: dict | None = None, act_seed=0):
    """Observations, rewards and infos of ``n`` seeded random steps after a reset."""
    obs, info = e.reset(seed=seed, options=options)
    rng = np.random.default_rng(act_seed)
    out_obs, out_rew, infos = [obs], [], [info]
    for _ in range(n):
        obs, r, term, trunc, info = e.step(rng.uniform(-1, 1, 6).astype(np.float32))
        out_obs.append(obs), out_rew.append(r), infos.append(info)
        if term or trunc:
            break
    return np.array(out_obs), np.array(out_rew), infos


# ------------------------------------------------------------------ API
def test_registered_and_passes_gymnasium_check_env() -> None:
    assert ENV_ID in envs.ENV_IDS and ENV_ID in gym.registry
    e = gym.make(ENV_ID, render_mode="rgb_array")
    try:
        check_env(e.unwrapped)
    finally:
        e.close()


def test_urdf_copy_has_resolved_mesh_paths() -> None:
    text = ur5_urdf_path().read_text()
    assert "package://" not in text and "ur5/collision/forearm.stl" in text


def test_info_has_the_same_typed_keys_at_reset_and_step(env: UR5DynamicObstacleEnv) -> None:
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (12,)
    assert env.observation_space.contains(obs)
    assert tuple(info) == INFO_KEYS
    assert all(info[k] == 0.0 for k in ("r_target", "r_obstacle", "r_energy", "r_time"))
    assert info["episode_return"] == 0.0
    for _ in range(3):
        obs, reward, term, trunc, step_info = env.step(env.action_space.sample())
        assert tuple(step_info) == INFO_KEYS
        assert isinstance(reward, float) and not term and not trunc
        for key in INFO_KEYS:
            if key == "guide":
                g = step_info[key]
                assert g.dtype == np.float32 and g.shape == (6,) and np.all(np.abs(g) <= 1)
            else:
                assert type(step_info[key]) is float, key
        assert env.observation_space.contains(obs)


def test_observation_layout_matches_pybullet(env: UR5DynamicObstacleEnv) -> None:
    obs, info = env.reset(seed=1)
    p, body = env.sim.p, env.robot.body
    np.testing.assert_allclose(obs[:6], START_POSE, atol=1e-6)
    for _ in range(5):
        obs, *_, info = env.step(np.array([0.3, -0.2, 0.4, 0.1, -0.5, 0.2], np.float32))
    q = [s[0] for s in p.getJointStates(body, env.robot.joint_indices)]
    ee = p.getLinkState(body, env.robot.ee_link, computeForwardKinematics=1)[4]
    np.testing.assert_allclose(obs[:6], q, atol=1e-6)
    np.testing.assert_allclose(obs[6:9], ee, atol=1e-6)
    d_target = np.linalg.norm(np.subtract(env.scene.target_position, ee))
    assert obs[9] == pytest.approx(d_target, abs=1e-6)
    assert info["d_target"] == pytest.approx(d_target, abs=1e-9)


def _independent_min(p, body: int, other: int, links: range) -> float:
    """Per-link closest-point queries (linkIndexA), the base's fixed links left out."""
    best = MAX_DISTANCE
    for link in links:
        for pt in p.getClosestPoints(body, other, MAX_DISTANCE, linkIndexA=link):
            best = min(best, pt[8])
    return max(best, 0.0)


def test_obstacle_distances_agree_with_closest_point_queries(env: UR5DynamicObstacleEnv) -> None:
    obs, _ = env.reset(seed=2)
    p, body, scene = env.sim.p, env.robot.body, env.scene
    # moving links: shoulder (1) .. wrist_3 (6) and ee_link (7); 0 (base_link) is fixed
    assert env.robot.moving_links == frozenset(range(1, 8))
    rng = np.random.default_rng(0)
    for t in range(60):
        if t % 6 == 0:
            d1 = _independent_min(p, body, scene.obstacle, range(1, 8))
            d2 = min(
                _independent_min(p, body, scene.ground, range(1, 8)),
                _independent_min(p, body, scene.platform, range(1, 8)),
            )
            assert obs[10] == pytest.approx(d1, abs=1e-6)
            assert obs[11] == pytest.approx(d2, abs=1e-6)
        obs, *_ = env.step(rng.uniform(-1, 1, 6))


def test_obstacle_in_the_env_moves_at_its_speed_inside_its_region(
    env: UR5DynamicObstacleEnv,
) -> None:
    env.reset(seed=3)
    p, ob = env.sim.p, env.scene.obstacle
    pos = [p.getBasePositionAndOrientation(ob)[0]]
    for _ in range(300):
        env.step(np.zeros(6))
        pos.append(p.getBasePositionAndOrientation(ob)[0])
    pos = np.array(pos)
    eps = 1e-9
    assert np.all(pos >= np.array(OBSTACLE_LOW) - eps) and np.all(
        pos <= np.array(OBSTACLE_HIGH) + eps
    )
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / env.dt
    # reflection steps are shorter; the median step is a free one
    assert np.median(speed) == pytest.approx(0.35, abs=0.01)
    assert np.percentile(speed, 95) < 0.35 + 5 * 0.02 * np.sqrt(3)


def test_obstacle_crosses_the_arms_path(env: UR5DynamicObstacleEnv) -> None:
    """Following the guide, the arm meets the obstacle in some of a few episodes."""
    hits = 0
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        for _ in range(120):
            obs, _, term, trunc, info = env.step(info["guide"])
        hits += info["collided"] == 1.0
    assert hits >= 1


# ------------------------------------------------------------------ guide, cap, truncation
def test_following_the_guide_reaches_the_target(free_env: UR5DynamicObstacleEnv) -> None:
    obs, info = free_env.reset(seed=0)
    assert obs[10] == pytest.approx(MAX_DISTANCE)  # no obstacle: d_obstacle1 at the horizon
    steps = 0
    while info["d_target"] >= free_env.target_radius and steps < 40:
        obs, _, _, _, info = free_env.step(info["guide"])
        steps += 1
    assert info["reached"] == 1.0, f"not reached after {steps} steps: d={info['d_target']:.3f} m"
    assert steps <= 30
    assert info["collided"] == 0.0


def test_guide_is_dls_on_the_current_jacobian(free_env: UR5DynamicObstacleEnv) -> None:
    _, info = free_env.reset(seed=0)
    q, ee = free_env.robot.read()
    jac = np.array(free_env.robot.jacobian(q))
    err = np.subtract(free_env.scene.target_position, ee)
    lam = free_env.guide_damping
    dq = jac.T @ np.linalg.solve(jac @ jac.T + lam**2 * np.eye(3), err)
    a = free_env.guide_gain * dq / (free_env.dt * free_env.robot.velocity_limits)
    a = a / max(1.0, np.max(np.abs(a)))
    np.testing.assert_allclose(info["guide"], a, rtol=1e-5, atol=1e-6)


def test_return_cap_ends_the_episode_at_exactly_200() -> None:
    """Guide to the target and stay: R ≈ 1 per step there, so the 200 cap is hit."""
    e = UR5DynamicObstacleEnv(obstacle_enabled=False)
    try:
        _, info = e.reset(seed=0)
        total, steps = 0.0, 0
        while True:
            _, r, term, trunc, info = e.step(info["guide"])
            total, steps = total + r, steps + 1
            if term or trunc:
                break
        assert term and not trunc and steps < 300
        assert info["episode_return"] == 200.0
        assert total == pytest.approx(200.0, abs=1e-9)
        assert info["success"] == 1.0 and info["reached"] == 1.0
        with pytest.raises(RuntimeError, match="reset"):
            e.step(np.zeros(6))
    finally:
        e.close()


def test_small_max_return_caps_early() -> None:
    e = UR5DynamicObstacleEnv(
        obstacle_enabled=False, max_return=5.0, reward_subset="target_obstacle"
    )
    try:
        _, info = e.reset(seed=0)
        for _ in range(100):
            _, r, term, trunc, info = e.step(info["guide"])
            if term:
                break
        assert term and info["episode_return"] == 5.0
    finally:
        e.close()


def test_max_steps_truncates() -> None:
    e = gym.make(ENV_ID, max_steps=7)
    try:
        e.reset(seed=0)
        flags = [e.step(np.zeros(6, np.float32))[2:4] for _ in range(7)]
        assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    finally:
        e.close()


@pytest.mark.parametrize("subset", ["all", "target_obstacle", "energy_time"])
def test_reward_is_the_sum_of_the_subsets_terms(subset: str) -> None:
    terms = {"all": ("r_target", "r_obstacle", "r_energy", "r_time"),
             "target_obstacle": ("r_target", "r_obstacle"),
             "energy_time": ("r_energy", "r_time")}[subset]  # fmt: skip
    e = UR5DynamicObstacleEnv(reward_subset=subset, max_steps=25)
    try:
        _, rew, infos = _rollout(e, 25, seed=4)
        for r, info in zip(rew, infos[1:], strict=True):
            assert r == pytest.approx(sum(info[k] for k in terms), rel=1e-12)
            assert all(info[k] != 0.0 for k in ("r_obstacle", "r_energy", "r_time"))
        assert infos[-1]["episode_return"] == pytest.approx(rew.sum())
        assert infos[-1]["success"] == float(rew.sum() > 0)
    finally:
        e.close()


def test_collision_is_flagged_and_the_obstacle_does_not_push_the_arm() -> None:
    # a region shrunk to one point inside the forearm at the start pose
    inside = ((0.25, 0.02, 0.91), (0.25, 0.02, 0.91))
    e = UR5DynamicObstacleEnv(obstacle_region=inside)
    try:
        obs, info = e.reset(seed=0)
        assert obs[10] == 0.0 and info["collided"] == 1.0
        for _ in range(10):
            obs, *_, info = e.step(np.zeros(6))
        assert info["collided"] == 1.0
        np.testing.assert_allclose(obs[:6], START_POSE, atol=2e-3)  # still holding its pose
    finally:
        e.close()


# ------------------------------------------------------------------ seeding
def test_same_seed_same_episode_different_seed_differs(env: UR5DynamicObstacleEnv) -> None:
    obs_a, rew_a, _ = _rollout(env, 80, seed=11)
    obs_b, rew_b, _ = _rollout(env, 80, seed=12)
    obs_c, rew_c, _ = _rollout(env, 80, seed=11)
    np.testing.assert_array_equal(obs_a, obs_c)
    np.testing.assert_array_equal(rew_a, rew_c)
    assert not np.array_equal(obs_a[:, 10], obs_b[:, 10])  # another obstacle path


def test_episode_option_replays_the_kth_episode_of_a_sequence(env: UR5DynamicObstacleEnv) -> None:
    # a seeded sequence: reset(seed=21) is episode 0, each plain reset() the next one
    sequence = [_rollout(env, 10, seed=21)[0]]
    sequence += [_rollout(env, 10, seed=None)[0] for _ in range(3)]
    assert not np.array_equal(sequence[1][0], sequence[2][0])
    other = UR5DynamicObstacleEnv()  # a fresh instance, as a resumed run would have
    try:
        replay = _rollout(other, 10, seed=21, options={"episode": 2})[0]
        np.testing.assert_array_equal(replay, sequence[2])
        assert other.episode_index == 2
        # and the sequence goes on from there: the next plain reset is episode 3
        np.testing.assert_array_equal(_rollout(other, 10, seed=None)[0], sequence[3])
    finally:
        other.close()


# ------------------------------------------------------------------ bad input, render
@pytest.mark.parametrize(
    "action",
    [np.zeros(5), np.zeros((6, 1)), np.zeros(7), [0.0] * 5, np.array([0, 0, np.nan, 0, 0, 0])],
)
def test_bad_actions_raise(env: UR5DynamicObstacleEnv, action) -> None:
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_infinite_action_raises(env: UR5DynamicObstacleEnv) -> None:
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step([0, 0, 0, np.inf, 0, 0])


def test_out_of_range_actions_saturate(env: UR5DynamicObstacleEnv) -> None:
    env.reset(seed=5)
    *_, info = env.step(np.full(6, 3.0))
    assert info["r_energy"] == pytest.approx(-np.tanh(np.sqrt(6)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"reward_subset": "target_only"}, "'target_only'"),
        ({"render_mode": "human"}, "render_mode"),
        ({"physics_hz": 250}, "sub-steps"),
        ({"max_steps": 0}, "max_steps"),
        ({"d_target_floor": 9.0}, "d_target_floor"),
        ({"obstacle_speed": -1.0}, "obstacle_speed"),
        ({"obstacle_region": ((1, 1, 1), (0, 0, 0))}, "below"),
    ],
)
def test_bad_kwargs_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        UR5DynamicObstacleEnv(**kwargs)


def test_render_returns_an_rgb_image() -> None:
    e = UR5DynamicObstacleEnv(render_mode="rgb_array")
    try:
        e.reset(seed=0)
        img = e.render()
        assert img.shape == (240, 320, 3) and img.dtype == np.uint8
        assert img.std() > 10  # a scene, not a blank frame
    finally:
        e.close()


def test_randomized_target_rests_on_the_platform_and_is_reachable() -> None:
    e = UR5DynamicObstacleEnv(randomize_target=True, obstacle_enabled=False)
    try:
        places = []
        for seed in range(3):
            _, info = e.reset(seed=seed)
            x, y, z = e.scene.target_position
            assert 0.50 <= x <= 0.75 and -0.20 <= y <= 0.30 and z == pytest.approx(0.34)
            body_pos = pb.getBasePositionAndOrientation(
                e.scene.target, physicsClientId=e.sim.client_id
            )[0]
            assert body_pos == pytest.approx(e.scene.target_position)
            places.append((x, y))
            for _ in range(30):
                _, _, _, _, info = e.step(info["guide"])
            assert info["reached"] == 1.0 and info["collided"] == 0.0
        assert len(set(places)) == 3
    finally:
        e.close()


def test_render_is_none_without_render_mode(env: UR5DynamicObstacleEnv) -> None:
    assert env.render() is None
