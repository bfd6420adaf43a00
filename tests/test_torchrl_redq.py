"""torchrl-redq: REDQ's ensemble-min target (TorchRL's REDQLoss) as a population learner.

- Each member's critic subset S is drawn from its own generator: two seeds draw different
  subsets; a member's subsets are the same alone (K = 1) and among others (K = 3), and a
  paused member draws none; S is a uniformly random M-subset of the N critics.
- The critic target is the min over S, recomputed from first principles (plain
  ``F.linear`` over the members' flat rows): the critic, actor and α losses to 1e-6; a
  subset disjoint from S, or the whole ensemble, gives another critic loss.
- K = 3 stacked equals three solo runs (four updates, one with a member paused), each
  update's groups the critic, actor and α.
- A short population on the UR5 env finishes with finite losses (``Trainer.fresh``,
  ``harness run`` in a fresh process), and a stopped one resumes to the uninterrupted
  curves.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
import torch
import torch.nn.functional as F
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
from harness.training.algos import LEARNERS
from harness.training.algos.torchrl_redq import (
    REDQ_ENSEMBLE,
    REDQ_SUBSET,
    SUBSET,
    subset_from_normals,
)
from harness.training.ensemble import member_generators, per_member

ALGO = "torchrl-redq"
N, M = REDQ_ENSEMBLE, REDQ_SUBSET
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


def build(seeds: list[int], **overrides: Any) -> Any:
    configs = [make_config(ALGO, "smoke", seed=s, batch_size=BATCH, **overrides) for s in seeds]
    return LEARNERS[ALGO](configs, obs_dim=OBS, act_dim=ACT, device="cpu",
                          gens=member_generators(seeds, "cpu"))


def _subsets(learner: Any, gens: list[torch.Generator], active: list[bool]) -> torch.Tensor:
    """One update's subsets ``[K, M]``, drawn as the loop draws an update's noise."""
    noise = per_member(gens, active, (BATCH, learner.noise_dim), "cpu")
    td = learner.batch_td(make_batch(len(gens), torch.Generator().manual_seed(0)), noise)
    rows = td.get(SUBSET)
    assert bool((rows == rows[:, :1]).all())  # every row of a member holds its subset
    return rows[:, 0]


def test_each_member_draws_its_own_subsets() -> None:
    seeds = {1: [3], 3: [5, 3, 11], 0: [5]}  # 0: seed 5 alone
    learners = {k: build(s) for k, s in seeds.items()}
    gens = {k: list(member_generators(s, "cpu")) for k, s in seeds.items()}
    for k, learner in learners.items():  # as the learner's construction did (one draw each)
        for g in gens[k]:
            learner._seed(g)
    alone, among, other, five, five_alone = [], [], [], [], []
    for update in range(8):
        alone.append(_subsets(learners[1], gens[1], [True])[0])
        paused = update == 4  # member 0 (seed 5) paused: it draws nothing
        rows = _subsets(learners[3], gens[3], [not paused, True, True])
        among.append(rows[1])
        other.append(rows[2])
        if not paused:
            five.append(rows[0])
            five_alone.append(_subsets(learners[0], gens[0], [True])[0])
    for s in alone + other:
        assert s.tolist() == sorted(set(s.tolist())) and len(s) == M
        assert 0 <= int(s.min()) and int(s.max()) < N
    # seed 3's subsets: the same alone and at position 1 of 3; seed 11's not the same
    assert torch.equal(torch.stack(alone), torch.stack(among))
    assert not torch.equal(torch.stack(alone), torch.stack(other))
    assert torch.equal(torch.stack(five), torch.stack(five_alone))  # the pause drew nothing


def test_a_subset_is_a_uniformly_random_m_subset() -> None:
    z = torch.randn(9000, N, generator=torch.Generator().manual_seed(7))
    counts: dict[tuple[int, ...], int] = {}
    for row in subset_from_normals(z, N, M).tolist():
        counts[tuple(row)] = counts.get(tuple(row), 0) + 1
    assert set(counts) == set(itertools.combinations(range(N), M))  # all 45, none else
    expected = 9000 / math.comb(N, M)  # 200 each; ±5 standard deviations
    assert all(abs(c - expected) < 5 * math.sqrt(expected) for c in counts.values()), counts
    assert subset_from_normals(torch.zeros(N), N, M).tolist() == list(range(M))


# -- the target, from first principles ------------------------------------------------------

def _layers(learner: Any, block: str, k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Member k's (weight [(N,) out, in], bias [(N,) out]) per layer of block ``block``."""
    leaves = [v[k] for _, v in learner.layout.views(block)]
    return list(zip(leaves[0::2], leaves[1::2], strict=True))


def _mlp(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor) -> torch.Tensor:
    for n, (w, b) in enumerate(layers):
        x = F.linear(x, w, b)
        x = torch.relu(x) if n < len(layers) - 1 else x
    return x


def _critic(layers: list[tuple[torch.Tensor, torch.Tensor]], i: int, obs: torch.Tensor,
            act: torch.Tensor) -> torch.Tensor:
    """Critic i of an ensemble's layers on (obs, act): [B]."""
    return _mlp([(w[i], b[i]) for w, b in layers], torch.cat([obs, act], -1)).squeeze(-1)


def _policy(learner: Any, k: int, obs: torch.Tensor, eps: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Member k's reparameterised sample tanh(μ + ε σ) and its log π: NormalParamExtractor's
    σ = softplus(x + softplus⁻¹(1 − 0.01)) + 0.01 (at least 1e-4); tanh's log-Jacobian
    log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u))."""
    loc, raw = _mlp(_layers(learner, "actor_network_params", k), obs).chunk(2, -1)
    scale = (F.softplus(raw + math.log(math.expm1(0.99))) + 0.01).clamp_min(1e-4)
    u = loc + eps * scale
    log_prob = torch.distributions.Normal(loc, scale).log_prob(u) \
        - 2 * (math.log(2) - u - F.softplus(-2 * u))
    return torch.tanh(u), log_prob.sum(-1)


def _reference(learner: Any, k: int, batch: dict[str, torch.Tensor], noise: torch.Tensor,
               subset: list[int], alpha: float, gamma: float) -> dict[str, torch.Tensor]:
    """Member k's REDQ losses with target subset ``subset`` (TorchRL's REDQ: ensemble-mean
    actor loss, the α loss over both samples' log π, l2 critic loss over N × B)."""
    obs, act, nxt = batch["obs"][k], batch["action"][k], batch["next_obs"][k]
    eps, eps_next = noise[k, :, :ACT], noise[k, :, ACT:2 * ACT]
    online = _layers(learner, "qvalue_network_params", k)
    target = _layers(learner, "target_qvalue_network_params", k)
    a_next, logp_next = _policy(learner, k, nxt, eps_next)
    q_next = torch.stack([_critic(target, j, nxt, a_next) for j in subset])
    y = batch["reward"][k] + gamma * (1 - batch["terminated"][k]) * \
        (q_next - alpha * logp_next).min(0).values
    q_data = torch.stack([_critic(online, i, obs, act) for i in range(N)])
    a_pi, logp_pi = _policy(learner, k, obs, eps)
    q_pi = torch.stack([_critic(online, i, obs, a_pi) for i in range(N)])
    target_entropy = -float(ACT)
    return {"critic": ((q_data - y) ** 2).mean(),
            "actor": (alpha * logp_pi - q_pi).mean(),
            "alpha": (-alpha * (torch.cat([logp_pi, logp_next]) + target_entropy)).mean()}


def test_the_target_is_the_min_over_the_members_subset() -> None:
    gen = torch.Generator().manual_seed(2024)
    learner = build([3, 8], gamma=0.9)
    with torch.no_grad():  # targets away from the online critics, α per member
        for online, target in learner.targets():
            target.copy_(online + 0.2 * torch.randn(online.shape, generator=gen))
        learner._log_alpha().copy_(torch.tensor([0.4, 1.3]).log())
    batch = make_batch(2, gen)
    noise = torch.randn(2, BATCH, learner.noise_dim, generator=gen)
    subsets = learner.batch_td(batch, noise).get(SUBSET)[:, 0].tolist()
    assert subsets[0] != subsets[1]  # (for these draws) the two members' S differ
    losses = learner.losses(batch, noise, ["critic", "actor", "alpha"])
    for k, alpha in enumerate([0.4, 1.3]):
        with torch.no_grad():
            want = _reference(learner, k, batch, noise, subsets[k], alpha, 0.9)
        for g, v in want.items():
            torch.testing.assert_close(losses[g][k], v, **TOL, msg=lambda m, g=g: f"{g}: {m}")
        # A subset disjoint from S, or the whole ensemble, gives another critic loss.
        others = [list(o) for o in itertools.combinations(range(N), M)
                  if not set(o) & set(subsets[k])] + [list(range(N))]
        for other in others:
            with torch.no_grad():
                alt = _reference(learner, k, batch, noise, other, alpha, 0.9)["critic"]
            assert abs(float(alt) - float(losses["critic"][k].detach())) > 1e-4, other


# -- member = alone -------------------------------------------------------------------------

def test_three_stacked_members_are_three_solo_runs() -> None:
    stacked, _ = assert_stacked_members_are_solo_runs(
        build, [5, 11, 17], {"lr": 3e-3, "tau": 0.2, "alpha_min": 0.5},
        expect_groups={"critic", "actor", "alpha"})
    # α stayed inside [alpha_min, ∞) (the learner's clamp after each α step)
    assert bool((stacked._log_alpha() >= math.log(0.5) - 1e-7).all())


# -- real training ----------------------------------------------------------------------------

@pytest.mark.slow
def test_a_short_population_trains_with_finite_losses() -> None:
    assert_short_population_trains(ALGO, ("loss_critic", "loss_actor", "td_error", "q_policy",
                                          "entropy"))


@pytest.mark.slow
def test_harness_run_trains_redq_in_a_fresh_process(store: str) -> None:
    assert_harness_run_trains(store, ALGO)


@pytest.mark.slow
def test_a_stopped_redq_population_resumes_exactly(store: str) -> None:
    assert_stopped_population_resumes_exactly(
        store, members(ALGO, episodes=4, checkpoint_every=2),
        ("episode/return", "loss/critic", "loss/actor", "learner/td_error", "eval/return"))
