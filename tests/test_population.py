"""Populations: members trained in lock-step are the runs they would be alone.

Real env, real MLflow sqlite store, real signals. Tiny budgets (smoke profile).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.contract import TAG_RESUME_MISMATCH
from harness.grids.grid import expand, parse_grid
from harness.grids.planning import pack
from harness.training.algos import LEARNERS
from harness.training.checkpointing import checkpoint
from harness.training.runner import check_population, train, train_population
from reports.build import resumes
from reports.fetch import list_runs

pytestmark = pytest.mark.slow  # trains populations, spawns processes

ALGOS = ["ddpg", "td3", "sac"]


def _curve(uri: str, run_id: str, key: str = "episode/return") -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key)]


def _members(algo: str, episodes: int = 4, **overrides: object) -> list:
    """Three members that differ in strategy, reward subset and seed."""
    return [make_config(algo, "smoke", strategy=s, reward=r, seed=seed, episodes=episodes,
                        **overrides)
            for s, r, seed in (("dynamic", "all", 0), ("random", "all", 1),
                               ("dynamic", "energy_time", 2))]


# Batch 8 is the smoke profile's; at batch 6 every per-member tensor ([K, 6], [K, 6, 6],
# [K, 6, 18]) is off every vector width, so members land in kernels' scalar tails.
@pytest.mark.parametrize("batch", [8, 6])
@pytest.mark.parametrize("algo", ALGOS)
def test_a_member_learns_exactly_what_it_learns_alone(store: str, algo: str, batch: int) -> None:
    configs = _members(algo, batch_size=batch)
    together = train_population(configs, experiment="together")
    assert [r.status for r in together] == ["FINISHED"] * 3
    for config, member in zip(configs, together, strict=True):
        alone = train(config, experiment="alone")
        for key in ("episode/return", "loss/critic", "eval/return"):
            assert _curve(store, member.run_id, key) == _curve(store, alone.run_id, key), key
    run = MlflowClient(store).get_run(together[0].run_id)
    assert run.data.tags["population_size"] == "3"
    assert run.data.tags["config_hash"] == configs[0].config_hash()
    assert not checkpoint.checkpoint_path("together", configs).parent.exists()  # no litter


def _capabilities_below_this_cpu() -> list[str]:
    """The ``ATEN_CPU_CAPABILITY`` values this CPU runs other than its own (x86 only)."""
    order = ["default", "avx2", "avx512"]
    native = torch.backends.cpu.get_cpu_capability().lower()
    return order[:order.index(native)] if native in order else []


@pytest.mark.parametrize("capability", _capabilities_below_this_cpu() or
                         [pytest.param("default", marks=pytest.mark.skip(
                             reason="this CPU runs torch's default kernels only"))])
def test_member_equals_alone_on_each_instruction_set_the_cpu_has(capability: str) -> None:
    # The suite itself runs on the CPU's own capability; the member = alone tests run again
    # in a fresh process on each lower one (the capability is read when torch loads).
    env = {**os.environ, "ATEN_CPU_CAPABILITY": capability}
    probe = subprocess.run([sys.executable, "-c", "import torch; print("
                            "torch.backends.cpu.get_cpu_capability())"],
                           env=env, capture_output=True, text=True, check=True)
    assert probe.stdout.strip().lower() == capability
    # With them, the remedy with element-wise kernels of its own (LayerNorm) per algorithm.
    remedies = Path(__file__).with_name("test_remedies.py")
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           f"{__file__}::test_a_member_learns_exactly_what_it_learns_alone",
                           f"{remedies}::test_a_member_learns_exactly_what_it_learns_alone_with"
                           "_the_remedy", "-k", "alone and not with_the_remedy or layernorm"],
                          env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:]
    assert re.search(r"\b9 passed\b", done.stdout), done.stdout[-500:]


def test_members_that_end_episodes_at_different_steps_still_match_alone(store: str) -> None:
    # Member 2 holds almost still (no exploration noise) under energy_time with R_time's
    # prose branch (+≈0.3 a step) and a return cap of 1: its episodes end after a few
    # steps, the others' after 12. The members fall out of step, and a checkpoint after
    # every episode makes each pause at the barrier until the others catch up.
    configs = _members("td3", episodes=5, checkpoint_every=1,
                       env_options={"max_return": 1.0})
    configs[2] = make_config("td3", "smoke", strategy="random", reward="energy_time", seed=2,
                             episodes=5, checkpoint_every=1, r_time_far="prose",
                             noise_mu=0.0, noise_floor=0.0, env_options={"max_return": 1.0})
    together = train_population(configs, experiment="together")
    assert max(v for _, v in _curve(store, together[2].run_id, "episode/length")) < 12
    assert min(v for _, v in _curve(store, together[0].run_id, "episode/length")) == 12
    for config, member in zip(configs, together, strict=True):
        alone = train(config, experiment="alone")
        assert _curve(store, member.run_id) == _curve(store, alone.run_id)


def test_a_diverging_member_fails_alone_and_the_others_finish_unchanged(
        store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    configs = _members("sac", episodes=4)
    clean = train_population(configs, experiment="clean")
    cls = LEARNERS["sac"]
    real = cls.losses

    def poison_member_1(self, batch, noise, groups):  # noqa: ANN001, ANN202
        out = real(self, batch, noise, groups)
        if "critic" in out:
            bad = out["critic"].clone()
            bad[1] = float("nan")
            out["critic"] = bad
        return out

    monkeypatch.setattr(cls, "losses", poison_member_1)
    results = train_population(configs, experiment="poisoned")
    assert [r.status for r in results] == ["FINISHED", "FAILED", "FINISHED"]
    assert "non-finite critic loss" in (results[1].reason or "")
    run = MlflowClient(store).get_run(results[1].run_id)
    assert run.info.status == "FAILED" and "non-finite" in run.data.tags["failure_reason"]
    for k in (0, 2):
        assert _curve(store, results[k].run_id) == _curve(store, clean[k].run_id)


@pytest.mark.parametrize("algo", ALGOS)
def test_sigterm_kills_every_member_and_the_population_resumes_exactly(
        store: str, algo: str) -> None:
    configs = _members(algo, episodes=5, checkpoint_every=2)
    full = train_population(configs, experiment="uninterrupted")

    def stop(member: int, episode: int, _row: dict) -> None:
        if member == 2 and episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    first = train_population(configs, experiment="stopped", on_episode=stop)
    assert [r.status for r in first] == ["KILLED"] * 3
    path = checkpoint.checkpoint_path("stopped", configs)
    state = checkpoint.load(path)
    assert state is not None and [m["episode"] for m in state["members"]] == [3, 3, 3]
    assert checkpoint.populations("stopped") == {
        path.parent.name: [c.config_hash() for c in configs]}
    second = train_population(configs, experiment="stopped")
    assert [r.status for r in second] == ["FINISHED"] * 3
    for a, b, c in zip(first, second, full, strict=True):
        assert a.run_id == b.run_id
        for key in ("episode/return", "loss/critic", "eval/return"):
            assert _curve(store, b.run_id, key) == _curve(store, c.run_id, key), key
            assert len(_curve(store, c.run_id, key)) >= 2, key
        assert [s for s, _ in _curve(store, b.run_id)] == [1, 2, 3, 4, 5]
        assert TAG_RESUME_MISMATCH not in MlflowClient(store).get_run(b.run_id).data.tags
    assert not path.exists()


def test_a_sigterm_masked_by_a_librarys_error_still_ends_killed_and_resumes(
        store: str) -> None:
    """TensorDict's ``to_module`` fails in its ``__exit__`` when the stop unwinds through
    TorchRL's vmapped critics (CrossQ): the error the runner sees is a RuntimeError whose
    context is the stop. The members end KILLED with their checkpoint, not FAILED."""
    configs = _members("td3", episodes=5, checkpoint_every=2)
    full = train_population(configs, experiment="uninterrupted")

    def stop(member: int, episode: int, _row: dict) -> None:
        if member == 2 and episode == 3:
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)  # the handler raises here, at once
            finally:
                raise RuntimeError("Converting a tensordict to boolean value is not permitted")

    first = train_population(configs, experiment="stopped", on_episode=stop)
    assert [r.status for r in first] == ["KILLED"] * 3
    assert all("interrupted (SIGTERM); resumable" in (r.reason or "") for r in first)
    assert checkpoint.checkpoint_path("stopped", configs).exists()
    second = train_population(configs, experiment="stopped")
    assert [r.status for r in second] == ["FINISHED"] * 3
    for b, c in zip(second, full, strict=True):
        assert _curve(store, b.run_id) == _curve(store, c.run_id)


def test_a_resume_that_does_not_reproduce_the_stored_episodes_is_tagged(store: str) -> None:
    configs = _members("ddpg", episodes=5, checkpoint_every=2)

    def stop(member: int, episode: int, _row: dict) -> None:
        if member == 2 and episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    first = train_population(configs, experiment="stopped", on_episode=stop)
    path = checkpoint.checkpoint_path("stopped", configs)
    state = checkpoint.load(path)
    assert state is not None
    # Member 1's exploration stream is replaced: its recomputed episode 3 differs from the
    # one the first leg logged; the other members resume exactly.
    state["generators"][1] = torch.Generator().manual_seed(12345).get_state()
    checkpoint.save(path, state, members=[c.config_hash() for c in configs])
    second = train_population(configs, experiment="stopped")
    assert [r.status for r in second] == ["FINISHED"] * 3
    tags = [MlflowClient(store).get_run(r.run_id).data.tags for r in first]
    assert TAG_RESUME_MISMATCH not in tags[0] and TAG_RESUME_MISMATCH not in tags[2]
    assert re.fullmatch(r"episode 3: stored return -?[0-9.e+-]+, recomputed -?[0-9.e+-]+; the "
                        r"store keeps the stored values to episode 3, the recomputation's "
                        r"after it", tags[1][TAG_RESUME_MISMATCH])
    # The report's title page names it.
    runs = list_runs(MlflowClient(store), "stopped")
    assert resumes(runs) == (f"3 of 3 runs resumed from a checkpoint; 1 RESUMED INEXACTLY "
                             f"(tag resume_mismatch): {configs[1].run_name}")


def test_only_configurations_with_the_same_shapes_share_a_population() -> None:
    with pytest.raises(ValueError, match="^hidden: members of one population must share it"):
        check_population([make_config("td3", "smoke"), make_config("td3", "smoke", hidden=32,
                                                                   seed=1)])
    with pytest.raises(ValueError, match="^algo: "):
        check_population([make_config("td3", "smoke"), make_config("ddpg", "smoke")])
    with pytest.raises(ValueError, match="same configuration twice"):
        check_population([make_config("td3", "smoke")] * 2)


def test_the_launcher_packs_by_algorithm_and_picks_k_for_the_workers(store: str) -> None:
    grid = parse_grid({
        "name": "packing", "profile": "quick",
        "axes": {"algo": ["ddpg", "td3", "sac"], "strategy": ["random", "dynamic"],
                 "reward": ["all", "target_obstacle", "energy_time"], "seed": [0, 1, 2]},
        "studies": {"table4": {"reward": ["all"]}, "table5": {"strategy": ["dynamic"]}}})
    specs = expand(grid)
    fixed = pack("packing", specs, 12, workers=2)
    assert sorted(len(p.specs) for p in fixed) == [12, 12, 12]
    assert all(len({s.config.algo for s in p.specs}) == 1 for p in fixed)
    auto = pack("packing", specs, None, workers=2)
    # 36 quick runs on 2 workers: six populations of six balance the two workers.
    assert sorted(len(p.specs) for p in auto) == [6] * 6
    assert sorted(s.config_hash for p in auto for s in p.specs) == sorted(
        s.config_hash for s in specs)
    assert pack("packing", specs, 1, workers=2)[0].label.endswith("×1")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
@pytest.mark.parametrize("algo", ALGOS)
def test_a_population_trains_on_the_gpu(store: str, algo: str) -> None:
    results = train_population(_members(algo, episodes=3, device="cuda"), experiment="cuda")
    assert [r.status for r in results] == ["FINISHED"] * 3, [r.reason for r in results]


def test_tuned_alpha_stays_inside_its_bounds_per_member(store: str) -> None:
    # A large learning rate moves α fast; member 0 is bounded below at 0.85, member 1 not.
    base = dict(episodes=3, sac_alpha="tuned", lr=0.05)
    configs = [make_config("sac", "smoke", seed=0, alpha_min=0.85, **base),
               make_config("sac", "smoke", seed=1, **base)]
    bounded, free = train_population(configs, experiment="alpha")
    alphas = [[v for _, v in _curve(store, r.run_id, "episode/explore")] for r in (bounded, free)]
    assert min(alphas[1]) < 0.85  # unbounded, α falls below the bound...
    assert min(alphas[0]) == pytest.approx(0.85, rel=1e-5)  # ...the bounded one stops at it
    with pytest.raises(ValueError, match="alpha_max"):
        make_config("sac", "smoke", alpha_max=-1.0)
