"""Shared fixtures: every test gets its own real MLflow sqlite store and HARNESS_HOME."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A fresh local store under ``tmp_path``; returns its tracking URI."""
    home = tmp_path / "home"
    monkeypatch.setenv("HARNESS_HOME", str(home))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return f"sqlite:///{home / 'mlflow.db'}"


@pytest.fixture
def fresh_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A harness home and tracking store that do not exist yet (for "creates nothing")."""
    home = tmp_path / "home"
    monkeypatch.setenv("HARNESS_HOME", str(home))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{home / 'mlflow.db'}")
    return home


# Test tiers: `make test-fast` runs `-m "not slow"` (the pure tests: equations, grid,
# config, report math, readings), `make test` runs everything. Slow, by reading: a test
# that trains runs, starts Ray, spawns CLI subprocesses, builds PDFs or waits out a lock.
# A slow test says so in its own file: `pytestmark = pytest.mark.slow` at the top of a
# file slow as a whole, `@pytest.mark.slow` on a slow test in a file of pure ones.
