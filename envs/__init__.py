"""PyBullet environment of the UR5 dynamic-obstacle reaching task (SPEC §1-4).

Importing the package registers the gymnasium ids in :data:`ENV_IDS`.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {"UR5DynamicObstacle-v0": "envs.env:UR5DynamicObstacleEnv"}

for _env_id, _entry_point in ENV_IDS.items():
    # No max_episode_steps: the env truncates at its own ``max_steps`` kwarg, so a
    # TimeLimit wrapper would only hide that setting.
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point=_entry_point)

__all__ = ["ENV_IDS"]
