"""Storage errors: a store that cannot be written (its disk full, read-only, over quota),
said in one line naming the cause and the place, however MLflow, SQLAlchemy or sqlite
wrapped it.

MLflow re-raises sqlite's ``database or disk is full`` as an ``MlflowException`` whose
first line may be SQLAlchemy's "raised as a result of Query-invoked autoflush" and logs
the whole traceback first. :func:`storage_error` finds the cause in an exception's chain
(or its text) and turns it into a :class:`StorageError`; :func:`quiet_store_logs` drops
MLflow's traceback log of such an error (the harness says it in one line instead).
"""

from __future__ import annotations

import errno
import logging
import re
from collections.abc import Iterable
from typing import NamedTuple

from mlflow.exceptions import MlflowException
from mlflow.store.db import utils as db_utils

#: What sqlite and the OS say when the storage refuses a write → how the harness says it.
_TEXTS = (
    ("database or disk is full", "database or disk is full"),
    ("no space left on device", "no space left on device"),
    ("attempt to write a readonly database", "the database is read-only"),
    ("read-only file system", "read-only file system"),
    ("disk quota exceeded", "disk quota exceeded"),
    ("disk i/o error", "disk I/O error"),
)
_ERRNOS = {errno.ENOSPC: "no space left on device", errno.EROFS: "read-only file system",
           errno.EDQUOT: "disk quota exceeded"}
#: The loggers that print a traceback before MLflow re-raises a database error.
_NOISY_LOGGERS = (db_utils.__name__,)  # MLflow's store logger (its tracebacks)


class Cause(NamedTuple):
    """A storage failure: what went wrong in words, and the file when the OS named it."""

    words: str
    path: str | None = None


class StorageError(MlflowException):
    """A write that the storage refused (disk full, read-only store): ``str()`` is one line
    naming the place and the cause, ``cause`` the cause alone.

    An ``MlflowException``, so that the callers that already wait out or ignore a failed
    MLflow call (a heartbeat, a progress poll) treat it the same way.
    """

    def __init__(self, message: str, cause: str = "") -> None:
        super().__init__(message)
        self.cause = cause or message


def storage_cause(exc: BaseException) -> Cause | None:
    """The storage failure behind ``exc`` (looked for along its ``__cause__`` and
    ``__context__`` chain, in errno and in text), None when it is another error."""
    seen: set[int] = set()
    todo: list[BaseException | None] = [exc]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, StorageError):
            return Cause(e.cause)
        if isinstance(e, OSError) and e.errno in _ERRNOS:
            return Cause(_ERRNOS[e.errno], str(e.filename) if e.filename else None)
        found = text_cause(str(e))
        if found is not None:
            return Cause(found)
        todo += [e.__context__, e.__cause__]
    return None


def text_cause(text: str) -> str | None:
    """The storage failure a message names (``database or disk is full``, ...), if any."""
    low = text.lower()
    return next((said for needle, said in _TEXTS if needle in low), None)


def storage_error(exc: BaseException, place: str, verb: str = "written") -> StorageError | None:
    """``exc`` as a :class:`StorageError` (``<place> cannot be <verb>: <cause>``; the OS's
    file name, when it gave one, for ``place``), None when it is not a storage failure."""
    if isinstance(exc, StorageError):
        return exc
    cause = storage_cause(exc)
    if cause is None:
        return None
    where = f"the file {cause.path}" if cause.path else place
    return StorageError(f"{where} cannot be {verb}: {cause.words}", cause.words)


_OS_TEXT = re.compile(r"^(?:\w+Error: )?\[Errno \d+\] ([^:]+)(?:: '(.+)')?$")


def reason_line(reason: str) -> str | None:
    """The one-line storage message in a run's failure reason (``StorageError: …`` or an
    ``OSError: [Errno 28] …: '<file>'`` of a checkpoint write), None when the reason is
    not a storage failure."""
    first = reason.splitlines()[0] if reason else ""
    if text_cause(first) is None:
        return None
    if first.startswith(f"{StorageError.__name__}: "):
        return first.removeprefix(f"{StorageError.__name__}: ")
    match = _OS_TEXT.match(first)
    if match:
        words, path = match.group(1).lower(), match.group(2)
        return f"the file {path} cannot be written: {words}" if path else words
    return first


def first_storage_line(reasons: Iterable[str]) -> str | None:
    """The first of ``reasons`` (runs' failure reasons) that is a storage failure, as its
    one line (:func:`reason_line`); None when none is."""
    return next((line for r in reasons if (line := reason_line(r)) is not None), None)


def store_place(tracking_uri: str) -> str:
    """How a message names a store: ``the MLflow store /x/mlflow.db`` (a local sqlite file)
    or ``the MLflow store <uri>``."""
    return f"the MLflow store {tracking_uri.removeprefix('sqlite:///')}"


class _QuietStorageErrors(logging.Filter):
    """Drops a log record whose exception is a storage failure."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return exc is None or storage_cause(exc) is None


def quiet_store_logs() -> None:
    """Keep MLflow from logging a storage failure's traceback on stderr (once per
    process): the harness reports it as one line naming the cause."""
    for name in _NOISY_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, _QuietStorageErrors) for f in logger.filters):
            logger.addFilter(_QuietStorageErrors())
