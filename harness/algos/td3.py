"""TD3 (Fujimoto et al.): twin critics, target policy noise, delayed policy updates."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.objectives import SoftUpdate, TD3Loss

from harness.algos.base import Algorithm, adam, deterministic_actor, noisy_explorer, q_critic
from harness.config import RunConfig


def build(config: RunConfig, obs_dim: int, action_spec: TensorSpec, device: str) -> Algorithm:
    """TD3 with two Q-critics; the actor and the targets move every ``policy_delay`` updates."""
    act_dim = action_spec.shape[-1]
    actor = deterministic_actor(obs_dim, act_dim, config.hidden).to(device)
    critic = q_critic(obs_dim, act_dim, config.hidden).to(device)
    loss = TD3Loss(actor, critic, action_spec=action_spec, num_qvalue_nets=2,
                   loss_function="l2", delay_actor=True, delay_qvalue=True)
    loss.make_value_estimator(gamma=config.gamma)
    explore, set_episode, sigma = noisy_explorer(actor, action_spec, config, device)
    delay = config.policy_delay

    def losses(batch: TensorDictBase, update: int) -> dict[str, torch.Tensor]:
        out = {"critic": loss.value_loss(batch)[0]}
        if update % delay == 0:
            out["actor"] = loss.actor_loss(batch)[0]
        return out

    return Algorithm(
        name="td3", policy=actor, explore=explore, loss=loss,
        optimizers={"actor": adam(loss.actor_network_params, lr=config.lr),
                    "critic": adam(loss.qvalue_network_params, lr=config.lr)},
        target=SoftUpdate(loss, tau=config.tau), losses=losses,
        target_due=lambda u: u % delay == 0, set_episode=set_episode, explore_value=sigma,
    )
