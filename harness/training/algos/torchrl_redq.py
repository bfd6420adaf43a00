"""torchrl-redq: REDQ (Chen, Wang, Zhou & Ross 2021, "Randomized Ensembled Double
Q-Learning") as a loss factory of the TorchRL route.

An ensemble of N = :data:`REDQ_ENSEMBLE` Q-critics of the config's width, each trained
towards one target y = r + γ(1 − d) (min_{i ∈ S} Q'_i(s', ã') − α log π(ã'|s')), S a random
subset of M = :data:`REDQ_SUBSET` of the N target critics, drawn anew at each update;
the actor ascends the ensemble's mean Q(s, ã) − α log π(ã|s) with the project's SAC
actor (tanh-Gaussian, TorchRL's ``NormalParamExtractor``); α tuned towards −|A| from
``alpha_init``, kept inside [alpha_min, alpha_max] by the learner. This is REDQ's
ensemble-min target at UTD 1: the loop makes one update an env step (the config refuses
``updates_per_step`` ≠ 1 for every learner of ours), so REDQ's G = 20 is not available.
The loss is TorchRL's ``REDQLoss`` (its constructor, parameters, vmapped critics, value
estimator and α loss) with :class:`GivenSubsetREDQLoss`'s ``forward``: TorchRL's, with its
two random draws taken from the batch.

Member = alone: TorchRL's ``forward`` draws S with ``torch.randperm`` from the global
generator (under vmap every member would share one S, and member k's S would depend on
K and on the other members' draws) and samples ã, ã' from the global generator. Here
every draw of an update is the member's own generator's, made by the loop outside vmap
(``ensemble.per_member``: a paused member draws nothing) and passed in through the batch:

- ε at ``NOISE`` and ε' at ``("next", NOISE)``: the reparameterised samples ã at s (the
  actor and α losses) and ã' at s' (the target), as ``GivenNoiseTanhNormal`` takes them;
- S at :data:`SUBSET`: the first M of the argsort of the member's first N standard normals
  of its :data:`SUBSET` block (:func:`subset_from_normals`, in :meth:`REDQFactory.prepare`,
  outside vmap), ascending. N i.i.d. continuous draws are in a uniformly random order,
  so S is a uniformly random M-subset, a function of the member's own draws alone.

So member k's subsets, samples and initial weights do not depend on K
(``tests/test_torchrl_redq.py``); the values agree with a solo run to float rounding, as
for every ``torchrl-*`` learner (``torchrl_loss``'s docstring). The update runs under
``randomness="error"``: nothing else draws.

Kept from TorchRL's ``forward``: the target actor is the live one, detached (``tied``;
TorchRL's ``delay_actor=False``); the target critics are soft-updated copies
(``delay_qvalue=True``); the actor loss's critics are detached; the α loss averages over
both samples' log π (ã at s and ã' at s'), as TorchRL's does; ``loss_function="l2"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule, REDQLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss

from harness.config import RunConfig
from harness.training.algos.torchrl_factories import (
    FACTORIES,
    NOISE,
    Group,
    LossFactory,
    _q_critic,
    action_spec,
    tanh_normal_actor,
)
from harness.training.algos.torchrl_stats import critic_stats

REDQ_ENSEMBLE = 10  # N, the paper's (Table 1 of Chen et al.)
REDQ_SUBSET = 2  # M, the paper's
SUBSET = "subset"  # batch key: the member's M critic indices, ascending, on every row [B, M]


def subset_from_normals(z: torch.Tensor, n: int, m: int) -> torch.Tensor:
    """``[..., ≥ n]`` standard normals → ``[..., m]`` ascending indices in [0, n): the first
    m of the argsort of the first n (stable: equal draws, e.g. a paused member's zeros,
    give 0..m−1)."""
    return torch.argsort(z[..., :n], dim=-1, stable=True)[..., :m].sort(dim=-1).values


class GivenSubsetREDQLoss(REDQLoss):
    """``REDQLoss`` whose ``forward`` takes the target's critic subset from the batch's
    :data:`SUBSET` and its two samples' normals from ``NOISE`` / ``("next", NOISE)``
    (module docstring); otherwise TorchRL's ``forward`` (``reduction="mean"``, no gSDE)."""

    delay_actor = True  # built with a target actor, which the factory ties to the live one

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # type: ignore[override]
        n, m = self.num_qvalue_nets, self.sub_sample_len
        subset = tensordict.get(SUBSET)[0]  # [M]: every row holds the member's S
        selected = self.target_qvalue_network_params.apply(
            lambda t: t.index_select(0, subset), batch_size=[m])
        actor_params = torch.stack([self.actor_network_params,
                                    self.target_actor_network_params], 0)
        keys = self.actor_network.in_keys  # observation and NOISE
        actor_td = torch.stack([tensordict.select(*keys),
                                tensordict.get("next").select(*keys)], 0)  # [2, B]: s, s'
        with set_exploration_type(ExplorationType.RANDOM):
            dist_params = self._vmap_getdist(actor_td, actor_params)
            dist = self.actor_network.build_dist_from_params(dist_params)
            sample, log_prob = dist.rsample_and_log_prob()  # ε (ε') from the batch
        actor_td.set(self.tensor_keys.action, sample)
        q_keys = self.qvalue_network.in_keys
        batch = tensordict.batch_size
        q_td = torch.cat([actor_td[0].select(*q_keys).expand(n, *batch),  # Q_i(s, ã), detached
                          actor_td[1].select(*q_keys).expand(m, *batch),  # Q'_j(s', ã'), j ∈ S
                          tensordict.select(*q_keys).expand(n, *batch)], 0)  # Q_i(s, a)
        values = self._vmap_qvalue_network00(q_td, self._qvalue_params_cat(selected)).get(
            self.tensor_keys.state_action_value).squeeze(-1)
        q_actor, q_next, q_data = values.split([n, m, n], dim=0)
        log_prob_actor, log_prob_next = log_prob.unbind(0)
        next_value = (q_next - self.alpha * log_prob_next).min(0)[0]  # the min over S
        target_td = tensordict.select("next").copy()  # the batch's "next" left as it was
        target_td.set(("next", self.tensor_keys.value), next_value.unsqueeze(-1))
        target = self.value_estimator.value_estimate(target_td).squeeze(-1)
        loss_qvalue = distance_loss(q_data, target.expand_as(q_data),
                                    loss_function=self.loss_function)
        loss_actor = -(q_actor - self.alpha * log_prob_actor)
        # REDQLoss._loss_alpha's formula (its requires_grad check fails on vmap's tensors)
        loss_alpha = -self._safe_log_alpha.exp() * (log_prob.detach() + self.target_entropy)
        return TensorDict({
            "loss_actor": loss_actor.mean(), "loss_qvalue": loss_qvalue.mean(),
            "loss_alpha": loss_alpha.mean(),
            "state_action_value_actor": q_actor.detach(), "pred_value": q_data.detach(),
            "target_value": target.detach(), "log_prob": log_prob_actor.detach()}, [])


class REDQFactory(LossFactory):
    """``REDQLoss(num_qvalue_nets=10, sub_sample_len=2, loss_function="l2")``, TD(0),
    with :class:`GivenSubsetREDQLoss`'s ``forward`` (module docstring)."""

    policy = "tanh_normal"
    stat_groups = {"q_batch": "critic", "td_error": "critic", "q_policy": "actor",
                   "entropy": "actor"}
    tied = frozenset({"target_actor_network_params"})  # TorchRL's delay_actor=False
    groups = {"critic": Group(("qvalue_network_params",), ("loss_qvalue",)),
              "actor": Group(("actor_network_params",), ("loss_actor",)),
              "alpha": Group(("log_alpha",), ("loss_alpha",))}

    def __init__(self, config: RunConfig, ensemble: int = REDQ_ENSEMBLE,
                 subset: int = REDQ_SUBSET) -> None:
        if not 1 <= subset < ensemble:  # REDQLoss would clamp it into [1, N − 1]
            raise ValueError(f"REDQ: the subset M = {subset} is not in [1, N − 1 = "
                             f"{ensemble - 1}]")
        self.ensemble, self.subset = ensemble, subset
        # ε, ε', then enough [B, A] blocks that a member's SUBSET normals number ≥ N.
        self.noise = {NOISE: 1, ("next", NOISE): 1,
                      SUBSET: math.ceil(ensemble / config.batch_size)}

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        h = config.hidden
        actor = tanh_normal_actor(obs_dim, act_dim, h)
        # α's bounds are the learner's (it clamps log α after each α step); REDQLoss's own
        # clamp on use is then the identity.
        loss = GivenSubsetREDQLoss(
            actor, _q_critic(obs_dim, act_dim, h), num_qvalue_nets=self.ensemble,
            sub_sample_len=self.subset, loss_function="l2", alpha_init=config.alpha_init,
            min_alpha=config.alpha_min or 0.0, max_alpha=config.alpha_max or math.inf,
            fixed_alpha=False, action_spec=action_spec(act_dim),
            target_entropy=-float(act_dim), delay_qvalue=True)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        return loss

    def prepare(self, td: TensorDictBase) -> TensorDictBase:
        """The batch's :data:`SUBSET` normals ``[K, B, w]`` → each member's subset, on
        every row ``[K, B, M]`` (outside vmap; a view, no copy per row)."""
        z = td.get(SUBSET)
        k, b = z.shape[:2]
        idx = subset_from_normals(z.reshape(k, -1), self.ensemble, self.subset)
        return td.set(SUBSET, idx.unsqueeze(1).expand(k, b, self.subset))

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        out_td = loss(td)
        out = {g: out_td[self.groups[g].losses[0]] for g in groups}
        stats = {}
        if "critic" in groups:
            stats = critic_stats(out_td["pred_value"], out_td["target_value"])
        if "actor" in groups:
            stats["q_policy"] = out_td["state_action_value_actor"].mean()
            stats["entropy"] = -out_td["log_prob"].mean()
        return out, stats


# Registered beside torchrl_factories' three (harness.training.algos imports this module
# before it builds LEARNERS from FACTORIES; the name is in harness.config.TORCHRL_ALGOS).
FACTORIES["torchrl-redq"] = REDQFactory
