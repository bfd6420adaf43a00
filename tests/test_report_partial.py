"""`python -m reports.partial`: a study's runs of any status, in blocks, from MLflow."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.training.runner import train

pytestmark = pytest.mark.slow  # trains two runs, spawns the command

REPO = Path(__file__).resolve().parents[1]


def test_blocks_are_the_means_of_each_runs_logged_episodes_failed_ones_too(
        store: str, tmp_path: Path) -> None:
    runs = {s: train(make_config("td3", "smoke", strategy=s, seed=0, episodes=5),
                     experiment="part") for s in ("random", "dynamic")}
    client = MlflowClient(store)
    client.set_terminated(runs["dynamic"].run_id, status="FAILED")  # as a diverged member
    out = tmp_path / "partial"
    done = subprocess.run([sys.executable, "-m", "reports.partial", "part", "--out", str(out),
                           "--block", "2", "--tracking-uri", store], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "partial: 2 runs, 10 episodes" in done.stdout
    blocks = pd.read_csv(out / "blocks.csv")
    for strategy, run in runs.items():
        mine = blocks[blocks["run_name"].str.startswith(f"td3-{strategy}")]
        assert mine["first"].tolist() == [1, 3, 5] and mine["episodes"].tolist() == [2, 2, 1]
        returns = [m.value for m in sorted(client.get_metric_history(
            run.run_id, "episode/return"), key=lambda m: m.step)]
        expect = [np.mean(returns[0:2]), np.mean(returns[2:4]), returns[4]]
        assert mine["return"].to_numpy() == pytest.approx(expect, rel=1e-5)  # CSV: 6 digits
    rows = pd.read_csv(out / "curves.csv")
    assert set(rows["status"]) == {"FINISHED", "FAILED"} and len(rows) == 10
    assert "FAILED, 5 episodes" in (out / "blocks.md").read_text()
