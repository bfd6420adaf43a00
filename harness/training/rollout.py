"""The lock-step rollout: one frame of K members' envs through TorchRL's env API.

Each frame steps every active member's env once with the population's actions
(``EnvBase.step_and_maybe_reset`` on :class:`MemberEnvs`, the step TorchRL's
``Collector`` takes, with its ``_reset`` mask for the members whose episode ended) and
returns the transitions (s, a, r, terminated, s', and g(s') where the replay keeps it)
on the learner's device; a member whose episode ended is reset at once, so the next
frame's observation is its new episode's first. The tensordict step costs ≈ 0.1–0.2 ms
a frame of 10 members more than stepping the arrays (``benchmarks/rollout_api.py``),
1–4 % of a member-step; the Collector's own per-frame plumbing on top of it cost about
two members' env steps at K = 6, so the loop drives the env, not a Collector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness.training.env_adapter import GUIDE
from harness.training.population_env import STATS_KEY, MemberEnvs


@dataclass
class Frame:
    """One lock-step frame: what each member did and what it saw."""

    transition: dict[str, torch.Tensor]  # the replay's fields, [K, ...], on the device
    stepped: np.ndarray  # [K] bool: the members that stepped (the active ones)
    done: np.ndarray  # [K] bool: stepped members whose episode ended (their env is reset)
    reward: np.ndarray  # [K] float32 (0 where not stepped)
    stats: np.ndarray  # [K, len(STATS)] float32: reward terms and outcomes of the step


def _signed_zero_free(values: torch.Tensor) -> torch.Tensor:
    """A copy with −0.0 as +0.0 (−0.0 + 0.0 = +0.0): the replay and the checkpoints hold
    one value for a zero component of the guide."""
    return values + 0.0


class LockStepRollout:
    """K members' envs stepped in lock-step; :attr:`obs` and :attr:`guide` are the
    current frame's ``[K, obs]`` and ``[K, act]`` (CPU)."""

    def __init__(self, env: MemberEnvs, device: torch.device, next_guide: bool) -> None:
        self.env, self.device, self.next_guide = env, device, next_guide
        self.root = env.reset()  # the current frame: observation, guide, stats, done flags
        self.obs = self.root["observation"]
        self.guide = _signed_zero_free(self.root[GUIDE])

    def step(self, action: torch.Tensor, active: np.ndarray) -> Frame:
        """Step the ``active`` members with ``action [K, act]`` (on the device), reset the
        members whose episode ended, and return the frame."""
        env = self.env
        env.active = active
        self.root.set("action", action.detach().cpu())
        stepped, self.root = env.step_and_maybe_reset(self.root)
        nxt = stepped["next"]
        reward = nxt["reward"].view(-1)
        terminated = nxt["terminated"].view(-1)
        transition = {"obs": self.obs.to(self.device), "action": action,
                      "reward": reward.to(self.device),
                      "terminated": terminated.to(self.device),
                      "next_obs": nxt["observation"].to(self.device)}
        if self.next_guide:
            transition["next_guide"] = _signed_zero_free(nxt[GUIDE]).to(self.device)
        done = (terminated | nxt["truncated"].view(-1)).numpy() & active
        self.obs = self.root["observation"]
        self.guide = _signed_zero_free(self.root[GUIDE])
        return Frame(transition, active, done, reward.numpy(), nxt[STATS_KEY].numpy())

    def close(self) -> None:
        """Release the members' envs."""
        self.env.close()
