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

A write the storage refuses (disk full, read-only store) is not retried: it is raised as
a :class:`harness.store.storage.StorageError` naming the store (or the artifact) and the
cause in one line, whatever MLflow wrapped it in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import unquote, urlparse

T = TypeVar("T")

LOCKED_BUDGET_S = 300.0  # how long one write waits out a locked store before it fails
_FIRST_DELAY_S, _MAX_DELAY_S = 0.25, 5.0
_LOCKED = ("database is locked", "database table is locked")


def is_locked(exc: BaseException) -> bool:
    """Whether ``exc`` (MLflow's, SQLAlchemy's or sqlite3's) says the store is locked."""
    text = str(exc).lower()
    return any(m in text for m in _LOCKED)


def retry_locked(fn: Callable[[], T], budget_s: float = LOCKED_BUDGET_S, *,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> T:
    """``fn()``, called again with backoff (0.25 s doubling to 5 s) while it raises a
    locked-store error, for up to ``budget_s`` seconds of ``clock``; then that error.
    Other errors are raised at once. ``clock`` and ``sleep`` are the real ones unless a
    test drives time itself."""
    delay, deadline = _FIRST_DELAY_S, clock() + budget_s
    while True:
        try:
            return fn()
        except Exception as exc:
            if not is_locked(exc) or clock() + delay > deadline:
                raise
        sleep(delay)
        delay = min(delay * 2, _MAX_DELAY_S)


#: The client methods that only read (a storage error of theirs "cannot be read").
_READS = ("get_", "search_", "list_", "download_")
#: The client methods that write artifacts: a storage error names the artifact.
_ARTIFACT_WRITES = ("log_text", "log_artifact", "log_artifacts", "log_dict", "log_image",
                    "log_figure", "log_table")


class PatientClient:
    """An ``MlflowClient`` whose every method call goes through :func:`retry_locked`, and
    whose storage errors are :class:`~harness.store.storage.StorageError` (one line)."""

    def __init__(self, client: Any, budget_s: float = LOCKED_BUDGET_S, *,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self._client = client
        self._budget_s = budget_s
        self._clock, self._sleep = clock, sleep  # what retry_locked waits by

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._client, name)
        if not callable(attr):
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:
            try:
                return retry_locked(lambda: attr(*args, **kwargs), self._budget_s,
                                    clock=self._clock, sleep=self._sleep)
            except Exception as exc:
                from harness.store.storage import StorageError, storage_error

                if isinstance(exc, StorageError):
                    raise
                verb = "read" if name.startswith(_READS) else "written"
                error = storage_error(exc, self._place(name, args, kwargs), verb)
                if error is None:
                    raise
                raise error from exc

        return call

    def _place(self, method: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> str:
        """What a storage error of ``method`` names: the artifact it wrote (its run's
        artifact folder read back, best effort) or the store."""
        from harness.store.storage import store_place

        store = store_place(str(getattr(self._client, "tracking_uri", "")))
        if method not in _ARTIFACT_WRITES or not args:
            return store
        name = ""
        if method == "log_text":
            name = str(args[2] if len(args) > 2 else kwargs.get("artifact_file", ""))
        if method == "log_artifact" and len(args) > 1:
            sub = kwargs.get("artifact_path") or (args[2] if len(args) > 2 else None)
            name = f"{sub}/{Path(str(args[1])).name}" if sub else Path(str(args[1])).name
        try:
            root = self._client.get_run(args[0]).info.artifact_uri
        except Exception:  # noqa: BLE001 (only a better name is lost)
            return f"the artifacts of run {args[0]} in {store.removeprefix('the ')}"
        folder = unquote(urlparse(root).path) if root.startswith("file:") else root
        return f"the artifact {folder.rstrip('/')}/{name}" if name else f"the artifacts {folder}"


def patient(client: Any) -> Any:
    """``client`` wrapped in :class:`PatientClient` (once)."""
    return client if isinstance(client, PatientClient) else PatientClient(client)
