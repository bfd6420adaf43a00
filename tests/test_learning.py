"""The learners learn: TD3 on Pendulum-v1, a task whose results are known (slow)."""

from __future__ import annotations

from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from harness.config import RunConfig
from harness.grids.grid import expand, load_grid
from harness.training.runner import train

pytestmark = pytest.mark.slow  # trains until a learning threshold

GRID = Path(__file__).resolve().parent.parent / "ablations" / "validation.yaml"
RANDOM_POLICY_RETURN = -1200.0  # about what a uniform random policy scores on Pendulum-v1
THRESHOLD = -400.0


def pendulum_td3(seed: int = 0, episodes: int = 50) -> RunConfig:
    """The validation grid's TD3 run (rl-baselines3-zoo's hyper-parameters for Pendulum-v1
    that ours has: lr 1e-3, γ 0.98, Gaussian noise σ 0.1 held constant, buffer 200k; width
    256, docs/validation.md), cut to ``episodes`` 200-step episodes, evaluated at the end."""
    config = next(s.config for s in expand(load_grid(GRID))
                  if s.config.algo == "td3" and s.config.seed == seed)
    return config.model_copy(update={"episodes": episodes, "eval_every": episodes,
                                     "checkpoint_every": episodes})


def test_td3_learns_pendulum_in_10k_steps(store: str) -> None:
    config = pendulum_td3()
    assert (config.env, config.lr, config.gamma, config.noise_mu) == ("Pendulum-v1", 1e-3,
                                                                      0.98, 0.1)
    result = train(config, experiment="learning")
    assert result.status == "FINISHED", result.reason
    history = MlflowClient(store).get_metric_history(result.run_id, "eval/return")
    greedy = history[-1].value  # the grid's 10 fixed evaluation scenarios, the policy alone
    print(f"td3 on Pendulum-v1, {config.episodes * config.max_steps} steps: greedy return "
          f"{greedy:.1f} in {result.wall_s:.0f} s")
    assert greedy >= THRESHOLD, (f"greedy return {greedy:.1f} < {THRESHOLD} (random ≈ "
                                 f"{RANDOM_POLICY_RETURN:.0f}): TD3 did not learn")
