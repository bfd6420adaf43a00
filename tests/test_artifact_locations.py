"""Every artifact location is checked, whatever its scheme (issue 41.4): an experiment of
the local store whose artifacts would land outside HARNESS_HOME — a bare path (a store
MLflow created itself: ``<cwd>/mlruns/0``) or ``mlflow-artifacts:`` (a store ``mlflow
server`` created) — is refused with one line and creates nothing; ``harness ui`` as the
first command creates the store the harness way, so ``Default`` is inside it.
Commands in a fresh process, real sqlite stores."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from net_support import free_port

pytestmark = pytest.mark.slow  # spawns the CLI to train runs

ROOT = Path(__file__).resolve().parents[1]
RUN = [sys.executable, "-m", "harness_cli", "run", "--algo", "ddpg", "--profile", "smoke",
       "--quiet", "--experiment", "Default", "--set", "episodes=2"]


def _env(home: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return {**env, "HARNESS_HOME": str(home)}


def _made_by_mlflow(home: Path, root: str | None) -> str:
    """A store MLflow creates itself (its Default experiment where MLflow puts it)."""
    home.mkdir(parents=True)
    uri = f"sqlite:///{home / 'mlflow.db'}"
    if root is None:  # as MlflowClient(uri).search_experiments() does first
        MlflowClient(uri).search_experiments()
    else:  # as `mlflow server --default-artifact-root ROOT` does
        from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

        SqlAlchemyStore(uri, root).engine.dispose()
    return MlflowClient(uri).get_experiment_by_name("Default").artifact_location


@pytest.mark.parametrize("root,shown", [(None, "mlruns/0"),
                                        ("mlflow-artifacts:/", "mlflow-artifacts:/0")])
def test_default_outside_the_store_is_refused_in_one_line_and_nothing_is_written(
        root: str | None, shown: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    home = tmp_path / "home"
    location = _made_by_mlflow(home, root)
    assert shown in location
    done = subprocess.run(RUN, cwd=cwd, env=_env(home), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = [ln for ln in done.stderr.splitlines() if "INFO" not in ln]
    assert len(lines) == 1 and lines[0].startswith(
        "error: experiment 'Default' of ") and shown in lines[0], lines
    assert list(cwd.iterdir()) == []  # no ./mlruns
    client = MlflowClient(f"sqlite:///{home / 'mlflow.db'}")
    assert client.search_runs([client.get_experiment_by_name("Default").experiment_id]) == []


def test_harness_ui_first_creates_the_store_with_default_inside(tmp_path: Path) -> None:
    home = tmp_path / "home"
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    ui = subprocess.Popen([sys.executable, "-m", "harness_cli", "ui", "--port", str(free_port())],
                          cwd=cwd, env=_env(home), stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while not (home / "mlflow.db").exists() and time.time() < deadline:
            time.sleep(0.2)
    finally:
        ui.terminate()
        ui.wait(timeout=60)
    client = MlflowClient(f"sqlite:///{home / 'mlflow.db'}")
    location = client.get_experiment_by_name("Default").artifact_location
    assert location.startswith("file://") and str(home) in location
    done = subprocess.run(RUN, cwd=cwd, env=_env(home), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert list(cwd.iterdir()) == []
    (run,) = client.search_runs([client.get_experiment_by_name("Default").experiment_id])
    assert run.info.artifact_uri.startswith(f"file://{home}")
