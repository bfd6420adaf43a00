"""The lock-step rollout: one frame of K members' envs, written out by hand.

Each frame steps every active member's env once with the population's actions and
returns the transitions (s, a, r, terminated, s', and g(s') where the replay keeps it)
on the learner's device; a member whose episode ended is reset at once, so the next
frame's observation is its new episode's first. This is what TorchRL's ``Collector``
did for the loop (``step_and_maybe_reset`` with a ``_reset`` mask, one frame per batch),
without its per-frame tensordict plumbing: at K = 6 on the quick profile that plumbing
cost about as much as two members' env steps (docs/profiles.md). ``MemberEnvs`` stays
a TorchRL ``EnvBase``; the rollout drives its array-level step and reset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness.training.population_env import MemberEnvs


@dataclass
class Frame:
    """One lock-step frame: what each member did and what it saw."""

    transition: dict[str, torch.Tensor]  # the replay's fields, [K, ...], on the device
    stepped: np.ndarray  # [K] bool: the members that stepped (the active ones)
    done: np.ndarray  # [K] bool: stepped members whose episode ended (their env is reset)
    reward: np.ndarray  # [K] float32 (0 where not stepped)
    stats: np.ndarray  # [K, len(STATS)] float32: reward terms and outcomes of the step


def _signed_zero_free(values: np.ndarray) -> torch.Tensor:
    """A copy with −0.0 as +0.0: the guide as TorchRL's collector stored it (its output
    buffers kept the guide's −0.0 components as +0.0), so replay and checkpoints stay
    byte for byte what they were with the collector."""
    return torch.from_numpy(values + np.float32(0.0))


class LockStepRollout:
    """K members' envs stepped in lock-step; :attr:`obs` and :attr:`guide` are the
    current frame's ``[K, obs]`` and ``[K, act]`` (CPU)."""

    def __init__(self, env: MemberEnvs, device: torch.device, next_guide: bool) -> None:
        self.env, self.device, self.next_guide = env, device, next_guide
        env.reset_members(np.ones(env.batch_size[0], dtype=bool))
        self.obs = torch.from_numpy(env.obs.copy())
        self.guide = _signed_zero_free(env.guide)

    def step(self, action: torch.Tensor, active: np.ndarray) -> Frame:
        """Step the ``active`` members with ``action [K, act]`` (on the device), reset the
        members whose episode ended, and return the frame."""
        env = self.env
        env.active = active
        reward, terminated, truncated, stats = env.step_members(action.detach().cpu().numpy())
        next_obs = torch.from_numpy(env.obs.copy())
        transition = {"obs": self.obs.to(self.device), "action": action,
                      "reward": torch.from_numpy(reward).to(self.device),
                      "terminated": torch.from_numpy(terminated).to(self.device),
                      "next_obs": next_obs.to(self.device)}
        if self.next_guide:
            transition["next_guide"] = _signed_zero_free(env.guide).to(self.device)
        done = (terminated | truncated) & active
        if done.any():
            env.reset_members(done)
            self.obs = torch.from_numpy(env.obs.copy())
        else:
            self.obs = next_obs
        self.guide = _signed_zero_free(env.guide)
        return Frame(transition, active, done, reward, stats)

    def close(self) -> None:
        """Release the members' envs."""
        self.env.close()
