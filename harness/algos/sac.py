"""SAC (Haarnoja et al., 2018, with a value network): actor, V-critic + target, two Q-critics."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from harness.algos.base import OBS_KEY, Algorithm, adam, mlp, q_critic
from harness.config import RunConfig


def build(config: RunConfig, obs_dim: int, action_spec: TensorSpec, device: str) -> Algorithm:
    """SAC v1: the value network of Table 2 is passed to TorchRL's ``SACLoss``.

    Networks as in Table 2: actor, V-critic and its target, two Q-critics. TorchRL would
    also keep target Q-critics (``delay_qvalue``); ``sac_target_q`` turns that on.

    α starts at ``alpha_init`` (0.9, Table 3) and is tuned towards the default target
    entropy (−|A|).
    """
    act_dim = action_spec.shape[-1]
    body = nn.Sequential(mlp(obs_dim, 2 * act_dim, config.hidden), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(body, in_keys=[OBS_KEY], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        return_log_prob=False,
    ).to(device)
    qvalue = q_critic(obs_dim, act_dim, config.hidden).to(device)
    value = ValueOperator(mlp(obs_dim, 1, config.hidden), in_keys=[OBS_KEY]).to(device)
    loss = SACLoss(actor, qvalue, value_network=value, num_qvalue_nets=2, loss_function="l2",
                   alpha_init=config.alpha_init, action_spec=action_spec, delay_value=True,
                   delay_qvalue=config.sac_target_q)
    loss.make_value_estimator(gamma=config.gamma)

    def losses(batch: TensorDictBase, update: int) -> dict[str, torch.Tensor]:
        out = loss(batch)
        return {"actor": out["loss_actor"], "critic": out["loss_qvalue"] + out["loss_value"],
                "alpha": out["loss_alpha"]}

    alpha_opt = torch.optim.Adam([loss.log_alpha], lr=config.lr)
    return Algorithm(
        name="sac", policy=actor, explore=actor, loss=loss,
        optimizers={"actor": adam(loss.actor_network_params, lr=config.lr),
                    "critic": adam(loss.qvalue_network_params, loss.value_network_params,
                                   lr=config.lr),
                    "alpha": alpha_opt},
        target=SoftUpdate(loss, tau=config.tau), losses=losses, target_due=lambda u: True,
        set_episode=lambda episode: None,
        explore_value=lambda: float(loss.log_alpha.detach().exp()),
    )
