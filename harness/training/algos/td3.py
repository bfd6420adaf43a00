"""TD3 (Fujimoto et al.): twin critics, target policy smoothing, delayed policy updates."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.config import RunConfig
from harness.training.algos.base import Batch, DeterministicActorCritic, sa, saturation, td_target

POLICY_NOISE, NOISE_CLIP = 0.2, 0.5  # TorchRL's TD3Loss defaults (the TD3 paper's)


class TD3(DeterministicActorCritic):
    """As TorchRL's ``TD3Loss(num_qvalue_nets=2, loss_function="l2")``.

    Critic loss Σ_i mean (Q_i(s,a) − y)², y = r + γ(1−d) min_i Q'_i(s', clip(μ'(s') + ε));
    actor loss −Q_1(s, μ(s)) with the critics held fixed; the actor and every target move
    on each member's every ``policy_delay``-th update. The remedies (docs/remedies.md):
    ``bootstrap_guide`` bootstraps from the larger of the clipped double-Q at the smoothed
    target action and at the guide's action g(s') (no smoothing noise on g); ``target_clip``
    clips y; ``bc_alpha`` adds TD3+BC's term to the actor loss.
    """

    name = "td3"
    critics = 2

    def __init__(self, configs: Sequence[RunConfig], obs_dim: int, act_dim: int,
                 device: torch.device | str, gens: Sequence[torch.Generator]) -> None:
        super().__init__(configs, obs_dim, act_dim, device, gens)
        self.delay = configs[0].policy_delay
        self.noise_dim = act_dim  # target policy smoothing

    def due(self, updates: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        delayed = mask & (updates % self.delay == 0)
        return {"critic": mask, "actor": delayed, "target": delayed}

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        out = {}
        if "critic" in groups:
            with torch.no_grad():
                smoothing = (noise * POLICY_NOISE).clamp(-NOISE_CLIP, NOISE_CLIP)
                next_action = (self.actor.apply_flat(self.actor_target, batch["next_obs"])
                               + smoothing).clamp(-1.0, 1.0)
                next_q = self.critic_values(self.critic_target, batch["next_obs"],
                                            next_action).min(dim=1).values
                if self.bootstrap_guide:
                    next_q = self.guide_bootstrap(next_q, self.critic_values(
                        self.critic_target, batch["next_obs"], batch["next_guide"])
                        .min(dim=1).values)
                y = self.clip_target(td_target(batch, next_q, self.gamma))
            q = self.critic_values(self.critic.flat, batch["obs"], batch["action"])
            out["critic"] = (q - y.unsqueeze(1)).pow(2).mean(-1).sum(1)
            self.stats["q_batch"] = ("critic", q.detach()[:, 0].mean(-1))
            self.stats["td_error"] = ("critic", (q.detach() - y.unsqueeze(1)).abs().mean((1, 2)))
        if "actor" in groups:
            a_pi = self.actor(batch["obs"])
            q1 = self.critic.first_copy(self.critic.flat.detach())  # Q_1 alone, as TorchRL
            q_pi = self.critic.apply_flat(q1, sa(batch["obs"], a_pi)).squeeze(-1)
            out["actor"] = self.actor_objective(q_pi, a_pi, batch)
            self.stats["q_policy"] = ("actor", q_pi.detach().mean(-1))
            self.stats["saturation"] = ("actor", saturation(a_pi.detach()))
        return out
