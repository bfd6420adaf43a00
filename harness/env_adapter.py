"""The gymnasium env of a run config (the population env and the evaluations build on it).

The IK guide and the task-level outcome travel in gymnasium's ``info``;
``harness.population_env`` reads them into the members' tensordicts.
"""

from __future__ import annotations

import gymnasium as gym

from harness.config import RunConfig

ENV_ID = "UR5DynamicObstacle-v0"
EVAL_SEED_OFFSET = 1_000_003  # evaluation scenarios never coincide with training ones


def make_gym_env(config: RunConfig, render: bool = False) -> gym.Env:
    """The raw gymnasium env for ``config``.

    Its kwargs are :meth:`RunConfig.env_kwargs`: the reward subset, the episode length,
    the env readings (``r_time_far``, ``return_cap``, ``action_scale``) and env_options.
    """
    import envs  # noqa: F401  (registers the env id)

    kwargs = config.env_kwargs()
    if render:
        kwargs["render_mode"] = "rgb_array"
    return gym.make(ENV_ID, disable_env_checker=True, **kwargs)
