"""The ``torchrl-*`` learners: K members of a TorchRL LossModule trained in one vmap.

- With the native learner's parameters copied in, the first update's losses, gradients
  and diagnostics, and the greedy and exploratory actions, are the native learner's to
  1e-6, member by member (same batch, same noise).
- K = 3 stacked equals three solo torchrl runs on the same batches (four updates, the
  last with a member paused, which must not move at all, Adam moments included).
- A short population on the UR5 env finishes with finite losses (``Trainer.fresh``, and
  ``harness run`` in a fresh process), and a stopped population resumes to the
  uninterrupted curves.

Tiny networks (the smoke profile's width 16). The batch, the update and the checks these
share with the REDQ and CrossQ tests are ``tests/torchrl_support.py``'s.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
from torchrl_support import (
    ACT,
    BATCH,
    OBS,
    TOL,
    assert_harness_run_trains,
    assert_short_population_trains,
    assert_stacked_members_are_solo_runs,
    assert_stopped_population_resumes_exactly,
    make_batch,
    members,
)

from harness.config import make_config
from harness.training.algos import LEARNERS, Learner
from harness.training.algos.torchrl_loss import TorchRLLearner
from harness.training.ensemble import EnsembleMLP, member_generators

# case → (native algo, config overrides); SAC with α tuned (the α loss compared too) and
# with the target Q-critics of sac_target_q.
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "ddpg": ("ddpg", {}), "td3": ("td3", {}), "sac": ("sac", {"sac_alpha": "tuned"}),
    "sac-target_q": ("sac", {"sac_target_q": True}),
}
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


def build(algo: str, seeds: list[int], **overrides: Any) -> Learner:
    configs = [make_config(algo, "smoke", seed=s, **overrides) for s in seeds]
    return LEARNERS[algo](configs, obs_dim=OBS, act_dim=ACT, device="cpu",
                          gens=member_generators(seeds, "cpu"))


def _pairs(native: Any, case: str) -> list[tuple[str, EnsembleMLP, torch.Tensor]]:
    """(torchrl block, native network, native flat tensor) of each copied network."""
    algo, fields = CASES[case]
    if algo == "ddpg":
        return [("actor_network_params", native.actor, native.actor.flat),
                ("target_actor_network_params", native.actor, native.actor_target),
                ("value_network_params", native.critic, native.critic.flat),
                ("target_value_network_params", native.critic, native.critic_target)]
    if algo == "td3":
        return [("actor_network_params", native.actor, native.actor.flat),
                ("target_actor_network_params", native.actor, native.actor_target),
                ("qvalue_network_params", native.critic, native.critic.flat),
                ("target_qvalue_network_params", native.critic, native.critic_target)]
    pairs = [("actor_network_params", native.actor, native.actor.flat),
             ("qvalue_network_params", native.critic, native.critic.flat),
             ("value_network_params", native.value, native.value.flat),
             ("target_value_network_params", native.value, native.value_target)]
    if fields.get("sac_target_q"):
        pairs.append(("target_qvalue_network_params", native.critic, native.critic_target))
    return pairs


def _native_leaves(net: EnsembleMLP, flat: torch.Tensor) -> list[torch.Tensor]:
    """The native layers as TorchRL's leaves, member first: weight ``[K, (C,) out, in]``
    and bias ``[K, (C,) out]`` per layer (our layer computes x @ W + b, W = weight.T)."""
    k, c = flat.shape[0], net.copies
    out = []
    for w, b in net.layers(flat):
        w = w.reshape(k, c, *w.shape[1:]).transpose(-1, -2)
        b = b.reshape(k, c, -1)
        out += [w[:, 0], b[:, 0]] if c == 1 else [w, b]
    return out


def copy_native(native: Any, ours: TorchRLLearner, case: str) -> None:
    """Every network (and α) of ``native`` into ``ours``, member by member."""
    with torch.no_grad():
        for block, net, flat in _pairs(native, case):
            views = [v for _, v in ours.layout.views(block)]
            theirs = _native_leaves(net, flat.detach())
            assert [tuple(v.shape) for v in views] == [tuple(t.shape) for t in theirs], block
            for v, t in zip(views, theirs, strict=True):
                v.copy_(t)
        if hasattr(native, "log_alpha"):
            ours._log_alpha().copy_(native.log_alpha)


def perturb(native: Any, gen: torch.Generator) -> None:
    """Targets away from their online networks, α different per member."""
    with torch.no_grad():
        for online, target in native.targets():
            target.copy_(online + 0.1 * torch.randn(online.shape, generator=gen))
        if hasattr(native, "log_alpha"):
            native.log_alpha.copy_(torch.linspace(0.3, 1.2, native.k).log())


@pytest.mark.parametrize("case", list(CASES))
def test_the_first_update_is_the_native_learners(case: str) -> None:
    algo, fields = CASES[case]
    gen = torch.Generator().manual_seed(1234)
    native: Any = build(algo, [3, 8], **fields)
    perturb(native, gen)
    ours: Any = build(f"torchrl-{algo}", [3, 8], **fields)
    copy_native(native, ours, case)
    assert list(ours.groups()) == list(native.groups())
    assert ours.noise_dim == native.noise_dim
    batch = make_batch(2, gen)
    noise = torch.randn(2, BATCH, native.noise_dim, generator=gen) * (4.0 if algo == "td3" else 1)
    groups = list(native.groups())
    mine, theirs = ours.losses(batch, noise, groups), native.losses(batch, noise, groups)
    for g in groups:
        torch.testing.assert_close(mine[g], theirs[g], **TOL, msg=lambda m, g=g: f"{g}: {m}")
    for name, (group, value) in ours.stats.items():
        assert native.stats[name][0] == group
        torch.testing.assert_close(value, native.stats[name][1], **TOL)
    # Gradients, group by group, network by network, in the native layout's terms.
    pairs = {block: (net, flat) for block, net, flat in _pairs(native, case)}
    for g in groups:
        ours_params, native_params = ours.groups()[g], native.groups()[g]
        grads = torch.autograd.grad(mine[g].sum(), ours_params, retain_graph=True)
        want = torch.autograd.grad(theirs[g].sum(), native_params, retain_graph=True)
        for block, grad, ref, param in zip(ours.factory.groups[g].params, grads, want,
                                           native_params, strict=True):
            if block == "log_alpha":
                torch.testing.assert_close(grad[:, 0], ref, **TOL)
                continue
            net = pairs[block][0]
            assert pairs[block][1] is param
            got = [v for _, v in ours.layout.views(block, grad)]
            for n, (a, b) in enumerate(zip(got, _native_leaves(net, ref), strict=True)):
                where = f"{g} {block} leaf {n}"
                torch.testing.assert_close(a, b, **TOL, msg=lambda m, w=where: f"{w}: {m}")
    # Acting: the greedy action, and the exploratory one from the same normals.
    obs, eps = batch["obs"][:, :3], torch.randn(2, 3, ACT, generator=gen)
    with torch.no_grad():
        ours.sigma.copy_(torch.tensor([0.3, 0.7]))
        native.sigma.copy_(ours.sigma)
        torch.testing.assert_close(ours.greedy(obs), native.greedy(obs), **TOL)
        torch.testing.assert_close(ours.explore(obs, eps), native.explore(obs, eps), **TOL)
        torch.testing.assert_close(ours.explore_value(), native.explore_value(), **TOL)


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_three_stacked_members_are_three_solo_runs(algo: str) -> None:
    fields = {"lr": 3e-3, "tau": 0.2, "sac_alpha": "tuned", "alpha_min": 0.5}
    if algo != "sac":
        fields = {"lr": 3e-3, "tau": 0.2}
    _, opts = assert_stacked_members_are_solo_runs(
        lambda seeds, **f: build(f"torchrl-{algo}", seeds, **f), [5, 11, 17], fields)
    if algo == "td3":  # the delayed actor moved at updates 2 and 4 (member 1: 2 only)
        assert opts["actor"].step_count.tolist() == [2.0, 1.0, 2.0]


# -- real training ------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("algo", ["torchrl-ddpg", "torchrl-td3", "torchrl-sac"])
def test_a_short_population_trains_with_finite_losses(algo: str) -> None:
    assert_short_population_trains(algo, ("loss_critic", "loss_actor", "grad_critic",
                                          "td_error"))


@pytest.mark.slow
def test_harness_run_trains_a_torchrl_learner_in_a_fresh_process(store: str) -> None:
    assert_harness_run_trains(store, "torchrl-td3")


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["torchrl-td3", "torchrl-sac"])
def test_a_stopped_torchrl_population_resumes_exactly(store: str, algo: str) -> None:
    tuned = {"sac_alpha": "tuned"} if algo.endswith("sac") else {}
    assert_stopped_population_resumes_exactly(
        store, members(algo, episodes=4, checkpoint_every=2, **tuned),
        ("episode/return", "loss/critic", "loss/actor", "eval/return"))
