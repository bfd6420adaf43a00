"""The member schedule: who acts in a frame, and at which blend rate and noise.

A member is *active* in a frame unless it is paused at a checkpoint barrier, finished or
failed; its blend rate (Eq. 4) and noise σ follow from its episode. The schedule counts
each member's env steps over the run and in the running episode (rebuilt from the rows
after a restore: checkpoints are taken at episode boundaries) and says which members'
warm-up is still on and which can update.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.config import RunConfig
from harness.training.algos import Learner
from harness.training.exploration import blend_rate
from harness.training.recorder import Member


class MemberSchedule:
    """Active mask, blend rates, step counts of K members (``refresh`` after a change)."""

    def __init__(self, configs: Sequence[RunConfig], learner: Learner) -> None:
        self.configs, self.learner = list(configs), learner
        self.cfg = self.configs[0]
        k = len(self.configs)
        self.env_steps = torch.zeros(k, dtype=torch.long)
        self.episode_steps = torch.zeros(k, dtype=torch.long)
        self.active = torch.ones(k, dtype=torch.bool)
        self.rates = torch.ones(k)
        self._handover = [c.strategy == "handover" for c in self.configs]

    def restore(self, members: Sequence[Member]) -> None:
        """Step counts of restored members: the lengths of their recorded episodes."""
        self.env_steps = torch.tensor([int(sum(r["length"] for r in m.rows)) for m in members],
                                      dtype=torch.long)

    def refresh(self, members: Sequence[Member], paused: set[int] | None) -> None:
        """Active mask, blend rates and noise σ from the members' state; ``paused``: the
        members waiting at a checkpoint barrier (None: no barrier is up)."""
        self.active = torch.tensor([m.status == "running" for m in members])
        if paused is not None:
            self.active &= torch.tensor([k in paused for k in range(len(members))]).logical_not()
        self.rates = torch.tensor([blend_rate(c.strategy, m.episode, c.max_episode)
                                   for c, m in zip(self.configs, members, strict=True)])
        self.learner.rate = self.rates.to(self.learner.device)
        for k, m in enumerate(members):
            self.learner.set_episode(k, m.episode)

    def step_rates(self) -> torch.Tensor:
        """Each member's blend rate at this step ``[K]``: the episode's (Eq. 4), or under
        ``handover`` 0 (the guide alone) for the first round((1 − rate) · max_steps) steps
        of the episode and 1 (the policy alone) after (JSRL; docs/remedies.md)."""
        if not any(self._handover):
            return self.rates
        h = torch.tensor([round((1.0 - float(r)) * c.max_steps)
                          for r, c in zip(self.rates, self.configs, strict=True)])
        policy = (self.episode_steps >= h).to(self.rates.dtype)
        return torch.where(torch.tensor(self._handover), policy, self.rates)

    def warm(self) -> torch.Tensor:
        """``[K]`` bool: active members still in their uniform warm-up."""
        return self.active & (self.env_steps < self.cfg.warmup_steps)

    def stepped(self, stepped: torch.Tensor) -> None:
        """Count one env step of the members in ``stepped`` ([K] bool)."""
        self.env_steps += stepped.long()
        self.episode_steps += stepped.long()

    def can_update(self, replay_size: torch.Tensor) -> torch.Tensor:
        """``[K]`` bool: active members whose replay holds more than a batch, warm-up over."""
        return self.active & (replay_size > self.cfg.batch_size) & (
            self.env_steps >= self.cfg.warmup_steps)
