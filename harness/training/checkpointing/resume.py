"""A population's checkpoint, checked before it is trusted: read (its digest and format:
``harness.training.checkpointing.checkpoint``), its identities against the store
(:func:`load_checked`) and its structure and values against the population
(:func:`restore`, ``Trainer.check_state``). Each failure is a
:class:`~harness.training.checkpointing.checkpoint.CheckpointRefused`; the caller
(``harness.training.plan``) keeps the file aside and starts the population afresh."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from harness.config import RunConfig
from harness.training.checkpointing import checkpoint
from harness.training.checkpointing.checkpoint import CheckpointMismatch

if TYPE_CHECKING:
    from harness.training.callbacks import Callback
    from harness.training.protocol import PopulationTrainer


def restore(kind: type[PopulationTrainer], members: list[RunConfig], state: dict[str, Any],
            callback: Callback) -> PopulationTrainer | None:
    """The population of ``members`` restored by ``kind.from_checkpoint`` from ``state``
    with ``callback`` (and no sinks yet), or :class:`~harness.training.checkpointing.
    checkpoint.CheckpointRefused` if the checkpoint does not fit it (nothing is changed:
    the runs are not touched).

    Any other fault returns None: the population is then built again where its failure
    is recorded on its runs.
    """
    if len(state["run_ids"]) != len(members):
        raise checkpoint.CheckpointRefused(f"it holds {len(state['run_ids'])} MLflow run ids "
                                           f"for {len(members)} members")
    try:
        return kind.from_checkpoint(members, [None] * len(members), state, callback=callback)
    except CheckpointMismatch as exc:
        raise checkpoint.CheckpointRefused(f"it does not fit this population ({exc})") from None
    except Exception:
        return None


# A member's status in a checkpoint → the statuses its MLflow run may have then.
_RUN_STATUS = {"running": ("RUNNING", "KILLED"), "finished": ("FINISHED",),
               "failed": ("FAILED",), "skipped": ("RUNNING", "KILLED", "FINISHED", "FAILED")}


def load_checked(path: Any, uri: str, experiment: str,
                 configs: Sequence[RunConfig]) -> dict[str, Any] | None:
    """The population's checkpoint, checked against the store: each run id names a run
    of ``experiment`` whose config hash is its member's and whose status is one the
    member's can have (so no checkpoint redirects one run's training into another);
    :class:`~harness.training.checkpointing.checkpoint.CheckpointRefused` otherwise. None:
    no checkpoint.
    """
    # MLflow is imported here: the trainer imports this package and never reads the store.
    from harness.store.tracking import experiment_id, run_info

    state = checkpoint.load(path)
    if not state:
        return state
    ids = state.get("run_ids")
    if not isinstance(ids, list) or not ids or not all(isinstance(i, str) for i in ids):
        raise checkpoint.CheckpointRefused("it has no MLflow run ids")
    members = state.get("members")
    if not isinstance(members, list) or len(members) != len(ids) or len(ids) != len(configs):
        raise checkpoint.CheckpointRefused(f"it holds {len(ids)} MLflow run ids for "
                                           f"{len(configs)} members")
    exp_id = experiment_id(experiment, uri)
    for k, (run_id, cfg) in enumerate(zip(ids, configs, strict=True)):
        run = run_info(run_id, uri)
        if run is None or run.experiment_id != exp_id:
            raise checkpoint.CheckpointRefused(
                f"run_ids[{k}]: MLflow run {run_id[:40]} is not in experiment {experiment} "
                f"of {uri}")
        if run.config_hash != cfg.config_hash():
            raise checkpoint.CheckpointRefused(
                f"run_ids[{k}]: MLflow run {run_id} is configuration {run.config_hash}, not "
                f"its member's {cfg.config_hash()}")
        status = members[k].get("status") if isinstance(members[k], dict) else None
        if run.status not in _RUN_STATUS.get(status, ()):
            raise checkpoint.CheckpointRefused(
                f"members[{k}]: status {str(status)[:20]!r} but its MLflow run {run_id} is "
                f"{run.status}")
    return state
