"""torchrl-crossq: CrossQ (Bhatt, Palenicek, Belousov, Argus, Amiranashvili, Brox & Peters
2024, "CrossQ: Batch Normalization in Deep RL for Greater Sample Efficiency and
Simplicity") as a loss factory of the TorchRL route.

SAC without target networks: two Q-critics of the config's width with BatchRenorm
(Ioffe 2017) before each linear layer (as the authors' PyTorch port in sb3-contrib:
BRN → Linear → ReLU → BRN → Linear → ReLU → BRN → Linear), trained towards
y = r + γ(1 − d) (min_i Q_i(s', ã') − α log π(ã'|s')) from the *live* critics, with
Q(s, a) and Q(s', ã') computed in one forward over the concatenated batch, so that the
BatchRenorm statistics are the mixture's (TorchRL's ``CrossQLoss.qvalue_loss``, whose
forward updates the running statistics once an update). The actor (the project's
tanh-Gaussian SAC actor) ascends min_i Q_i(s, ã) − α log π(ã|s) with the critics in eval
mode (their running statistics, ``CrossQLoss.actor_loss``); α is tuned towards −|A| from
``alpha_init`` and kept inside [alpha_min, alpha_max] by the learner. The actor and α step
at every 3rd update of the member (:data:`CROSSQ_POLICY_DELAY`, the paper's, fixed: the
config's ``policy_delay`` is TD3's and not hashed for CrossQ); no soft update (no targets).

The paper's settings kept: BatchRenorm momentum 0.01, ε 0.001, warm-up 100 000 updates
(r = 1, d = 0 before: plain batch norm), Adam β = (0.5, 0.999) for the critic and the
actor (α's Adam: the defaults, as sb3-contrib), ``loss_function="l2"``. Not kept: the
paper's widths (critic 2048, actor 256; here both ``hidden``) and learning rate (1e-3;
here ``lr``); the actor's BatchRenorm of sb3-contrib (its running statistics would have to
travel with every saved policy, ``policy_io``, and with acting); sb3-contrib's order (the
actor's loss on the stepped critics: here with ``update_order: critic_first``) and its
critic loss's ½ (TorchRL's sums the two critics' squared errors).

:class:`ClampedBatchRenorm1d` is TorchRL's ``BatchRenorm1d`` with its step counter kept at
``warmup_steps``: TorchRL's ``clamp_max`` is not in place, so its counter keeps counting
and the warm-up factor counter // warmup_steps reaches 2 at twice the warm-up (r and d
doubled), 3 at three times, and so on.

Member = alone: the running statistics are buffers of the critic block, laid out as
``[K, S]`` rows (``torchrl_layout.FlatLayout``'s state, one row block per dtype),
checkpointed with the learner, never stepped by Adam; the forward writes into a copy,
which the learner keeps for the members whose critic stepped (``after_step``), so a
paused member's statistics stay as they were. Every draw is the member's own: ε at
``NOISE`` (ã at s, the actor and α losses) and ε' at ``("next", NOISE)`` (ã' at s', the
target), taken by :class:`GivenNoiseSampleTanhNormal` (``CrossQLoss`` draws ã' with
``sample_and_log_prob``); the update runs under ``randomness="error"``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import BatchRenorm1d, ProbabilisticActor
from torchrl.objectives import CrossQLoss, LossModule, ValueEstimators

from harness.config import CROSSQ_POLICY_DELAY, RunConfig
from harness.training.algos.torchrl_factories import (
    FACTORIES,
    NOISE,
    GivenNoiseTanhNormal,
    Group,
    LossFactory,
    action_spec,
    tanh_normal_actor,
)
from harness.training.algos.torchrl_stats import soft_q_policy

BRN_MOMENTUM = 0.01  # the paper's (sb3-contrib's; 0.99 in the JAX code's convention)
BRN_EPS = 1e-3  # sb3-contrib's
BRN_WARMUP = 100_000  # updates of plain batch norm before renormalisation (the paper's)
ADAM_BETAS = (0.5, 0.999)  # the paper's, for the critic and the actor


class ClampedBatchRenorm1d(BatchRenorm1d):
    """TorchRL's ``BatchRenorm1d`` with its step counter held at ``warmup_steps`` (module
    docstring): the warm-up factor is 0, then 1."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = super().forward(x)
        if self.training:
            self.num_batches_tracked.clamp_max_(self.warmup_steps)
        return out


class GivenNoiseSampleTanhNormal(GivenNoiseTanhNormal):
    """:class:`GivenNoiseTanhNormal` whose (non-reparameterised) ``sample_and_log_prob``,
    CrossQLoss's draw of ã', is its given-noise sample, detached."""

    def sample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()
                            ) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return self.rsample_and_log_prob(sample_shape)


def crossq_actor(obs_dim: int, act_dim: int, hidden: int) -> ProbabilisticActor:
    """SAC's policy (``tanh_normal_actor``) drawing ã' from the given noise too."""
    actor = tanh_normal_actor(obs_dim, act_dim, hidden)
    actor.module[-1].distribution_class = GivenNoiseSampleTanhNormal
    return actor


def brn_critic_body(in_features: int, hidden: int, warmup: int = BRN_WARMUP) -> nn.Sequential:
    """BRN → Linear → ReLU → BRN → Linear → ReLU → BRN → Linear (``nn.Linear`` init)."""
    def brn(n: int) -> ClampedBatchRenorm1d:
        return ClampedBatchRenorm1d(n, momentum=BRN_MOMENTUM, eps=BRN_EPS, warmup_steps=warmup)

    return nn.Sequential(brn(in_features), nn.Linear(in_features, hidden), nn.ReLU(),
                         brn(hidden), nn.Linear(hidden, hidden), nn.ReLU(),
                         brn(hidden), nn.Linear(hidden, 1))


class _Concat(nn.Module):
    """``net`` on (observation, action) concatenated."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], -1))


class CrossQFactory(LossFactory):
    """``CrossQLoss(num_qvalue_nets=2, loss_function="l2")``, TD(0), BatchRenorm critics
    (module docstring); the actor and α step every :data:`CROSSQ_POLICY_DELAY` updates."""

    policy = "tanh_normal"
    noise = {NOISE: 1, ("next", NOISE): 1}  # ε (ã at s), ε' (ã' at s')
    delayed = True  # the actor and α every CROSSQ_POLICY_DELAY updates (no targets)
    policy_delay = CROSSQ_POLICY_DELAY  # not the config's (TD3's; not hashed for CrossQ)
    adam_betas = {"critic": ADAM_BETAS, "actor": ADAM_BETAS}
    stat_groups = {"td_error": "critic", "entropy": "actor", "q_policy": "actor"}
    groups = {"critic": Group(("qvalue_network_params",), ("loss_qvalue",)),
              "actor": Group(("actor_network_params",), ("loss_actor",)),
              "alpha": Group(("log_alpha",), ("loss_alpha",))}

    def __init__(self, config: RunConfig, warmup: int = BRN_WARMUP) -> None:
        self.warmup = warmup

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        h = config.hidden
        critic = TensorDictModule(_Concat(brn_critic_body(obs_dim + act_dim, h, self.warmup)),
                                  in_keys=["observation", "action"],
                                  out_keys=["state_action_value"])
        # α's bounds are the learner's (it clamps log α after each α step): CrossQLoss's
        # own clamp is in place on .data, which vmap cannot take.
        loss = CrossQLoss(crossq_actor(obs_dim, act_dim, h), critic, num_qvalue_nets=2,
                          loss_function="l2", alpha_init=config.alpha_init, fixed_alpha=False,
                          action_spec=action_spec(act_dim), target_entropy=-float(act_dim))
        loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        return loss

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """CrossQLoss's forward, in its order: the critic loss (its forward updates the
        running statistics), then the actor's and α's (eval-mode critics)."""
        out, stats = {}, {}
        if "critic" in groups:
            out["critic"], meta = loss.qvalue_loss(td)  # type: ignore[operator]
            stats["td_error"] = meta["td_error"].mean()  # TorchRL's: max_i |Q_i − y|
        if "actor" in groups or "alpha" in groups:
            actor, meta = loss.actor_loss(td)  # type: ignore[operator]
            if "actor" in groups:
                out["actor"] = actor
                stats["entropy"] = -meta["log_prob"].mean()
                stats["q_policy"] = soft_q_policy(loss, actor, meta["log_prob"])
            if "alpha" in groups:
                out["alpha"] = loss.alpha_loss(meta["log_prob"])  # type: ignore[operator]
        return out, stats


# Registered beside torchrl_factories' (harness.training.algos imports this module before
# it builds LEARNERS from FACTORIES; the name is in harness.config.TORCHRL_ALGOS).
FACTORIES["torchrl-crossq"] = CrossQFactory
