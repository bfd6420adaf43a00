"""The population plan: what a population's training will do, read from a real MLflow
sqlite store and the population's checkpoint folder, before any run is touched.

Runs are made with the real writer (``RunTracker``) and ended by hand; checkpoints with
the real file writer. Nothing trains here.
"""

from __future__ import annotations

from dataclasses import FrozenInstanceError

import pytest
from mlflow.tracking import MlflowClient

from harness.config import RunConfig, make_config
from harness.store.tracking import RunTracker
from harness.training.checkpointing import CheckpointRefused, checkpoint
from harness.training.plan import plan_population, refuse


def _configs() -> list[RunConfig]:
    return [make_config("ddpg", "smoke", seed=seed, episodes=4, checkpoint_every=2)
            for seed in (0, 1, 2)]


def _run(config: RunConfig, uri: str, status: str, experiment: str = "exp") -> str:
    """A run of ``config`` ended ``status`` (nothing trained)."""
    tracker = RunTracker.start(config, experiment, tracking_uri=uri)
    tracker.finish(status, reason=None if status == "FINISHED" else f"ended {status}")
    return tracker.run_id


def test_a_fresh_plan_skips_the_finished_member_and_reopens_the_killed_one(store: str) -> None:
    configs = _configs()
    finished = _run(configs[1], store, "FINISHED")
    killed = _run(configs[2], store, "KILLED")
    gone = _run(configs[0], store, "FAILED")  # no longer reopenable: a new run instead
    plan = plan_population(configs, "exp", store, reopen=[gone, None, killed])
    assert plan.state is None
    assert plan.done == {1: finished}
    assert plan.positions == (0, 2) and plan.index == {0: 0, 2: 1}
    assert plan.members == [configs[0], configs[2]]
    assert plan.run_ids == (None, killed)
    assert plan.opens == (0, 1)
    assert plan.path == checkpoint.checkpoint_path("exp", [configs[0], configs[2]])
    assert plan.hashes == [configs[0].config_hash(), configs[2].config_hash()]
    assert not plan.nothing_to_train
    with pytest.raises(FrozenInstanceError):
        plan.positions = (0,)  # type: ignore[misc]


def test_a_plan_with_every_member_finished_trains_nothing(store: str) -> None:
    configs = _configs()[:2]
    ids = [_run(c, store, "FINISHED") for c in configs]
    plan = plan_population(configs, "exp", store)
    assert plan.nothing_to_train and plan.positions == () and plan.done == dict(enumerate(ids))


def test_a_resumed_plan_holds_every_member_and_opens_only_the_resumable_runs(
        store: str) -> None:
    configs = _configs()
    ids = [_run(configs[0], store, "KILLED"), _run(configs[1], store, "FINISHED"),
           _run(configs[2], store, "KILLED")]
    path = checkpoint.checkpoint_path("exp", configs)
    # The store's checks read the members' statuses and run ids only (the trainer checks
    # the rest when it restores): member 1 was skipped, its run FINISHED elsewhere.
    state = {"members": [{"status": "running"}, {"status": "skipped"}, {"status": "running"}],
             "run_ids": ids}
    checkpoint.save(path, state, members=[c.config_hash() for c in configs])
    plan = plan_population(configs, "exp", store, reopen=[None, None, None])
    assert plan.state is not None and plan.state["run_ids"] == ids
    assert plan.positions == (0, 1, 2) and plan.done == {1: ids[1]}
    assert plan.run_ids == tuple(ids) and plan.opens == (0, 2) and plan.path == path


def test_a_checkpoint_the_store_does_not_vouch_for_is_set_aside_and_the_plan_is_fresh(
        store: str, capsys: pytest.CaptureFixture[str]) -> None:
    configs = _configs()[:2]
    other = _run(make_config("td3", "smoke"), store, "KILLED")  # another configuration's run
    mine = _run(configs[1], store, "KILLED")
    path = checkpoint.checkpoint_path("exp", configs)
    checkpoint.save(path, {"members": [{"status": "running"}] * 2, "run_ids": [other, mine]},
                    members=[c.config_hash() for c in configs])
    plan = plan_population(configs, "exp", store, reopen=[None, mine])
    assert plan.state is None and plan.positions == (0, 1) and plan.run_ids == (None, mine)
    assert not path.exists() and len(list(path.parent.glob("refused-*.pt"))) == 1
    assert f"warning: checkpoint {path} refused: run_ids[0]" in capsys.readouterr().err
    assert MlflowClient(store).get_run(mine).info.status == "KILLED"  # untouched


def test_a_checkpoint_the_trainer_refuses_turns_the_plan_fresh(
        store: str, capsys: pytest.CaptureFixture[str]) -> None:
    configs = _configs()
    finished = _run(configs[0], store, "FINISHED")
    ids = [finished, _run(configs[1], store, "KILLED"), _run(configs[2], store, "KILLED")]
    path = checkpoint.checkpoint_path("exp", configs)
    checkpoint.save(path, {"members": [{"status": "skipped"}, {"status": "running"},
                                       {"status": "running"}], "run_ids": ids})
    resumed = plan_population(configs, "exp", store, reopen=[None, ids[1], None])
    assert resumed.state is not None and resumed.opens == (1, 2)
    fresh = refuse(resumed, CheckpointRefused("it does not fit this population"), store)
    assert fresh.state is None and fresh.positions == (1, 2) and fresh.done == {0: finished}
    assert fresh.run_ids == (ids[1], None)  # the caller's reopen, not the checkpoint's ids
    assert fresh.path == checkpoint.checkpoint_path("exp", configs[1:])
    assert not path.exists() and len(list(path.parent.glob("refused-*.txt"))) == 1
    assert "it does not fit this population" in capsys.readouterr().err
