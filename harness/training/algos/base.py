"""What every learner gives the one training loop, and the pieces DDPG/TD3/SAC share.

A learner holds the stacked networks of K members (``harness.training.ensemble``) and writes its
losses as plain tensor functions of a member-first batch ``[K, B, ...]``: each loss is a
``[K]`` vector, one entry per member, so the loop can mask members, check each one's
loss for non-finite values and step only the members that are due. The losses are the
ones TorchRL's ``DDPGLoss``, ``TD3Loss`` and ``SACLoss(value_network=...)`` compute
(``tests/test_learners.py`` checks them against those modules on the same parameters and
batch); written out here so that one call covers K members at the plain-torch floor.

The remedies (``docs/remedies.md``; off by default, shared by a population's members)
change these losses in one place each: ``critic_norm`` the critics' bodies (:func:`mlp`),
``target_clip`` the critic targets (:meth:`Learner.clip_target`), ``bc_alpha`` /
``bc_fade`` the actor loss (:meth:`Learner.actor_objective`) and ``bootstrap_guide`` the
bootstrap value (:meth:`Learner.guide_bootstrap`, with the guide's action
``batch["next_guide"]``). Each of the last three also records its engagement in
:attr:`Learner.stats` (``harness.contract.ENGAGEMENT``), computed on detached values
beside the loss, so no value or draw of the update changes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from harness.config import REMEDY_DEFAULTS, RunConfig
from harness.contract import ENGAGE_BC, ENGAGE_BOOTSTRAP, ENGAGE_CLIP
from harness.health.rules import q_bounds
from harness.training.ensemble import EnsembleMLP

# obs, action [K,B,A], reward, terminated [K,B], next_obs; next_guide [K,B,A] (the guide's
# action at s') where the replay keeps it (bootstrap_guide).
Batch = dict[str, torch.Tensor]

# Fields that must be equal across the members of a population: they fix the networks'
# and the update's shapes, or the schedule the lock-step loop follows.
SHARED_FIELDS = ("algo", "hidden", "batch_size", "buffer_size", "updates_per_step", "lr",
                 "tau", "gamma", "policy_delay", "sac_target_q", "sac_alpha", "update_order",
                 "episodes", "max_steps", "eval_every", "eval_episodes", "checkpoint_every",
                 "final_eval_episodes", "gif", "device", "threads", *REMEDY_DEFAULTS)


def gaussian_noise_schedule(config: RunConfig, episode: int) -> float:
    """σ for ``episode`` (1-based): max(σ_min, μ (1 − κ)^(episode − 1))."""
    return max(config.noise_floor, config.noise_mu * (1.0 - config.noise_kappa) ** (episode - 1))


class Learner(nn.Module):
    """K members of one algorithm: networks, targets, per-member exploration state.

    Subclasses define ``groups`` (optimiser group → parameters), ``targets`` (pairs of
    online / target flat parameters, soft-updated), ``noise_dim`` (standard normals each
    member draws per sample in an update), :meth:`greedy`, :meth:`explore` and
    :meth:`losses`.
    """

    name = "base"
    adam_betas: dict[str, tuple[float, float]] = {}  # group → its Adam's betas, if not Adam's

    def __init__(self, configs: Sequence[RunConfig], obs_dim: int, act_dim: int,
                 device: torch.device | str) -> None:
        super().__init__()
        self.configs = list(configs)
        self.k, self.obs_dim, self.act_dim = len(configs), obs_dim, act_dim
        self.noise_dim = 0  # standard normals per sampled transition, per member, per update
        self.explore_noise_dim = act_dim  # standard normals per member per env step
        self.device = torch.device(device)
        self.gamma = configs[0].gamma
        self.hidden = configs[0].hidden
        self.register_buffer("sigma", torch.zeros(self.k))  # DDPG/TD3 exploration noise σ
        # Each member's blend rate this episode (Eq. 4), set by the loop; bc_fade weighs the
        # behaviour-cloning term by 1 − rate. Not state: it follows from the episode.
        self.rate = torch.ones(self.k, device=self.device)
        # Diagnostics of the last losses() call: name → (group, [K] values), read and
        # cleared by the loop (q_batch, q_policy, td_error, saturation, entropy, and the
        # remedies' engagement).
        self.stats: dict[str, tuple[str, torch.Tensor]] = {}
        # The diagnostics of harness.contract.LEARNER_DIAGNOSTICS this learner never gives
        # (the health monitor's non_finite rule does not read them as "NaN where computed").
        self.unrecorded: frozenset[str] = frozenset()
        # Per-step diagnostics of the last acting call (harness.training.acting): name →
        # ([K] values, [K] bool members), read and cleared by the next update call.
        self.step_stats: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        # The remedies (docs/remedies.md), equal across the members (SHARED_FIELDS).
        first = configs[0]
        self.critic_norm = first.critic_norm == "layernorm"
        self.bc_alpha, self.bc_fade = first.bc_alpha, first.bc_fade
        self.target_clip, self.bootstrap_guide = first.target_clip, first.bootstrap_guide
        # target_clip's range per member: health.rules.q_bounds, the range of a sound Q.
        bounds = torch.tensor([q_bounds(c) for c in configs], device=self.device).view(-1, 2)
        self.register_buffer("q_lo", bounds[:, 0].clone(), persistent=False)  # from configs
        self.register_buffer("q_hi", bounds[:, 1].clone(), persistent=False)

    # -- the interface the loop drives ------------------------------------------------
    def groups(self) -> dict[str, list[torch.Tensor]]:
        """Optimiser group → its member-first parameters."""
        raise NotImplementedError

    def targets(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(online, target) flat parameter pairs moved by the soft update."""
        raise NotImplementedError

    def due(self, updates: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Which members each group (and ``target``) steps at this update ([K] bool each).

        ``updates`` counts each member's updates, this one included.
        """
        return {**{g: mask for g in self.groups()}, "target": mask}

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        """The policy alone (no noise): ``[K, B, obs] → [K, B, act]`` in [-1, 1]."""
        raise NotImplementedError

    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The algorithm's own exploratory action ``[K, R, act]`` for ``obs [K, R, obs]``
        with standard normals ``noise [K, R, act]``."""
        raise NotImplementedError

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        """The ``[K]`` loss of each optimiser group in ``groups`` on ``batch``."""
        raise NotImplementedError

    def after_step(self, group: str, mask: torch.Tensor) -> None:
        """Called after the optimiser step of ``group`` (SAC keeps α inside its bounds)."""

    def clip_target(self, y: torch.Tensor, second: bool = False) -> torch.Tensor:
        """``target_clip``: each member's critic target ``y [K, B]`` clipped to its
        [:attr:`q_lo`, :attr:`q_hi`]; ``y`` itself when the remedy is off.

        Records ``engage_clip``: the share of the targets outside the range; ``second``:
        a second target of the same size in the same losses call (SAC's V-target after
        its Q-target), so the share is over both."""
        if not self.target_clip:
            return y
        lo, hi = self.q_lo.view(-1, 1), self.q_hi.view(-1, 1)
        with torch.no_grad():
            share = ((y < lo) | (y > hi)).to(torch.float32).flatten(1).mean(-1)
            if second:
                share = (self.stats[ENGAGE_CLIP][1] + share) / 2
            self.stats[ENGAGE_CLIP] = ("critic", share)
        return torch.clamp(y, lo, hi)

    def guide_bootstrap(self, policy_value: torch.Tensor,
                        guide_value: torch.Tensor) -> torch.Tensor:
        """``bootstrap_guide`` (IBRL): the larger of the policy's proposal ``[K, B]`` and
        the guide's, element by element; records ``engage_bootstrap``, the share of the
        targets where the guide's is strictly larger (the one taken)."""
        self.stats[ENGAGE_BOOTSTRAP] = ("critic", (guide_value > policy_value)
                                        .to(torch.float32).mean(-1))
        return torch.maximum(policy_value, guide_value)

    def actor_objective(self, q_pi: torch.Tensor, action_pi: torch.Tensor,
                        batch: Batch) -> torch.Tensor:
        """The ``[K]`` term of the actor loss that the critic gives, from ``q_pi [K, B]``
        (Q at the policy's action ``action_pi [K, B, A]``; the critic held fixed).

        Off: −mean Q. With ``bc_alpha`` (TD3+BC, Fujimoto & Gu 2021): −λ mean Q +
        w mean (π(s) − a)², λ = α / mean |Q| (detached, over the member's batch), the
        squared error averaged over batch and action dims as the reference code's
        ``F.mse_loss``, a the stored (executed) action, w = 1 − rate with ``bc_fade``
        (the member's blend rate this episode), else 1.

        Records ``engage_bc``: |w bc| / (|λ mean Q| + |w bc|), the BC term's share of
        the two terms (SAC's α log π term left out; 0 when both are 0).
        """
        if self.bc_alpha is None:
            return -q_pi.mean(-1)
        lam = self.bc_alpha / q_pi.detach().abs().mean(-1)
        bc = (action_pi - batch["action"]).pow(2).flatten(1).mean(-1)
        weight = 1.0 - self.rate if self.bc_fade else 1.0
        with torch.no_grad():
            q_term, bc_term = (lam * q_pi.mean(-1)).abs(), (weight * bc).abs()
            total = q_term + bc_term
            self.stats[ENGAGE_BC] = ("actor", torch.where(total > 0, bc_term / total, 0.0))
        return -lam * q_pi.mean(-1) + weight * bc

    def set_episode(self, member: int, episode: int) -> None:
        """Per-episode exploration schedule of one member (DDPG/TD3 noise σ)."""
        self.sigma[member] = gaussian_noise_schedule(self.configs[member], episode)

    def explore_value(self) -> torch.Tensor:
        """Per member: noise σ (DDPG/TD3) or α (SAC), for logging."""
        return self.sigma

    @torch.no_grad()
    def soft_update(self, mask: torch.Tensor, tau: float) -> None:
        """θ' ← θ' + τ (θ − θ') for the members in ``mask``."""
        weight = (mask.to(torch.float32) * tau).view(-1, 1)
        for online, target in self.targets():
            target.lerp_(online, weight)

    def flat_state(self) -> dict[str, torch.Tensor]:
        """Every tensor of the learner (networks, targets, α, σ) for a checkpoint."""
        return {k: v.detach().clone() for k, v in self.state_dict().items()}


class DeterministicActorCritic(Learner):
    """DDPG/TD3: a tanh actor, ``critics`` Q-critics stacked as copies, both with targets.

    Exploration adds each member's Gaussian noise σ to the actor's action, projected
    back into [-1, 1].
    """

    critics = 1

    def __init__(self, configs: Sequence[RunConfig], obs_dim: int, act_dim: int,
                 device: torch.device | str, gens: Sequence[torch.Generator]) -> None:
        super().__init__(configs, obs_dim, act_dim, device)
        self.actor = mlp(self, obs_dim, act_dim, gens, out_act="tanh")
        self.critic = mlp(self, obs_dim + act_dim, 1, gens, copies=self.critics,
                          norm=self.critic_norm)
        self.actor_target = target_copy(self.actor)
        self.critic_target = target_copy(self.critic)

    def groups(self) -> dict[str, list[torch.Tensor]]:
        return {"critic": [self.critic.flat], "actor": [self.actor.flat]}

    def targets(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return [(self.actor.flat, self.actor_target), (self.critic.flat, self.critic_target)]

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)

    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        return (self.actor(obs) + self.sigma.view(-1, 1, 1) * noise).clamp(-1.0, 1.0)

    def critic_values(self, flat: torch.Tensor, obs: torch.Tensor,
                      action: torch.Tensor) -> torch.Tensor:
        """Q(s, a) with critic parameters ``flat``: ``[K, B]``, or ``[K, 2, B]`` for two."""
        return self.critic.apply_flat(flat, sa(obs, action)).squeeze(-1)


def mlp(learner: Learner, in_features: int, out_features: int, gens: Sequence[torch.Generator],
        copies: int = 1, out_act: str | None = None, norm: bool = False) -> EnsembleMLP:
    """Three linear layers with two ReLUs (the paper's actor and critic bodies), stacked;
    ``norm``: a LayerNorm before each ReLU (``critic_norm``)."""
    return EnsembleMLP(learner.k, in_features, out_features, learner.hidden, gens,
                       copies=copies, out_act=out_act, device=learner.device, norm=norm)


def target_copy(net: EnsembleMLP) -> nn.Parameter:
    """A frozen copy of ``net``'s flat parameters (a target network's)."""
    return nn.Parameter(net.flat.detach().clone(), requires_grad=False)


def saturation(action: torch.Tensor) -> torch.Tensor:
    """Per member: the share of action components within 1 % of the bounds ±1."""
    return (action.abs() > 0.99).to(torch.float32).flatten(1).mean(-1)


def td_target(batch: Batch, next_value: torch.Tensor, gamma: float) -> torch.Tensor:
    """r + γ (1 − terminated) V(s'): TD(0), bootstrapping through truncation."""
    return batch["reward"] + gamma * (1.0 - batch["terminated"]) * next_value


def sa(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """The critic's input: state and action concatenated."""
    return torch.cat([obs, action], dim=-1)
