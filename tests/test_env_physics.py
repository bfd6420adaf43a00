"""The arm physics option (``arm``: dynamic | kinematic) and the sub-step count.

Real PyBullet throughout. The pinned numbers were computed on the code before the option
existed (commit 4f0ada3): the default env must keep giving them bit for bit.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from pydantic import ValidationError

from envs.env import UR5DynamicObstacleEnv, check_options
from envs.ur5 import JOINT_NAMES, START_POSE, ur5_urdf_path
from harness.config import make_config
from harness_cli.main import main as cli_main

# obs at steps 0, 9, 19 and the rewards, of seed 7 under the guide (even steps) and
# default_rng(3) uniform actions (odd steps).
PINNED_OBS = {
    0: [-0.005346194840967655, -1.5158344507217407, 1.6769317388534546, -1.5833392143249512,
        -1.5697580575942993, -4.826373469768441e-07, 0.4925215244293213, 0.10660387575626373,
        0.755197286605835, 0.44410794973373413, 0.18982385098934174, 0.31690528988838196],
    9: [0.0865582600235939, -0.712916374206543, 1.4941205978393555, -1.4815815687179565,
        -1.9181214570999146, 0.03819804638624191, 0.5925840139389038, 0.13286283612251282,
        0.36868536472320557, 0.07210694253444672, 0.10154585540294647, 0.042400021106004715],
    19: [0.19610589742660522, -0.6569294333457947, 1.3734769821166992, -1.625927209854126,
         -1.7568761110305786, -0.16446717083454132, 0.6264431476593018, 0.22020792961120605,
         0.3691164553165436, 0.1259072721004486, 0.0, 0.048697397112846375],
}
PINNED_REWARDS = {0: -1.2795011455284173, 9: -1.5371068202495055, 19: -1.540511466895289}
PINNED_SUM = -28.333203650853967
PINNED_DDPG_QUICK = "e54d7e61a52b"  # tests/test_readings.py PINNED, the same config


def urdf_limits() -> dict[str, tuple[float, float, float]]:
    """(lower, upper, velocity) of each arm joint, read from the URDF file itself."""
    root = ET.parse(ur5_urdf_path(visual=False)).getroot()
    out = {}
    for joint in root.iter("joint"):
        limit = joint.find("limit")
        if joint.get("name") in JOINT_NAMES and limit is not None:
            out[joint.get("name")] = (float(limit.get("lower")), float(limit.get("upper")),
                                      float(limit.get("velocity")))
    return out


def joint_state(env: UR5DynamicObstacleEnv) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and velocities as PyBullet holds them."""
    states = env.sim.p.getJointStates(env.robot.body, env.robot.joint_indices)
    return np.array([s[0] for s in states]), np.array([s[1] for s in states])


@pytest.fixture
def kinematic():
    env = UR5DynamicObstacleEnv(arm="kinematic")
    yield env
    env.close()


def test_default_env_gives_the_pinned_steps_of_the_code_before_the_option() -> None:
    for options in ({}, {"arm": "dynamic", "physics_hz": 240}):
        env = UR5DynamicObstacleEnv(**options)
        try:
            _, info = env.reset(seed=7)
            rng = np.random.default_rng(3)
            rewards = []
            for t in range(20):
                a = info["guide"] if t % 2 == 0 else rng.uniform(-1, 1, 6)
                obs, reward, _, _, info = env.step(a)
                rewards.append(reward)
                if t in PINNED_OBS:
                    assert [float(x) for x in obs] == PINNED_OBS[t], (options, t)
                    assert reward == PINNED_REWARDS[t], (options, t)
            assert sum(rewards) == PINNED_SUM
        finally:
            env.close()


def test_default_hash_is_pinned_and_the_kinematic_arm_is_a_new_config() -> None:
    default = make_config("ddpg", "quick", seed=0)
    assert default.config_hash() == PINNED_DDPG_QUICK
    kin = make_config("ddpg", "quick", seed=0, env_options={"arm": "kinematic"})
    assert kin.config_hash() != PINNED_DDPG_QUICK
    assert kin.env_kwargs()["arm"] == "kinematic"


def test_physics_hz_sets_the_sub_step_count() -> None:
    for hz, n in ((240, 12), (80, 4), (20, 1)):
        env = UR5DynamicObstacleEnv(physics_hz=hz)
        assert env.sim.n_substeps == n
        env.close()


def test_kinematic_arm_keeps_the_urdf_joint_and_velocity_limits() -> None:
    limits = urdf_limits()
    lower, upper, vmax = (np.array([limits[n][i] for n in JOINT_NAMES]) for i in range(3))
    # table1 commands 2π rad/s, twice the URDF limit: the limit must hold, not the command.
    env = UR5DynamicObstacleEnv(arm="kinematic", action_scale="table1", max_steps=100)
    try:
        env.reset(seed=0)
        for _ in range(60):  # 60 · 3.15 rad/s · 0.05 s > the longest way to a limit
            q0, _ = joint_state(env)
            env.step(np.ones(6))
            q1, v1 = joint_state(env)
            assert np.all(q1 <= upper) and np.all(q1 >= lower)
            assert np.all(np.abs(q1 - q0) <= vmax * env.dt + 1e-12)
            free = q1 < upper
            np.testing.assert_allclose((q1 - q0)[free], vmax[free] * env.dt, rtol=1e-9)
            assert np.all(v1[~free] == 0.0) and np.all(v1[free] == vmax[free])
        assert np.all(joint_state(env)[0] == upper)  # every joint ran into its limit
    finally:
        env.close()


def test_kinematic_arm_integrates_the_commanded_velocity_exactly(kinematic) -> None:
    r = kinematic.robot
    kinematic.reset(seed=1)
    assert np.all(joint_state(kinematic)[0] == np.array(START_POSE))
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1.3, 1.3, 6)  # out of range saturates, as in dynamic mode
        q0, _ = joint_state(kinematic)
        obs = kinematic.step(a)[0]
        v = np.clip(a, -1.0, 1.0) * r.velocity_scale
        expected = np.clip(q0 + v * kinematic.dt, r.lower, r.upper)
        q1, v1 = joint_state(kinematic)
        assert np.all(q1 == expected)
        assert np.all(v1 == v)
        assert np.all(obs[:6] == q1.astype(np.float32))
        assert list(obs[6:9]) == [np.float32(x) for x in r.read()[1]]


def test_kinematic_arm_driven_into_the_platform_collides() -> None:
    env = UR5DynamicObstacleEnv(arm="kinematic", obstacle_enabled=False)
    try:
        env.reset(seed=0)
        # The shoulder lift turned positive swings the whole arm forward and down.
        a, info, obs = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]), None, None
        for _ in range(30):
            obs, _, _, _, info = env.step(a)
            if info["collided"]:
                break
        assert info["collided"] == 1.0 and obs[11] == 0.0
        s, b, links = env.sim, env.robot.body, env.robot.moving_links
        assert min(s.min_distance(b, links, env.scene.platform),
                   s.min_distance(b, links, env.scene.ground)) <= 0.0
        assert obs[10] == np.float32(5.0)  # no obstacle: d_obstacle1 reads MAX_DISTANCE
    finally:
        env.close()


def test_kinematic_arm_under_the_obstacle_collides(kinematic) -> None:
    _, info = kinematic.reset(seed=0)
    assert info["collided"] == 0.0
    ee = kinematic.robot.read()[1]
    kinematic.scene.obstacle_motion.position = list(ee)  # the sphere's centre on the flange
    obs, _, _, _, info = kinematic.step(np.zeros(6))
    assert obs[10] == 0.0 and info["collided"] == 1.0


def test_the_obstacle_moves_the_same_in_both_modes() -> None:
    paths = {}
    for arm in ("dynamic", "kinematic"):
        env = UR5DynamicObstacleEnv(arm=arm)
        try:
            _, info = env.reset(seed=11)
            path = [tuple(env.scene.obstacle_motion.position)]
            for _ in range(120):  # the guide: each arm goes its own way
                _, _, term, trunc, info = env.step(info["guide"])
                path.append(tuple(env.scene.obstacle_motion.position))
                if term or trunc:
                    break
            env.reset()  # the next episode's spawn too
            path.append(tuple(env.scene.obstacle_motion.position))
            paths[arm] = path
        finally:
            env.close()
    assert paths["dynamic"] == paths["kinematic"]


def test_the_guide_alone_reaches_the_target_with_the_kinematic_arm(kinematic) -> None:
    for k in range(3):
        _, info = kinematic.reset(seed=0, options={"episode": k})
        done, terminated = False, False
        while not done:
            _, _, terminated, truncated, info = kinematic.step(info["guide"])
            done = terminated or truncated
        assert info["reached"] == 1.0 and terminated  # at the return cap
        assert math.isclose(info["episode_return"], 200.0)


@pytest.mark.parametrize(("options", "match"), [
    ({"arm": "floppy"}, r"^arm must be one of dynamic, kinematic, got 'floppy'$"),
    ({"arm": 1}, r"^arm must be a string, got 1$"),
    ({"arm": "Kinematic"}, r"^arm must be one of dynamic, kinematic, got 'Kinematic'$"),
])
def test_a_bad_arm_is_refused_in_one_line(options: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_options(**options)
    with pytest.raises(ValueError, match=match):
        UR5DynamicObstacleEnv(**options)
    with pytest.raises(ValidationError, match=match[1:-1]):
        make_config("ddpg", "smoke", env_options=options)


@pytest.mark.slow
def test_harness_run_trains_with_the_kinematic_arm(store: str,
                                                   capsys: pytest.CaptureFixture) -> None:
    argv = ["run", "--algo", "td3", "--profile", "smoke", "--quiet", "--experiment", "kin"]
    assert cli_main([*argv, "--set", "env_options={arm: kinematic}"]) == 0
    runs = MlflowClient(store).search_runs(
        [MlflowClient(store).get_experiment_by_name("kin").experiment_id])
    assert [(r.info.status, r.data.params["env.arm"]) for r in runs] == [
        ("FINISHED", "kinematic")]
    assert cli_main([*argv, "--set", "env_options={arm: floppy}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: ") and "arm must be one of dynamic, kinematic" in err
