"""A locked sqlite store is waited out, not a failed run (harness/store/patient.py)."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest
from mlflow.exceptions import MlflowException

from harness.config import make_config
from harness.store.patient import is_locked, retry_locked
from harness.store.tracking import RunTracker, client


@pytest.mark.slow
def test_a_runs_writes_wait_out_a_store_locked_past_the_busy_timeout(store: str) -> None:
    tracker = RunTracker.start(make_config("td3", "smoke"), "patient")
    db = Path(store.removeprefix("sqlite:///"))
    held = threading.Event()

    def hold_lock() -> None:  # what a long read or another writer does to a commit
        con = sqlite3.connect(db, isolation_level=None)
        con.execute("BEGIN EXCLUSIVE")
        held.set()
        time.sleep(23.0)  # past the 20 s busy timeout MLflow gives sqlite
        con.execute("COMMIT")
        con.close()

    thread = threading.Thread(target=hold_lock)
    thread.start()
    assert held.wait(10)
    t0 = time.monotonic()
    tracker.log_metrics({"episode/return": -1.5}, step=1)
    tracker.flush()
    waited = time.monotonic() - t0
    thread.join()
    assert waited > 20.0  # it did meet the lock, and got through it
    history = client().get_metric_history(tracker.run_id, "episode/return")
    assert [(m.step, m.value) for m in history] == [(1, -1.5)]  # written once
    tracker.finish("FINISHED")
    assert client().get_run(tracker.run_id).info.status == "FINISHED"


def test_a_lock_that_outlasts_the_budget_is_the_error() -> None:
    calls = []

    def locked() -> None:
        calls.append(1)
        raise MlflowException("(sqlite3.OperationalError) database is locked")

    with pytest.raises(MlflowException, match="database is locked"):
        retry_locked(locked, budget_s=1.0)
    assert len(calls) >= 3  # 0.25 + 0.5 s of backoff fit in the budget


def test_other_errors_are_raised_at_once() -> None:
    calls = []

    def broken() -> None:
        calls.append(1)
        raise MlflowException("no such table: runs")

    with pytest.raises(MlflowException, match="no such table"):
        retry_locked(broken, budget_s=10.0)
    assert len(calls) == 1
    assert is_locked(sqlite3.OperationalError("database table is locked"))
    assert not is_locked(ValueError("locked out"))
