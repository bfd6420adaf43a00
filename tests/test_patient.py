"""A locked sqlite store is waited out, not a failed run (harness/store/patient.py).

The patient client's time is injected: these tests drive it with a fake clock that only
its own sleeps advance, and assert the retry schedule exactly, in milliseconds of real
time whatever the machine's speed.
"""

from __future__ import annotations

import inspect
import sqlite3
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from sqlalchemy import event
from sqlalchemy.engine import Engine

from harness.config import make_config
from harness.store.patient import LOCKED_BUDGET_S, PatientClient, is_locked, retry_locked
from harness.store.tracking import RunTracker, client

BACKOFF = [0.25, 0.5, 1.0, 2.0, 4.0]  # then 5 s a retry
LOCKED = "(sqlite3.OperationalError) database is locked"


class FakeClock:
    """The patient client's clock: it moves only when the client sleeps, and calls
    ``on_sleep(now)`` after each sleep (to release a lock at a given time)."""

    def __init__(self, on_sleep: Callable[[float], None] | None = None) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []
        self._on_sleep = on_sleep

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds
        if self._on_sleep is not None:
            self._on_sleep(self.now)


BUSY_MS = 50


@pytest.fixture
def short_busy_timeout() -> Iterator[list[str]]:
    """MLflow gives every sqlite session ``PRAGMA busy_timeout = 20000``: 20 s of real
    time inside sqlite per attempt against a held lock. Here it is 50 ms: every attempt
    still meets sqlite's own refusal (``database is locked``), only sooner. Yields the
    statements rewritten (so a test sees the write went through MLflow's session)."""
    seen: list[str] = []

    def shorten(conn, cursor, statement, parameters, context, executemany):  # noqa: ANN001, ANN202
        if statement.strip().lower().startswith("pragma busy_timeout"):
            seen.append(statement)
            statement = f"PRAGMA busy_timeout = {BUSY_MS};"
        return statement, parameters

    event.listen(Engine, "before_cursor_execute", shorten, retval=True)
    try:
        yield seen
    finally:
        event.remove(Engine, "before_cursor_execute", shorten)


@pytest.mark.slow
def test_a_runs_writes_wait_out_a_store_locked_past_the_busy_timeout(
        store: str, short_busy_timeout: list[str]) -> None:
    started = RunTracker.start(make_config("td3", "smoke"), "patient")
    db = Path(store.removeprefix("sqlite:///"))
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # what a long read or another writer does to a commit
    held_s = 23.0  # of the client's clock: past MLflow's 20 s busy timeout, as in real life

    def release(now: float) -> None:
        if now >= held_s and holder.in_transaction:
            holder.execute("COMMIT")

    clock = FakeClock(release)
    patient = PatientClient(MlflowClient(store), clock=clock, sleep=clock.sleep)
    tracker = RunTracker(patient, started.run_id, flush_every_s=3600, heartbeat_every_s=3600)
    short_busy_timeout.clear()
    tracker.log_metrics({"episode/return": -1.5}, step=1)
    tracker.flush()
    released = not holder.in_transaction
    holder.close()
    # It met the lock on every attempt until the lock went (0.25 + … + 5 = 22.75 s < 23 s
    # held: one more 5 s wait), then got through.
    assert clock.sleeps == BACKOFF + [5.0] * 4
    assert released  # by the fake clock's 23rd second, not by a real wait
    assert short_busy_timeout  # the write was MLflow's, under sqlite's busy timeout
    history = client().get_metric_history(tracker.run_id, "episode/return")
    assert [(m.step, m.value) for m in history] == [(1, -1.5)]  # written once
    tracker.finish("FINISHED")
    assert client().get_run(tracker.run_id).info.status == "FINISHED"


def test_a_lock_that_outlasts_the_budget_is_the_error() -> None:
    calls = []

    def locked() -> None:
        calls.append(1)
        raise MlflowException(LOCKED)

    clock = FakeClock()
    with pytest.raises(MlflowException, match="database is locked"):
        retry_locked(locked, budget_s=1.0, clock=clock, sleep=clock.sleep)
    assert clock.sleeps == [0.25, 0.5]  # the next wait (1 s) would end past the budget
    assert len(calls) == 3


def test_the_patient_client_waits_its_budget_in_a_doubling_backoff_capped_at_5_s() -> None:
    class Locked:
        calls = 0

        def log_batch(self, run_id: str) -> None:
            Locked.calls += 1
            raise MlflowException(LOCKED)

    clock = FakeClock()
    patient = PatientClient(Locked(), clock=clock, sleep=clock.sleep)
    with pytest.raises(MlflowException, match="database is locked"):
        patient.log_batch("run")
    # 0.25 … 4 s (7.75 s), then 5 s while a wait ends within 300 s: 58 of them (297.75 s)
    assert clock.sleeps == BACKOFF + [5.0] * 58
    assert sum(clock.sleeps) <= LOCKED_BUDGET_S < sum(clock.sleeps) + 5.0
    assert Locked.calls == len(clock.sleeps) + 1


def test_the_patient_client_waits_by_the_real_clock_unless_told() -> None:
    for waits in (PatientClient, retry_locked):
        defaults = inspect.signature(waits).parameters
        assert defaults["clock"].default is time.monotonic
        assert defaults["sleep"].default is time.sleep


def test_other_errors_are_raised_at_once() -> None:
    calls = []

    def broken() -> None:
        calls.append(1)
        raise MlflowException("no such table: runs")

    clock = FakeClock()
    with pytest.raises(MlflowException, match="no such table"):
        retry_locked(broken, budget_s=10.0, clock=clock, sleep=clock.sleep)
    assert len(calls) == 1 and clock.sleeps == []
    assert is_locked(sqlite3.OperationalError("database table is locked"))
    assert not is_locked(ValueError("locked out"))
