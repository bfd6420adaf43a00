"""DDPG (Lillicrap et al.): actor, critic and both targets (paper Table 2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.algos.base import Batch, DeterministicActorCritic, saturation, td_target


class DDPG(DeterministicActorCritic):
    """Deterministic actor (tanh) and one Q-critic, each with a soft-updated target.

    As TorchRL's ``DDPGLoss(delay_actor=True, delay_value=True, loss_function="l2")``:
    critic loss mean (Q(s,a) − y)², y = r + γ(1−d) Q'(s', μ'(s')); actor loss −Q(s, μ(s))
    with the critic held fixed.
    """

    name = "ddpg"

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        out = {}
        if "critic" in groups:
            with torch.no_grad():
                next_action = self.actor.apply_flat(self.actor_target, batch["next_obs"])
                y = td_target(batch, self.critic_values(self.critic_target, batch["next_obs"],
                                                        next_action), self.gamma)
            q = self.critic_values(self.critic.flat, batch["obs"], batch["action"])
            out["critic"] = (q - y).pow(2).mean(-1)
            self.stats["q_batch"] = ("critic", q.detach().mean(-1))
            self.stats["td_error"] = ("critic", (q.detach() - y).abs().mean(-1))
        if "actor" in groups:
            a_pi = self.actor(batch["obs"])
            q_pi = self.critic_values(self.critic.flat.detach(), batch["obs"], a_pi)
            out["actor"] = -q_pi.mean(-1)
            self.stats["q_policy"] = ("actor", q_pi.detach().mean(-1))
            self.stats["saturation"] = ("actor", saturation(a_pi.detach()))
        return out
