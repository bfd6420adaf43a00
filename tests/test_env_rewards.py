"""Reward terms (Eq. 7-11), subsets, the cap, the guide's algebra and the obstacle's motion.

Pure functions: no PyBullet here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import rewards
from envs.guide import dls_step, guide_action
from envs.rewards import RewardParams, r_energy, r_obstacle, r_target, r_time
from envs.scene import MovingObstacle


# ------------------------------------------------------------------ Eq. 7: R_target
@pytest.mark.parametrize(
    ("d", "expected"),
    [
        (4.0, 2.0 / 16.0),  # inside δ: 2 / d²
        (2.0, 0.5),
        (7.9, 2.0 / 7.9**2),
        (8.0, 1.0 / (8.0 * 4.0)),  # at δ: the linear branch
        (10.0, 1.0 / (8.0 * 6.0)),
        (60.0, 1.0 / (8.0 * 56.0)),
    ],
)
def test_r_target_matches_eq7(d: float, expected: float) -> None:
    assert r_target(d, delta=8.0, d_floor=1.0) == pytest.approx(expected, rel=1e-12)


def test_r_target_is_continuous_at_delta() -> None:
    for delta in (8.0, 3.0, 12.5):
        left = r_target(delta * (1 - 1e-9), delta=delta, d_floor=0.5)
        right = r_target(delta, delta=delta, d_floor=0.5)
        assert left == pytest.approx(right, rel=1e-6)
        assert right == pytest.approx(2.0 / delta**2)


def test_r_target_floor_keeps_it_finite() -> None:
    assert r_target(0.0, d_floor=1.0) == 2.0
    assert r_target(0.3, d_floor=1.0) == 2.0
    assert r_target(1e-300, d_floor=0.1) == pytest.approx(200.0)
    assert r_target(1.5, d_floor=1.0) == pytest.approx(2.0 / 2.25)  # floor inactive above it


# ------------------------------------------------------------------ Eq. 8-9: R_obstacle
def test_r_obstacle_matches_eq9_and_takes_the_min() -> None:
    assert r_obstacle(5.0, 30.0) == pytest.approx(-((15.0 / 20.0) ** 0.5))
    assert r_obstacle(30.0, 5.0) == pytest.approx(-((15.0 / 20.0) ** 0.5))
    assert r_obstacle(45.0, 100.0, d_ref1=15.0, p=2.0) == pytest.approx(-((15.0 / 60.0) ** 2))
    assert r_obstacle(0.0, 10.0) == pytest.approx(-1.0)
    assert r_obstacle(-7.0, 10.0) == pytest.approx(-1.0)  # penetration counts as contact
    assert -1.0 < r_obstacle(1e-6, 1e6) < 0.0


# ------------------------------------------------------------------ Eq. 10-11
def test_r_energy_matches_eq10() -> None:
    assert r_energy(0.0) == 0.0
    assert r_energy(1.0) == pytest.approx(-math.tanh(1.0))
    assert r_energy(math.sqrt(6)) == pytest.approx(-math.tanh(math.sqrt(6)))


def test_r_time_matches_eq11_on_both_sides_of_d_ref2() -> None:
    assert r_time(1.0, d_target=3.0) == pytest.approx(math.exp(-1.0) - 1.0)
    assert r_time(0.0, d_target=3.0) == 0.0
    assert r_time(1.0, d_target=5.0) == pytest.approx(1.0 / (1.0 + math.e))  # d ≥ d_ref2
    assert r_time(0.0, d_target=40.0) == pytest.approx(0.5)
    assert r_time(2.0, d_target=4.0, d_ref2=3.0) == pytest.approx(1.0 / (1.0 + math.exp(2.0)))


# ------------------------------------------------------------------ subsets and cap
def test_subsets_are_the_papers_table5() -> None:
    assert rewards.SUBSETS == {
        "all": ("target", "obstacle", "energy", "time"),
        "target_obstacle": ("target", "obstacle"),
        "energy_time": ("energy", "time"),
    }


def test_compute_terms_and_combine() -> None:
    params = RewardParams()
    terms = rewards.compute_terms(3.0, 20.0, 12.0, 0.7, params)
    assert terms == {
        "target": r_target(3.0),
        "obstacle": r_obstacle(20.0, 12.0),
        "energy": r_energy(0.7),
        "time": r_time(0.7, 3.0),
    }
    assert rewards.combine(terms, "all") == pytest.approx(sum(terms.values()))
    assert rewards.combine(terms, "target_obstacle") == pytest.approx(
        terms["target"] + terms["obstacle"]
    )
    assert rewards.combine(terms, "energy_time") == pytest.approx(terms["energy"] + terms["time"])
    with pytest.raises(ValueError, match="'bogus'"):
        rewards.combine(terms, "bogus")


def test_cap_reward_lands_exactly_on_the_cap() -> None:
    assert rewards.cap_reward(3.0, 150.0, 200.0) == (3.0, False)
    assert rewards.cap_reward(7.5, 195.0, 200.0) == (5.0, True)
    assert rewards.cap_reward(5.0, 195.0, 200.0) == (5.0, True)  # ≥ cap ends it


@pytest.mark.parametrize(
    "kwargs",
    [{"d_target_floor": 0.0}, {"d_target_floor": 8.0}, {"delta": 0.0}, {"p": -1.0}],
)
def test_reward_params_are_validated(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        RewardParams(**kwargs)


# ------------------------------------------------------------------ guide algebra
def test_dls_step_matches_the_formula() -> None:
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(3, 6))
    err = rng.normal(size=3)
    lam = 0.05
    expected = jac.T @ np.linalg.solve(jac @ jac.T + lam**2 * np.eye(3), err)
    got = dls_step(jac.tolist(), err.tolist(), lam)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)


def test_guide_action_scales_as_a_whole_into_the_box() -> None:
    rng = np.random.default_rng(1)
    jac = rng.normal(size=(3, 6))
    vmax = [3.15, 3.15, 3.15, 3.2, 3.2, 3.2]
    small = guide_action(jac.tolist(), [0, 0, 0], [1e-3, 0, 0], 0.05, vmax, 0.5, 0.05)
    dq = np.array(dls_step(jac.tolist(), [1e-3, 0, 0], 0.05))
    np.testing.assert_allclose(small, 0.5 * dq / (0.05 * np.array(vmax)), rtol=1e-5)
    big = guide_action(jac.tolist(), [0, 0, 0], [5.0, 0, 0], 0.05, vmax, 0.5, 0.05)
    assert big.dtype == np.float32 and big.shape == (6,)
    assert np.max(np.abs(big)) == pytest.approx(1.0)
    raw = np.array(dls_step(jac.tolist(), [5.0, 0, 0], 0.05)) / np.array(vmax)
    np.testing.assert_allclose(big, raw / np.max(np.abs(raw)), rtol=1e-5)  # same direction


# ------------------------------------------------------------------ obstacle motion
LOW, HIGH = (0.40, -0.70, 0.65), (0.85, 0.70, 1.05)


def _walk(noise: float, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, nominal velocities before each step, and reflection flags."""
    ob = MovingObstacle(LOW, HIGH, speed=0.35, noise=noise)
    ob.reset(np.random.default_rng(seed))
    pos, vel, flipped = [list(ob.position)], [], []
    for _ in range(n):
        before = list(ob.velocity)
        ob.step(0.05)
        vel.append(before)
        flipped.append(before != ob.velocity)
        pos.append(list(ob.position))
    return np.array(pos), np.array(vel), np.array(flipped)


def test_obstacle_speed_is_35_cm_s_with_2_cm_s_noise_and_stays_inside() -> None:
    pos, vel, flipped = _walk(noise=0.02, n=20000)
    assert np.all(pos >= np.array(LOW)) and np.all(pos <= np.array(HIGH))
    assert np.linalg.norm(vel, axis=1) == pytest.approx(0.35)  # nominal speed never drifts
    step_v = np.diff(pos, axis=0)[~flipped] / 0.05
    speed = np.linalg.norm(step_v, axis=1)
    assert speed.mean() == pytest.approx(0.35, abs=0.003)
    residual = step_v - vel[~flipped]  # the per-axis noise, in m/s
    assert residual.mean(axis=0) == pytest.approx([0, 0, 0], abs=0.001)
    assert residual.std(axis=0) == pytest.approx([0.02, 0.02, 0.02], rel=0.05)
    assert flipped.sum() > 20  # it really bounces around the box


def test_obstacle_without_noise_moves_at_exactly_the_speed() -> None:
    pos, _, flipped = _walk(noise=0.0, n=2000, seed=3)
    speed = np.linalg.norm(np.diff(pos, axis=0)[~flipped], axis=1) / 0.05
    np.testing.assert_allclose(speed, 0.35, rtol=1e-9)


def test_obstacle_region_is_validated() -> None:
    with pytest.raises(ValueError, match="below"):
        MovingObstacle((0, 0, 1), (1, 1, 0), 0.35, 0.02)
