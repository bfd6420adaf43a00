"""The loop's side of issue 22: the paper's schedule as an exact prefix, the handover
strategy, the warm-up, the noise after the blend, the guide-alone baseline of every
evaluation and the onsets. Real PyBullet envs, real MLflow stores, smoke budgets."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.grids.grid import expand, parse_grid
from harness.training.ensemble import per_member
from harness.training.env_adapter import EVAL_SEED_OFFSET, GUIDE, make_gym_env, reset_episode
from harness.training.evaluation import Evaluator
from harness.training.exploration import blend
from harness.training.onsets import onsets
from harness.training.runner import train
from harness.training.trainer import Trainer

pytestmark = pytest.mark.slow  # trains runs

REPO = Path(__file__).resolve().parents[1]
ALGOS = ["ddpg", "td3", "sac"]


def _curve(uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key)]


# -- the schedule prefix ----------------------------------------------------------------
def test_every_committed_standard_run_keeps_its_config_hash() -> None:
    # New fields (schedule_episodes, the remedies) are hashed only off their defaults.
    grid = parse_grid(yaml.safe_load((REPO / "ablations" / "standard.yaml").read_text()))
    manifest = json.loads((REPO / "exports" / "standard" / "manifest.json").read_text())
    assert {s.config_hash for s in expand(grid)} == {r["config_hash"] for r in manifest["runs"]}


def test_schedule_episodes_is_hashed_only_where_it_changes_the_run() -> None:
    plain = make_config("td3", "smoke", episodes=4)
    assert make_config("td3", "smoke", episodes=4, schedule_episodes=4).config_hash() == \
        plain.config_hash()
    assert make_config("td3", "smoke", episodes=4, schedule_episodes=8).config_hash() != \
        plain.config_hash()
    assert plain.max_episode == 4
    assert make_config("td3", "smoke", episodes=4, schedule_episodes=8).max_episode == 8


@pytest.mark.parametrize("algo", ALGOS)
def test_a_run_on_a_longer_schedule_is_an_exact_prefix_of_the_long_run(
        store: str, algo: str) -> None:
    short = train(make_config(algo, "smoke", episodes=3, schedule_episodes=6),
                  experiment="prefix")
    full = train(make_config(algo, "smoke", episodes=6), experiment="prefix")
    for key in ("episode/return", "episode/rate", "loss/critic", "loss/actor"):
        assert _curve(store, short.run_id, key) == _curve(store, full.run_id, key)[:3], key
    rates = [v for _, v in _curve(store, short.run_id, "episode/rate")]
    assert rates == pytest.approx([1 / 6, 2 / 6, 3 / 6], abs=1e-7)  # Eq. 4 with 6, float32


def test_a_schedule_shorter_than_the_run_is_refused_in_one_line(fresh_home: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "harness_cli", "run", "--algo", "td3",
                           "--profile", "smoke", "--set", "schedule_episodes=2", "--quiet"],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: schedule_episodes: 2 is less than episodes 3 (the rate would "
        "pass 1)"]
    assert not fresh_home.exists()


# -- the loop's remedies ----------------------------------------------------------------
def _trainer(**overrides: object) -> Trainer:
    return Trainer.fresh([make_config("td3", "smoke", **overrides)], [None])


def test_handover_gives_the_guide_the_first_steps_of_each_episode() -> None:
    t = _trainer(strategy="handover", episodes=4)
    assert float(t.schedule.rates[0]) == 0.25  # episode 1 of 4: h = round(0.75 × 12) = 9
    for step, expected in ((0, 0.0), (8, 0.0), (9, 1.0), (11, 1.0)):
        t.schedule.episode_steps[0] = step
        assert float(t.schedule.step_rates()[0]) == expected, step
    dynamic = _trainer(strategy="dynamic", episodes=4)
    dynamic.schedule.episode_steps[0] = 3
    assert float(dynamic.schedule.step_rates()[0]) == 0.25


def test_handover_executes_the_guide_then_the_policy(store: str) -> None:
    # The replay keeps g(s') with bootstrap_guide: the executed action at step t of the
    # guide's part is the guide at s_t, i.e. next_guide of step t - 1.
    t = _trainer(strategy="handover", episodes=2, bootstrap_guide=True)
    t.sinks = [_Sink()]
    t.run()
    actions, next_guide = t.replay.data["action"][0], t.replay.data["next_guide"][0]
    h = round((1 - 0.5) * 12)  # episode 1 of 2
    assert torch.equal(actions[1:h], next_guide[:h - 1])
    assert not torch.equal(actions[h:12], next_guide[h - 1:11])  # the policy's, with noise


def test_no_update_before_the_warm_up_ends() -> None:
    plain, warm = _trainer(episodes=3), _trainer(episodes=3, warmup_steps=20)
    for t in (plain, warm):
        t.sinks = [_Sink()]
        t.run()
    # 36 steps; an update once the buffer holds more than a batch (8), and with the
    # warm-up once 20 steps are done: 28 updates against 17.
    assert int(plain.update.updates[0]) == 36 - 8
    assert int(warm.update.updates[0]) == 36 - 20 + 1


@pytest.mark.parametrize("after", [False, True])
def test_the_noise_goes_inside_or_after_the_blend(after: bool) -> None:
    t = _trainer(episodes=4, noise_after_blend=after)
    t.learner.sigma[0] = 0.3
    obs = torch.linspace(-1, 1, 12).view(1, 12)
    guide = torch.full((1, 6), 0.5)
    start = t.gens[0].get_state()
    out = t.act(obs, guide)
    t.gens[0].set_state(start)
    noise = per_member(t.gens, [True], (6,), "cpu")
    with torch.no_grad():
        pi = t.learner.actor(obs.unsqueeze(1))[:, 0]
    rate = torch.tensor([[0.25]])
    explored = (pi + 0.3 * noise).clamp(-1, 1)
    if after:  # the noise at full weight: executed noise σ (up to the clamp)
        expected = (blend(pi, guide, rate) + (explored - pi)).clamp(-1, 1)
    else:  # executed noise rate · σ
        expected = blend(explored, guide, rate)
    assert torch.allclose(out, expected, atol=1e-6)


class _Sink:
    """A member's record kept in memory (the loop's MemberSink protocol)."""

    def __init__(self) -> None:
        self.metrics: dict[str, list[tuple[int, float]]] = {}

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        for k, v in metrics.items():
            self.metrics.setdefault(k, []).append((step, v))

    def log_table(self, frame: pd.DataFrame, name: str) -> None: ...
    def log_bytes(self, data: bytes, name: str) -> None: ...
    def log_text(self, text: str, name: str) -> None: ...
    def set_tags(self, tags: dict[str, str]) -> None: ...
    def flush(self) -> None: ...
    def heartbeat(self) -> None: ...


# -- attribution: the guide alone, the onsets --------------------------------------------
def test_the_guide_baseline_is_the_guide_played_alone_on_the_evaluation_scenarios() -> None:
    config = make_config("ddpg", "smoke", eval_episodes=2)
    env = make_gym_env(config)
    returns, reached = [], []
    for e in range(2):  # recomputed here: the env's guide executed as the action
        _obs, info = reset_episode(env, config, config.seed + EVAL_SEED_OFFSET, e, first=True)
        total, done = 0.0, False
        while not done:
            _obs, r, term, trunc, info = env.step(info[GUIDE])
            total, done = total + r, term or trunc
        returns.append(total)
        reached.append(info["reached"])
    env.close()
    evaluator = Evaluator([config])
    base = evaluator.baselines(0)
    evaluator.close()
    assert base["guide_return"] == pytest.approx(np.mean(returns), abs=1e-9)
    assert base["guide_reached_rate"] == np.mean(reached)
    assert base["guide_success_rate"] == np.mean([r > 0 for r in returns])


def test_the_baselines_leave_the_greedy_evaluation_bit_identical() -> None:
    config = make_config("td3", "smoke", eval_episodes=2)
    policy = _trainer(eval_episodes=2)._greedy
    first, second = Evaluator([config]), Evaluator([config])
    second.baselines(0)  # computed before any evaluation here, after it there
    a, b = first._play(policy, [0], {0: first._env(0)}), second.evaluate(policy, [0])
    assert a[0]["return"] == b[0]["return"] and a[0]["reached_rate"] == b[0]["reached_rate"]
    first.close()
    second.close()


def test_onsets_on_a_designed_run() -> None:
    episodes = pd.DataFrame({
        "episode": [1, 2, 3, 4, 5, 6],
        "saturation": [0.1, 0.95, 0.2, 0.99, 1.0, 1.0],
        "q_batch": [1.0, 50.0, 150.0, 250.0, 1e6, 1e9],
        "q_policy": [1.0, 300.0, 10.0, 10.0, 10.0, math.nan],
        "success": [1.0, 1.0, 0.0, 1.0, 0.0, 0.0],
        "rate": [1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6, 1.0],
    })
    evals = pd.DataFrame({"episode": [2, 4, 6], "reached_rate": [0.0, 0.0, 0.5]})
    assert onsets(episodes, evals, q_cap=200.0) == {
        "saturation": 2.0, "q_over_cap": 2.0, "last_success": 4.0,
        "last_success_rate": 4 / 6, "greedy_reached": 6.0}
    never = onsets(episodes.assign(success=0.0, saturation=0.0, q_policy=0.0, q_batch=0.0),
                   evals.assign(reached_rate=0.0), q_cap=200.0)
    assert all(math.isnan(v) for v in never.values())


def test_a_run_records_its_baselines_and_onsets_in_mlflow(store: str) -> None:
    config = make_config("ddpg", "smoke", episodes=4, lr=5.0)  # lr 5: it saturates at once
    result = train(config, experiment="attribution")
    metrics = MlflowClient(store).get_run(result.run_id).data.metrics
    assert metrics["eval/guide_reached_rate"] == 1.0  # the guide reaches the target
    assert "eval/guide_return" in metrics and "eval/rest_return" in metrics
    assert metrics["onset/saturation"] >= 1
