"""The stacked learners against TorchRL's losses, against themselves alone, and MaskedAdam.

- Each learner's ``[K]`` losses (and their gradients) are, member by member, the losses
  TorchRL 0.14.1's ``DDPGLoss``, ``TD3Loss`` and ``SACLoss`` (v1, with a value network)
  compute on the same parameters, the same batch and the same random draws.
- One stacked update of K members is K separate updates of one member each.
- ``MaskedAdam`` is ``torch.optim.Adam`` element-wise, per member, and a member left out of
  a step keeps its parameters, moments and step count bit for bit.

Tiny networks (the smoke profile's hidden width 16): the whole file runs in seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, Actor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss, LossModule, SACLoss, TD3Loss, ValueEstimators
from torchrl_support import stacked_update

from harness.config import make_config
from harness.training.algos import LEARNERS, Learner
from harness.training.algos.base import Batch
from harness.training.ensemble import EnsembleMLP, member_generators
from harness.training.masked_adam import MaskedAdam

OBS, ACT, BATCH = 12, 6, 16
RTOL, ATOL = 1e-5, 1e-6
# Learner cases: the algorithm and its config overrides. SAC is checked with α tuned (so
# the α loss is compared too) and, separately, with the target Q-critics of sac_target_q.
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "ddpg": ("ddpg", {}),
    "td3": ("td3", {}),
    "sac": ("sac", {"sac_alpha": "tuned"}),
    "sac-target_q": ("sac", {"sac_target_q": True}),
}

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


# -- building learners and data -------------------------------------------------------------

def build(case: str, seeds: Sequence[int], **overrides: Any) -> Learner:
    """A learner of ``case`` with one member per seed (smoke-profile networks)."""
    algo, fields = CASES[case]
    configs = [make_config(algo, "smoke", seed=s, **fields, **overrides) for s in seeds]
    return LEARNERS[algo](configs, obs_dim=OBS, act_dim=ACT, device="cpu",
                          gens=member_generators([c.seed for c in configs], "cpu"))


def make_batch(k: int, gen: torch.Generator, b: int = BATCH) -> tuple[Batch, torch.Tensor]:
    """A member-first batch ``[k, b, ...]`` (some transitions terminated) and truncation flags.

    The truncations mark further transitions ``done`` for TorchRL without terminating
    them: both must bootstrap through them.
    """
    batch = {
        "obs": torch.randn(k, b, OBS, generator=gen),
        "action": torch.rand(k, b, ACT, generator=gen) * 2 - 1,
        "reward": torch.randn(k, b, generator=gen),
        "terminated": (torch.rand(k, b, generator=gen) < 0.3).float(),
        "next_obs": torch.randn(k, b, OBS, generator=gen),
    }
    truncated = torch.rand(k, b, generator=gen) < 0.3
    return batch, truncated


def member_td(batch: Batch, truncated: torch.Tensor, k: int) -> TensorDict:
    """Member ``k``'s slice of ``batch`` as a TorchRL transition TensorDict."""
    terminated = batch["terminated"][k].bool().unsqueeze(-1)
    return TensorDict({
        "observation": batch["obs"][k].clone(),
        "action": batch["action"][k].clone(),
        "next": {
            "observation": batch["next_obs"][k].clone(),
            "reward": batch["reward"][k].unsqueeze(-1).clone(),
            "done": terminated | truncated[k].unsqueeze(-1),
            "terminated": terminated,
        },
    }, batch_size=[batch["obs"].shape[1]])


def perturb(learner: Learner, gen: torch.Generator) -> None:
    """Move every target away from its online network, and α per member.

    With targets equal to the online networks (as built), a loss that used the one for
    the other would still agree; the same for a member that read another member's α.
    """
    with torch.no_grad():
        for online, target in learner.targets():
            target.copy_(online + 0.1 * torch.randn(online.shape, generator=gen))
        if hasattr(learner, "log_alpha"):
            alphas = torch.linspace(0.3, 1.2, learner.k)
            learner.log_alpha.copy_(alphas.log())


# -- moving parameters between our flat layout and TorchRL's modules -----------------------

def member_layers(net: EnsembleMLP, flat: torch.Tensor,
                  k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Member ``k``'s layers as ``nn.Linear`` holds them: ``(weight [C, out, in], bias [C, out])``.

    Our layer computes ``x @ W + b`` with ``W [in, out]``, so ``nn.Linear.weight = W.T``.
    """
    c = net.copies
    return [(w[k * c:(k + 1) * c].transpose(1, 2), b[k * c:(k + 1) * c, 0])
            for w, b in net.layers(flat.detach())]


def leaves(params: TensorDictBase) -> list[torch.Tensor]:
    """A TorchRL parameter TensorDict's tensors in module order (weight, bias per layer)."""
    return [v for _, v in params.items(True, True)]


def load(params: TensorDictBase, layers: list[tuple[torch.Tensor, torch.Tensor]],
         stacked: bool) -> None:
    """Write ``layers`` into TorchRL's parameters in place (``stacked``: one row per copy)."""
    tensors = leaves(params)
    assert len(tensors) == 2 * len(layers)
    for (w, b), tw, tb in zip(layers, tensors[0::2], tensors[1::2], strict=True):
        if not stacked:
            w, b = w[0], b[0]
        assert tw.shape == w.shape and tb.shape == b.shape, (tw.shape, w.shape)
        tw.data.copy_(w)
        tb.data.copy_(b)


def torchrl_layers(tensors: Sequence[torch.Tensor],
                   stacked: bool) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """TorchRL per-layer tensors (values or gradients) as ``(weight [C,out,in], bias [C,out])``."""
    ws, bs = list(tensors[0::2]), list(tensors[1::2])
    if not stacked:
        ws, bs = [w.unsqueeze(0) for w in ws], [b.unsqueeze(0) for b in bs]
    return list(zip(ws, bs, strict=True))


def assert_layers_close(ours: list[tuple[torch.Tensor, torch.Tensor]],
                        theirs: list[tuple[torch.Tensor, torch.Tensor]], what: str,
                        exact: bool = False) -> None:
    """Layer by layer, weight and bias: equal (``exact``) or within RTOL/ATOL."""
    assert len(ours) == len(theirs), what
    for n, ((w, b), (tw, tb)) in enumerate(zip(ours, theirs, strict=True)):
        for mine, other, part in ((w, tw, "weight"), (b, tb, "bias")):
            if exact:
                assert torch.equal(mine, other.detach()), f"{what}: layer {n} {part}"
            else:
                torch.testing.assert_close(mine, other, rtol=RTOL, atol=ATOL,
                                           msg=lambda m, n=n, p=part: f"{what}, layer {n} {p}: {m}")


def mlp(in_features: int, out_features: int, hidden: int) -> MLP:
    """TorchRL's MLP shaped like our networks: two hidden ReLU layers."""
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden, hidden],
               activation_class=nn.ReLU)


SPEC = Bounded(-1.0, 1.0, (ACT,))


def det_actor(hidden: int) -> Actor:
    """A deterministic tanh actor (DDPG, TD3)."""
    return Actor(nn.Sequential(mlp(OBS, ACT, hidden), nn.Tanh()), in_keys=["observation"],
                 spec=SPEC)


def q_critic(hidden: int) -> ValueOperator:
    """Q(s, a) on ``observation`` and ``action`` concatenated."""
    return ValueOperator(mlp(OBS + ACT, 1, hidden), in_keys=["observation", "action"])


def torchrl_loss(case: str, learner: Learner, k: int,
                 policy_noise: float = 0.2) -> tuple[LossModule, list[tuple[str, Any, Any, bool]]]:
    """TorchRL's loss for ``case`` holding member ``k``'s parameters (online and target).

    Returns the loss and the ``(param attribute, our net, our flat, stacked)`` it was
    loaded from.
    """
    algo, fields = CASES[case]
    h = learner.hidden
    lrn: Any = learner
    loss: LossModule
    if algo == "ddpg":
        loss = DDPGLoss(det_actor(h), q_critic(h), delay_actor=True, delay_value=True,
                        loss_function="l2")
        pairs = [("actor_network_params", lrn.actor, lrn.actor.flat, False),
                 ("target_actor_network_params", lrn.actor, lrn.actor_target, False),
                 ("value_network_params", lrn.critic, lrn.critic.flat, False),
                 ("target_value_network_params", lrn.critic, lrn.critic_target, False)]
    elif algo == "td3":
        loss = TD3Loss(det_actor(h), q_critic(h), action_spec=SPEC, num_qvalue_nets=2,
                       loss_function="l2", policy_noise=policy_noise, noise_clip=0.5)
        pairs = [("actor_network_params", lrn.actor, lrn.actor.flat, False),
                 ("target_actor_network_params", lrn.actor, lrn.actor_target, False),
                 ("qvalue_network_params", lrn.critic, lrn.critic.flat, True),
                 ("target_qvalue_network_params", lrn.critic, lrn.critic_target, True)]
    else:
        tuned = fields.get("sac_alpha") == "tuned"
        target_q = bool(fields.get("sac_target_q"))
        body = TensorDictModule(nn.Sequential(mlp(OBS, 2 * ACT, h), NormalParamExtractor()),
                                in_keys=["observation"], out_keys=["loc", "scale"])
        actor = ProbabilisticActor(body, in_keys=["loc", "scale"], distribution_class=TanhNormal,
                                   spec=SPEC)
        value = ValueOperator(mlp(OBS, 1, h), in_keys=["observation"])
        loss = SACLoss(actor, q_critic(h), value_network=value, num_qvalue_nets=2,
                       loss_function="l2", delay_value=True, delay_qvalue=target_q,
                       alpha_init=float(lrn.log_alpha[k].detach().exp()), fixed_alpha=not tuned)
        pairs = [("actor_network_params", lrn.actor, lrn.actor.flat, False),
                 ("qvalue_network_params", lrn.critic, lrn.critic.flat, True),
                 ("value_network_params", lrn.value, lrn.value.flat, False),
                 ("target_value_network_params", lrn.value, lrn.value_target, False)]
        if target_q:
            pairs.append(("target_qvalue_network_params", lrn.critic, lrn.critic_target, True))
        with torch.no_grad():
            loss.log_alpha.copy_(lrn.log_alpha[k])
    loss.make_value_estimator(ValueEstimators.TD0, gamma=learner.gamma)
    for attr, net, flat, stacked in pairs:
        params = getattr(loss, attr)
        load(params, member_layers(net, flat, k), stacked)
        # The copy itself: TorchRL's tensors are member k's layers.
        assert_layers_close(member_layers(net, flat, k), torchrl_layers(leaves(params), stacked),
                            f"{attr} copy", exact=True)
    return loss, pairs


class Draws:
    """Fixed standard normals handed out in call order in place of a sampler's draws."""

    def __init__(self) -> None:
        self.queue: list[torch.Tensor] = []
        self.calls = 0

    def load(self, *eps: torch.Tensor) -> None:
        """The draws the next calls return; the previous ones must all have been used."""
        assert not self.queue, f"{len(self.queue)} draws were never asked for"
        self.queue = [e.clone() for e in eps]

    def take(self, shape: Sequence[int], dtype: torch.dtype | None = None) -> torch.Tensor:
        """The next draw, which must have ``shape``."""
        self.calls += 1
        assert self.queue, "a random draw that the test did not expect"
        eps = self.queue.pop(0)
        assert tuple(shape) == tuple(eps.shape), (tuple(shape), tuple(eps.shape))
        return eps.to(dtype) if dtype is not None else eps

    def standard_normal(self, shape: Sequence[int], dtype: torch.dtype,
                        device: torch.device) -> torch.Tensor:
        """Stands in for ``torch.distributions.normal._standard_normal`` (Normal.rsample)."""
        return self.take(shape, dtype).to(device)

    def randn_like(self, t: torch.Tensor, **_: Any) -> torch.Tensor:
        """Stands in for ``torch.randn_like`` (TD3Loss's target-policy smoothing noise)."""
        return self.take(t.shape, t.dtype)


def torchrl_losses(case: str, loss: LossModule, td: TensorDict, eps: torch.Tensor,
                   draws: Draws) -> dict[str, torch.Tensor]:
    """TorchRL's losses on ``td`` in our groups' terms (``eps``: member k's noise row)."""
    algo, _ = CASES[case]
    lss: Any = loss
    if algo == "ddpg":
        return {"critic": lss.loss_value(td.clone())[0], "actor": lss.loss_actor(td.clone())[0]}
    if algo == "td3":
        draws.load(eps)
        critic = lss.value_loss(td.clone())[0]
        draws.load()
        return {"critic": critic, "actor": lss.actor_loss(td.clone())[0]}
    eps_v, eps_pi = eps.chunk(2, dim=-1)
    draws.load()  # the Q-loss's V'(s') draws nothing
    q_loss = lss.qvalue_v1_loss(td.clone())[0]
    draws.load(eps_v)  # the V-target's action sample
    v_loss = lss.value_loss(td.clone())[0]
    draws.load(eps_pi)  # the actor loss's (and α loss's) sample
    actor, meta = lss.actor_loss(td.clone())
    draws.load()
    return {"critic": q_loss + v_loss, "actor": actor,
            "alpha": lss.alpha_loss(meta["log_prob"]).mean()}


def our_params(learner: Learner) -> dict[str, torch.Tensor]:
    """Our trainable member-first tensors, named ``<group><index>`` (for gradient checks)."""
    return {f"{g}{i}": p for g, ps in learner.groups().items() for i, p in enumerate(ps)}


# -- 1. the losses are TorchRL's ------------------------------------------------------------

@pytest.mark.parametrize("case", list(CASES))
def test_losses_equal_torchrl_losses_on_the_same_parameters(
        case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Per member, every loss and its gradients equal TorchRL's on member k's parameters.

    K = 2 so that a member reading another member's parameters, batch rows, noise or α
    fails. TD3 is checked twice: with no smoothing noise, and with TorchRL's
    ``randn_like`` draws replaced by our (large, often clipped) noise. SAC's
    ``Normal.rsample`` draws are replaced by our noise in call order (V-target sample
    first, actor-loss sample second).
    """
    algo, fields = CASES[case]
    gen = torch.Generator().manual_seed(1234)
    learner = build(case, [3, 8])
    perturb(learner, gen)
    batch, truncated = make_batch(learner.k, gen)
    draws = Draws()
    monkeypatch.setattr(torch.distributions.normal, "_standard_normal", draws.standard_normal)
    monkeypatch.setattr(torch, "randn_like", draws.randn_like)

    variants: list[tuple[float, torch.Tensor]] = []
    if algo == "td3":
        variants.append((0.0, torch.zeros(learner.k, BATCH, learner.noise_dim)))
        variants.append((0.2, 4.0 * torch.randn(learner.k, BATCH, learner.noise_dim,
                                                 generator=gen)))
    else:
        variants.append((0.2, torch.randn(learner.k, BATCH, learner.noise_dim, generator=gen)))
    groups = list(learner.groups())
    if fields.get("sac_alpha") == "tuned":
        assert groups == ["critic", "actor", "alpha"]
    elif algo == "sac":
        assert groups == ["critic", "actor"] and not learner.log_alpha.requires_grad

    for policy_noise, noise in variants:
        ours = learner.losses(batch, noise, groups)
        assert set(ours) == set(groups)
        params = our_params(learner)
        for k in range(learner.k):
            loss, pairs = torchrl_loss(case, learner, k, policy_noise=policy_noise)
            td = member_td(batch, truncated, k)
            theirs = torchrl_losses(case, loss, td, noise[k], draws)
            for g in groups:
                torch.testing.assert_close(ours[g][k], theirs[g], rtol=RTOL, atol=ATOL,
                                           msg=lambda m, g=g, k=k: f"{g} loss, member {k}: {m}")

            # Gradients: each of our losses (member k's entry alone) against TorchRL's
            # w.r.t. every network, in our flat layout; other members get exactly zero.
            for g in groups:
                mine = torch.autograd.grad(ours[g][k], list(params.values()), retain_graph=True,
                                           allow_unused=True)
                mine_by = dict(zip(params, mine, strict=True))
                for name, grad in mine_by.items():
                    if grad is None:
                        continue
                    others = torch.cat([grad[:k], grad[k + 1:]])
                    assert torch.count_nonzero(others) == 0, f"{g} loss of {k} moves {name}"
                _check_grads(g, k, mine_by, loss, pairs, theirs[g], learner)
    # Every TorchRL draw came from our noise: TD3's smoothing noise (both variants) and
    # SAC's two samples, per member.
    assert draws.calls == {"ddpg": 0, "td3": 4, "sac": 4}[algo]


def _check_grads(group: str, k: int, mine: dict[str, torch.Tensor | None], loss: LossModule,
                 pairs: list[tuple[str, Any, Any, bool]], their_loss: torch.Tensor,
                 learner: Learner) -> None:
    """Our gradient of ``group``'s loss of member ``k`` is TorchRL's, network by network.

    Compared layer by layer through the networks' views (``EnsembleMLP.layers`` applied to
    the gradient), so padding in the flat rows does not matter. A network TorchRL gives no
    gradient (a critic inside the actor loss, the actor inside the critic loss, the
    networks inside the α loss) must get none (or zeros) from us.
    """
    online = {id(flat): (attr, net, stacked) for attr, net, flat, stacked in pairs
              if isinstance(flat, nn.Parameter) and flat.requires_grad}
    lss: Any = loss
    for name, p in our_params(learner).items():
        ours = mine[name]
        if p is getattr(learner, "log_alpha", None):
            their = (torch.autograd.grad(their_loss, lss.log_alpha, retain_graph=True,
                                         allow_unused=True)[0]
                     if lss.log_alpha.requires_grad else None)
            if their is None:
                assert ours is None or torch.count_nonzero(ours) == 0, (
                    f"our {group} loss gives {name} a gradient; TorchRL's gives none")
                continue
            assert ours is not None, f"our {group} loss gives {name} no gradient; TorchRL's does"
            torch.testing.assert_close(ours[k], their, rtol=RTOL, atol=ATOL,
                                       msg=lambda m: f"d {group} loss / d log α, member {k}: {m}")
            continue
        attr, net, stacked = online[id(p)]
        tensors = leaves(getattr(loss, attr))
        grads = torch.autograd.grad(their_loss, tensors, retain_graph=True, allow_unused=True)
        if all(gr is None for gr in grads):
            assert ours is None or torch.count_nonzero(ours) == 0, (
                f"our {group} loss gives {name} a gradient; TorchRL's gives none")
            continue
        assert ours is not None, f"our {group} loss gives {name} no gradient; TorchRL's does"
        theirs = torchrl_layers([torch.zeros_like(t) if gr is None else gr
                                 for t, gr in zip(tensors, grads, strict=True)], stacked)
        assert_layers_close(member_layers(net, ours, k), theirs,
                            f"d {group} loss / d {name}, member {k}")


def test_td3_target_smoothing_noise_is_scaled_by_0_2_and_clipped_at_0_5() -> None:
    """TD3's critic target, written out: ã = clip(μ'(s') + clip(0.2 ε, ±0.5), ±1)."""
    gen = torch.Generator().manual_seed(7)
    learner: Any = build("td3", [0, 1])
    perturb(learner, gen)
    batch, _ = make_batch(2, gen)
    noise = torch.randn(2, BATCH, ACT, generator=gen) * 4.0
    noise[0, 0] = 100.0  # far past the clip: the smoothing is exactly +0.5
    with torch.no_grad():
        mu = learner.actor.apply_flat(learner.actor_target, batch["next_obs"])
        smooth = (0.2 * noise).clamp(-0.5, 0.5)
        assert smooth[0, 0].eq(0.5).all() and (smooth.abs() == 0.5).float().mean() > 0.2
        next_a = (mu + smooth).clamp(-1.0, 1.0)
        next_q = learner.critic.apply_flat(learner.critic_target,
                                           torch.cat([batch["next_obs"], next_a], -1))
        next_v = next_q.squeeze(-1).min(1).values
        y = batch["reward"] + learner.gamma * (1 - batch["terminated"]) * next_v
        q = learner.critic(torch.cat([batch["obs"], batch["action"]], -1)).squeeze(-1)
        expected = (q - y.unsqueeze(1)).pow(2).mean(-1).sum(1)
        got = learner.losses(batch, noise, ["critic"])["critic"]
    torch.testing.assert_close(got, expected, rtol=RTOL, atol=ATOL)
    unclipped = learner.losses(batch, noise / 100.0, ["critic"])["critic"]
    assert not torch.allclose(unclipped, got)  # the noise does reach the target


# -- 2. one stacked update is K separate updates --------------------------------------------

def _optimizers(learner: Learner) -> dict[str, MaskedAdam]:
    """One MaskedAdam per group, as the trainer builds them."""
    return {g: MaskedAdam(p, lr=learner.configs[0].lr) for g, p in learner.groups().items()}


def _state(learner: Learner, opts: dict[str, MaskedAdam]) -> dict[str, torch.Tensor]:
    """Every member-first tensor: the learner's and the optimisers' moments and steps."""
    out = dict(learner.flat_state())
    for g, opt in opts.items():
        sd: Any = opt.state_dict()
        out[f"opt.{g}.step"] = sd["step"]
        for i, (m, v) in enumerate(zip(sd["exp_avg"], sd["exp_avg_sq"], strict=True)):
            out[f"opt.{g}.m{i}"], out[f"opt.{g}.v{i}"] = m, v
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_one_stacked_update_equals_separate_updates(case: str) -> None:
    """K = 3 members stepped together are three one-member learners stepped alone.

    Same seeds give the same initial weights; then three updates with every member on
    (TD3: the actor and targets move on update 2 only), and a fourth with member 1 left
    out, which must leave member 1 exactly as it was.
    """
    seeds = [5, 11, 17]
    tau = 0.2
    overrides = {"lr": 3e-3, "tau": tau}  # big enough steps to tell members apart
    stacked = build(case, seeds, **overrides)
    alone = [build(case, [s], **overrides) for s in seeds]
    opts = _optimizers(stacked)
    opts_alone = [_optimizers(a) for a in alone]
    state = _state(stacked, opts)
    for k, a in enumerate(alone):
        for name, t in _state(a, opts_alone[k]).items():
            assert torch.equal(state[name][k], t[0]), f"{name}: member {k} starts elsewhere"

    gen = torch.Generator().manual_seed(99)
    updates = torch.zeros(3, dtype=torch.long)
    updates_alone = [torch.zeros(1, dtype=torch.long) for _ in seeds]
    masks = [torch.ones(3, dtype=torch.bool)] * 3 + [torch.tensor([True, False, True])]
    for step, mask in enumerate(masks, start=1):
        batch, _ = make_batch(3, gen)
        noise = (torch.randn(3, BATCH, stacked.noise_dim, generator=gen) if stacked.noise_dim
                 else torch.empty(0))
        before = {n: t.clone() for n, t in _state(stacked, opts).items()}
        old_targets = [t.detach().clone() for _, t in stacked.targets()]
        losses = stacked_update(stacked, opts, batch, noise, updates, mask)
        after = _state(stacked, opts)
        # The soft update, written out: θ' ← θ' + τ (θ − θ') with the stepped θ, for the
        # members whose targets are due; the others' targets stay.
        rate = (stacked.due(updates, mask)["target"].float() * tau).view(-1, 1)
        for (online, target), old in zip(stacked.targets(), old_targets, strict=True):
            torch.testing.assert_close(target, old + rate * (online.detach() - old),
                                       rtol=1e-6, atol=1e-7)
        for k, a in enumerate(alone):
            if not mask[k]:
                for name, t in after.items():
                    assert torch.equal(t[k], before[name][k]), f"{name}: paused member {k} moved"
                continue
            one = {n: v[k:k + 1] for n, v in batch.items()}
            one_noise = noise[k:k + 1] if stacked.noise_dim else noise
            losses_alone = stacked_update(a, opts_alone[k], one, one_noise, updates_alone[k],
                                          torch.ones(1, dtype=torch.bool))
            assert set(losses_alone) == set(losses)
            for g, v in losses_alone.items():
                torch.testing.assert_close(losses[g][k], v[0], rtol=RTOL, atol=ATOL)
            if step in (1, 3, 4):
                for name, t in _state(a, opts_alone[k]).items():
                    torch.testing.assert_close(
                        after[name][k], t[0], rtol=RTOL, atol=1e-7,
                        msg=lambda m, n=name, k=k, s=step: f"{n}, member {k}, update {s}: {m}")
    if case == "td3":  # the delayed actor moved at update 2 only (and 4 for members 0, 2)
        assert opts["actor"].step_count.tolist() == [2.0, 1.0, 2.0]
        assert opts["critic"].step_count.tolist() == [4.0, 3.0, 4.0]


# -- 3. MaskedAdam ---------------------------------------------------------------------------

def _tensors(gen: torch.Generator, shapes: Sequence[tuple[int, ...]]) -> list[torch.Tensor]:
    """Standard normal tensors of ``shapes`` from ``gen``."""
    return [torch.randn(s, generator=gen) for s in shapes]


def test_masked_adam_matches_torch_adam_and_leaves_masked_members_untouched() -> None:
    """20 steps: all members on = ``torch.optim.Adam``; a per-member schedule = one Adam per
    member stepped only when on; a member left out (its gradient NaN) is untouched bitwise.
    """
    lr, k = 1e-2, 3
    shapes = [(k, 10), (k, 4, 5)]
    gen = torch.Generator().manual_seed(0)
    init = _tensors(gen, shapes)

    # All members on: torch.optim.Adam on the whole tensors.
    ours = [p.clone().requires_grad_() for p in init]
    ref = [p.clone().requires_grad_() for p in init]
    opt, torch_opt = MaskedAdam(ours, lr=lr), torch.optim.Adam(ref, lr=lr)
    for _ in range(20):
        for p, q, g in zip(ours, ref, _tensors(gen, shapes), strict=True):
            p.grad, q.grad = g.clone(), g.clone()
        opt.step(torch.ones(k, dtype=torch.bool))
        torch_opt.step()
    for i, (p, q) in enumerate(zip(ours, ref, strict=True)):
        st = torch_opt.state[q]
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(opt.exp_avg[i], st["exp_avg"], rtol=1e-6, atol=1e-8)
        torch.testing.assert_close(opt.exp_avg_sq[i], st["exp_avg_sq"], rtol=1e-6, atol=1e-10)
    assert opt.step_count.tolist() == [20.0] * k
    assert (ours[0] - init[0]).abs().max() > 0.1  # it did move

    # A per-member schedule: member k's rows are a torch Adam of their own, stepped when on.
    ours = [p.clone().requires_grad_() for p in init]
    ref_rows = [[p[m].clone().requires_grad_() for p in init] for m in range(k)]
    opt = MaskedAdam(ours, lr=lr)
    torch_opts = [torch.optim.Adam(rows, lr=lr) for rows in ref_rows]
    masks = torch.rand(20, k, generator=gen) < 0.6
    masks[:, 1] = torch.arange(20) % 3 == 0  # member 1 mostly left out
    masks[0] = torch.tensor([True, False, True])  # member 1 left out before its first step
    for mask in masks:
        grads = _tensors(gen, shapes)
        for p, g in zip(ours, grads, strict=True):
            p.grad = torch.where(mask.view(-1, *[1] * (g.dim() - 1)), g, float("nan"))
        before = ([p.detach().clone() for p in ours], [m.clone() for m in opt.exp_avg],
                  [v.clone() for v in opt.exp_avg_sq], opt.step_count.clone())
        opt.step(mask)
        for m in range(k):
            if mask[m]:
                for row, g in zip(ref_rows[m], grads, strict=True):
                    row.grad = g[m].clone()
                torch_opts[m].step()
                continue
            for now, then in zip((*ours, *opt.exp_avg, *opt.exp_avg_sq),
                                 (*before[0], *before[1], *before[2]), strict=True):
                assert torch.equal(now[m], then[m]), f"member {m} moved while left out"
            assert opt.step_count[m] == before[3][m]
    for t in (*ours, *opt.exp_avg, *opt.exp_avg_sq):
        assert torch.isfinite(t).all(), "a left-out member's NaN gradient leaked in"
    for m in range(k):
        assert opt.step_count[m] == masks[:, m].sum()
        for i, row in enumerate(ref_rows[m]):
            st = torch_opts[m].state[row]
            torch.testing.assert_close(ours[i][m], row, rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(opt.exp_avg[i][m], st["exp_avg"], rtol=1e-6, atol=1e-8)
            torch.testing.assert_close(opt.exp_avg_sq[i][m], st["exp_avg_sq"], rtol=1e-6,
                                       atol=1e-10)

