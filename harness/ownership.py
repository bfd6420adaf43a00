"""One owner per configuration: claims a driver holds on what it trains, and store locks.

This module sits below the store, training and grids (it imports only
``harness.contract``): the store locks its first open and an import's configurations
here, ``harness run`` and a grid's driver claim what they train here, and a cluster's
registry (``harness.grids.ray_claims``) plugs in through :func:`add_holder_lookup`
rather than by an import from here.

A claim is an exclusive ``fcntl.flock`` on
``$HARNESS_HOME/claims/<experiment>/<config_hash>.lock`` (beside the checkpoints), taken
without blocking and held by the ``harness grid`` driver until it exits. The kernel
drops the lock when the holder's process is gone, however it ends (kill -9 included), so
a claim's lease is the life of its holder: there is nothing to expire by hand. The file
keeps ``pid@host since <unix time>`` of the last holder, which the plan shows for a
configuration that is "running elsewhere". Two drivers on one machine (or on machines
that share ``HARNESS_HOME``) never train one configuration at once; across hosts with
separate ``HARNESS_HOME`` folders the RUNNING run's heartbeat is the guard
(``docs/grids.md``), and on a Ray cluster the cluster's claim registry
(``harness.grids.ray_claims``: a :class:`Claims` that also leases each key there, and a
lookup that :func:`holder` asks after the local lock).

:func:`store_lock` serialises the first open of a local sqlite store (MLflow migrates a
fresh database's schema when it first opens it; two processes at once race in that).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from harness.contract import experiment_dir, harness_home


def claims_dir(experiment: str) -> Path:
    """Folder of the claim files of ``experiment`` (a checked name: never outside
    ``HARNESS_HOME``)."""
    return experiment_dir(harness_home() / "claims", experiment)


def holder_text() -> str:
    """Who this process is, as a claim names its holder: ``pid@host since <unix time>``."""
    return f"{os.getpid()}@{socket.gethostname()} since {time.time():.0f}\n"


#: Claim registries beyond the local locks (``harness.grids.ray_claims``: a cluster's),
#: asked by :func:`holder` in turn: ``lookup(experiment, key)`` → holder or None.
_LOOKUPS: list[Callable[[str, str], str | None]] = []


def add_holder_lookup(lookup: Callable[[str, str], str | None]) -> None:
    """Have :func:`holder` also ask ``lookup`` (until :func:`remove_holder_lookup`)."""
    _LOOKUPS.append(lookup)


def remove_holder_lookup(lookup: Callable[[str, str], str | None]) -> None:
    """Stop asking ``lookup`` (a no-op when it was not added)."""
    with suppress(ValueError):
        _LOOKUPS.remove(lookup)


class Claims:
    """The claims this process holds on configurations of one experiment."""

    def __init__(self, experiment: str) -> None:
        self.root = claims_dir(experiment)
        self.held: dict[str, int] = {}  # config hash -> open, locked fd

    def _take(self, key: str) -> bool:
        if key in self.held:
            return True
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / f"{key}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.pwrite(fd, holder_text().encode(), 0)
        self.held[key] = fd
        return True

    def claim(self, keys: Iterable[str]) -> bool:
        """Claim every one of ``keys`` or none of them (in sorted order: no deadlock)."""
        taken = []
        for key in sorted(set(keys)):
            fresh = key not in self.held
            if not self._take(key):
                for k in taken:
                    self.release(k)
                return False
            if fresh:
                taken.append(key)
        return True

    def release(self, key: str) -> None:
        """Give a claim up (the file stays: removing it would race another claimer)."""
        fd = self.held.pop(key, None)
        if fd is not None:
            os.close(fd)  # closing the descriptor drops the lock

    def close(self) -> None:
        """Release every claim."""
        for key in list(self.held):
            self.release(key)


def holder(experiment: str, key: str) -> str | None:
    """Who holds the claim on ``key`` (``pid@host since …``), None when nobody does: the
    local lock's holder, else the first registry lookup that names one.

    Read-only: a missing file (or folder) is not created.
    """
    local = _local_holder(experiment, key)
    if local is not None:
        return local
    for lookup in list(_LOOKUPS):
        found = lookup(experiment, key)
        if found:
            return found
    return None


def _local_holder(experiment: str, key: str) -> str | None:
    path = claims_dir(experiment) / f"{key}.lock"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


@contextmanager
def _exclusive(fd: int) -> Iterator[None]:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # waits; released when the descriptor closes
        yield
    finally:
        os.close(fd)


def store_lock(db: Path) -> contextlib.AbstractContextManager[None]:
    """Hold an exclusive lock on ``<db>.lock`` (waiting for it) while creating the store."""
    db.parent.mkdir(parents=True, exist_ok=True)
    return _exclusive(os.open(db.with_name(db.name + ".lock"),
                              os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644))


def folder_lock(folder: Path) -> contextlib.AbstractContextManager[None]:
    """Hold an exclusive lock on the existing directory ``folder`` itself (waiting for
    it): one writer at a time, no lock file left in the folder (an export's)."""
    return _exclusive(os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC))
