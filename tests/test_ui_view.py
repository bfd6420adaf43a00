"""The MLflow UI opens on the study (issue 40.2): experiments of the training kind, with a
description; the link ``harness ui`` / ``harness grid`` print names the training view and
the study view, whose columns put the key ones first."""

from __future__ import annotations

import json
from pathlib import Path

from mlflow.tracking import MlflowClient

from harness.store.client import ensure_experiment
from harness_cli.ui import study_columns, study_link, study_view


def test_a_created_experiment_is_of_the_training_kind_and_described(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    exp = MlflowClient(uri).get_experiment(ensure_experiment("quick", uri))
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    assert "`harness grid` invocation" in exp.tags["mlflow.note.content"]


def test_the_link_opens_the_training_view_on_the_key_columns(tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.get_experiment(ensure_experiment("remedies", uri))
    link = study_link("http://127.0.0.1:5000", client, exp, ["bootstrap_guide"])
    assert link == (f"http://127.0.0.1:5000/#/experiments/{exp.experiment_id}/runs"
                    "?workflowType=machine_learning&viewStateShareKey=study")
    state = json.loads(client.get_experiment(exp.experiment_id).tags[
        "mlflow.sharedViewState.study"])
    assert state["selectedColumns"][:10] == [
        "tags.`algo`", "tags.`strategy`", "tags.`reward`", "tags.`seed`",
        "tags.`axis.bootstrap_guide`", "tags.`health`",
        "metrics.`final_eval/final_reached_rate`", "metrics.`final_eval/final_success_rate`",
        "metrics.`final_eval/final_return`", "metrics.`summary/success_rate`"]
    assert state["columnOrder"] == state["selectedColumns"]
    assert [k["groupByData"] for k in state["groupBy"]["groupByKeys"]] == [
        "algo", "strategy", "reward", "axis.bootstrap_guide"]  # a configuration: no seed
    assert state["runsHiddenMode"] == "SHOW_ALL"  # every run in the charts


def test_no_extra_axis_no_extra_column() -> None:
    assert study_columns() == study_view()["selectedColumns"]
    assert not any("axis." in c for c in study_columns())
