"""The paper's ambiguous readings as options (docs/readings.md): what each one changes,
its validation, and that adding them left the hashes of recorded runs as they were."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from envs import rewards
from envs.env import TABLE1_VELOCITY, UR5DynamicObstacleEnv, check_options
from envs.guide import dls_step
from envs.rewards import RewardParams, r_time
from harness.config import READINGS, RunConfig, make_config
from harness.training.env_adapter import make_gym_env

FAR, NEAR = 40.0, 3.0  # cm: either side of d_ref2 = 5


# ------------------------------------------------------------------ r_time_far
@pytest.mark.parametrize("a", [0.0, 0.3, 1.0, math.sqrt(6)])
def test_r_time_far_branches_from_first_principles(a: float) -> None:
    equation = 1.0 / (1.0 + math.exp(a))  # Eq. 11 as printed
    prose = 1.0 / (1.0 + math.exp(-a))  # §4.4: positively correlated with the amplitude
    assert r_time(a, FAR) == pytest.approx(equation, rel=1e-12)  # the default is Eq. 11
    assert r_time(a, FAR, far="equation") == pytest.approx(equation, rel=1e-12)
    assert r_time(a, FAR, far="prose") == pytest.approx(prose, rel=1e-12)
    assert r_time(a, FAR, far="equation") + r_time(a, FAR, far="prose") == pytest.approx(1.0)
    # Near the target both readings are Eq. 11's first branch.
    for far in rewards.R_TIME_FAR:
        assert r_time(a, NEAR, far=far) == pytest.approx(math.exp(-a) - 1.0, rel=1e-12)


def test_r_time_far_numbers_and_monotonicity() -> None:
    assert r_time(1.0, FAR, far="equation") == pytest.approx(0.2689414213699951)
    assert r_time(1.0, FAR, far="prose") == pytest.approx(0.7310585786300049)
    assert r_time(0.0, FAR, far="prose") == r_time(0.0, FAR, far="equation") == 0.5
    grid = [0.0, 0.5, 1.0, 2.0]
    eq = [r_time(a, FAR, far="equation") for a in grid]
    pr = [r_time(a, FAR, far="prose") for a in grid]
    assert eq == sorted(eq, reverse=True) and pr == sorted(pr)  # falls vs rises with ‖A‖


def test_r_time_far_is_validated() -> None:
    with pytest.raises(ValueError, match=r"r_time_far must be one of equation, prose, got 'both'"):
        r_time(1.0, FAR, far="both")
    with pytest.raises(ValueError, match=r"r_time_far must be one of"):
        RewardParams(r_time_far="text")
    terms = rewards.compute_terms(FAR, 50.0, 50.0, 1.0, RewardParams(r_time_far="prose"))
    assert terms["time"] == pytest.approx(1.0 / (1.0 + math.exp(-1.0)))


def _env(**kwargs: object) -> UR5DynamicObstacleEnv:
    return UR5DynamicObstacleEnv(obstacle_enabled=False, **kwargs)


@pytest.mark.parametrize("far", ["equation", "prose"])
def test_env_pays_the_chosen_far_branch(far: str) -> None:
    env = _env(r_time_far=far)
    try:
        env.reset(seed=0)
        action = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.6])  # wrist_3 only: the EE stays far
        _, reward, *_, info = env.step(action)
        assert info["d_target"] * 100 > env.reward_params.d_ref2
        sign = 1.0 if far == "equation" else -1.0
        assert info["r_time"] == pytest.approx(1.0 / (1.0 + math.exp(sign * 0.6)), rel=1e-9)
        parts = ("r_target", "r_obstacle", "r_energy", "r_time")
        assert reward == pytest.approx(sum(info[k] for k in parts), rel=1e-9)
    finally:
        env.close()


# ------------------------------------------------------------------ return_cap
def _run_to_cap(return_cap: str) -> list[tuple[float, bool, bool, float]]:
    """Under energy_time + prose a slow wrist turn earns ≈ 0.425 a step: the cap of 200
    is reached at a step whose reward must be clipped."""
    env = _env(reward_subset="energy_time", r_time_far="prose", max_steps=600,
               return_cap=return_cap)
    action = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.1])
    out = []
    try:
        env.reset(seed=0)
        while True:
            _, reward, terminated, truncated, info = env.step(action)
            out.append((reward, terminated, truncated, info["episode_return"]))
            if terminated or truncated:
                break
        with pytest.raises(RuntimeError, match="finished episode"):
            env.step(action)
    finally:
        env.close()
    return out


def test_return_cap_truncate_ends_truncated_at_exactly_200() -> None:
    term, trunc = _run_to_cap("terminate"), _run_to_cap("truncate")
    per_step = -math.tanh(0.1) + 1.0 / (1.0 + math.exp(-0.1))
    n = math.ceil(200.0 / per_step)
    assert len(term) == len(trunc) == n < 600  # the cap, not max_steps, ended them
    assert [r for r, *_ in term] == [r for r, *_ in trunc]  # same rewards, same clip
    last_reward, terminated, truncated, ret = trunc[-1]
    assert (terminated, truncated, ret) == (False, True, 200.0)
    assert last_reward < per_step - 1e-6  # clipped to land on the cap
    assert term[-1][1:] == (True, False, 200.0)
    assert not any(t or u for _, t, u, _ in trunc[:-1])


# ------------------------------------------------------------------ action_scale
def _joint_velocities(env: UR5DynamicObstacleEnv) -> np.ndarray:
    states = env.sim.p.getJointStates(env.robot.body, env.robot.joint_indices)
    return np.array([s[1] for s in states])


@pytest.mark.parametrize("scale", ["urdf", "table1"])
def test_action_scale_sets_the_commanded_joint_velocity(scale: str) -> None:
    env = _env(action_scale=scale)
    try:
        env.reset(seed=0)
        urdf = env.robot.velocity_limits
        expected = urdf if scale == "urdf" else np.full(6, TABLE1_VELOCITY)
        np.testing.assert_allclose(env.robot.velocity_scale, expected)
        # Shoulder pan (vertical axis) and wrist_3 carry no gravity load: they reach the
        # commanded speed within one 0.05 s step.
        env.step(np.array([1.0, 0.0, 0.0, 0.0, 0.0, -1.0]))
        vel = _joint_velocities(env)
        assert vel[0] == pytest.approx(expected[0], rel=1e-3)
        assert vel[5] == pytest.approx(-expected[5], rel=1e-3)
        if scale == "table1":
            assert vel[0] > 1.9 * urdf[0]  # 2π rad/s, not the URDF's 3.15
    finally:
        env.close()


def test_table1_guide_is_normalised_by_the_same_scale() -> None:
    """The guide's action, executed, turns the joints at gain · Δq / dt whatever the scale
    (unsaturated at the start pose under table1), so its meaning does not change."""
    env = _env(action_scale="table1")
    try:
        _, info = env.reset(seed=0)
        q, ee = env.robot.read()
        target = env.scene.target_position
        err = [t - e for t, e in zip(target, ee, strict=True)]
        dq = np.array(dls_step(env.robot.jacobian(q), err, env.guide_damping))
        wanted = env.guide_gain * dq / env.dt  # rad/s
        assert np.abs(wanted).max() < TABLE1_VELOCITY  # no saturation here
        np.testing.assert_allclose(info["guide"] * TABLE1_VELOCITY, wanted, rtol=1e-5, atol=1e-6)
        env.step(info["guide"])
        vel = _joint_velocities(env)
        assert vel[0] == pytest.approx(wanted[0], rel=1e-3)  # the unloaded pan joint
    finally:
        env.close()


# ------------------------------------------------------------------ env validation
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"r_time_far": "sometimes"}, r"r_time_far must be one of equation, prose, got 'sometimes'"),
    ({"return_cap": "clip"}, r"return_cap must be one of terminate, truncate, got 'clip'"),
    ({"action_scale": "2pi"}, r"action_scale must be one of urdf, table1, got '2pi'"),
    ({"guide_gain": "0.3"}, r"guide_gain must be a number, got '0.3'"),
    ({"randomize_target": 1}, r"randomize_target must be a bool, got 1"),
    ({"guide_gain": -1.0}, r"guide_gain must be a finite number > 0, got -1.0"),
    ({"colour": "red"}, r"unknown env option 'colour'; the env takes reward_subset, "),
])
def test_env_options_are_checked_without_a_world(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_options(**kwargs)
    if "colour" not in kwargs:  # the constructor says the same
        with pytest.raises(ValueError, match=match):
            UR5DynamicObstacleEnv(**kwargs)


# ------------------------------------------------------------------ RunConfig fields
def test_readings_are_fields_with_these_defaults() -> None:
    config = make_config("sac", "smoke")
    assert {r: getattr(config, r) for r in READINGS} == {
        "r_time_far": "equation", "return_cap": "terminate", "action_scale": "urdf",
        "sac_alpha": "fixed", "update_order": "simultaneous",
    }
    for name in READINGS:
        assert RunConfig.model_fields[name].description


@pytest.mark.parametrize(("field", "value"), [
    ("r_time_far", "prosaic"), ("return_cap", "stop"), ("action_scale", "radians"),
    ("sac_alpha", "auto"), ("update_order", "actor_first"),
])
def test_readings_refuse_unknown_values(field: str, value: str) -> None:
    with pytest.raises(ValidationError, match=rf"{field}\n  Input should be "):
        make_config("td3", "smoke", **{field: value})


@pytest.mark.parametrize(("options", "match"), [
    ({"r_time_far": "prose"}, r"r_time_far: set by the RunConfig field 'r_time_far'"),
    ({"reward_subset": "all"}, r"reward_subset: set by the RunConfig field 'reward'"),
    ({"render_mode": "rgb_array"}, r"render_mode: set by the harness"),
    ({"guide_gian": 0.3}, r"unknown env option 'guide_gian'"),
    ({"guide_gain": 0.0}, r"guide_gain must be a finite number > 0, got 0.0"),
])
def test_env_options_are_validated_by_runconfig(options: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        make_config("ddpg", "smoke", env_options=options)


def test_make_gym_env_passes_the_env_readings() -> None:
    config = make_config("td3", "smoke", r_time_far="prose", return_cap="truncate",
                         action_scale="table1", env_options={"guide_gain": 0.3})
    env = make_gym_env(config)
    try:
        inner = env.unwrapped
        assert inner.reward_params.r_time_far == "prose"
        assert (inner.return_cap, inner.action_scale) == ("truncate", "table1")
        assert inner.guide_gain == 0.3 and inner.max_steps == config.max_steps
        np.testing.assert_allclose(inner.robot.velocity_scale, TABLE1_VELOCITY)
    finally:
        env.close()


# ------------------------------------------------------------------ hash stability
# Computed on the code before the readings existed (commit 95098ec): runs recorded then
# must keep their identity. The SAC runs of that code tuned α.
PINNED = {
    ("ddpg", "quick"): "e54d7e61a52b", ("td3", "quick"): "cc47a8189140",
    ("ddpg", "paper"): "d3d5c1effd5a", ("td3", "smoke"): "34d01536bd97",
}
PINNED_SAC_TUNED = {"quick": "3fe3dce317c1", "paper": "cf5b23da4da7", "smoke": "edca07c5a602"}


@pytest.mark.parametrize(("algo", "profile"), list(PINNED))
def test_hash_of_recorded_configs_is_unchanged(algo: str, profile: str) -> None:
    config = make_config(algo, profile, seed=0)
    assert config.config_hash() == PINNED[algo, profile]
    legacy = {"r_time_far": "equation", "return_cap": "terminate", "action_scale": "urdf",
              "sac_alpha": "tuned", "update_order": "simultaneous"}
    assert make_config(algo, profile, seed=0, **legacy).config_hash() == PINNED[algo, profile]
    assert config.run_name == f"{algo}-dynamic-all-s0"


@pytest.mark.parametrize("profile", list(PINNED_SAC_TUNED))
def test_sac_tuned_keeps_its_recorded_hash_and_fixed_is_new(profile: str) -> None:
    tuned = make_config("sac", profile, seed=0, sac_alpha="tuned")
    fixed = make_config("sac", profile, seed=0)  # the default now
    assert tuned.config_hash() == PINNED_SAC_TUNED[profile]
    assert fixed.config_hash() != tuned.config_hash()
    assert make_config("sac", "quick", seed=0).config_hash() == "c6d97ea2a8cf"
    assert fixed.run_name == "sac-dynamic-all-s0"
    assert tuned.run_name == "sac-dynamic-all-s0-sac_alpha=tuned"


@pytest.mark.parametrize(("field", "value"), [
    ("r_time_far", "prose"), ("return_cap", "truncate"), ("action_scale", "table1"),
    ("update_order", "critic_first"),
])
def test_a_reading_off_its_default_is_a_new_run(field: str, value: str) -> None:
    for algo in ("ddpg", "td3", "sac"):
        base = make_config(algo, "quick", seed=0)
        other = make_config(algo, "quick", seed=0, **{field: value})
        assert other.config_hash() != base.config_hash()
        assert other.run_name == f"{base.run_name}-{field}={value}"


def test_sac_alpha_is_hashed_and_named_only_for_sac() -> None:
    for algo in ("ddpg", "td3"):
        tuned = make_config(algo, "quick", seed=0, sac_alpha="tuned")
        assert tuned.config_hash() == PINNED.get((algo, "quick"))
        assert tuned.run_name == f"{algo}-dynamic-all-s0"
