"""torchrl-crossq: CrossQ (TorchRL's CrossQLoss, BatchRenorm critics) as a population learner.

- The BatchRenorm statistics are the critic block's state: ``[K, S]`` rows in the
  learner's state_dict (so in checkpoints), in no optimiser group; the warm-up counter
  stops at ``warmup_steps`` (TorchRL's own keeps counting).
- The stacked losses equal a plain ``CrossQLoss``'s forward on member k's parameters and
  batch (and its running statistics after, those of the member's committed rows), to 1e-6,
  in the warm-up and after it (renormalised).
- K = 3 stacked equals three solo runs over seven updates (the actor and α every third),
  a paused member's parameters, Adam moments and BatchRenorm rows left bit for bit.
- The config refuses the learner-side remedies; a short population trains through
  ``runner.train`` and ``harness run`` (fresh process); a stopped one resumes to the
  uninterrupted curves (the statistics restored with the rest).
"""

from __future__ import annotations

from typing import Any

import pytest
import torch
from mlflow.tracking import MlflowClient
from pydantic import ValidationError
from torchrl_support import (
    ACT,
    BATCH,
    OBS,
    TOL,
    assert_harness_run_trains,
    assert_stacked_members_are_solo_runs,
    assert_stopped_population_resumes_exactly,
    make_batch,
    members,
    stacked_update,
)

from harness.config import LEARNER_REMEDIES, error_line, make_config
from harness.training.algos import LEARNERS
from harness.training.algos import torchrl_factories as factories
from harness.training.algos.torchrl_crossq import ADAM_BETAS, CrossQFactory
from harness.training.ensemble import member_generators
from harness.training.update import make_optimizers

ALGO = "torchrl-crossq"
WARMUP = 2  # a short BatchRenorm warm-up, so that the tests renormalise too
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


@pytest.fixture
def short_warmup(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(factories.FACTORIES, ALGO, lambda c: CrossQFactory(c, warmup=WARMUP))


def build(seeds: list[int], **overrides: Any) -> Any:
    configs = [make_config(ALGO, "smoke", seed=s, batch_size=BATCH, **overrides) for s in seeds]
    return LEARNERS[ALGO](configs, obs_dim=OBS, act_dim=ACT, device="cpu",
                          gens=member_generators(seeds, "cpu"))


def _state(learner: Any) -> dict[str, torch.Tensor]:
    return {n: t for n, t in learner.state_dict().items() if ".state." in n}


def test_the_statistics_are_state_not_parameters(short_warmup: None) -> None:
    learner = build([1, 2], policy_delay=5)  # TD3's field: not CrossQ's (nor in its hash)
    assert learner.delay == 3 and learner.targets() == []
    assert make_config(ALGO, "smoke", policy_delay=5).config_hash() == \
        make_config(ALGO, "smoke").config_hash()
    assert learner.adam_betas == {"critic": ADAM_BETAS, "actor": ADAM_BETAS}
    rows = _state(learner)
    assert sorted(rows) == ["layout.state.qvalue_network_params__float32",
                            "layout.state.qvalue_network_params__int64"]
    # three BatchRenorms on each of the 2 critics: mean and var (in 18 + 2 · 16 wide) and a
    # counter each, member first
    width = OBS + ACT + 2 * learner.hidden
    assert rows["layout.state.qvalue_network_params__float32"].shape == (2, 2 * 2 * width)
    assert rows["layout.state.qvalue_network_params__int64"].shape == (2, 2 * 3)
    grouped = [p for ps in learner.groups().values() for p in ps]
    assert not any(p is r for p in grouped for r in rows.values())
    gen = torch.Generator().manual_seed(0)
    opts, updates = make_optimizers(learner, 3e-3), torch.zeros(2, dtype=torch.long)
    for _ in range(5):
        stacked_update(learner, opts, make_batch(2, gen),
                       torch.randn(2, BATCH, learner.noise_dim, generator=gen), updates,
                       torch.ones(2, dtype=torch.bool))
    counters = _state(learner)["layout.state.qvalue_network_params__int64"]
    assert counters.tolist() == [[WARMUP] * 6] * 2  # held at the warm-up (5 forwards)
    assert opts["actor"].step_count.tolist() == [1.0, 1.0]  # at update 3 only


@pytest.mark.parametrize("forwards", [0, 4])  # in the warm-up; renormalised after it
def test_the_losses_are_plain_crossq_losses(short_warmup: None, forwards: int) -> None:
    gen = torch.Generator().manual_seed(7)
    learner = build([3, 8], gamma=0.9)
    opts, updates = make_optimizers(learner, 3e-3), torch.zeros(2, dtype=torch.long)
    for _ in range(forwards):  # moves the weights and the running statistics
        stacked_update(learner, opts, make_batch(2, gen),
                       torch.randn(2, BATCH, learner.noise_dim, generator=gen), updates,
                       torch.ones(2, dtype=torch.bool))
    with torch.no_grad():
        learner._log_alpha().copy_(torch.tensor([0.4, 1.3]).log())
    batch = make_batch(2, gen)
    noise = torch.randn(2, BATCH, learner.noise_dim, generator=gen)
    before = learner.layout.params().detach().clone()  # member k's, statistics included
    losses = learner.losses(batch, noise, ["critic", "actor", "alpha"])
    learner.after_step("critic", torch.ones(2, dtype=torch.bool))
    after = learner.layout.params().detach()
    td = learner.batch_td(batch, noise)
    for k, seed in enumerate([3, 8]):
        config = make_config(ALGO, "smoke", seed=seed, batch_size=BATCH, gamma=0.9)
        plain = CrossQFactory(config, warmup=WARMUP).make_loss(config, OBS, ACT)
        params = before[k].clone()
        with params.to_module(plain):
            out = plain(td[k].clone())
        for g, key in (("critic", "loss_qvalue"), ("actor", "loss_actor"),
                       ("alpha", "loss_alpha")):
            torch.testing.assert_close(losses[g][k], out[key], **TOL,
                                       msg=lambda m, g=g: f"{g}: {m}")
        stats = params.get("qvalue_network_params")
        for key, value in stats.items(True, True):
            if "running" in key[-1] or key[-1] == "num_batches_tracked":
                want = after.get(("qvalue_network_params", *key))[k]
                torch.testing.assert_close(want, value, **TOL)
                was = before.get(("qvalue_network_params", *key))[k]
                if "running" in key[-1]:  # (the counter stays at the warm-up once there)
                    assert not torch.equal(value, was), key


def test_three_stacked_members_are_three_solo_runs(short_warmup: None) -> None:
    on = torch.ones(3, dtype=torch.bool)
    _, opts = assert_stacked_members_are_solo_runs(  # (paused: BatchRenorm rows and moments)
        build, [5, 11, 17], {"lr": 3e-3, "alpha_min": 0.5},
        masks=[on, on, torch.tensor([True, False, True]), on, on, on, on],
        partial_groups=True)  # (another member may be due where k is not)
    # the actor and α at each member's updates 3 and 6: member 1 (paused once) at the
    # population's 4 and 7, the others at 3 and 6
    assert opts["actor"].step_count.tolist() == [2.0, 2.0, 2.0]
    assert opts["alpha"].step_count.tolist() == [2.0, 2.0, 2.0]
    assert opts["critic"].step_count.tolist() == [7.0, 6.0, 7.0]


@pytest.mark.parametrize("remedy", LEARNER_REMEDIES)
def test_the_config_refuses_the_learner_side_remedies(remedy: str) -> None:
    value = {"critic_norm": "layernorm", "bc_alpha": 2.5, "bc_fade": True,
             "target_clip": True, "bootstrap_guide": True}[remedy]
    extra = {"bc_alpha": 2.5} if remedy == "bc_fade" else {}  # bc_fade needs it: named first
    named = "bc_alpha" if extra else remedy
    with pytest.raises(ValidationError, match=f"{named}: not implemented by the torchrl-\\* "
                                              "learners") as info:
        make_config(ALGO, "smoke", **{remedy: value, **extra})
    assert error_line(info.value) == f"{named}: not implemented by the torchrl-* learners"
    make_config(ALGO, "smoke")  # and takes the defaults


# -- real training ----------------------------------------------------------------------------

@pytest.mark.slow
def test_runner_train_trains_crossq(store: str) -> None:
    from harness.training.runner import train

    config = make_config(ALGO, "smoke", seed=0, episodes=2, max_steps=20)
    result = train(config, experiment="crossq")
    assert result.status == "FINISHED"
    run = MlflowClient(store).get_run(result.run_id)
    for key in ("loss/critic", "loss/actor", "learner/td_error"):
        assert torch.isfinite(torch.tensor(run.data.metrics[key])), key


@pytest.mark.slow
def test_harness_run_trains_crossq_in_a_fresh_process(store: str) -> None:
    assert_harness_run_trains(store, ALGO)


@pytest.mark.slow
def test_a_stopped_crossq_population_resumes_exactly(store: str, short_warmup: None) -> None:
    assert_stopped_population_resumes_exactly(
        store, members(ALGO, episodes=4, checkpoint_every=2),
        ("episode/return", "loss/critic", "loss/actor", "learner/td_error", "eval/return"))
