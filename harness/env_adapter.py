"""The environment as TorchRL sees it: the gymnasium env wrapped, with its info read in.

The IK guide and the task-level outcome travel in gymnasium's ``info``; they are read
into the tensordict so the action-selection module and the loop can use them without
knowing PyBullet.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, GymWrapper
from torchrl.envs.gym_like import default_info_dict_reader

from harness.config import RunConfig

ENV_ID = "UR5DynamicObstacle-v0"
TERM_KEYS = ("r_target", "r_obstacle", "r_energy", "r_time")
# Task-level outcomes read at an episode's last step (success, the paper's return > 0,
# is computed by the loop from the return).
OUTCOME_KEYS = ("reached", "collided", "d_target")
# The entries of the env's info (envs.env.INFO_KEYS) that training reads into its tensordicts.
READ_INFO_KEYS = ("guide", *TERM_KEYS, *OUTCOME_KEYS)
EVAL_SEED_OFFSET = 1_000_003  # evaluation scenarios never coincide with training ones


class _Float32InfoReader(default_info_dict_reader):
    """Reads the named info entries as float32 (TorchRL's reader wants numpy values)."""

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        info = {k: np.asarray(info_dict[k], dtype=np.float32) for k in self.keys if k in info_dict}
        return super().__call__(info, tensordict)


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


def make_env(config: RunConfig, seed: int, first_episode: int = 0,
             render: bool = False) -> EnvBase:
    """TorchRL env whose episode ``n`` (counted from ``first_episode``) is seeded by (seed, n).

    Starting at ``first_episode`` is what lets a resumed run meet the same obstacle
    paths it would have met had it never stopped.
    """
    gym_env = make_gym_env(config, render=render)
    gym_env.reset(seed=seed, options={"episode": first_episode})
    env = GymWrapper(gym_env, device="cpu")
    # Specs given up front: without them TorchRL runs a dummy rollout to infer them,
    # which would consume a seeded episode.
    specs = {key: Unbounded(shape=(6,) if key == "guide" else (), dtype=torch.float32)
             for key in READ_INFO_KEYS}
    env.set_info_dict_reader(_Float32InfoReader(list(READ_INFO_KEYS), spec=specs))
    return env
