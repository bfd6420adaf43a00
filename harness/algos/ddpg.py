"""DDPG (Lillicrap et al.): actor, critic and both targets (paper Table 2)."""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.objectives import DDPGLoss, SoftUpdate

from harness.algos.base import Algorithm, adam, deterministic_actor, noisy_explorer, q_critic
from harness.config import RunConfig


def build(config: RunConfig, obs_dim: int, action_spec: TensorSpec, device: str) -> Algorithm:
    """DDPG with target actor and target critic, l2 critic loss."""
    act_dim = action_spec.shape[-1]
    actor = deterministic_actor(obs_dim, act_dim, config.hidden).to(device)
    critic = q_critic(obs_dim, act_dim, config.hidden).to(device)
    loss = DDPGLoss(actor, critic, loss_function="l2", delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=config.gamma)
    explore, set_episode, sigma = noisy_explorer(actor, action_spec, config, device)

    def losses(batch: TensorDictBase, update: int) -> dict[str, object]:
        out = loss(batch)
        return {"actor": out["loss_actor"], "critic": out["loss_value"]}

    return Algorithm(
        name="ddpg", policy=actor, explore=explore, loss=loss,
        optimizers={"actor": adam(loss.actor_network_params, lr=config.lr),
                    "critic": adam(loss.value_network_params, lr=config.lr)},
        target=SoftUpdate(loss, tau=config.tau), losses=losses, target_due=lambda u: True,
        set_episode=set_episode, explore_value=sigma,
    )
