"""Waiting out a locked sqlite store instead of failing the runs that write to it.

SQLite commits one writer at a time, and a commit waits for the readers to leave. A long
read (a report, an ad-hoc query of ``mlflow.db``) or a burst of other writers can hold
the lock past the busy timeout (MLflow sets 20 s), and the write raises ``database is
locked``. Nothing is wrong with the run, yet before this module one such error ended a
whole population FAILED (a one-minute ad-hoc query did it to the standard study). Every
client of ``harness.store.tracking.client`` (the runs' writer, the launcher) and the report's
reader go through :func:`patient`, which retries a call with backoff for up to
:data:`LOCKED_BUDGET_S`: a rolled-back commit has written nothing, so a retry never
writes twice.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

LOCKED_BUDGET_S = 300.0  # how long one write waits out a locked store before it fails
_FIRST_DELAY_S, _MAX_DELAY_S = 0.25, 5.0
_LOCKED = ("database is locked", "database table is locked")


def is_locked(exc: BaseException) -> bool:
    """Whether ``exc`` (MLflow's, SQLAlchemy's or sqlite3's) says the store is locked."""
    text = str(exc).lower()
    return any(m in text for m in _LOCKED)


def retry_locked(fn: Callable[[], T], budget_s: float = LOCKED_BUDGET_S) -> T:
    """``fn()``, called again with backoff (0.25 s doubling to 5 s) while it raises a
    locked-store error, for up to ``budget_s`` seconds; then that error. Other errors
    are raised at once."""
    delay, deadline = _FIRST_DELAY_S, time.monotonic() + budget_s
    while True:
        try:
            return fn()
        except Exception as exc:
            if not is_locked(exc) or time.monotonic() + delay > deadline:
                raise
        time.sleep(delay)
        delay = min(delay * 2, _MAX_DELAY_S)


class PatientClient:
    """An ``MlflowClient`` whose every method call goes through :func:`retry_locked`."""

    def __init__(self, client: Any, budget_s: float = LOCKED_BUDGET_S) -> None:
        self._client = client
        self._budget_s = budget_s

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._client, name)
        if not callable(attr):
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:
            return retry_locked(lambda: attr(*args, **kwargs), self._budget_s)

        return call


def patient(client: Any) -> Any:
    """``client`` wrapped in :class:`PatientClient` (once)."""
    return client if isinstance(client, PatientClient) else PatientClient(client)
