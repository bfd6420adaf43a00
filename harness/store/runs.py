"""The runs of an experiment as the launcher sees them: listed by config hash, their
status, and the orphans (RUNNING runs whose process is gone) marked KILLED."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterable
from contextlib import suppress
from dataclasses import dataclass, field
from typing import Any

from mlflow.exceptions import MlflowException

from harness.contract import (
    TAG_CONFIG_HASH,
    TAG_FAILURE_REASON,
    TAG_HEARTBEAT,
    TAG_HOST,
    TAG_KILLED_REASON,
    TAG_PID,
    TAG_PROGRESS,
    iter_runs,
    resolve_tracking_uri,
)
from harness.store.client import client, store_exists
from harness.store.liveness import process_alive
from harness.store.storage import StorageError


@dataclass(frozen=True)
class RunInfoLite:
    """What the launcher needs to know of an existing run."""

    run_id: str
    status: str
    run_name: str
    start_time: int
    tags: dict[str, str] = field(default_factory=dict)


def existing_runs(experiment: str, tracking_uri: str | None = None,
                  grid_runs: bool = False) -> dict[str, list[RunInfoLite]]:
    """All runs of ``experiment`` keyed by their ``config_hash`` tag, and the parent runs
    of grid invocations (which have none) under ``""`` when ``grid_runs``. Creates
    nothing."""
    uri = tracking_uri or resolve_tracking_uri()
    if not store_exists(uri):
        return {}
    mlflow_client = client(uri)
    exp = mlflow_client.get_experiment_by_name(experiment)
    if exp is None:
        return {}
    out: dict[str, list[RunInfoLite]] = {}
    for run in iter_runs(mlflow_client, exp.experiment_id, grid_runs=grid_runs):
        tags = dict(run.data.tags)
        lite = RunInfoLite(run.info.run_id, run.info.status, run.info.run_name or "",
                           run.info.start_time or 0, tags)
        out.setdefault(tags.get(TAG_CONFIG_HASH, ""), []).append(lite)
    return out


def episodes_done(experiment: str, hashes: set[str], tracking_uri: str | None = None) -> int:
    """Episodes recorded so far by the newest run of each of ``hashes`` (progress bars)."""
    newest: dict[str, RunInfoLite] = {}
    for key, runs in existing_runs(experiment, tracking_uri).items():
        if key in hashes and runs:
            newest[key] = max(runs, key=lambda r: r.start_time)
    return sum(int(r.tags.get(TAG_PROGRESS, "0") or 0) for r in newest.values())


def run_status(run_id: str | None, tracking_uri: str | None = None) -> str | None:
    """Status of an active run ``run_id`` (RUNNING, FINISHED, ...), None when there is none."""
    found = run_info(run_id, tracking_uri)
    return found.status if found is not None else None


@dataclass(frozen=True)
class RunIdentity:
    """Who an active run is: its experiment, its config hash tag and its status."""

    experiment_id: str
    config_hash: str
    status: str


def run_info(run_id: str | None, tracking_uri: str | None = None) -> RunIdentity | None:
    """The identity of active run ``run_id``, None when there is none."""
    if not run_id:
        return None
    try:
        run = client(tracking_uri or resolve_tracking_uri()).get_run(run_id)
    except MlflowException:
        return None
    if run.info.lifecycle_stage != "active":
        return None
    return RunIdentity(run.info.experiment_id, run.data.tags.get(TAG_CONFIG_HASH, ""),
                       run.info.status)


def experiment_id(experiment: str, tracking_uri: str | None = None) -> str | None:
    """The id of ``experiment`` in the store, None when it has none (nothing is created)."""
    uri = tracking_uri or resolve_tracking_uri()
    if not store_exists(uri):
        return None
    exp = client(uri).get_experiment_by_name(experiment)
    return exp.experiment_id if exp is not None else None


ORPHAN_REASON = "process died without ending the run"


def mark_orphans(experiment: str, tracking_uri: str | None = None, stale_after_s: float = 120.0,
                 dry_run: bool = False, reason: str = ORPHAN_REASON) -> list[str]:
    """Mark RUNNING runs whose process is gone as KILLED (``killed_reason``: ``reason``);
    return their ids.

    A run is an orphan when its process ran on this host and is dead, or (for runs of
    other hosts) when its heartbeat is older than ``stale_after_s``. The parent run of a
    grid invocation whose driver died is one too. A store that cannot be written raises
    :class:`~harness.store.storage.StorageError` (the runs stay orphans for the next
    start).
    """
    uri = tracking_uri or resolve_tracking_uri()
    orphans = []
    now = time.time()
    for runs in existing_runs(experiment, uri, grid_runs=True).values():
        for run in runs:
            if run.status != "RUNNING":
                continue
            alive = process_alive(run.tags.get(TAG_HOST, ""), run.tags.get(TAG_PID, ""))
            beat = float(run.tags.get(TAG_HEARTBEAT, run.start_time / 1000))
            if alive is False or (alive is None and now - beat > stale_after_s):
                orphans.append(run.run_id)
    if not dry_run:
        mlflow_client = client(uri)
        for run_id in orphans:
            end_run(mlflow_client, run_id, "KILLED", reason)
    return orphans


def end_run(mlflow_client: Any, run_id: str, status: str, reason: str) -> None:
    """End ``run_id`` with ``status`` and its reason tag (``killed_reason`` or
    ``failure_reason``). The tag is best effort on a store that cannot take it (a full
    disk may still take the status, an update in place); the status is not."""
    key = TAG_FAILURE_REASON if status == "FAILED" else TAG_KILLED_REASON
    with suppress(StorageError):
        mlflow_client.set_tag(run_id, key, reason[:4900])
    mlflow_client.set_terminated(run_id, status=status)


def end_own_runs(experiment: str, reason: str, tracking_uri: str | None = None) -> list[str]:
    """End KILLED (``killed_reason``: ``reason``) the runs of ``experiment`` that this
    process left RUNNING (its host and pid), e.g. when the store refused a write in the
    middle of a population; their ids. Best effort: what the store cannot take stays
    RUNNING, an orphan that the next start marks."""
    uri = tracking_uri or resolve_tracking_uri()
    me, host = str(os.getpid()), socket.gethostname()
    ended = []
    try:
        mine = [r.run_id for rs in existing_runs(experiment, uri).values() for r in rs
                if r.status == "RUNNING" and r.tags.get(TAG_PID) == me
                and r.tags.get(TAG_HOST) == host]
        for run_id in mine:  # (a store with none is never opened, nor created)
            end_run(client(uri), run_id, "KILLED", reason)
            ended.append(run_id)
    except (MlflowException, OSError):  # the store cannot take it (or be read) now
        pass
    return ended


#: "The latest FINISHED run" of a configuration, the one the report reads and an export
#: carries: the latest to end, then to start, then the greatest run id (the columns
#: ``reports.fetch`` sorts its runs by).
LATEST_ORDER = ("end_time", "start_time", "run_id")


def latest_finished(runs: Iterable[Any]) -> Any | None:
    """The latest FINISHED of ``runs`` (MLflow ``Run`` objects) by :data:`LATEST_ORDER`;
    None when none is FINISHED."""
    done = [r for r in runs if r.info.status == "FINISHED"]
    return max(done, default=None, key=lambda r: (r.info.end_time or 0,
                                                  r.info.start_time or 0, r.info.run_id))
