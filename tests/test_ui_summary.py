"""What the MLflow UI shows at a glance: a run's key numbers, its description, previewable
tables, a readable GIF, and a grid parent's summary. Real training, real sqlite store."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import imageio.v3 as iio
import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.contract import (
    EPISODES_CSV,
    EPISODES_TABLE,
    EVAL_CSV,
    EVAL_TABLE,
    GREEDY_GIF,
    KEY_PREFIX,
    TAG_NOTE,
)
from harness.grids.launch import run_grid
from harness.store import tracking
from harness.store.ui_summary import grid_summary, log_grid_summary
from harness.training.runner import train, train_population

pytestmark = pytest.mark.slow  # trains a grid


def _download(client: MlflowClient, run_id: str, name: str, tmp: Path) -> Path:
    return Path(client.download_artifacts(run_id, name, str(tmp)))


def test_a_member_run_carries_its_key_numbers_note_csv_tables_and_a_readable_gif(
        store: str, tmp_path: Path) -> None:
    config = make_config("ddpg", "smoke", episodes=4, gif=True)
    result = train(config, experiment="ui")
    client = MlflowClient(store)
    run = client.get_run(result.run_id)
    key = {k[len(KEY_PREFIX):]: v for k, v in run.data.metrics.items()
           if k.startswith(KEY_PREFIX)}
    assert key["eval_return"] == run.data.metrics["eval/return"]  # the last evaluation
    evals = [m.value for m in client.get_metric_history(result.run_id, "eval/return")]
    assert key["best_eval_return"] == max(evals)
    assert key["train_success_rate"] == run.data.metrics["summary/success_rate"]
    assert math.isclose(key["train_return"], run.data.metrics["summary/mean_return"])
    assert key["unhealthy"] == float(run.data.tags["health"] == "unhealthy")
    assert sorted(run.data.metrics)[0].startswith(KEY_PREFIX)  # sorts first in the UI
    note = run.data.tags[TAG_NOTE]
    assert note.startswith(f"**{config.run_name}**") and "FINISHED at episode 4 of 4" in note
    assert f"return {key['eval_return']:.2f}" in note
    for table, csv in ((EPISODES_TABLE, EPISODES_CSV), (EVAL_TABLE, EVAL_CSV)):
        parquet = pd.read_parquet(_download(client, result.run_id, table, tmp_path))
        text = pd.read_csv(_download(client, result.run_id, csv, tmp_path))
        pd.testing.assert_frame_equal(text, parquet, check_dtype=False)
    gif = _download(client, result.run_id, GREEDY_GIF, tmp_path).read_bytes()
    assert iio.imread(io.BytesIO(gif), index=0).shape[:2] == (480, 640)


def test_the_grid_parent_run_carries_the_grid_summary(store: str) -> None:
    configs = [make_config("td3", "smoke", seed=s, strategy=st, episodes=2)
               for s, st in ((0, "dynamic"), (1, "random"), (2, "random"))]
    results = train_population(configs, experiment="g")
    parent = tracking.start_grid_run("g", "grid-g-now", "harness grid g.yaml")
    client = MlflowClient(store)
    log_grid_summary(client, parent, [r.run_id for r in results] + [""])
    run = client.get_run(parent)
    metrics = {k[len(KEY_PREFIX):]: v for k, v in run.data.metrics.items()}
    members = [client.get_run(r.run_id).data.metrics for r in results]
    assert metrics["runs"] == metrics["finished"] == 3 and metrics["failed"] == 0
    assert metrics["train_success_rate"] == sum(m["summary/success_rate"]
                                                for m in members) / 3
    assert math.isclose(metrics["train_return"],
                        sum(m["summary/mean_return"] for m in members) / 3)
    unhealthy = sum(client.get_run(r.run_id).data.tags["health"] == "unhealthy"
                    for r in results)
    assert metrics["unhealthy"] == unhealthy
    note = run.data.tags[TAG_NOTE]
    assert note.startswith(f"**3 runs**: 3 finished, 0 failed, {unhealthy} unhealthy")
    assert "| td3 dynamic | 1 | 1 |" in note and "| td3 random | 2 | 2 |" in note
    assert grid_summary(client, [])[0]["runs"] == 0


def test_a_grid_leaves_its_summary_on_its_parent_run(store: str, tmp_path: Path) -> None:
    grid = {"name": "tinyui", "profile": "smoke",
            "axes": {"algo": ["ddpg", "sac"], "strategy": ["random"], "reward": ["all"],
                     "seed": [0]},
            "overrides": {"episodes": 2, "max_steps": 8}}
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(grid, sort_keys=False))
    assert run_grid(str(path), workers=1, progress=False) == 0
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("tinyui")
    parents = client.search_runs([exp.experiment_id],
                                 filter_string="tags.`harness.kind` = 'grid'")
    assert len(parents) == 1
    metrics = parents[0].data.metrics
    assert metrics[f"{KEY_PREFIX}runs"] == metrics[f"{KEY_PREFIX}finished"] == 2
    assert parents[0].data.tags[TAG_NOTE].startswith("**2 runs**: 2 finished, 0 failed")


def test_the_printed_links_open_a_shared_view_of_the_key_columns(store: str) -> None:
    train(make_config("sac", "smoke", episodes=2), experiment="view")
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("view")
    links = tracking.ui_links("http://127.0.0.1:5000", store)
    assert links == [("view", f"http://127.0.0.1:5000/#/experiments/{exp.experiment_id}/runs"
                      "?workflowType=machine_learning&viewStateShareKey=harness")]
    state = json.loads(client.get_experiment(exp.experiment_id).tags[
        "mlflow.sharedViewState.harness"])
    run = client.search_runs([exp.experiment_id])[0]
    shown = {c.split(".", 1)[1].strip("`") for c in state["selectedColumns"]}
    assert {f"{KEY_PREFIX}eval_return", f"{KEY_PREFIX}train_return", "algo", "health"} <= shown
    assert {k for k in run.data.metrics if k.startswith(KEY_PREFIX)} <= shown
    assert tracking.ui_links("http://127.0.0.1:5000", store) == links  # written once
