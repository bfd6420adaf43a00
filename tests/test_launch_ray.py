"""The Ray backend: a local Ray (2 CPUs) runs a tiny grid to completion, same store."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

from harness.grids.grid import expand, parse_grid
from harness.grids.launch import run_grid
from harness.store import tracking

pytestmark = pytest.mark.slow  # starts Ray

ray = pytest.importorskip("ray")


def test_ray_backend_runs_the_grid_to_completion(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    # No MLFLOW_TRACKING_URI and a relative HARNESS_HOME: the driver resolves the sqlite
    # path and hands it to the Ray workers, whose working directory is not ours.
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    # Ray's 30 s for a starting raylet to register: the launcher raises it (issue 24's
    # "timed out during startup" under load); the variable is restored after the test.
    monkeypatch.setenv("RAY_raylet_start_wait_time_s", "0")
    monkeypatch.delenv("RAY_raylet_start_wait_time_s")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HARNESS_HOME", "home")
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump({
        "name": "rayed", "profile": "smoke",
        "axes": {"algo": ["ddpg", "sac"], "strategy": ["dynamic"], "reward": ["all"],
                 "seed": [0]},
        "studies": {"table4": {}},
        "overrides": {"episodes": 2, "max_steps": 8},
    }))
    grid = parse_grid(yaml.safe_load(path.read_text()))
    assert not ray.is_initialized()
    assert run_grid(path, workers=2, backend="ray", progress=False) == 0
    assert not ray.is_initialized()  # the launcher shut down the Ray it started
    assert os.environ["RAY_raylet_start_wait_time_s"] == "120"
    assert "grid rayed: 2 runs: 2 FINISHED" in capsys.readouterr().out

    uri = f"sqlite:///{tmp_path / 'home' / 'mlflow.db'}"
    assert tracking.resolve_tracking_uri() == uri
    runs = [r for rs in tracking.existing_runs("rayed", uri).values() for r in rs]
    assert sorted(r.tags["config_hash"] for r in runs) == sorted(
        s.config_hash for s in expand(grid))
    assert all(r.status == "FINISHED" and r.tags["grid"] == "rayed" for r in runs)
    # Rerun on Ray: everything is done, nothing is started (Ray is not even needed).
    assert run_grid(path, backend="ray", progress=False) == 0
    assert len([r for rs in tracking.existing_runs("rayed", uri).values() for r in rs]) == 2
