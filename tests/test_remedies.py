"""The learner-side remedies (docs/remedies.md) against hand-computed references.

- Each remedy's losses and gradients, member by member, equal a plain-torch computation
  of its formula on the same parameters, batch and draws (``reference``: the networks
  rebuilt from a member's flat row with ``F.linear`` / ``F.layer_norm``, the losses
  written out from the papers' equations), for every algorithm it applies to.
- LayerNorm inside stacked networks is K-independent bit for bit (values and gradients).
- With every remedy at its default the layout, the hash and the losses are the plain ones;
  a remedy that is on but cannot act (a clip range nothing leaves) changes no bit.
- Population members still learn bit for bit what they learn alone with each remedy on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import Any

import pytest
import torch
from mlflow.tracking import MlflowClient
from torch.distributions import Normal
from torch.distributions.transforms import TanhTransform
from torch.nn import functional as F

from harness.config import REMEDY_DEFAULTS, make_config
from harness.health.rules import step_reward_floor
from harness.training.algos import LEARNERS, Learner
from harness.training.algos.base import Batch
from harness.training.ensemble import MEMBER_BLOCK, EnsembleMLP, member_generators
from harness.training.runner import train, train_population

OBS, ACT, BATCH = 12, 6, 16
RTOL, ATOL = 1e-5, 1e-5
ALGOS = ["ddpg", "td3", "sac"]
# Each remedy alone, as config overrides (bc_fade needs bc_alpha), and all at once.
REMEDIES: dict[str, dict[str, Any]] = {
    "layernorm": {"critic_norm": "layernorm"},
    "bc": {"bc_alpha": 2.5},
    "bc_fade": {"bc_alpha": 2.5, "bc_fade": True},
    "target_clip": {"target_clip": True},
    "bootstrap_guide": {"bootstrap_guide": True},
}
ALL_ON = {k: v for r in REMEDIES.values() for k, v in r.items()}
# Members that differ where the remedies read per-member values: the reward subset and
# return cap (target_clip's range), the seed, and (set in the tests) the blend rate.
MEMBERS = [{"seed": 0, "reward": "all"},
           {"seed": 1, "reward": "energy_time", "env_options": {"max_return": 50.0}},
           {"seed": 2, "reward": "all"}]


# -- building learners and data -------------------------------------------------------------

def build(algo: str, members: Sequence[dict[str, Any]] = MEMBERS, **overrides: Any) -> Learner:
    """A learner of ``algo`` with one member per entry (smoke-profile networks)."""
    configs = [make_config(algo, "smoke", **m, **overrides) for m in members]
    return LEARNERS[algo](configs, obs_dim=OBS, act_dim=ACT, device="cpu",
                          gens=member_generators([c.seed for c in configs], "cpu"))


def perturb(learner: Learner, gen: torch.Generator) -> None:
    """Move every network and target apart (LayerNorm gains off 1, biases off 0 too)."""
    with torch.no_grad():
        nets = [m for m in (getattr(learner, n, None) for n in ("actor", "critic", "value"))
                if isinstance(m, EnsembleMLP)]
        for net in nets:
            net.flat.add_(0.2 * torch.randn(net.flat.shape, generator=gen))
        for online, target in learner.targets():
            target.copy_(online + 0.2 * torch.randn(online.shape, generator=gen))


def make_batch(k: int, gen: torch.Generator, reward_scale: float = 1.0) -> Batch:
    """A member-first batch with the guide's action at s' (some transitions terminated)."""
    return {
        "obs": torch.randn(k, BATCH, OBS, generator=gen),
        "action": torch.rand(k, BATCH, ACT, generator=gen) * 2 - 1,
        "reward": torch.randn(k, BATCH, generator=gen) * reward_scale,
        "terminated": (torch.rand(k, BATCH, generator=gen) < 0.3).float(),
        "next_obs": torch.randn(k, BATCH, OBS, generator=gen),
        "next_guide": torch.rand(k, BATCH, ACT, generator=gen) * 2 - 1,
    }


# -- the reference: networks from a flat row, losses from the formulas -----------------------

def net(row: torch.Tensor, dims: Sequence[int], norm: bool, copy: int,
        x: torch.Tensor) -> torch.Tensor:
    """The MLP of one member's flat ``row`` (copy ``copy``) on ``x [B, in]``.

    Read with its own offsets: per layer the weight ``[in, out]`` (x @ W), the bias, and
    after a hidden layer's bias (``norm``) the LayerNorm's gain and bias; each copy a whole
    number of MEMBER_BLOCKs. Linear → LayerNorm → ReLU, as RLPD's critic.
    """
    hidden = sum(dims[1:-1])
    used = sum(i * o + o for i, o in pairwise(dims)) + (2 * hidden if norm else 0)
    per_copy = math.ceil(used / MEMBER_BLOCK) * MEMBER_BLOCK
    p, off, h = row[copy * per_copy:(copy + 1) * per_copy], 0, x
    for n, (i, o) in enumerate(pairwise(dims)):
        w = p[off:off + i * o].view(i, o)
        b = p[off + i * o:off + i * o + o]
        off += i * o + o
        h = F.linear(h, w.T, b)
        if n < len(dims) - 2:
            if norm:
                h = F.layer_norm(h, (o,), p[off:off + o], p[off + o:off + 2 * o], eps=1e-5)
                off += 2 * o
            h = F.relu(h)
    return h


def feasible_range(learner: Learner, k: int) -> tuple[float, float]:
    """target_clip's range of member k: the worst step reward / (1 − γ) to the return cap,
    for SAC's soft values the cap raised by the largest entropy bonus α_max |A| log 2 / (1 − γ)
    and no floor (docs/remedies.md)."""
    c = learner.configs[k]
    cap = float(c.env_options.get("max_return", 200.0))
    if c.algo == "sac":
        alpha = (c.alpha_max or 10 * c.alpha_init) if c.sac_alpha == "tuned" else c.alpha_init
        return -math.inf, cap + alpha * ACT * math.log(2) / (1 - c.gamma)
    return step_reward_floor(c.reward) / (1 - c.gamma), cap


def reference(learner: Learner, k: int, batch: Batch, noise: torch.Tensor,
              clipped: list[torch.Tensor] | None = None
              ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Member k's critic and actor losses and their gradients (w.r.t. its flat rows),
    computed with plain torch from the formulas; ``clipped`` collects the unclipped
    targets (to check the clip bites)."""
    c, lrn = learner.configs[k], learner
    norm = c.critic_norm == "layernorm"
    gamma, h = c.gamma, c.hidden
    o, a, r, d, o2, g = (batch[n][k] for n in ("obs", "action", "reward", "terminated",
                                               "next_obs", "next_guide"))
    actor = lrn.actor.flat[k].detach().clone().requires_grad_()
    critic = lrn.critic.flat[k].detach().clone().requires_grad_()
    actor_dims, q_dims = [OBS, h, h, lrn.actor.dims[-1]], [OBS + ACT, h, h, 1]

    def q(row: torch.Tensor, copy: int, s: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return net(row, q_dims, norm, copy, torch.cat([s, act], -1)).squeeze(-1)

    lo, hi = feasible_range(learner, k)

    def clip(y: torch.Tensor) -> torch.Tensor:
        if clipped is not None:
            clipped.append(y)
        return y.clamp(lo, hi) if c.target_clip else y

    def bc(q_pi: torch.Tensor, a_pi: torch.Tensor) -> torch.Tensor:
        if c.bc_alpha is None:
            return -q_pi.mean()
        lam = c.bc_alpha / q_pi.abs().mean().detach()  # TD3+BC, Fujimoto & Gu 2021
        w = 1.0 - float(learner.rate[k]) if c.bc_fade else 1.0
        return -lam * q_pi.mean() + w * F.mse_loss(a_pi, a)

    critic_params = [critic]
    if c.algo in ("ddpg", "td3"):
        copies = 1 if c.algo == "ddpg" else 2
        with torch.no_grad():
            a_t, q_t = lrn.actor_target[k], lrn.critic_target[k]
            a2 = torch.tanh(net(a_t, actor_dims, False, 0, o2))
            if c.algo == "td3":
                a2 = (a2 + (noise[k] * 0.2).clamp(-0.5, 0.5)).clamp(-1, 1)
            nq = torch.stack([q(q_t, i, o2, a2) for i in range(copies)]).min(0).values
            if c.bootstrap_guide:  # IBRL: the better of the two proposals
                nq_g = torch.stack([q(q_t, i, o2, g) for i in range(copies)]).min(0).values
                nq = torch.maximum(nq, nq_g)
            y = clip(r + gamma * (1 - d) * nq)
        critic_loss = sum(((q(critic, i, o, a) - y) ** 2).mean() for i in range(copies))
        a_pi = torch.tanh(net(actor, actor_dims, False, 0, o))
        actor_loss = bc(q(critic.detach(), 0, o, a_pi), a_pi)
    else:
        value = lrn.value.flat[k].detach().clone().requires_grad_()
        critic_params.append(value)
        v_dims = [OBS, h, h, 1]
        alpha = float(lrn.log_alpha[k].exp())
        eps_v, eps_pi = noise[k].chunk(2, -1)
        q_fixed = lrn.critic_target[k] if c.sac_target_q else critic.detach()

        def min_q(row: torch.Tensor, s: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
            return torch.minimum(q(row, 0, s, act), q(row, 1, s, act))

        def policy(row: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, ...]:
            loc, raw = net(row, actor_dims, False, 0, o).chunk(2, -1)
            scale = (F.softplus(raw + math.log(math.expm1(0.99))) + 0.01).clamp_min(1e-4)
            u = loc + scale * eps
            act = torch.tanh(u)
            logp = (Normal(loc, scale).log_prob(u)
                    - TanhTransform().log_abs_det_jacobian(u, act)).sum(-1)
            return act, logp, loc

        with torch.no_grad():
            nv = net(lrn.value_target[k], v_dims, norm, 0, o2).squeeze(-1)
            if c.bootstrap_guide:
                nv = torch.maximum(nv, min_q(q_fixed, o2, g))
            y = clip(r + gamma * (1 - d) * nv)
            a_v, logp_v, _ = policy(actor.detach(), eps_v)
            v_target = clip(min_q(q_fixed, o, a_v) - alpha * logp_v)
        half = BATCH // 2
        q_pred = torch.cat([q(critic, 0, o[:half], a[:half]), q(critic, 1, o[half:], a[half:])])
        v = net(value, v_dims, norm, 0, o).squeeze(-1)
        critic_loss = ((q_pred - y) ** 2).mean() + ((v - v_target) ** 2).mean()
        a_pi, logp, loc = policy(actor, eps_pi)
        q_pi = min_q(critic.detach(), o, a_pi)
        actor_loss = (alpha * logp).mean() + bc(q_pi, torch.tanh(loc))
    grads = dict(zip(["critic", "value"], torch.autograd.grad(critic_loss, critic_params),
                     strict=False))
    grads["actor"] = torch.autograd.grad(actor_loss, actor)[0]
    return {"critic": critic_loss.detach(), "actor": actor_loss.detach()}, grads


def ours(learner: Learner, batch: Batch,
         noise: torch.Tensor) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The learner's ``[K]`` critic and actor losses and its gradients per network."""
    losses = learner.losses(batch, noise, ["critic", "actor"])
    for p in learner.parameters():
        p.grad = None
    (losses["critic"].sum() + losses["actor"].sum()).backward()
    nets = {"critic": learner.critic, "actor": learner.actor}
    if hasattr(learner, "value"):
        nets["value"] = learner.value
    grads = {n: m.flat.grad for n, m in nets.items()}
    return {n: v.detach() for n, v in losses.items()}, grads


def setup(algo: str, overrides: dict[str, Any], reward_scale: float = 1.0
          ) -> tuple[Learner, Batch, torch.Tensor]:
    """A perturbed learner of MEMBERS with ``overrides``, distinct blend rates, a batch and
    the update's standard normals."""
    gen = torch.Generator().manual_seed(7)
    learner = build(algo, **overrides)
    perturb(learner, gen)
    learner.rate = torch.tensor([0.25, 0.7, 0.0])
    batch = make_batch(learner.k, gen, reward_scale)
    noise = torch.randn(learner.k, BATCH, learner.noise_dim, generator=gen)
    return learner, batch, noise


# -- 1. each remedy's math ------------------------------------------------------------------

@pytest.mark.parametrize("remedy", [*REMEDIES, "all", "none"])
@pytest.mark.parametrize("algo", ALGOS)
def test_losses_and_gradients_equal_the_hand_computed_reference(algo: str, remedy: str) -> None:
    overrides = {"all": ALL_ON, "none": {}, **REMEDIES}[remedy]
    # Rewards large enough that the clip bites at both ends where there are ends.
    learner, batch, noise = setup(algo, overrides, reward_scale=800.0)
    mine, my_grads = ours(learner, batch, noise)
    for k in range(learner.k):
        unclipped: list[torch.Tensor] = []
        theirs, their_grads = reference(learner, k, batch, noise, unclipped)
        for group in ("critic", "actor"):
            torch.testing.assert_close(mine[group][k], theirs[group], rtol=RTOL, atol=ATOL,
                                       msg=lambda m, g=group, k=k: f"member {k} {g} loss: {m}")
        for name, grad in their_grads.items():
            # float32 sums in another order: absolute slack in units of the largest entry
            scale = float(grad.abs().max())
            torch.testing.assert_close(my_grads[name][k, :grad.numel()], grad, rtol=RTOL,
                                       atol=ATOL * max(scale, 1.0),
                                       msg=lambda m, n=name, k=k: f"member {k} {n}: {m}")
        if learner.target_clip:  # the clip acted: some targets were outside the range
            lo, hi = feasible_range(learner, k)
            ys = torch.cat(unclipped)
            assert (ys > hi).any() and (lo == -math.inf or (ys < lo).any())


@pytest.mark.parametrize("algo", ALGOS)
def test_bootstrap_guide_changes_the_target_only_through_the_guides_proposal(algo: str) -> None:
    # The guide's proposal moves the critic loss; a proposal equal to the target policy's
    # (DDPG: g(s') = μ'(s')) leaves it bit for bit.
    learner, batch, noise = setup(algo, REMEDIES["bootstrap_guide"])
    plain = build(algo)
    plain.load_state_dict(learner.state_dict())
    base = ours(plain, batch, noise)[0]["critic"]
    assert not torch.equal(ours(learner, batch, noise)[0]["critic"], base)
    # A guide whose proposal is worth nothing more is never taken: DDPG's g(s') = μ'(s').
    if algo == "ddpg":
        same = dict(batch, next_guide=learner.actor.apply_flat(learner.actor_target,
                                                               batch["next_obs"]))
        assert torch.equal(ours(learner, same, noise)[0]["critic"], base)


def test_bc_fade_weighs_the_term_by_the_guides_share() -> None:
    # Rate 1 (the policy alone): the faded loss is TD3+BC's without its BC term, i.e.
    # −λ mean Q; rate 0: the full term.
    learner, batch, noise = setup("td3", REMEDIES["bc_fade"])
    full = build("td3", bc_alpha=2.5)
    full.load_state_dict(learner.state_dict())
    learner.rate = torch.tensor([1.0, 0.0, 1.0])
    faded, _ = ours(learner, batch, noise)
    plain, _ = ours(full, batch, noise)
    assert torch.equal(faded["actor"][1], plain["actor"][1])
    q_pi = learner.critic.apply_flat(learner.critic.first_copy(learner.critic.flat.detach()),
                                     torch.cat([batch["obs"], learner.actor(batch["obs"])], -1))
    q_pi = q_pi.squeeze(-1).detach()
    torch.testing.assert_close(faded["actor"][[0, 2]], -2.5 * q_pi.mean(-1)[[0, 2]]
                               / q_pi.abs().mean(-1)[[0, 2]], rtol=RTOL, atol=ATOL)


# -- 2. LayerNorm in stacked networks ---------------------------------------------------------

@pytest.mark.parametrize("hidden", [16, 64, 100])
@pytest.mark.parametrize("batch", [6, 8, 37])
def test_layernorm_member_is_bitwise_the_same_whatever_k(hidden: int, batch: int) -> None:
    seeds = [4, 5, 6, 7, 8]
    alone = EnsembleMLP(1, OBS + ACT, 1, hidden, member_generators([6], "cpu"), copies=2,
                        norm=True)
    stacked = EnsembleMLP(len(seeds), OBS + ACT, 1, hidden, member_generators(seeds, "cpu"),
                          copies=2, norm=True)
    gen = torch.Generator().manual_seed(hidden + batch)
    with torch.no_grad():  # gains and biases off 1 and 0, the same for member 6 in both
        stacked.flat.add_(0.3 * torch.randn(stacked.flat.shape, generator=gen))
        alone.flat.copy_(stacked.flat[2:3])
    x = torch.randn(len(seeds), batch, OBS + ACT, generator=gen) * 3
    out_k, out_1 = stacked(x), alone(x[2:3])
    assert torch.equal(out_k[2], out_1[0])
    out_k.pow(2).sum().backward()
    out_1.pow(2).sum().backward()
    assert stacked.flat.grad is not None and alone.flat.grad is not None
    assert torch.equal(stacked.flat.grad[2], alone.flat.grad[0])


def test_layernorm_starts_as_nn_layernorm_on_the_plain_networks_weights() -> None:
    # Gains 1, biases 0, and the linear layers draw what the plain network draws.
    gens = member_generators([3, 9], "cpu")
    plain = EnsembleMLP(2, OBS, 1, 16, member_generators([3, 9], "cpu"))
    normed = EnsembleMLP(2, OBS, 1, 16, gens, norm=True)
    for (w, b), (wn, bn) in zip(plain.layers(plain.flat), normed.layers(normed.flat),
                                strict=True):
        assert torch.equal(w, wn) and torch.equal(b, bn)
    norms = normed.norms(normed.flat)
    assert len(norms) == 2 and plain.norms(plain.flat) == []
    for gain, shift in norms:
        assert torch.equal(gain, torch.ones_like(gain))
        assert torch.equal(shift, torch.zeros_like(shift))
    assert normed.per_copy % MEMBER_BLOCK == 0


@pytest.mark.parametrize("algo", ALGOS)
def test_critic_norm_normalises_every_critic_and_no_actor(algo: str) -> None:
    learner = build(algo, critic_norm="layernorm")
    assert learner.critic.norm and not learner.actor.norm
    assert getattr(learner, "value", learner.critic).norm
    plain = build(algo)
    extra = 2 * 2 * learner.hidden  # two hidden layers × (gain, bias)
    assert learner.critic._used == plain.critic._used + extra


# -- 3. every remedy at its default is the plain learner --------------------------------------

@pytest.mark.parametrize("algo", ALGOS)
def test_remedies_at_their_defaults_change_nothing(algo: str) -> None:
    explicit = build(algo, **REMEDY_DEFAULTS)
    plain = build(algo)
    assert [c.config_hash() for c in explicit.configs] == [c.config_hash() for c in plain.configs]
    assert {n: t.shape for n, t in explicit.state_dict().items()} == \
        {n: t.shape for n, t in plain.state_dict().items()}
    gen = torch.Generator().manual_seed(1)
    batch = make_batch(3, gen)
    noise = torch.randn(3, BATCH, plain.noise_dim, generator=gen)
    a, ga = ours(explicit, batch, noise)
    b, gb = ours(plain, batch, noise)
    assert all(torch.equal(a[n], b[n]) for n in a) and all(torch.equal(ga[n], gb[n]) for n in ga)


@pytest.mark.parametrize("algo", ALGOS)
def test_a_clip_range_nothing_leaves_changes_no_bit(algo: str) -> None:
    # target_clip on, every target inside the range: the clamp is the identity, bit for bit.
    learner, batch, noise = setup(algo, {})
    clipped = build(algo, target_clip=True)
    clipped.load_state_dict(learner.state_dict())
    clipped.rate = learner.rate
    a, ga = ours(learner, batch, noise)
    b, gb = ours(clipped, batch, noise)
    assert all(torch.equal(a[n], b[n]) for n in a) and all(torch.equal(ga[n], gb[n]) for n in ga)


# -- 4. a member learns what it learns alone, with each remedy on ----------------------------

def _curve(uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key)]


# bc_fade runs bc_alpha's path and reads the per-member rate: bc alone adds nothing here.
@pytest.mark.slow
@pytest.mark.parametrize("remedy", [r for r in REMEDIES if r != "bc"])
@pytest.mark.parametrize("algo", ALGOS)
def test_a_member_learns_exactly_what_it_learns_alone_with_the_remedy(
        store: str, algo: str, remedy: str) -> None:
    configs = [make_config(algo, "smoke", strategy=s, reward=r, seed=seed, episodes=3,
                           **REMEDIES[remedy])
               for s, r, seed in (("dynamic", "all", 0), ("random", "all", 1),
                                  ("dynamic", "energy_time", 2))]
    together = train_population(configs, experiment="together")
    assert [r.status for r in together] == ["FINISHED"] * 3
    for config, member in zip(configs, together, strict=True):
        alone = train(config, experiment="alone")
        for key in ("episode/return", "loss/critic", "loss/actor", "eval/return"):
            curve = _curve(store, member.run_id, key)
            assert curve, key  # the learner updated (and was evaluated)
            assert curve == _curve(store, alone.run_id, key), key
