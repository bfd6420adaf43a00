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
#
# Not yet moved into their files (the report tests, edited elsewhere at the time): each
# entry goes when its file carries the mark; a renamed test here would turn fast, so
# keep this empty rather than longer.
_NOT_YET_MARKED = {
    "test_report.py": None,  # the whole file
    "test_report_aggregates.py": {"test_tiny_grid_with_an_extra_axis"},
    "test_report_pdf.py": {"test_pdf_reads_back_with_captions_verdicts_and_orientation",
                           "test_pdf_is_byte_identical_when_built_twice"},
    "test_report_readings.py": {
        "test_a_grid_with_a_readings_study_keeps_table4_to_the_default_reading"},
    "test_report_validation.py": {"test_validation_page_from_ours_and_sb3_runs",
                                  "test_no_page_without_peer_runs"},
}


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        name = item.path.name
        if name not in _NOT_YET_MARKED:
            continue
        tests = _NOT_YET_MARKED[name]
        if tests is None or getattr(item, "originalname", item.name) in tests:
            item.add_marker(pytest.mark.slow)
