"""The env's shape (issue 39.5): options checked once by a schema, a task object that
holds the reward and the success rule, a short ``step``, no reach into PyBullet's client."""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import numpy as np
import pytest

from envs import rewards
from envs.env import UR5DynamicObstacleEnv, check_options, option_defaults
from envs.options import EnvOptions
from envs.scene import OBSTACLE_HIGH, OBSTACLE_LOW

ENV_PY = Path(__file__).resolve().parent.parent / "envs" / "env.py"


def test_the_options_schema_is_the_constructors_keywords() -> None:
    defaults = option_defaults()
    assert list(defaults)[:3] == ["reward_subset", "max_steps", "max_return"]
    assert list(defaults)[-1] == "arm" and len(defaults) == 24
    built = EnvOptions()
    assert {name: getattr(built, name) for name in defaults} == defaults
    assert (built.n_substeps, built.region) == (12, (OBSTACLE_LOW, OBSTACLE_HIGH))
    assert built.reward_params == rewards.RewardParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.dt = 0.1  # type: ignore[misc]


def test_options_keep_the_values_as_given() -> None:
    options = EnvOptions(delta=6, obstacle_region=((0.4, -0.5, 0.7), (0.8, 0.5, 1.0)))
    assert type(options.delta) is int and options.reward_params.delta == 6
    assert options.region == ((0.4, -0.5, 0.7), (0.8, 0.5, 1.0))


def test_an_unknown_option_is_refused_in_one_line_by_the_constructor_too() -> None:
    match = r"^unknown env option 'colour'; the env takes reward_subset, max_steps, "
    with pytest.raises(ValueError, match=match):
        check_options(colour="red")
    with pytest.raises(ValueError, match=match):
        UR5DynamicObstacleEnv(colour="red")


def test_the_first_bad_field_in_field_order_is_the_one_named() -> None:
    with pytest.raises(ValueError, match=r"^reward_subset must be a string, got 3$"):
        EnvOptions(reward_subset=3, arm="x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^max_steps must be a positive integer, got -1$"):
        EnvOptions(max_steps=-1, physics_hz=250)
    with pytest.raises(ValueError, match=r"^target_radius must be a finite number > 0"):
        EnvOptions(target_radius=-0.1, delta=-1)


@pytest.mark.parametrize("subset", sorted(rewards.SUBSETS))
def test_the_task_rewards_the_subset_and_succeeds_above_zero(subset: str) -> None:
    env = UR5DynamicObstacleEnv(reward_subset=subset)
    try:
        _, info = env.reset(seed=4)
        rng = np.random.default_rng(0)
        for _ in range(5):
            _, reward, _, _, info = env.step(rng.uniform(-1, 1, 6))
            terms = {t: info[f"r_{t}"] for t in rewards.TERMS}
            assert env.task.compute_reward(terms) == pytest.approx(reward, abs=1e-12)
            assert reward == pytest.approx(rewards.combine(terms, subset), abs=1e-12)
            d = (info["d_target"], 0.3, 0.2)
            assert env.task.compute_terms(*d, 0.5) == rewards.compute_terms(
                *(x * 100.0 for x in d), 0.5, env.reward_params)
        assert env.task.is_success(0.1) and not env.task.is_success(0.0)
        assert env.task.is_reached(0.0) and not env.task.is_reached(env.target_radius)
        assert env.task.is_collision(0.0, 1.0) and not env.task.is_collision(0.1, 0.1)
    finally:
        env.close()


def test_env_py_builds_through_the_sim_wrapper_and_checks_nothing_itself() -> None:
    tree = ast.parse(ENV_PY.read_text(encoding="utf-8"))
    reaches = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute)
               and n.attr == "p" and isinstance(n.value, ast.Attribute) and n.value.attr == "sim"]
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert reaches == [] and not names & {"locals", "inspect", "pb"}


def test_step_and_the_constructor_are_short() -> None:
    for member in (UR5DynamicObstacleEnv.step, UR5DynamicObstacleEnv.__init__):
        assert len(inspect.getsource(member).splitlines()) <= 40, member.__name__
