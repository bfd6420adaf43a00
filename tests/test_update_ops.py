"""The stacked update's and the acting step's aten op counts, pinned as upper bounds.

The fixed cost of an update (what makes small populations expensive) is mostly per-op
dispatch, and the op count is deterministic on any machine (unlike a time): each
algorithm's count per update and per acting step at K = 1, standard profile, may only
fall. ``benchmarks/update_ops.py`` measures the same counts beside a baseline tree (and
the CPU ms; docs/profiles.md, "The stacked update's op count"). A change that cuts ops
lowers the bound here; one that adds ops must say why.
"""

from __future__ import annotations

import pytest
import torch
from torch.profiler import ProfilerActivity, profile

from harness.config import make_config
from harness.training.acting import explore
from harness.training.trainer import Trainer

# aten::* events (nested ones included) per call at K = 1, standard profile (width 64,
# batch 64), kinematic arm; measured on the code of issue 36 item 2 (baseline before it:
# update 856 / 732 / 1307, acting 116 / 116 / 212).
MAX_UPDATE_OPS = {"ddpg": 582, "td3": 528.5, "sac": 998}
MAX_ACT_OPS = {"ddpg": 55, "td3": 55, "sac": 124}
CALLS = 20  # even: TD3's delayed actor steps on every other update


def _trainer(algo: str) -> Trainer:
    config = make_config(algo, "standard", seed=0, device="cpu", threads=1, episodes=1,
                         env_options={"arm": "kinematic"})
    trainer = Trainer.fresh([config], [None])
    g = torch.Generator().manual_seed(0)
    obs, act = trainer.learner.obs_dim, trainer.learner.act_dim
    every = torch.ones(1, dtype=torch.bool)
    for _ in range(2 * config.batch_size):
        trainer.replay.add({"obs": torch.randn(1, obs, generator=g),
                            "action": torch.rand(1, act, generator=g) * 2 - 1,
                            "reward": torch.randn(1, generator=g), "terminated": torch.zeros(1),
                            "next_obs": torch.randn(1, obs, generator=g)}, every)
    return trainer


def _ops(fn) -> float:  # type: ignore[no-untyped-def]
    for _ in range(5):  # caches built (target views, constants), as the benchmark does
        fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(CALLS):
            fn()
    return sum(e.count for e in prof.key_averages() if e.key.startswith("aten::")) / CALLS


@pytest.mark.parametrize("algo", sorted(MAX_UPDATE_OPS))
def test_the_update_and_acting_run_no_more_ops_than_pinned(algo: str) -> None:
    trainer = _trainer(algo)
    every = torch.ones(1, dtype=torch.bool)
    learner = trainer.learner
    obs, guide = torch.zeros(1, learner.obs_dim), torch.zeros(1, learner.act_dim)
    warm, rate = torch.zeros(1, dtype=torch.bool), torch.full((1,), 0.5)
    update_ops = _ops(lambda: trainer.update(every))
    act_ops = _ops(lambda: explore(learner, trainer.cfg, trainer.gens, every, warm, rate, obs,
                                   guide))
    assert update_ops <= MAX_UPDATE_OPS[algo], (algo, update_ops)
    assert act_ops <= MAX_ACT_OPS[algo], (algo, act_ops)
