"""The learners learn: TD3 on Pendulum-v1, a task whose results are known (slow)."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

from harness.config import RunConfig, make_config
from harness.train import train

RANDOM_POLICY_RETURN = -1200.0  # about what a uniform random policy scores on Pendulum-v1
THRESHOLD = -400.0


def pendulum_td3(seed: int = 0, episodes: int = 50) -> RunConfig:
    """TD3 on Pendulum-v1 with rl-baselines3-zoo's hyper-parameters for it (those ours has:
    lr 1e-3, γ 0.98, Gaussian noise σ 0.1 held constant, buffer 200k), 200-step episodes;
    width 256 (zoo: [400, 300]) and updates from the first batch on (zoo: 10k random steps
    first), as ablations/validation.yaml and docs/validation.md say."""
    return make_config(
        "td3", "paper", env="Pendulum-v1", strategy="random", seed=seed, episodes=episodes,
        max_steps=200, lr=1e-3, gamma=0.98, buffer_size=200_000, batch_size=256, hidden=256,
        noise_mu=0.1, noise_kappa=0.0, noise_floor=0.1, eval_every=episodes,
        eval_episodes=10, checkpoint_every=episodes, gif=False)


@pytest.mark.slow
def test_td3_learns_pendulum_in_10k_steps(store: str) -> None:
    config = pendulum_td3()
    result = train(config, experiment="learning")
    assert result.status == "FINISHED", result.reason
    history = MlflowClient(store).get_metric_history(result.run_id, "eval/return")
    greedy = history[-1].value  # 10 fixed evaluation scenarios, the policy alone
    print(f"td3 on Pendulum-v1, {config.episodes * config.max_steps} steps: greedy return "
          f"{greedy:.1f} in {result.wall_s:.0f} s")
    assert greedy >= THRESHOLD, f"greedy return {greedy:.1f} < {THRESHOLD} (random ≈ " \
                                f"{RANDOM_POLICY_RETURN:.0f}): TD3 did not learn"
