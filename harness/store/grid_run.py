"""The parent run of a ``harness grid`` invocation, and the report attached to the latest one."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from harness.contract import (
    GRID_KIND,
    REPORT_DIR,
    TAG_GRID,
    TAG_HEARTBEAT,
    TAG_HOST,
    TAG_PID,
    TAG_RUN_KIND,
    TAG_RUN_NAME,
    resolve_tracking_uri,
)
from harness.store.client import client, ensure_experiment
from harness.store.commit import source_tags


def start_grid_run(experiment: str, run_name: str, command: str,
                   tracking_uri: str | None = None) -> str:
    """Open the parent run of one ``harness grid`` invocation; return its id.

    Tagged ``harness.kind=grid`` (``contract.iter_runs`` leaves it out of the members)
    and with this process's host/pid, so a driver that dies leaves an orphan that the
    next grid marks KILLED like any run.
    """
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    exp_id = ensure_experiment(experiment, mlflow_client.tracking_uri)
    tags = {TAG_RUN_KIND: GRID_KIND, TAG_GRID: experiment, TAG_RUN_NAME: run_name,
            TAG_HOST: socket.gethostname(), TAG_PID: str(os.getpid()),
            TAG_HEARTBEAT: f"{time.time():.1f}", **source_tags(command)}
    return mlflow_client.create_run(exp_id, run_name=run_name, tags=tags).info.run_id



def attach_report(experiment: str, pdf: Path, tracking_uri: str | None = None) -> str | None:
    """Log ``pdf`` as ``report/report.pdf`` on the experiment's latest grid run (the parent
    run of the last ``harness grid``), so the UI shows the report beside the runs; its id,
    or None when the experiment has no grid run (runs made by ``harness run`` alone)."""
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    exp = mlflow_client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    latest = mlflow_client.search_runs([exp.experiment_id],
                                       filter_string=f"tags.`{TAG_RUN_KIND}` = '{GRID_KIND}'",
                                       order_by=["attributes.start_time DESC"], max_results=1)
    if not latest:
        return None
    run_id = latest[0].info.run_id
    mlflow_client.log_artifact(run_id, str(pdf), artifact_path=REPORT_DIR)
    return run_id
