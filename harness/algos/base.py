"""What every algorithm builder returns, and the pieces they share (paper Table 2)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, AdditiveGaussianModule, ValueOperator
from torchrl.objectives import LossModule, SoftUpdate

from harness.config import RunConfig

OBS_KEY = "observation"
ACTION_KEY = "action"


@dataclass
class Algorithm:
    """The parts of one DRL algorithm that the shared training loop drives.

    ``losses(batch, update_index)`` returns the named losses to minimise at this update;
    each name is an optimiser group in ``optimizers``. ``target_due(update_index)`` says
    whether the target networks are soft-updated after this update.
    """

    name: str
    policy: TensorDictModule  # greedy actor: the policy alone
    explore: TensorDictModule  # the algorithm's own exploratory actor
    loss: LossModule
    optimizers: dict[str, torch.optim.Optimizer]
    target: SoftUpdate
    losses: Callable[[TensorDictBase, int], dict[str, torch.Tensor]]
    target_due: Callable[[int], bool]
    set_episode: Callable[[int], None]  # per-episode exploration schedule
    explore_value: Callable[[], float]  # noise σ (DDPG/TD3) or α (SAC), for logging


def mlp(in_features: int, out_features: int, hidden: int) -> MLP:
    """Three linear layers with two ReLUs (the paper's actor and critic bodies)."""
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden, hidden],
               activation_class=nn.ReLU)


def deterministic_actor(obs_dim: int, act_dim: int, hidden: int) -> TensorDictModule:
    """DDPG/TD3 actor: MLP with a tanh output, action in [-1, 1]."""
    net = nn.Sequential(mlp(obs_dim, act_dim, hidden), nn.Tanh())
    return TensorDictModule(net, in_keys=[OBS_KEY], out_keys=[ACTION_KEY])


def q_critic(obs_dim: int, act_dim: int, hidden: int) -> TensorDictModule:
    """Q(s, a) critic on the concatenated state and action."""
    return ValueOperator(mlp(obs_dim + act_dim, 1, hidden), in_keys=[OBS_KEY, ACTION_KEY])


def gaussian_noise_schedule(config: RunConfig, episode: int) -> float:
    """σ for ``episode`` (1-based): max(σ_min, μ (1 − κ)^(episode − 1))."""
    return max(config.noise_floor, config.noise_mu * (1.0 - config.noise_kappa) ** (episode - 1))


def adam(*param_groups: TensorDictBase, lr: float) -> torch.optim.Optimizer:
    """Adam (learning rate η of Table 3) over the parameters held in loss-module params."""
    params = [p for group in param_groups for p in group.flatten_keys().values()]
    return torch.optim.Adam(params, lr=lr)


def noisy_explorer(actor: TensorDictModule, action_spec: TensorSpec, config: RunConfig,
                   device: str) -> tuple[TensorDictModule, Callable[[int], None],
                                         Callable[[], float]]:
    """DDPG/TD3 exploration: the actor plus Gaussian noise on the SPEC §5 schedule.

    Returns the exploratory policy, the per-episode schedule setter and a σ reader. The
    noisy action is projected back into the action bounds.
    """
    noise = AdditiveGaussianModule(
        spec=action_spec, sigma_init=float(config.noise_mu),
        sigma_end=float(min(config.noise_floor, config.noise_mu)), annealing_num_steps=1,
        device=device,
    )

    def set_episode(episode: int) -> None:
        noise.sigma.fill_(gaussian_noise_schedule(config, episode))

    return TensorDictSequential(actor, noise), set_episode, lambda: float(noise.sigma)
