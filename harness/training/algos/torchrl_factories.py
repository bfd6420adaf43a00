"""Loss factories: one member's TorchRL ``LossModule`` and how a population trains it.

A factory is what a TorchRL user writes to add an algorithm (docs/training.md, *Add an
algorithm*), in the shape of BenchMARL's ``Algorithm``: :meth:`LossFactory.make_loss`
builds one member's loss from its config (``_get_loss``), :attr:`LossFactory.groups` names
each optimiser group's parameter blocks and loss terms (``_get_parameters``), and
:meth:`LossFactory.terms` computes one member's loss terms on its batch (default: the
loss's ``forward``). ``torchrl_loss.TorchRLLearner`` trains K members in one ``torch.vmap``.

The three registered here (:data:`FACTORIES`; ``torchrl_redq`` adds REDQ's) build
``DDPGLoss``, ``TD3Loss`` and ``SACLoss(value_network=...)`` with the native learners'
networks (three linear layers, two ReLUs, width ``hidden``; tanh actors; a TanhNormal
actor with TorchRL's ``NormalParamExtractor``) and options aligned to the native
learners (``tests/test_torchrl_losses.py``). Every random draw of an update comes from
the member's own generator, passed in through the batch:

- TD3's target policy smoothing: the actor adds clip(0.2 ε, ±0.5) to μ'(s') when the batch
  holds ε at ``("next", SMOOTHING)`` (s' alone has it); ``TD3Loss(policy_noise=0)``: its
  own ``randn_like`` draw, times 0, changes no value (one global draw per update).
- SAC's two reparameterised samples (the V-target's and the actor loss's): the actor's
  TanhNormal takes ε from the batch's ``NOISE`` key (:class:`GivenNoiseTanhNormal`); the
  V-network lists ``NOISE`` among its in_keys (and ignores it) so that ``value_loss``'s
  ``select`` keeps it. :meth:`SACFactory.terms` calls the sub-losses with ε_V and ε_π.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torch.distributions.utils import _sum_rightmost
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import DDPGLoss, LossModule, SACLoss, TD3Loss, ValueEstimators

from harness.config import RunConfig
from harness.training.algos.td3 import NOISE_CLIP, POLICY_NOISE
from harness.training.algos.torchrl_stats import critic_stats, soft_q_policy

NOISE = "noise"  # the batch key of SAC's reparameterisation noise ε [B, A]
SMOOTHING = "smoothing"  # under "next": TD3's target policy noise ε [B, A]


@dataclass(frozen=True)
class Group:
    """An optimiser group: the parameter blocks it steps, the ``loss_*`` terms it sums."""

    params: tuple[str, ...]
    losses: tuple[str, ...]


class LossFactory:
    """One member's TorchRL loss and how the learner trains it (see the module docstring).

    ``policy``: ``deterministic`` (the actor writes ``action``; exploration adds σ noise)
    or ``tanh_normal`` (a ``ProbabilisticActor`` reading :data:`NOISE`). ``noise``: batch
    key → how many ``[B, A]`` blocks of per-member standard normals it takes at each update
    (drawn by the loop from the member's generator, as for the native learners).
    ``randomness``: the ``torch.vmap`` randomness mode of the update ("error" where the
    loss draws nothing itself). ``stat_groups``: the diagnostics :meth:`terms` returns,
    each with the group whose members it is recorded for. ``delayed``: the actor and
    the targets step every ``policy_delay`` updates of the member (TD3), else every one.
    ``tied``: the loss's ``target_`` blocks that are to be its online blocks, detached
    (a loss under vmap must be built with every target it reads; these get no copy).
    """

    groups: dict[str, Group] = {}
    policy = "deterministic"
    noise: dict[str | tuple[str, ...], int] = {}
    randomness = "error"
    stat_groups: dict[str, str] = {}
    delayed = False
    tied: frozenset[str] = frozenset()

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        """One member's loss module (its networks initialised from the global generator,
        which the learner seeds from the member's own)."""
        raise NotImplementedError

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """One member's scalar loss per group in ``groups`` and its diagnostics, on its
        batch ``td`` (called under ``torch.vmap``); default: the loss's ``forward``."""
        out = loss(td)
        return {g: sum(out[k] for k in self.groups[g].losses) for g in groups}, {}

    def prepare(self, td: TensorDictBase) -> TensorDictBase:
        """The stacked batch ``[K, B]`` as the loss reads it, made outside vmap (default: as is)."""
        return td


def mlp(in_features: int, out_features: int, hidden: int) -> MLP:
    """The native learners' body: three linear layers, two ReLUs (``nn.Linear`` init)."""
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden, hidden],
               activation_class=nn.ReLU)


def action_spec(act_dim: int) -> Bounded:
    """Actions in [-1, 1]^act_dim."""
    return Bounded(-1.0, 1.0, (act_dim,))


class FirstInput(nn.Module):
    """``net`` on its first input; the others (kept for a loss's ``select``) ignored."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, *_: torch.Tensor | None) -> torch.Tensor:
        return self.net(x)


class TanhActor(TensorDictModuleBase):
    """A tanh actor ``observation → action``; with ``smoothing`` ε in its input, TD3's
    target policy smoothing μ(s) + clip(σ ε, ±c) (clipped to [-1, 1] by ``TD3Loss``)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.in_keys, self.out_keys = ["observation", SMOOTHING], ["action"]
        self.module = nn.Sequential(mlp(obs_dim, act_dim, hidden), nn.Tanh())

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        action = self.module(td.get("observation"))
        eps = td.get(SMOOTHING, None)
        if eps is not None:  # as the native TD3: (ε · 0.2).clamp(−0.5, 0.5)
            action = action + (eps * POLICY_NOISE).clamp(-NOISE_CLIP, NOISE_CLIP)
        td.set("action", action)
        return td


class GivenNoiseTanhNormal(TanhNormal):
    """TorchRL's TanhNormal whose reparameterised sample takes its standard normals ε
    from ``noise`` (the member's own) when given: tanh(loc + ε · scale), scored as
    ``TanhNormal.rsample_and_log_prob`` scores its own draw."""

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor,
                 noise: torch.Tensor | None = None, **kwargs: object) -> None:
        self.noise = noise
        super().__init__(loc, scale, **kwargs)  # type: ignore[arg-type]

    def rsample_and_log_prob(self, sample_shape: torch.Size | tuple[int, ...] = ()
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.noise is None or tuple(sample_shape):
            return super().rsample_and_log_prob(sample_shape)
        root = self.root_dist
        preimage = root.loc + self.noise * root.scale  # Normal.rsample's loc + ε · scale
        transform = self.transforms[0]
        sample = transform(preimage)
        log_prob = self.base_dist.log_prob(preimage) - _sum_rightmost(
            transform.log_abs_det_jacobian(preimage, sample), len(self.event_shape))
        return sample, log_prob


def tanh_normal_actor(obs_dim: int, act_dim: int, hidden: int) -> ProbabilisticActor:
    """SAC's and REDQ's policy: an MLP to (loc, scale), a GivenNoiseTanhNormal on them."""
    body = TensorDictModule(nn.Sequential(mlp(obs_dim, 2 * act_dim, hidden),
                                          NormalParamExtractor()),
                            in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(body, in_keys={"loc": "loc", "scale": "scale", "noise": NOISE},
                              distribution_class=GivenNoiseTanhNormal, spec=action_spec(act_dim))


def _q_critic(obs_dim: int, act_dim: int, hidden: int) -> TensorDictModule:
    return TensorDictModule(mlp(obs_dim + act_dim, 1, hidden), in_keys=["observation", "action"],
                            out_keys=["state_action_value"])


class DDPGFactory(LossFactory):
    """``DDPGLoss(delay_actor=True, delay_value=True, loss_function="l2")``, TD(0): the
    native DDPG (target y = r + γ(1−d) Q'(s', μ'(s')))."""

    groups = {"critic": Group(("value_network_params",), ("loss_value",)),
              "actor": Group(("actor_network_params",), ("loss_actor",))}
    stat_groups = {"q_batch": "critic", "td_error": "critic", "q_policy": "actor"}

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        actor = TanhActor(obs_dim, act_dim, config.hidden)
        loss = DDPGLoss(actor, _q_critic(obs_dim, act_dim, config.hidden), delay_actor=True,
                        delay_value=True, loss_function="l2")
        loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        return loss

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        out, stats = {}, {}
        if "critic" in groups:
            out["critic"], meta = loss.loss_value(td)  # type: ignore[operator]
            stats = critic_stats(meta["pred_value"], meta["target_value"])
        if "actor" in groups:
            out["actor"] = loss.loss_actor(td)[0]  # type: ignore[operator]
            stats["q_policy"] = -out["actor"].detach()  # the loss is −mean Q(s, μ(s))
        return out, stats


class TD3Factory(LossFactory):
    """``TD3Loss(num_qvalue_nets=2, loss_function="l2")``, TD(0), smoothing noise from the
    member's generator; the actor and targets move every ``policy_delay`` updates."""

    groups = {"critic": Group(("qvalue_network_params",), ("loss_qvalue",)),
              "actor": Group(("actor_network_params",), ("loss_actor",))}
    noise = {("next", SMOOTHING): 1}
    randomness = "same"  # TD3Loss's randn_like (times policy_noise 0) must be allowed
    delayed = True
    stat_groups = {"q_batch": "critic", "td_error": "critic", "q_policy": "actor"}

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        actor = TanhActor(obs_dim, act_dim, config.hidden)
        loss = TD3Loss(actor, _q_critic(obs_dim, act_dim, config.hidden),
                       action_spec=action_spec(act_dim), num_qvalue_nets=2, policy_noise=0.0,
                       noise_clip=NOISE_CLIP, loss_function="l2")
        loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        return loss

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        out, stats = {}, {}
        if "critic" in groups:
            out["critic"], meta = loss.value_loss(td)  # type: ignore[operator]
            stats = critic_stats(meta["pred_value"], meta["target_value"])
        if "actor" in groups:
            out["actor"], meta = loss.actor_loss(td)  # type: ignore[operator]
            stats["q_policy"] = meta["state_action_value_actor"][0].mean()
        return out, stats


class SACFactory(LossFactory):
    """``SACLoss(value_network=..., num_qvalue_nets=2, loss_function="l2")``, TD(0): the
    native SAC v1 (a target V; target Q-critics with ``sac_target_q``; the actor's and,
    without it, the Q-critics' targets tied to the live ones). α per member
    from ``alpha_init``; tuned (``sac_alpha: tuned``) towards −|A|, kept inside
    [alpha_min, alpha_max] by the learner after each α step (not by SACLoss's in-place
    clamp, which vmap cannot take)."""

    policy = "tanh_normal"
    noise = {NOISE: 2}  # ε_V (the V-target's sample), then ε_π (the actor loss's)
    stat_groups = {"td_error": "critic", "entropy": "actor", "q_policy": "actor"}

    def __init__(self, tuned: bool = False, target_q: bool = False) -> None:
        # The V-target reads the live actor and (without sac_target_q) the live Q-critics,
        # held fixed: built as targets, tied to the online blocks.
        self.tied = frozenset({"target_actor_network_params"} |
                              (set() if target_q else {"target_qvalue_network_params"}))
        self.groups = {"critic": Group(("qvalue_network_params", "value_network_params"),
                                       ("loss_qvalue", "loss_value")),
                       "actor": Group(("actor_network_params",), ("loss_actor",))}
        if tuned:
            self.groups["alpha"] = Group(("log_alpha",), ("loss_alpha",))

    def make_loss(self, config: RunConfig, obs_dim: int, act_dim: int) -> LossModule:
        h = config.hidden
        actor = tanh_normal_actor(obs_dim, act_dim, h)
        value = TensorDictModule(FirstInput(mlp(obs_dim, 1, h)), in_keys=["observation", NOISE],
                                 out_keys=["state_value"])
        loss = SACLoss(actor, _q_critic(obs_dim, act_dim, h), value_network=value,
                       num_qvalue_nets=2, loss_function="l2", delay_actor=True,
                       delay_value=True, delay_qvalue=True, alpha_init=config.alpha_init,
                       fixed_alpha=config.sac_alpha != "tuned", action_spec=action_spec(act_dim),
                       target_entropy=-float(act_dim))
        loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
        return loss

    def terms(self, loss: LossModule, td: TensorDictBase, groups: Sequence[str]
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        eps_v, eps_pi = td.get(NOISE).chunk(2, dim=-1)
        out, stats = {}, {}
        if "critic" in groups:
            q_loss, meta = loss.qvalue_v1_loss(td)  # type: ignore[operator]
            v_loss = loss.value_loss(td.set(NOISE, eps_v))[0]  # type: ignore[operator]
            out["critic"] = q_loss + v_loss
            td_error = meta["td_error"].sqrt()  # TorchRL's is (Q − y)²
            stats = {"td_error": td_error.mean()}  # (no Q values in its metadata: no q_batch)
        if "actor" in groups or "alpha" in groups:
            actor, meta = loss.actor_loss(td.set(NOISE, eps_pi))  # type: ignore[operator]
            if "actor" in groups:
                out["actor"] = actor
                stats["entropy"] = -meta["log_prob"].mean()
                stats["q_policy"] = soft_q_policy(loss, actor, meta["log_prob"])
            if "alpha" in groups:
                out["alpha"] = loss.alpha_loss(meta["log_prob"]).mean()  # type: ignore[operator]
        return out, stats


def make_factory(name: str, config: RunConfig) -> LossFactory:
    """The factory of algorithm ``name`` (a key of :data:`FACTORIES`) for ``config``."""
    return FACTORIES[name](config)


# Algorithm name → its factory for a config (the names ``harness.config.TORCHRL_ALGOS``).
FACTORIES = {"torchrl-ddpg": lambda _c: DDPGFactory(), "torchrl-td3": lambda _c: TD3Factory(),
             "torchrl-sac": lambda c: SACFactory(tuned=c.sac_alpha == "tuned",
                                                 target_q=c.sac_target_q)}
