"""SAC (Haarnoja et al., 2018, with a value network): actor, V-critic + target, two Q-critics."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from harness.config import RunConfig
from harness.training.algos.base import Batch, Learner, mlp, sa, saturation, target_copy, td_target
from harness.training.ensemble import memberwise

# TorchRL's NormalParamExtractor: scale = softplus(x + b) + 0.01 with softplus(b) = 0.99,
# so a zero output means scale 1; never below 1e-4.
_SCALE_MIN, _SCALE_LB = 0.01, 1e-4
_SCALE_BIAS = math.log(math.expm1(1.0 - _SCALE_MIN))
_LOG2 = math.log(2.0)


class SAC(Learner):
    """SAC v1 as TorchRL's ``SACLoss(value_network=..., num_qvalue_nets=2, loss_function="l2")``.

    - Q-loss: each Q-critic on its half of the batch, towards y = r + γ(1−d) V'(s');
      the mean over the whole batch.
    - V-loss: mean (V(s) − [min_i Q_i(s, ã) − α log π(ã|s)])², ã a fresh sample, the
      Q-critics (or their targets with ``sac_target_q``) held fixed.
    - actor loss: mean α log π(a|s) − min_i Q_i(s, a), a reparameterised, Q held fixed.
    - α loss (``sac_alpha: tuned``): mean −log α (log π + H̄), H̄ = −|A|; one α per member.

    The remedies (docs/remedies.md): ``critic_norm`` normalises the Q-critics and V;
    ``target_clip`` clips y and the V-target to ``health.rules.q_bounds`` (a soft value's
    range); ``bc_alpha``: actor loss mean α log π − λ min_i Q_i + w (tanh(loc) − a)², on the
    policy's mean action; ``bootstrap_guide``: y = r + γ(1−d) max(V'(s'), min_i Q_i(s', g(s')))
    with the Q-critics the V-target reads (the replay keeps g(s'), not g(s), so the
    V-target itself cannot take the guide's proposal).
    """

    name = "sac"

    def __init__(self, configs: Sequence[RunConfig], obs_dim: int, act_dim: int,
                 device: torch.device | str, gens: Sequence[torch.Generator]) -> None:
        super().__init__(configs, obs_dim, act_dim, device)
        self.noise_dim = 2 * act_dim  # one sample for the V-target, one for the actor loss
        self.tuned = configs[0].sac_alpha == "tuned"
        self.target_entropy = -float(act_dim)
        self.actor = mlp(self, obs_dim, 2 * act_dim, gens)
        self.critic = mlp(self, obs_dim + act_dim, 1, gens, copies=2, norm=self.critic_norm)
        self.value = mlp(self, obs_dim, 1, gens, norm=self.critic_norm)
        self.value_target = target_copy(self.value)
        self.target_q = configs[0].sac_target_q
        if self.target_q:
            self.critic_target = target_copy(self.critic)
        alpha = torch.tensor([math.log(c.alpha_init) for c in configs], device=self.device)
        self.log_alpha = nn.Parameter(alpha, requires_grad=self.tuned)
        # Bounds of the tuned α per member (TorchRL's min_alpha / max_alpha), ±inf if unset.
        self.register_buffer("log_alpha_lo", torch.tensor(
            [math.log(c.alpha_min) if c.alpha_min else -math.inf for c in configs],
            device=self.device), persistent=False)  # from the configs: not checkpointed
        self.register_buffer("log_alpha_hi", torch.tensor(
            [math.log(c.alpha_max) if c.alpha_max else math.inf for c in configs],
            device=self.device), persistent=False)

    def groups(self) -> dict[str, list[torch.Tensor]]:
        out = {"critic": [self.critic.flat, self.value.flat], "actor": [self.actor.flat]}
        if self.tuned:
            out["alpha"] = [self.log_alpha]
        return out

    def targets(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        pairs = [(self.value.flat, self.value_target)]
        if self.target_q:
            pairs.append((self.critic.flat, self.critic_target))
        return pairs

    def _dist(self, flat: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = self.actor.apply_flat(flat, obs).chunk(2, dim=-1)
        scale = (memberwise(F.softplus, raw + _SCALE_BIAS) + _SCALE_MIN).clamp_min(_SCALE_LB)
        return loc, scale

    def sample(self, flat: torch.Tensor, obs: torch.Tensor,
               eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised TanhNormal action and its log-probability ``[K, B]``."""
        return self._squash(*self._dist(flat, obs), eps)

    @staticmethod
    def _squash(loc: torch.Tensor, scale: torch.Tensor,
                eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = loc + scale * eps
        log_normal = -0.5 * eps.pow(2) - memberwise(torch.log, scale) - 0.5 * math.log(2 * math.pi)
        # log(1 − tanh(u)²) written stably: 2 (log 2 − u − softplus(−2u)).
        log_jac = 2.0 * (_LOG2 - u - memberwise(F.softplus, -2.0 * u))
        return memberwise(torch.tanh, u), (log_normal - log_jac).sum(-1)

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return memberwise(torch.tanh, self._dist(self.actor.flat, obs)[0])

    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        return self.sample(self.actor.flat, obs, noise)[0]

    def alpha(self) -> torch.Tensor:
        """Each member's entropy coefficient α ``[K]`` (held fixed: no gradient)."""
        return memberwise(torch.exp, self.log_alpha.detach())

    def explore_value(self) -> torch.Tensor:
        return self.alpha()

    @torch.no_grad()
    def after_step(self, group: str, mask: torch.Tensor) -> None:
        if group == "alpha":
            self.log_alpha.copy_(torch.maximum(torch.minimum(self.log_alpha, self.log_alpha_hi),
                                               self.log_alpha_lo))

    def _min_q(self, flat: torch.Tensor, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.critic.apply_flat(flat, sa(obs, action)).squeeze(-1).min(dim=1).values

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        alpha = self.alpha().view(-1, 1)
        eps_v, eps_pi = noise.chunk(2, dim=-1)
        obs = batch["obs"]
        k, b = obs.shape[:2]
        # The Q-critics that the V-target (and bootstrap_guide's proposal) read.
        q_flat = self.critic_target if self.target_q else self.critic.flat.detach()
        if "critic" in groups:
            with torch.no_grad():
                next_v = self.value.apply_flat(self.value_target, batch["next_obs"]).squeeze(-1)
                if self.bootstrap_guide:
                    next_v = self.guide_bootstrap(next_v, self._min_q(q_flat, batch["next_obs"],
                                                                      batch["next_guide"]))
                y = self.clip_target(td_target(batch, next_v, self.gamma))
            halves = sa(obs, batch["action"]).view(k, 2, b // 2, -1)
            q = self.critic.apply_flat(self.critic.flat, halves).squeeze(-1)  # [K, 2, B/2]
            q_loss = (q - y.view(k, 2, b // 2)).pow(2).flatten(1).mean(-1)
            self.stats["q_batch"] = ("critic", q.detach().mean(dim=(1, 2)))
            self.stats["td_error"] = ("critic", (q.detach() - y.view(k, 2, b // 2)).abs()
                                      .mean(dim=(1, 2)))
            with torch.no_grad():
                a_v, logp_v = self.sample(self.actor.flat.detach(), obs, eps_v)
                v_target = self.clip_target(self._min_q(q_flat, obs, a_v) - alpha * logp_v,
                                            second=True)
            v = self.value(obs).squeeze(-1)
            out["critic"] = q_loss + (v - v_target).pow(2).mean(-1)
        if "actor" in groups or "alpha" in groups:
            loc, scale = self._dist(self.actor.flat, obs)
            a_pi, logp = self._squash(loc, scale, eps_pi)
            if "actor" in groups:
                q_pi = self._min_q(self.critic.flat.detach(), obs, a_pi)
                if self.bc_alpha is None:  # SAC's own actor loss: E[α log π − min_i Q_i]
                    out["actor"] = (alpha * logp - q_pi).mean(-1)
                else:  # TD3+BC on the mean action tanh(loc)
                    mean_action = memberwise(torch.tanh, loc)
                    out["actor"] = ((alpha * logp).mean(-1)
                                    + self.actor_objective(q_pi, mean_action, batch))
                self.stats["q_policy"] = ("actor", q_pi.detach().mean(-1))
                self.stats["entropy"] = ("actor", -logp.detach().mean(-1))
                squashed = memberwise(torch.tanh, loc.detach())
                self.stats["saturation"] = ("actor", saturation(squashed))
            if "alpha" in groups and self.tuned:
                out["alpha"] = -(self.log_alpha.view(-1, 1)
                                 * (logp.detach() + self.target_entropy)).mean(-1)
        return out
