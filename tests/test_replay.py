"""``harness replay``: a run's saved actor, loaded from the store, plays what the run logged.

Real env, real MLflow sqlite store, real training (smoke profile, a few episodes of a
few steps); the CLI in a fresh process.
"""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.contract import POLICY_FILES
from harness.store.tracking import RunTracker
from harness.training.env_adapter import EVAL_SEED_OFFSET, make_gym_env, reset_episode
from harness.training.evaluation import TERM_KEYS
from harness.training.policy_io import (
    PolicyError,
    decode,
    encode,
    is_new_best,
    learner_snapshots,
)
from harness.training.policy_replay import build_policy, find_run, load_policy, replay
from harness.training.runner import train, train_population
from harness.training.trainer import Trainer
from harness_cli.main import main

pytestmark = pytest.mark.slow  # trains runs

ALGOS = ["ddpg", "td3", "sac"]
EVAL_KEYS = {"return": "eval/return", "reached_rate": "eval/reached_rate",
             "success_rate": "eval/success_rate"}


def _config(algo: str, seed: int = 0, **overrides: object):
    """Evaluations at episodes 2, 4, 6, of two scenarios each."""
    fields = dict(episodes=6, eval_episodes=2, seed=seed)
    return make_config(algo, "smoke", **{**fields, **overrides})


def _evals(uri: str, run_id: str) -> dict[str, dict[int, float]]:
    client = MlflowClient(uri)
    return {k: {m.step: m.value for m in client.get_metric_history(run_id, key)}
            for k, key in EVAL_KEYS.items()}


def _check_replay_equals_the_log(uri: str, run_id: str) -> None:
    """Both saved policies replay their evaluation's logged numbers exactly; best is the
    evaluation with the highest return (a tie: the earlier)."""
    client = MlflowClient(uri)
    logged = _evals(uri, run_id)
    returns = logged["return"]
    for which in ("final", "best"):
        saved = load_policy(client, find_run(client, run_id), which)
        episode = saved.meta["eval_episode"]
        want = max(returns) if which == "final" else min(
            e for e, v in returns.items() if v == max(returns.values()))
        assert episode == want, (which, returns)
        rows, means = replay(saved)
        assert len(rows) == saved.config.eval_episodes
        for key, by_episode in logged.items():  # a NaN rate is not logged (Pendulum)
            assert means[key] == by_episode.get(episode, math.nan) or (
                episode not in by_episode and math.isnan(means[key])), (which, key)
        assert saved.meta["eval_return"] == returns[episode]
        assert saved.meta["config_hash"] == saved.config.config_hash()


@pytest.mark.parametrize("algo", ALGOS)
def test_replayed_policies_give_the_logged_evaluations(store: str, algo: str) -> None:
    result = train(_config(algo), experiment="replay")
    assert result.status == "FINISHED", result.reason
    names = {a.path for a in MlflowClient(store).list_artifacts(result.run_id)}
    assert {p for pair in POLICY_FILES.values() for p in pair} <= names
    _check_replay_equals_the_log(store, result.run_id)
    # More episodes than the evaluation's: its scenarios come first, in order.
    saved = load_policy(MlflowClient(store), find_run(MlflowClient(store), result.run_id))
    rows, _ = replay(saved, episodes=3)
    assert [r["return"] for r in rows[:2]] == [r["return"] for r in replay(saved)[0]]
    assert all(r["steps"] <= saved.config.max_steps for r in rows)
    # Where each return came from: under reward "all", below the cap, the terms' sums
    # add up to the return (the return is their sum, step by step)
    assert saved.config.reward == "all"
    for r in rows:
        assert r["closest_cm"] >= 0 and r["r_obstacle"] < 0 and r["r_energy"] <= 0
        if r["return"] < 199.0:
            assert sum(r[k] for k in TERM_KEYS) == pytest.approx(r["return"], abs=1e-6)


class _Sink:
    """A member's record kept in memory (the trainer needs one per member)."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}

    def log_metrics(self, metrics: dict[str, float], step: int) -> None: ...
    def log_table(self, frame: object, name: str) -> None: ...
    def log_bytes(self, data: bytes, name: str) -> None:
        self.files[name] = data

    def log_text(self, text: str, name: str) -> None:
        self.files[name] = text.encode()

    def set_tags(self, tags: dict[str, str]) -> None: ...
    def flush(self) -> None: ...
    def heartbeat(self) -> None: ...


def _observations(config, n: int = 40) -> np.ndarray:
    """Observations of real evaluation scenarios (random actions in between)."""
    env = make_gym_env(config)
    rng = np.random.default_rng(0)
    out = []
    try:
        obs, _ = reset_episode(env, config, config.seed + EVAL_SEED_OFFSET, 0, first=True)
        while len(out) < n:
            out.append(obs)
            obs, _r, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            if term or trunc:
                obs, _ = env.reset()
    finally:
        env.close()
    return np.stack(out).astype(np.float32)


@pytest.mark.parametrize("algo", ALGOS)
def test_member_k_of_a_population_acts_bitwise_as_the_population_did(algo: str) -> None:
    configs = [_config(algo, seed=s, strategy=st) for s, st in
               ((0, "dynamic"), (1, "random"), (2, "dynamic"))]
    sinks = [_Sink() for _ in configs]
    trainer = Trainer.fresh(configs, sinks)
    trainer.run()
    assert [m.status for m in trainer.members] == ["finished"] * 3
    obs = _observations(configs[0])
    for k, config in enumerate(configs):
        stacked = np.stack([trainer._greedy(o[None], [k])[0] for o in obs])
        # What the recorder saved for member k, read back as the store would give it.
        snap = learner_snapshots(trainer.learner)(k)
        tensors = decode(sinks[k].files[POLICY_FILES["final"][0]])
        assert torch_equal(tensors, snap.tensors)
        alone = build_policy(config, tensors, snap.obs_dim, snap.act_dim)
        replayed = np.stack([alone(o[None], [0])[0] for o in obs])
        assert replayed.tobytes() == stacked.tobytes(), k
    # The members differ (else the test could not tell them apart).
    assert not np.array_equal(trainer._greedy(obs[:1], [0]), trainer._greedy(obs[:1], [1]))


def encode_plain(payload: object) -> bytes:
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def torch_equal(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(a[n].dtype == b[n].dtype and bool((a[n] == b[n]).all())
                                    for n in a)


@pytest.mark.parametrize("algo", ALGOS)
def test_each_member_of_a_stored_population_replays_its_own_evaluations(
        store: str, algo: str) -> None:
    configs = [_config(algo, seed=s) for s in (3, 4)]
    results = train_population(configs, experiment="pop")
    assert [r.status for r in results] == ["FINISHED"] * 2
    for r in results:
        _check_replay_equals_the_log(store, r.run_id)


# sb3-crossq: its actor's BatchRenorm statistics travel with the saved policy
@pytest.mark.parametrize("algo", ["sb3-sac", "sb3-crossq"])
def test_a_peer_run_replays_its_evaluations(store: str, algo: str) -> None:
    pytest.importorskip({"sb3-crossq": "sb3_contrib"}.get(algo, "stable_baselines3"))
    config = make_config(algo, "smoke", seed=2, env="Pendulum-v1", strategy="random",
                         max_steps=15, episodes=4)
    result = train(config, experiment="peer")
    assert result.status == "FINISHED", result.reason
    _check_replay_equals_the_log(store, result.run_id)


def test_the_cli_replays_a_run_in_a_fresh_process(store: str, tmp_path: Path) -> None:
    result = train(_config("td3"), experiment="cli")
    logged = _evals(store, result.run_id)["return"]
    gif = tmp_path / "ep.gif"
    proc = subprocess.run([sys.executable, "-m", "harness_cli", "replay", result.run_id,
                           "--policy", "best", "--gif", str(gif)],
                          capture_output=True, text=True, env=os.environ.copy(), timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    best = max(logged.values())
    assert lines[0].startswith(f"run {result.run_id} (td3-dynamic-all-s0), best policy")
    mean = next(i for i, line in enumerate(lines) if line.startswith("mean "))
    assert lines[mean].split()[:2] == ["mean", f"{best:.4f}"]
    # then where each return came from: the four terms' sums and the closest approach
    assert lines[mean + 1].split() == ["episode", "r_target", "r_obstacle", "r_energy",
                                       "r_time", "closest_cm"]
    first = [float(v) for v in lines[mean + 2].split()[1:]]
    assert first[1] < 0 and first[2] <= 0 and first[4] >= 0  # repulsion, energy: ≤ 0
    assert lines[-1] == f"GIF written: {gif}"
    assert gif.read_bytes()[:4] == b"GIF8"
    # By name, by config-hash prefix and by the 8-character run id the reports print.
    for ref in ("td3-dynamic-all-s0", _config("td3").config_hash()[:6], result.run_id[:8]):
        assert main(["replay", ref, "--episodes", "1"]) == 0


def test_the_cli_refuses_unknown_old_and_ambiguous_runs(
        store: str, capsys: pytest.CaptureFixture) -> None:
    config = _config("ddpg", episodes=2)
    for experiment in ("one", "two"):
        train(config, experiment=experiment)
    old = RunTracker.start(config.model_copy(update={"seed": 9}), "old")
    old.finish("FINISHED")  # a run recorded before policies were saved
    capsys.readouterr()

    def refused(*args: str) -> str:
        assert main(["replay", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
        return err

    assert ("no training run has this id (or id prefix), name or config-hash prefix"
            in refused("feedbeef"))
    assert "ambiguous, 2 runs match" in refused(config.config_hash()[:5])
    assert "ambiguous, 2 runs match" in refused(config.run_name)
    assert main(["replay", config.run_name, "--experiment", "two", "--episodes", "1"]) == 0
    capsys.readouterr()
    assert "has no saved final policy" in refused(old.run_id)
    assert "not a run id, run name or config-hash prefix" in refused("x' OR '1'='1")
    assert "no such experiment" in refused(config.run_name, "--experiment", "three")
    assert "expected an integer from 1 to 10000" in refused(old.run_id, "--episodes", "0")


def test_the_best_policy_is_the_first_evaluation_with_the_highest_return() -> None:
    def best(*returns: float) -> list[int]:
        evals = [{"return": r} for r in returns]
        return [i for i in range(len(evals)) if is_new_best(evals[:i + 1])]

    assert best(-3.0, -1.0, -2.0, -1.0, 0.5) == [0, 1, 4]  # the tie at -1.0 keeps the first
    assert best(math.nan, -5.0, math.inf, -4.0) == [1, 3]  # never a non-finite one


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_a_damaged_or_hostile_policy_file_is_refused_without_unpickling(
        tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="not a saved policy"):
        decode(b"not a torch file")
    marker = tmp_path / "ran"

    class Hostile:
        def __reduce__(self) -> tuple:  # unpickled, it would create the marker file
            return (open, (str(marker), "w"))

    for payload in (Hostile(), {"actor": Hostile()}):
        buf = io.BytesIO()
        torch.save(payload, buf)
        with pytest.raises(PolicyError, match="not a saved policy"):
            decode(buf.getvalue())
    assert not marker.exists()
    with pytest.raises(PolicyError, match="expected a mapping of names to tensors"):
        decode(encode_plain({"actor": [1.0, 2.0]}))
    snap = learner_snapshots(Trainer.fresh([_config("ddpg")], [_Sink()]).learner)(0)
    with pytest.raises(PolicyError, match="is not the one its config builds"):
        build_policy(_config("ddpg", hidden=32), decode(encode(snap)), snap.obs_dim,
                     snap.act_dim)
