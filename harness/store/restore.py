"""A run recreated from another store's record (``harness import``)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from mlflow.entities import Metric

from harness.contract import CSV_COPIES, TAG_CONFIG_HASH
from harness.store.client import BATCH_LIMIT, client, log_params


def restore_run(experiment_id: str, tracking_uri: str, *, run_name: str,
                tags: dict[str, str], params: dict[str, str],
                metrics: list[tuple[str, float, int, int]], artifacts: Path, status: str,
                start_time: int, end_time: int | None) -> str:
    """Recreate a run carried from another store (``harness import``, harness/store/archive.py).

    ``metrics`` are ``(key, value, timestamp, step)`` points; each table's CSV copy
    (``CSV_COPIES``), which an export leaves out, is written again from the table. The run gets its
    ``config_hash`` tag last, after it has ended with ``status``: until then no grid
    takes it for its configuration (a grid would resume a KILLED one), and a run whose
    writing fails is deleted. Returns the new run's id.
    """
    mlflow_client = client(tracking_uri)
    key = tags.get(TAG_CONFIG_HASH, "")
    run_id = mlflow_client.create_run(
        experiment_id, start_time=start_time, run_name=run_name,
        tags={k: v for k, v in tags.items() if k != TAG_CONFIG_HASH}).info.run_id
    try:
        log_params(mlflow_client, run_id, params)
        points = [Metric(k, v, ts, step) for k, v, ts, step in metrics]
        for i in range(0, len(points), BATCH_LIMIT):
            mlflow_client.log_batch(run_id, metrics=points[i : i + BATCH_LIMIT])
        mlflow_client.log_artifacts(run_id, str(artifacts))
        for table, csv in CSV_COPIES.items():  # an export leaves the CSV copies out
            if (artifacts / table).is_file() and not (artifacts / csv).exists():
                text = pd.read_parquet(artifacts / table).to_csv(index=False)
                mlflow_client.log_text(run_id, text, csv)
        mlflow_client.set_terminated(run_id, status=status, end_time=end_time)
        mlflow_client.set_tag(run_id, TAG_CONFIG_HASH, key)
    except BaseException:
        mlflow_client.delete_run(run_id)
        raise
    return run_id
