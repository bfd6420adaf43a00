"""stable-baselines3's learners in the harness: same protocol, same record, one per population."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.tracking import MlflowClient
from pydantic import ValidationError

from harness.config import PEER_ALGOS, make_config
from harness.contract import ONSET_PREFIX
from harness.grids.grid import GridError, expand, parse_grid
from harness.grids.launch import run_grid
from harness.grids.planning import pack
from harness.training import peers
from harness.training.env_adapter import make_gym_env
from harness.training.onsets import ONSETS
from harness.training.policy_io import PolicyError, decode, encode, peer_snapshots
from harness.training.population_env import MemberEnvs
from harness.training.recorder import DIAGNOSTICS
from harness.training.runner import check_population, train

PENDULUM = dict(env="Pendulum-v1", strategy="random", max_steps=15)
# The learner each peer is compared with (ours, else the TorchRL loss of the same algorithm).
OURS = {"sb3-ddpg": "ddpg", "sb3-td3": "td3", "sb3-sac": "sac", "sb3-crossq": "torchrl-crossq"}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sb3-ddpg", "sb3-td3", "sb3-sac", "sb3-crossq"])
def test_peer_run_leaves_the_same_record_as_ours(store: str, algo: str) -> None:
    config = make_config(algo, "smoke", seed=2, **PENDULUM)
    result = train(config, experiment="peer")
    assert result.status == "FINISHED", result.reason
    ours = train(make_config(OURS[algo], "smoke", seed=2, **PENDULUM), experiment="peer")
    client = MlflowClient(store)
    run, own = client.get_run(result.run_id), client.get_run(ours.run_id)
    assert run.data.tags["algo"] == algo
    assert run.data.tags["config_hash"] == config.config_hash()
    assert set(run.data.params) == set(own.data.params)
    # One recorder writes both; SB3 exposes none of our learner diagnostics (NaN: unstored).
    # The onsets are logged where they happened (which depends on how each run went).
    def kept(keys: set[str]) -> set[str]:
        return {k for k in keys if not k.startswith(ONSET_PREFIX)}

    assert kept(set(run.data.metrics)) == kept(set(own.data.metrics)) - {
        f"learner/{k}" for k in DIAGNOSTICS}
    for metrics in (run.data.metrics, own.data.metrics):
        assert set(metrics) - kept(set(metrics)) <= {f"{ONSET_PREFIX}{k}" for k in ONSETS}
    history = client.get_metric_history(result.run_id, "episode/return")
    assert [m.step for m in history] == [1, 2, 3]
    assert [m.step for m in client.get_metric_history(result.run_id, "eval/return")] == [2, 3]
    tmp = str(Path(store[10:]).parent)
    rows = pd.read_parquet(client.download_artifacts(result.run_id, "episodes.parquet", tmp))
    mine = pd.read_parquet(client.download_artifacts(ours.run_id, "episodes.parquet", tmp))
    assert list(rows.columns) == list(mine.columns)
    assert rows["length"].tolist() == [15.0] * 3


def test_peer_meets_the_same_episodes_as_ours() -> None:
    config = make_config("sb3-td3", "smoke", seed=4, **PENDULUM)
    env = peers.EpisodeSeeded(peers.make_gym_env(config), config, config.seed)
    members = MemberEnvs([config.model_copy(update={"algo": "td3"})], [0])
    try:
        for _ in range(3):
            theirs = env.reset(seed=123)[0]  # SB3's own seed is not used
            ours = members.reset()["observation"][0].numpy()
            np.testing.assert_allclose(theirs, ours, rtol=1e-6)
    finally:
        env.close()
        members.close()


def test_hyper_parameters_map_onto_sb3() -> None:
    config = make_config("sb3-sac", "smoke", lr=1e-3, gamma=0.98, hidden=32,
                         sac_alpha="tuned", alpha_init=0.5, **PENDULUM)
    kw = peers.sb3_kwargs(config, act_dim=1)
    assert (kw["learning_rate"], kw["gamma"], kw["policy_kwargs"], kw["ent_coef"],
            kw["learning_starts"]) == (1e-3, 0.98, {"net_arch": [32, 32]}, "auto_0.5",
                                       config.batch_size)
    td3 = make_config("sb3-td3", "smoke", noise_mu=0.1, noise_floor=0.1, **PENDULUM)
    kw = peers.sb3_kwargs(td3, act_dim=1)
    noise = kw["action_noise"]
    state = np.random.get_state()  # SB3's noise draws from numpy's global generator
    try:
        np.random.seed(3)
        drawn = noise()
        np.random.seed(3)
        assert drawn.tolist() == np.random.normal(0.0, [0.1]).astype(np.float32).tolist()
    finally:
        np.random.set_state(state)
    assert (kw["policy_delay"], kw["target_policy_noise"], kw["target_noise_clip"]) == (2, 0.2, 0.5)


def test_crossq_maps_onto_sb3_contribs_crossq_without_target_networks() -> None:
    config = make_config("sb3-crossq", "smoke", lr=1e-3, gamma=0.98, hidden=32, batch_size=16,
                         buffer_size=500, updates_per_step=2, alpha_init=0.5, tau=0.02,
                         policy_delay=5, seed=7, **PENDULUM)
    assert peers.sb3_kwargs(config, act_dim=1) == dict(
        learning_rate=1e-3, buffer_size=500, learning_starts=16, batch_size=16, gamma=0.98,
        train_freq=1, gradient_steps=2, ent_coef="auto_0.5", policy_delay=3,
        policy_kwargs={"net_arch": {"pi": [32, 32], "qf": [32, 32]}}, device="cpu", seed=7,
        verbose=0)  # no tau (no targets), no action noise; the delay is CrossQ's, not TD3's


@pytest.mark.parametrize("algo", PEER_ALGOS)
def test_every_mapped_argument_is_one_the_peers_constructor_takes(algo: str) -> None:
    module, name = peers.MODELS[algo]
    takes = inspect.signature(getattr(importlib.import_module(module), name)).parameters
    config = make_config(algo, "smoke", sac_alpha="tuned", **PENDULUM)
    assert set(peers.sb3_kwargs(config, act_dim=1)) - set(takes) == set()


@pytest.mark.slow  # trains a (short) run
def test_a_saved_crossq_actor_acts_as_the_trained_model_in_eval_mode() -> None:
    from torchrl_support import Sink

    config = make_config("sb3-crossq", "smoke", seed=3, **{**PENDULUM, "max_steps": 20})
    trainer = peers.PeerTrainer.fresh([config], [Sink()])
    assert [m.status for m in trainer.run()] == ["finished"]
    model = trainer.model  # its actor's BatchRenorm has stepped (every 3rd update)
    # α is what CrossQ tuned (an entropy peer records α, not a noise σ).
    assert trainer.members[0].rows[-1]["explore"] == float(model.log_ent_coef.exp().item())
    snap = peer_snapshots(model)(0)
    stats = {n: t for n, t in snap.tensors.items() if n.endswith((".ra_mean", ".steps"))}
    assert len(stats) == 6 and all(t.any() for t in stats.values())  # BatchRenorm has moved
    tensors = decode(encode(snap))
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, (32, 3)).astype(np.float32)
    replayed = peers.peer_policy(config, tensors)(obs, [0])
    assert replayed.tobytes() == peers.greedy_actions(model, obs).tobytes()
    # In train mode the actor normalises by the batch's statistics: other actions.
    model.actor.set_training_mode(True)
    with torch.no_grad():
        batch_normed = model.actor(torch.as_tensor(obs), deterministic=True).numpy()
    assert not np.allclose(batch_normed, replayed)
    without = {n: t for n, t in tensors.items() if not n.endswith(".ra_mean")}
    with pytest.raises(PolicyError, match=r"not the one its config builds \(Error\(s\) in "
                                          r"loading state_dict for Actor"):
        peers.peer_policy(config, without)


def test_a_peer_has_no_guided_strategy() -> None:
    with pytest.raises(ValidationError, match=r"strategy: sb3-td3 has no guided action"):
        make_config("sb3-td3", "smoke", strategy="dynamic")


def _uninstalled(monkeypatch: pytest.MonkeyPatch, module: str) -> None:
    """Make ``peers`` see ``module`` as not installed."""
    real = importlib.import_module

    def without(name: str, *args: Any) -> Any:
        if name == module:
            raise ImportError(f"No module named {module!r}")
        return real(name, *args)

    monkeypatch.setattr(peers.importlib, "import_module", without)


def test_missing_extra_is_one_line_naming_the_install(monkeypatch: pytest.MonkeyPatch,
                                                      store: str) -> None:
    _uninstalled(monkeypatch, "stable_baselines3")
    config = make_config("sb3-td3", "smoke", **PENDULUM)
    with pytest.raises(ValueError, match=r"^algo: .*pip install -e '\.\[peers\]'$"):
        check_population([config])
    grid = {"name": "v", "profile": "smoke", "overrides": {"env": "Pendulum-v1"},
            "axes": {"algo": ["sb3-td3"], "strategy": ["random"], "reward": ["all"],
                     "seed": [0]}}
    with pytest.raises(GridError, match=r"axes\.algo: .*pip install -e '\.\[peers\]'"):
        parse_grid(grid)
    assert run_grid(grid, workers=1, progress=False) == 2
    assert not Path(store[10:]).exists()


def test_a_missing_sb3_contrib_names_the_install_for_sb3_crossq_only(
        monkeypatch: pytest.MonkeyPatch) -> None:
    _uninstalled(monkeypatch, "sb3_contrib")
    crossq = make_config("sb3-crossq", "smoke", **PENDULUM)
    with pytest.raises(ValueError, match=r"^algo: sb3-crossq needs sb3-contrib, the optional "
                                         r"peers extra: pip install -e '\.\[peers\]'$"):
        check_population([crossq])
    env = make_gym_env(crossq)
    try:
        with pytest.raises(ValueError, match=r"^algo: sb3-crossq needs sb3-contrib"):
            peers.make_model(crossq, env)
    finally:
        env.close()
    grid = {"name": "v", "profile": "smoke", "overrides": {"env": "Pendulum-v1"},
            "axes": {"algo": ["sb3-sac", "sb3-crossq"], "strategy": ["random"],
                     "reward": ["all"], "seed": [0]}}
    with pytest.raises(GridError, match=r"axes\.algo: sb3-crossq needs sb3-contrib.*"
                                        r"pip install -e '\.\[peers\]'"):
        parse_grid(grid)
    check_population([make_config("sb3-sac", "smoke", **PENDULUM)])  # stable-baselines3's
    parse_grid({**grid, "axes": {**grid["axes"], "algo": ["sb3-sac"]}})  # need no contrib


def test_peers_are_never_stacked_into_a_population() -> None:
    grid = parse_grid({"name": "v", "profile": "smoke", "overrides": {"env": "Pendulum-v1"},
                       "axes": {"algo": ["td3", "sb3-td3"], "strategy": ["random"],
                                "reward": ["all"], "seed": [0, 1, 2]}})
    pops = pack("v", expand(grid), population=3, workers=1)
    sizes = sorted((p.specs[0].config.algo, len(p.specs)) for p in pops)
    assert sizes == [("sb3-td3", 1)] * 3 + [("td3", 3)]
    with pytest.raises(ValueError, match=r"algo: a sb3-td3 run is a population of one"):
        check_population([s.config for s in expand(grid) if s.config.algo == "sb3-td3"])
