"""The gymnasium env of a run config, and what the harness reads from it.

The default env is the paper's UR5 task (``envs/``): its IK guide and task-level
outcome travel in gymnasium's ``info``; ``harness.training.population_env`` reads them
into the members' tensordicts. Any other registered gymnasium id (``RunConfig.env``,
looked up in the registry by ``harness.env_registry``, never imported from) is
built with ``max_steps`` as its time limit and ``env_options`` as its keyword arguments, then
adapted: a Dict (or any non-flat) observation space is flattened, the actions are
rescaled to [-1, 1] from the Box bounds, and only what it provides is read — the guide
where ``info`` has one, ``reached`` from ``info["is_success"]`` where present (the
goal-conditioned convention); a discrete action space is refused (docs/environment.md).

Episode seeding: the UR5 env draws episode n from ``default_rng([seed, n])`` itself;
any other env's episode n is reset with the seed :func:`episode_seed` derives from
(seed, n), so it too is the same whatever population it runs in, and on resume.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from harness.config import DEFAULT_ENV, RunConfig
from harness.env_registry import GUIDE, adapted

ENV_ID = DEFAULT_ENV
EVAL_SEED_OFFSET = 1_000_003  # evaluation scenarios never coincide with training ones
# The final evaluation's scenarios (harness/training/final_eval.py): apart from training's
# and from the periodic evaluations' (which pick the best actor), so the best actor is not
# scored on the scenarios it was picked on.
FINAL_EVAL_SEED_OFFSET = 2_000_029
SUCCESS = "is_success"  # the goal-conditioned envs' own success flag
__all__ = ["GUIDE", "EVAL_SEED_OFFSET", "FINAL_EVAL_SEED_OFFSET", "SUCCESS",
           "is_ur5", "make_gym_env",
           "episode_seed", "reset_episode", "reached_of", "outcome_stats"]


def is_ur5(config: RunConfig) -> bool:
    """Whether ``config`` runs the paper's UR5 env (every UR5-only path applies)."""
    return config.env == DEFAULT_ENV


def make_gym_env(config: RunConfig, render: bool = False) -> gym.Env:
    """The gymnasium env for ``config``, adapted (module docstring).

    The UR5 env's kwargs are :meth:`RunConfig.env_kwargs`: the reward subset, the
    episode length, the env readings (``r_time_far``, ``return_cap``, ``action_scale``)
    and env_options.
    """
    kwargs = config.env_kwargs()
    if render:
        kwargs["render_mode"] = "rgb_array"
    if is_ur5(config):
        import envs  # noqa: F401  (registers the env id)

        return gym.make(ENV_ID, disable_env_checker=True, **kwargs)
    return adapted(config.env, kwargs, config.max_steps)


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of another env's 0-based ``episode`` for a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def reset_episode(env: gym.Env, config: RunConfig, seed: int, episode: int,
                  first: bool) -> tuple[Any, dict[str, Any]]:
    """Reset ``env`` into the 0-based ``episode`` of the stream seeded ``seed``.

    The UR5 env is seeded at the first reset of a stream (``first``) and then continues
    it; any other env is reset with :func:`episode_seed` every time.
    """
    if is_ur5(config):
        if first:
            return env.reset(seed=seed, options={"episode": episode})
        return env.reset()
    return env.reset(seed=episode_seed(seed, episode))


def reached_of(config: RunConfig, info: dict[str, Any]) -> float:
    """The episode's ``reached`` at its last step: the UR5 env's own, else
    ``info["is_success"]``; NaN where the env has neither."""
    if is_ur5(config):
        return float(info["reached"])
    return float(info[SUCCESS]) if SUCCESS in info else math.nan


def outcome_stats(config: RunConfig, info: dict[str, Any], names: tuple[str, ...]) -> list[float]:
    """``names`` (reward terms, then outcomes) read from one step's ``info``.

    The UR5 env gives them all; another env gives ``reached`` at most (NaN: absent).
    """
    if is_ur5(config):
        return [info[name] for name in names]
    return [reached_of(config, info) if name == "reached" else math.nan for name in names]
