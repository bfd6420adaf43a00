"""The training loop on the real env, the real TorchRL pieces and a real sqlite MLflow store."""

from __future__ import annotations

import os
import signal

import pytest
import torch
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.store.fingerprint import training_code_hash
from harness.store.tracking import existing_runs
from harness.training.algos import LEARNERS
from harness.training.checkpointing import checkpoint
from harness.training.exploration import blend, blend_rate
from harness.training.runner import train
from harness_cli.main import main as cli_main

pytestmark = pytest.mark.slow  # trains runs


def _history(uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key)]


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
@pytest.mark.parametrize("strategy", ["random", "dynamic"])
def test_smoke_run_finishes_with_its_record(store: str, algo: str, strategy: str) -> None:
    config = make_config(algo, "smoke", strategy=strategy, reward="all", seed=3)
    result = train(config, experiment="smoke", command="pytest smoke")
    assert result.status == "FINISHED", result.reason
    run = MlflowClient(store).get_run(result.run_id)
    tags, params, metrics = run.data.tags, run.data.params, run.data.metrics
    assert {k: tags[k] for k in ("algo", "strategy", "reward", "seed", "profile")} == {
        "algo": algo, "strategy": strategy, "reward": "all", "seed": "3", "profile": "smoke"}
    assert tags["config_hash"] == config.config_hash() and tags["git_commit"]
    assert tags["code_hash"] == training_code_hash()  # the code on disk, as trained
    assert params["episodes"] == str(config.episodes) and params["lr"] == str(config.lr)
    assert set(params) == set(config.flat_params())
    episodes = config.episodes
    assert [s for s, _ in _history(store, result.run_id, "episode/return")] == list(
        range(1, episodes + 1))
    evals = [s for s, _ in _history(store, result.run_id, "eval/reached_rate")]
    assert evals == [e for e in range(1, episodes + 1)
                     if e % config.eval_every == 0 or e == episodes]
    assert metrics["summary/episodes"] == episodes
    artifacts = {a.path for a in MlflowClient(store).list_artifacts(result.run_id)}
    assert {"episodes.parquet", "eval.parquet", "config.yaml", "command.txt"} <= artifacts
    # The checkpoint of a finished run is gone; a second call trains nothing.
    assert not checkpoint.checkpoint_path("smoke", config).exists()
    again = train(config, experiment="smoke")
    assert again.skipped and again.run_id == result.run_id


def test_same_seed_same_curve_other_seed_other_curve(store: str) -> None:
    base = make_config("td3", "smoke", strategy="dynamic", episodes=4)
    returns = []
    for experiment, seed in (("a", 1), ("b", 1), ("c", 2)):
        result = train(base.model_copy(update={"seed": seed}), experiment=experiment)
        returns.append([v for _, v in _history(store, result.run_id, "episode/return")])
    assert returns[0] == returns[1]
    assert returns[0] != returns[2]


def test_blend_rate_follows_episode_over_max_and_random_never_reads_the_guide(
        store: str) -> None:
    assert [blend_rate("dynamic", e, 4) for e in (1, 2, 4)] == [0.25, 0.5, 1.0]
    assert blend_rate("random", 1, 4) == 1.0
    # Two members, one dynamic at episode 1 of 4 (rate 0.25), one random (rate 1) whose
    # guide holds NaN: it must not leak into the action.
    action = torch.tensor([[0.8] * 6, [0.3] * 6])
    guide = torch.tensor([[-0.4] * 6, [float("nan")] * 6])
    out = blend(action, guide, torch.tensor([[blend_rate("dynamic", 1, 4)], [1.0]]))
    assert torch.allclose(out[0], torch.full((6,), 0.25 * 0.8 - 0.75 * 0.4))
    assert torch.equal(out[1], torch.full((6,), 0.3))
    assert torch.equal(blend(torch.full((1, 6), 3.0), torch.zeros(1, 6), torch.ones(1, 1)),
                       torch.ones(1, 6))  # clipped to the action bounds
    for strategy, expected in (("dynamic", [1 / 3, 2 / 3, 1.0]), ("random", [1.0] * 3)):
        config = make_config("ddpg", "smoke", strategy=strategy)
        result = train(config, experiment=strategy)
        rates = [v for _, v in _history(store, result.run_id, "episode/rate")]
        assert rates == pytest.approx(expected)


def test_stopped_run_resumes_at_next_episode_without_duplicate_steps(store: str) -> None:
    config = make_config("sac", "smoke", strategy="dynamic", episodes=6, checkpoint_every=2)
    full = train(config, experiment="uninterrupted")
    expected = [v for _, v in _history(store, full.run_id, "episode/return")]

    seen: list[int] = []

    def stop_at_5(episode: int, _row: dict) -> None:
        seen.append(episode)
        if episode == 5:
            os.kill(os.getpid(), signal.SIGTERM)  # a real signal, as a scheduler sends it

    first = train(config, experiment="stopped", on_episode=stop_at_5)
    assert first.status == "KILLED"
    ckpt = checkpoint.load(checkpoint.checkpoint_path("stopped", config))
    # The checkpoint of episode 4: the member's next episode is 5.
    assert ckpt is not None and ckpt["members"][0]["episode"] == 5
    assert ckpt["run_ids"] == [first.run_id]
    resumed_at: list[int] = []
    second = train(config, experiment="stopped", on_episode=lambda e, _r: resumed_at.append(e))
    assert second.status == "FINISHED" and second.run_id == first.run_id
    assert resumed_at[0] == 5  # the episode after the checkpoint
    history = _history(store, second.run_id, "episode/return")
    assert [s for s, _ in history] == list(range(1, 7))  # every step once
    assert [v for _, v in history] == expected  # and the same curve as without the stop
    runs = existing_runs("stopped", store)[config.config_hash()]
    assert len(runs) == 1 and runs[0].tags.get("resumed") == "true"


def test_non_finite_loss_fails_the_run_with_its_reason(store: str,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    cls = LEARNERS["ddpg"]
    real = cls.losses
    monkeypatch.setattr(cls, "losses", lambda self, *a: {
        k: v * float("nan") for k, v in real(self, *a).items()})
    result = train(make_config("ddpg", "smoke"), experiment="nan")
    assert result.status == "FAILED"
    run = MlflowClient(store).get_run(result.run_id)
    assert run.info.status == "FAILED"
    assert "non-finite" in run.data.tags["failure_reason"]


def test_cli_run_and_bad_override(store: str, capsys: pytest.CaptureFixture) -> None:
    assert cli_main(["run", "--algo", "ddpg", "--profile", "smoke", "--quiet",
                     "--set", "episodes=2"]) == 0
    assert "FINISHED" in capsys.readouterr().out
    assert cli_main(["run", "--algo", "ddpg", "--profile", "smoke", "--set", "lr=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: lr")
    assert cli_main(["run", "--algo", "ddpg", "--set", "nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli_main(["run", "--algo", "ddpg", "--set", "seed=1"]) == 2
    assert capsys.readouterr().err.strip() == "error: --set seed: use --seed for this field"


# Checkpoints that fail a check (refused, kept aside, the run trained from episode 0):
# tests/test_checkpoint_trust.py.


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_cuda_smoke(store: str) -> None:
    result = train(make_config("sac", "smoke", device="cuda"), experiment="cuda")
    assert result.status == "FINISHED", result.reason


@pytest.mark.parametrize("argv, field", [
    (["--set", "lr=.inf"], "lr"), (["--seed", "4294967296"], "seed"),
    (["--device", "banana"], "device"), (["--episodes", "1000000000000"], "episodes")])
def test_cli_run_refuses_hostile_values_before_recording_anything(
        store: str, capsys: pytest.CaptureFixture, argv: list[str], field: str) -> None:
    assert cli_main(["run", "--algo", "td3", "--profile", "smoke", "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {field}: ")
    assert not os.path.exists(store.removeprefix("sqlite:///"))  # no store was created


def test_a_diverging_run_is_tagged_unhealthy_while_it_runs_and_keeps_running(
        store: str) -> None:
    tags_seen: list[str] = []
    client = MlflowClient(store)

    def watch(episode: int, _row: dict) -> None:  # what the MLflow UI shows mid-run
        run = client.search_runs([client.get_experiment_by_name("div").experiment_id])[0]
        tags_seen.append(run.data.tags.get("health", ""))

    diverging = train(make_config("ddpg", "smoke", lr=5.0, episodes=6), experiment="div",
                      on_episode=watch)
    assert diverging.status == "FINISHED"  # a tag, not a stop
    assert tags_seen[0] == "unhealthy"  # flagged at its first episode, while running
    run = client.get_run(diverging.run_id)
    assert "q_below_floor" in run.data.tags["health_rules"].split(",")
    assert "health.md" in {a.path for a in client.list_artifacts(diverging.run_id)}
    healthy = train(make_config("td3", "smoke"), experiment="ok")
    assert client.get_run(healthy.run_id).data.tags["health"] == "healthy"
