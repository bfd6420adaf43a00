"""K members' environments as one batched TorchRL env (batch size ``[K]``).

Member k's env is built from its own config (reward subset, env options) and seeded by
its own seed: its episode n is drawn from ``default_rng([seed, n])`` (the env's own
seeding), so a member meets the same obstacle paths whatever population it runs in,
and a resumed member starts again at the episode after its checkpoint.

Resets are per member (TorchRL's ``_reset`` mask; the training loop's lock-step
rollout, ``harness.training.rollout``, calls the array-level :meth:`MemberEnvs.step_members`
and :meth:`MemberEnvs.reset_members` that ``_step`` and ``_reset`` wrap). A member marked
inactive (paused at a checkpoint barrier, finished or failed) is not stepped: its entries
repeat its current observation with a zero reward, and the loop ignores them. The IK
guide and the episode's task-level outcome travel as two tensors, ``guide [K, act]`` and
``stats [K, len(STATS)]``; on an env that has no guide it stays zero (only ``random``
runs there), and a stat the env does not give is NaN (``harness.training.env_adapter``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from harness.config import RunConfig
from harness.training.env_adapter import GUIDE, make_gym_env, outcome_stats, reset_episode

STATS_KEY = "stats"
# Reward terms (summed over the episode) and outcomes (read at its last step).
TERMS = ("r_target", "r_obstacle", "r_energy", "r_time")
OUTCOMES = ("reached", "collided", "d_target")
STATS = TERMS + OUTCOMES


class MemberEnvs(EnvBase):
    """One gymnasium env per member, stepped in a loop, exchanged as ``[K]`` tensordicts."""

    def __init__(self, configs: Sequence[RunConfig], first_episodes: Sequence[int],
                 seed_offset: int = 0) -> None:
        super().__init__(device="cpu", batch_size=torch.Size([len(configs)]))
        self.configs = list(configs)
        self.envs = [make_gym_env(c) for c in configs]
        self.seeds = [c.seed + seed_offset for c in configs]
        self.next_episode = list(first_episodes)  # 0-based index of each member's next reset
        self._seeded = [False] * len(configs)
        self.active = np.ones(len(configs), dtype=bool)
        k = len(configs)
        space = self.envs[0].observation_space
        self.obs_dim = int(space.shape[0])
        self.act_dim = int(self.envs[0].action_space.shape[0])
        self.observation_spec = Composite(
            observation=Unbounded(shape=(k, self.obs_dim)),
            guide=Unbounded(shape=(k, self.act_dim)),
            stats=Unbounded(shape=(k, len(STATS))), shape=(k,))
        self.action_spec = Bounded(-1.0, 1.0, shape=(k, self.act_dim))
        self.reward_spec = Unbounded(shape=(k, 1))
        flag = Categorical(2, shape=(k, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(),
                                   shape=(k,))
        # Each member's current observation and guide (updated in place by a step or reset).
        self.obs = np.zeros((k, self.obs_dim), dtype=np.float32)
        self.guide = np.zeros((k, self.act_dim), dtype=np.float32)

    def _reset_member(self, k: int) -> None:
        # The first reset fixes the seeded sequence and its place.
        obs, info = reset_episode(self.envs[k], self.configs[k], self.seeds[k],
                                  self.next_episode[k], first=not self._seeded[k])
        self._seeded[k] = True
        self.next_episode[k] += 1
        self.obs[k] = obs
        if GUIDE in info:
            self.guide[k] = info[GUIDE]

    def reset_members(self, mask: np.ndarray) -> None:
        """Start the next episode of each member in ``mask`` ([K] bool)."""
        for i in np.flatnonzero(mask):
            self._reset_member(int(i))

    def step_members(self, actions: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step each :attr:`active` member with its row of ``actions [K, act]``; return
        ``reward``, ``terminated``, ``truncated`` ``[K]`` and ``stats [K, len(STATS)]``
        (zeros for members not stepped). :attr:`obs` and :attr:`guide` are updated."""
        k = self.batch_size[0]
        reward = np.zeros(k, dtype=np.float32)
        terminated = np.zeros(k, dtype=bool)
        truncated = np.zeros(k, dtype=bool)
        stats = np.zeros((k, len(STATS)), dtype=np.float32)
        for i in np.flatnonzero(self.active):
            obs, r, term, trunc, info = self.envs[i].step(actions[i])
            self.obs[i] = obs
            if GUIDE in info:
                self.guide[i] = info[GUIDE]
            reward[i], terminated[i], truncated[i] = r, term, trunc
            stats[i] = outcome_stats(self.configs[i], info, STATS)
        return reward, terminated, truncated, stats

    def _reset(self, tensordict: TensorDictBase | None = None, **_: Any) -> TensorDictBase:
        k = self.batch_size[0]
        mask = np.ones(k, dtype=bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(k).cpu().numpy()
        self.reset_members(mask)
        false = torch.zeros(k, 1, dtype=torch.bool)
        return TensorDict({
            "observation": torch.from_numpy(self.obs.copy()),
            GUIDE: torch.from_numpy(self.guide.copy()),
            STATS_KEY: torch.zeros(k, len(STATS)),
            "done": false, "terminated": false.clone(), "truncated": false.clone(),
        }, batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward, terminated, truncated, stats = self.step_members(
            tensordict["action"].detach().cpu().numpy())
        terminated, truncated = terminated.reshape(-1, 1), truncated.reshape(-1, 1)
        return TensorDict({
            "observation": torch.from_numpy(self.obs.copy()),
            GUIDE: torch.from_numpy(self.guide.copy()),
            STATS_KEY: torch.from_numpy(stats),
            "reward": torch.from_numpy(reward.reshape(-1, 1)),
            "done": torch.from_numpy(terminated | truncated),
            "terminated": torch.from_numpy(terminated), "truncated": torch.from_numpy(truncated),
        }, batch_size=self.batch_size)

    def _set_seed(self, seed: int | None) -> None:
        """Seeding is per member, from the configs (the collector's seed is not used)."""

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Release every member's PyBullet client."""
        for env in self.envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
