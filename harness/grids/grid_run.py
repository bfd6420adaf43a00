"""What one ``harness grid`` invocation records in MLflow around its runs: the parent
"grid run" (the grid file, the plan, the command; at the end the summary and a status)
and, after a worker died or the store refused a write, the runs it left RUNNING marked
KILLED."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import yaml

from harness.contract import COMMAND_FILE, GRID_FILE, PLAN_FILE, SUMMARY_FILE
from harness.grids.grid import Grid
from harness.grids.launch_texts import Outcome


def _grid_text(source: Any, grid: Grid) -> str:
    """The grid file as given (a path), else the grid as YAML."""
    if isinstance(source, str | Path):
        return Path(source).read_text(encoding="utf-8")
    return yaml.safe_dump(grid.model_dump(), sort_keys=False)


def open_grid_run(grid: Grid, uri: str, command: str, source: Any, plan_text: str) -> str:
    """The parent run of this invocation, holding the grid file and the plan ("" on error)."""
    from harness.store import tracking

    run_id = ""
    try:
        name = f"grid-{grid.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_id = tracking.start_grid_run(grid.name, name, command, uri)
        mlflow_client = tracking.client(uri)
        mlflow_client.log_text(run_id, _grid_text(source, grid), GRID_FILE)
        mlflow_client.log_text(run_id, plan_text + "\n", PLAN_FILE)
        mlflow_client.log_text(run_id, command + "\n", COMMAND_FILE)
    except Exception as exc:  # the grid still runs; only its parent run (or files) missing
        what = f"grid run {run_id} lacks its files" if run_id else "no grid run in MLflow"
        print(f"warning: {what}: {type(exc).__name__}: {exc}".splitlines()[0],
              file=sys.stderr)
    return run_id  # once created, it is ended at the end like any


def close_grid_run(run_id: str, uri: str, summary_text: str, outcomes: list[Outcome],
                   stopped: bool) -> str | None:
    """End the grid run with its summary; its status is set even when the store cannot
    take the summary. Returns the storage error (one line) that left it RUNNING, if one
    did; any other error is a warning."""
    from harness.store import tracking, ui_summary
    from harness.store.storage import StorageError

    status = ("KILLED" if stopped or any(o.status == "KILLED" for o in outcomes)
              else "FINISHED" if all(o.status in ("FINISHED", "RUNNING") for o in outcomes)
              else "FAILED")
    try:
        mlflow_client = tracking.client(uri)
        try:
            mlflow_client.log_text(run_id, summary_text + "\n", SUMMARY_FILE)
            ui_summary.log_grid_summary(mlflow_client, run_id, [o.run_id for o in outcomes])
        except StorageError:  # the summary is printed; the status matters more
            pass
        mlflow_client.set_terminated(run_id, status=status)
    except StorageError as exc:
        return str(exc)
    except Exception as exc:
        print(f"warning: grid run {run_id}: {type(exc).__name__}: {exc}".splitlines()[0],
              file=sys.stderr)
    return None


def end_left_runs(experiment: str, uri: str, stale_after_s: float, full: str | None,
                  outcomes: dict[str, Outcome]) -> tuple[str | None, int]:
    """Mark KILLED the runs left RUNNING by a dead process (a worker, or one whose store
    refused a write; reason: the storage error ``full`` when there is one) and read them
    so in ``outcomes``. Returns the storage error (``full``, or the one that kept the
    marking from the store) and how many runs it left RUNNING (orphans for the next
    start to mark)."""
    from harness.store import tracking
    from harness.store.runs import ORPHAN_REASON
    from harness.store.storage import StorageError

    reason = f"{full}; a rerun resumes it" if full else ORPHAN_REASON
    try:
        marked = set(tracking.mark_orphans(experiment, uri, stale_after_s=stale_after_s,
                                           reason=reason))
    except StorageError as exc:
        try:
            left = len(tracking.mark_orphans(experiment, uri, stale_after_s=stale_after_s,
                                             dry_run=True))
        except Exception:  # noqa: BLE001 (not even readable: say what is known)
            left = 0
        return full or str(exc), left
    for key, o in outcomes.items():
        if o.run_id in marked:
            outcomes[key] = Outcome(o.spec, "KILLED", o.wall_s, o.reason, o.run_id)
    return full, 0
