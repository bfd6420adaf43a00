"""The one MLflow writer, as one import surface: where runs are stored, how a run is
started, logged and ended.

The layout a run leaves behind is the contract documented in ``docs/mlflow_schema.md``.
Everything goes through :class:`mlflow.tracking.MlflowClient` (no fluent global state),
so several runs can live in one process and a run can be resumed by id. The parts live
in modules of their own:

- :mod:`harness.store.client`: the patient client, a fresh store built whole under a
  lock, experiments (:func:`client`, :func:`ensure_experiment`, :func:`store_exists`);
- :mod:`harness.store.runs`: an experiment's runs by config hash, their status, the
  orphans marked KILLED (:func:`existing_runs`, :func:`run_status`,
  :func:`mark_orphans`), with :mod:`harness.store.liveness` (is a run's process alive);
- :mod:`harness.store.commit`: the running code's commit, read from the git files;
- :mod:`harness.store.grid_run`: the parent run of a ``harness grid``, the attached report;
- :mod:`harness.store.ui_links`: each experiment's runs table in the MLflow UI;
- :mod:`harness.store.run_tracker`: :class:`RunTracker`, one run's writer;
- :mod:`harness.store.restore`: a run recreated from an export (``harness import``).

The names below are those the training loop, the launcher and the tests import from
here; new code may import from the modules themselves.
"""

from __future__ import annotations

from harness.contract import resolve_tracking_uri
from harness.store.client import StoreError, client, ensure_experiment, store_exists
from harness.store.commit import git_commit
from harness.store.commit import read_commit as _read_commit
from harness.store.grid_run import attach_report, start_grid_run
from harness.store.restore import restore_run
from harness.store.run_tracker import RETURN_KEY, RunTracker, read_artifact_text
from harness.store.runs import (
    RunInfoLite,
    existing_runs,
    experiment_id,
    mark_orphans,
    run_info,
    run_status,
)
from harness.store.ui_links import ui_links

__all__ = [
    "RETURN_KEY", "RunInfoLite", "RunTracker", "StoreError", "_read_commit",
    "attach_report", "client", "ensure_experiment", "existing_runs", "experiment_id",
    "git_commit", "mark_orphans", "read_artifact_text", "resolve_tracking_uri",
    "restore_run", "run_info", "run_status", "start_grid_run", "store_exists", "ui_links",
]
