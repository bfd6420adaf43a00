"""Links to each experiment's runs table in the MLflow UI (``harness ui``)."""

from __future__ import annotations

from harness.contract import resolve_tracking_uri
from harness.store.client import client
from harness.store.ui_summary import shared_view

#: MLflow 3's UI opens an experiment on its GenAI overview ("Send your first trace")
#: unless the URL asks for the model-training views; this query does (checked in
#: headless Chromium against MLflow 3.18, docs/mlflow_schema.md).
UI_QUERY = "workflowType=machine_learning"


def ui_links(base: str, tracking_uri: str | None = None) -> list[tuple[str, str]]:
    """(experiment name, URL of its runs table) for every experiment of the store that
    has a run, ``base`` the UI's address (``http://127.0.0.1:5000``)."""
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    out = []
    for exp in mlflow_client.search_experiments():
        if mlflow_client.search_runs([exp.experiment_id], max_results=1):
            out.append((exp.name, f"{base}/#/experiments/{exp.experiment_id}/runs?{UI_QUERY}"
                        + shared_view(mlflow_client, exp)))  # the key columns shown
    return sorted(out)

