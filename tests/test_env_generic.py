"""Any gymnasium env: the UR5 identity kept, the adaptations, the refusals (real store)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from gymnasium import spaces
from mlflow.tracking import MlflowClient
from pydantic import ValidationError

from harness.config import DEFAULT_ENV, make_config
from harness.grids.grid import GridError, parse_grid
from harness.store.tracking import read_artifact_text
from harness.training.env_adapter import make_gym_env, reset_episode
from harness.training.population_env import STATS, MemberEnvs
from harness.training.runner import train

REPO = Path(__file__).resolve().parent.parent
GOAL_ENV = "TinyGoal-v0"


class TinyGoal(gym.Env):
    """A goal-conditioned toy: Dict observations, a Box(-2, 2) action, ``is_success``."""

    def __init__(self) -> None:
        box = spaces.Box(-5.0, 5.0, (2,), np.float32)
        self.observation_space = spaces.Dict(
            {"achieved_goal": box, "desired_goal": box, "observation": box})
        self.action_space = spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.last_action = np.zeros(2)

    def _obs(self) -> dict[str, np.ndarray]:
        return {"achieved_goal": self.pos, "desired_goal": self.goal, "observation": self.pos}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = np.zeros(2, np.float32)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self.last_action = np.asarray(action, dtype=np.float64)
        self.pos = np.clip(self.pos + 0.1 * self.last_action, -5, 5).astype(np.float32)
        dist = float(np.linalg.norm(self.pos - self.goal))
        return self._obs(), -dist, False, False, {"is_success": float(dist < 0.2)}


if GOAL_ENV not in gym.registry:
    gym.register(GOAL_ENV, entry_point=TinyGoal)


def test_ur5_hash_and_params_keep_their_identity() -> None:
    ur5 = make_config("td3", "quick", strategy="random", seed=1)
    assert make_config("td3", "quick", strategy="random", seed=1, env=DEFAULT_ENV
                       ).config_hash() == ur5.config_hash()
    assert ur5.run_name == "td3-random-all-s1"
    other = make_config("td3", "quick", strategy="random", seed=1, env="Pendulum-v1")
    assert other.config_hash() != ur5.config_hash()
    assert other.run_name == "td3-random-all-s1-env=Pendulum-v1"


@pytest.mark.slow
def test_pendulum_run_records_what_the_env_gives(store: str) -> None:
    config = make_config("td3", "smoke", env="Pendulum-v1", strategy="random", max_steps=15)
    result = train(config, experiment="pend")
    assert result.status == "FINISHED", result.reason
    client = MlflowClient(store)
    run = client.get_run(result.run_id)
    assert run.data.params["env"] == "Pendulum-v1"
    assert [m.step for m in client.get_metric_history(result.run_id, "episode/return")] == [1, 2, 3]
    # Pendulum has no success flag, no reward terms: absent, not zero.
    assert not client.get_metric_history(result.run_id, "episode/reached")
    assert "summary/reached_rate" not in run.data.metrics
    assert "env: Pendulum-v1" in read_artifact_text(client, result.run_id, "config.yaml")
    tmp = str(Path(store[10:]).parent)
    rows = pd.read_parquet(client.download_artifacts(result.run_id, "episodes.parquet", tmp))
    assert rows["length"].tolist() == [15.0] * 3
    assert rows[["reached", "r_target", "collided"]].isna().all().all()
    assert (rows["return"] < 0).all()


def test_dict_observations_are_flattened_actions_rescaled_success_read() -> None:
    config = make_config("sac", "smoke", env=GOAL_ENV, strategy="random")
    env = make_gym_env(config)
    try:
        assert env.observation_space.shape == (6,)
        assert env.action_space.low.tolist() == [-1.0, -1.0]
        obs, _ = reset_episode(env, config, 3, 0, first=True)
        assert obs.shape == (6,)
        env.step(np.array([1.0, -0.5], np.float32))
        assert env.unwrapped.last_action.tolist() == pytest.approx([2.0, -1.0])
    finally:
        env.close()
    members = MemberEnvs([config], [0])
    try:
        out = members.rand_step(members.reset())["next", "stats"][0]
        assert float(out[STATS.index("reached")]) in (0.0, 1.0)
        assert math.isnan(float(out[STATS.index("r_target")]))
    finally:
        members.close()


def test_generic_episode_stream_is_seeded_per_episode() -> None:
    config = make_config("td3", "smoke", env="Pendulum-v1", strategy="random")
    env = make_gym_env(config)
    try:
        first = [reset_episode(env, config, 5, e, first=e == 0)[0] for e in range(3)]
        again = reset_episode(env, config, 5, 2, first=False)[0]  # episode 2 on resume
        other = reset_episode(env, config, 6, 0, first=True)[0]
    finally:
        env.close()
    np.testing.assert_array_equal(first[2], again)
    assert not np.array_equal(first[0], first[1]) and not np.array_equal(first[0], other)


@pytest.mark.parametrize(("overrides", "match"), [
    ({"strategy": "dynamic"}, r"strategy: 'dynamic' blends in the env's guide"),
    ({"reward": "energy_time"}, r"reward: 'energy_time' is a setting of the UR5 env"),
    ({"return_cap": "truncate"}, r"return_cap: 'truncate' is a setting of the UR5 env"),
    ({"env": "CartPole-v1"}, r"env: CartPole-v1 has a Discrete action space"),
    ({"env": "NoSuchEnv-v0"}, r"env: 'NoSuchEnv-v0' cannot be made"),
    ({"env_options": {"nope": 1}}, r"env_options: Pendulum-v1 refuses them"),
])
def test_refusals_name_the_field(overrides: dict[str, Any], match: str) -> None:
    fields = {"env": "Pendulum-v1", "strategy": "random", **overrides}
    with pytest.raises(ValidationError, match=match):
        make_config("td3", "smoke", **fields)


def test_grid_env_axis_and_its_refusal() -> None:
    base = {"name": "g", "profile": "smoke", "overrides": {"env": "Pendulum-v1"},
            "axes": {"algo": ["td3"], "strategy": ["random"], "reward": ["all"], "seed": [0]}}
    parse_grid(base)
    axis = {**base, "overrides": {}, "axes": {**base["axes"],
                                              "env": ["Pendulum-v1", "MountainCarContinuous-v0"]}}
    assert len(parse_grid(axis).axes.values_of("env")) == 2
    dynamic = {**base, "axes": {**base["axes"], "strategy": ["dynamic"]}}
    with pytest.raises(GridError, match=r"strategy: 'dynamic' blends in the env's guide"):
        parse_grid(dynamic)


@pytest.mark.slow
def test_cli_refuses_dynamic_on_a_guideless_env_and_records_nothing(tmp_path: Path) -> None:
    env = {"HARNESS_HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-m", "harness_cli", "run", "--algo", "td3", "--profile", "smoke",
         "--set", "env=Pendulum-v1"], cwd=REPO, env=env, capture_output=True, text=True,
        timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "'dynamic' blends in the env's guide" in lines[0], proc.stderr
    assert not (tmp_path / "home").exists()


@pytest.mark.slow
def test_cli_trains_on_another_env(tmp_path: Path) -> None:
    env = {"HARNESS_HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-m", "harness_cli", "run", "--algo", "sac", "--strategy", "random",
         "--profile", "smoke", "--set", "env=Pendulum-v1"], cwd=REPO, env=env,
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "sac-random-all-s0-env=Pendulum-v1: FINISHED" in proc.stdout
