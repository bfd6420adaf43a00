"""DDPG (Lillicrap et al.): actor, critic and both targets (paper Table 2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.training.algos.base import Batch, DeterministicActorCritic, saturation, td_target


class DDPG(DeterministicActorCritic):
    """Deterministic actor (tanh) and one Q-critic, each with a soft-updated target.

    As TorchRL's ``DDPGLoss(delay_actor=True, delay_value=True, loss_function="l2")``:
    critic loss mean (Q(s,a) − y)², y = r + γ(1−d) Q'(s', μ'(s')); actor loss −Q(s, μ(s))
    with the critic held fixed. The remedies (docs/remedies.md): ``bootstrap_guide``
    bootstraps from max(Q'(s', μ'(s')), Q'(s', g(s'))); ``target_clip`` clips y;
    ``bc_alpha`` adds TD3+BC's term to the actor loss.
    """

    name = "ddpg"

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        out = {}
        if "critic" in groups:
            with torch.no_grad():
                next_action = self.actor.apply_flat(self.actor_target, batch["next_obs"])
                next_q = self.critic_values(self.critic_target, batch["next_obs"], next_action)
                if self.bootstrap_guide:
                    next_q = self.guide_bootstrap(next_q, self.critic_values(
                        self.critic_target, batch["next_obs"], batch["next_guide"]))
                y = self.clip_target(td_target(batch, next_q, self.gamma))
            q = self.critic_values(self.critic.flat, batch["obs"], batch["action"])
            out["critic"] = (q - y).pow(2).mean(-1)
            self.stats["q_batch"] = ("critic", q.detach().mean(-1))
            self.stats["td_error"] = ("critic", (q.detach() - y).abs().mean(-1))
        if "actor" in groups:
            a_pi = self.actor(batch["obs"])
            q_pi = self.critic_values(self.critic.flat.detach(), batch["obs"], a_pi)
            out["actor"] = self.actor_objective(q_pi, a_pi, batch)
            self.stats["q_policy"] = ("actor", q_pi.detach().mean(-1))
            self.stats["saturation"] = ("actor", saturation(a_pi.detach()))
        return out
