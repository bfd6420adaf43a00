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
# Files slow as a whole:
SLOW_FILES = frozenset({
    "test_archive.py", "test_cli_report.py", "test_concurrency.py", "test_input_limits.py",
    "test_launch.py", "test_launch_ray.py", "test_learning.py", "test_population.py",
    "test_guided_loop.py", "test_report.py", "test_store.py", "test_train.py",
    "test_plot.py",
    "test_replay.py", "test_ui_summary.py",
    "test_cluster.py", "test_final_eval.py", "test_checkpoint_trust.py",
    "test_artifact_locations.py", "test_storage_errors.py",
})
# Files whose other tests are pure: only these tests are slow (tests already marked
# `@pytest.mark.slow` in their file need no entry).
SLOW_TESTS = {
    "test_env_physics.py": {"test_harness_run_trains_with_the_kinematic_arm"},
    "test_env_generic.py": {"test_pendulum_run_records_what_the_env_gives",
                            "test_cli_refuses_dynamic_on_a_guideless_env_and_records_nothing"},
    "test_health.py": {"test_healthy_smoke_run_is_not_flagged",
                       "test_diverging_run_is_flagged_and_the_report_lists_it"},
    "test_patient.py": {"test_a_runs_writes_wait_out_a_store_locked_past_the_busy_timeout"},
    "test_peers.py": {"test_peer_run_leaves_the_same_record_as_ours"},
    "test_report_aggregates.py": {"test_tiny_grid_with_an_extra_axis"},
    "test_report_pdf.py": {"test_pdf_reads_back_with_captions_verdicts_and_orientation",
                           "test_pdf_is_byte_identical_when_built_twice"},
    "test_report_readings.py": {
        "test_a_grid_with_a_readings_study_keeps_table4_to_the_default_reading"},
    "test_remedies.py": {"test_a_member_learns_exactly_what_it_learns_alone_with_the_remedy"},
    "test_report_validation.py": {"test_validation_page_from_ours_and_sb3_runs",
                                  "test_no_page_without_peer_runs"},
    "test_selection.py": {
        "test_the_cli_refuses_a_bad_where_in_a_fresh_process_and_creates_nothing"},
}


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        name = item.path.name
        test = getattr(item, "originalname", item.name)
        if name in SLOW_FILES or test in SLOW_TESTS.get(name, ()):
            item.add_marker(pytest.mark.slow)
