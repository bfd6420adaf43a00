"""Ablation grids as data: load a grid YAML, validate it, expand it into runs.

The schema and its validation are :mod:`harness.grids.schema` (the YAML's keys, the
example there) with the value checks of :mod:`harness.grids.checks`; the expansion into
:class:`RunSpec` objects is :mod:`harness.grids.expansion`. This module reads a file
within the input limits (:func:`load_grid`), turns the first validation error into one
:class:`GridError` line naming the file and the field, and checks the command line's
``--study`` and ``--workers``; it is the import surface of the grid for its callers.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from harness import strict_yaml
from harness.config import error_message
from harness.contract import ECHO_MAX, short
from harness.grids.expansion import RunSpec, expand, grid_axis_fields
from harness.grids.schema import AXES, MAX_RUNS, Axes, Grid, Study

__all__ = ["AXES", "MAX_MESSAGE", "MAX_RUNS", "MAX_WORKERS", "Axes", "Grid", "GridError",
           "RunSpec", "Study", "check_studies", "check_workers", "expand",
           "grid_axis_fields", "load", "load_grid", "parse_grid", "workers_cap"]

MAX_WORKERS = 1024
"""Most workers of a Ray grid (the cluster's size is known only once it is reached)."""
MAX_MESSAGE = 300
"""Longest error message (:class:`GridError`); each word is cut at ``ECHO_MAX`` too."""


class GridError(ValueError):
    """A grid that cannot be run. ``str()`` is one line naming the file and the field."""

    def __init__(self, message: str, source: str | None = None) -> None:
        # Values are quoted through contract.short where the message is made; cutting
        # every word and the whole line here also bounds what no site foresaw (a key).
        words = [w if len(w) <= ECHO_MAX + 2 else w[:ECHO_MAX] + "…" for w in message.split()]
        line = " ".join(words)
        self.message = line if len(line) <= MAX_MESSAGE else line[:MAX_MESSAGE - 1] + "…"
        self.source = source
        super().__init__(f"{source}: {self.message}" if source else self.message)


def check_studies(grid: Grid, names: Collection[str]) -> None:
    """GridError naming the first of ``names`` that is not a study of ``grid``."""
    for name in names:
        if name not in grid.studies:
            raise GridError(f"--study {short(name)}: not a study of grid {grid.name} "
                            f"({', '.join(grid.studies)})")


def workers_cap(backend: str) -> int:
    """The most workers a grid may ask for on ``backend``.

    Local: twice this machine's cores (a worker process trains on one core; more only
    share them). Ray: :data:`MAX_WORKERS`.
    """
    return 2 * (os.cpu_count() or 1) if backend == "local" else MAX_WORKERS


def check_workers(workers: int | None, backend: str) -> None:
    """GridError naming ``--workers`` (and the cap) unless ``workers`` is None (the
    default) or 1 to :func:`workers_cap`."""
    if workers is None:
        return
    cap = workers_cap(backend)
    if workers < 1:
        raise GridError(f"--workers: must be at least 1 (got {workers})")
    if workers > cap:
        why = (f"twice this machine's {os.cpu_count() or 1} cores" if backend == "local"
               else "the cap of the ray backend")
        raise GridError(f"--workers: {workers} is more than {cap} ({why})")


HEARTBEAT_S = 30.0  # a run's heartbeat interval (RunTracker): no run is stale sooner


def check_stale_after(seconds: float) -> None:
    """GridError naming ``--stale-after`` unless it is a finite number of seconds of at
    least the heartbeat interval (a live run of another host would be taken for dead)."""
    if not (math.isfinite(seconds) and seconds >= HEARTBEAT_S):
        raise GridError(f"--stale-after: must be a number of seconds of at least "
                        f"{HEARTBEAT_S:g}, the runs' heartbeat interval (got {seconds})")


def check_export_dir(folder: str | None) -> None:
    """GridError naming ``--export`` unless ``folder`` is None, a writable folder, or can
    be made in a writable folder (checked before anything trains)."""
    if folder is None:
        return
    path = Path(folder)
    probe = path if path.exists() else next(
        (p for p in path.absolute().parents if p.exists()), Path("/"))
    if path.exists() and not path.is_dir():
        raise GridError(f"--export: {short(folder)} exists and is not a folder")
    try:  # a real write: permissions alone do not tell (root, /proc, a read-only mount)
        fd, name = tempfile.mkstemp(prefix=".export-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise GridError(f"--export: {short(folder)} cannot be written ({probe}: "
                        f"{exc.strerror or type(exc).__name__})") from None


def _where(err: Mapping[str, Any]) -> str:
    ctx = err.get("ctx") or {}
    if "where" in ctx:
        return str(ctx["where"])
    out = ""
    for part in err["loc"]:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "top level"


def _message(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    if kind == "grid":
        return err["msg"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key is missing"
    if kind == "too_short":
        return "must not be empty"
    return error_message(err)  # the one formatter of a pydantic error (harness.config)


def parse_grid(data: Any, source: str | None = None) -> Grid:
    """Validate already-loaded YAML data as a :class:`Grid`; raise :class:`GridError`."""
    if not isinstance(data, dict):
        what = "an empty file" if data is None else type(data).__name__
        raise GridError(f"top level: expected a mapping of grid keys, got {what}", source)
    try:
        return Grid.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise GridError(f"{_where(err)}: {_message(err)}", source) from None


def load_grid(path: str | Path) -> Grid:
    """Read a grid YAML file within the input limits (:mod:`harness.strict_yaml`: size,
    no anchors/aliases, no duplicate keys) and validate it fully."""
    source = str(path)
    try:
        data = strict_yaml.load_file(path)
    except FileNotFoundError:
        raise GridError("no such file", source) from None
    except strict_yaml.YamlInputError as exc:
        raise GridError(str(exc), source) from None
    except OSError as exc:
        raise GridError(f"cannot read: {exc.strerror or type(exc).__name__}", source) from None
    return parse_grid(data, source)


def load(grid: str | Path | Grid | Mapping[str, Any]) -> tuple[Grid, str]:
    """A grid from a path, a mapping or a :class:`Grid`, with a label for messages."""
    if isinstance(grid, Grid):
        return grid, grid.name
    if isinstance(grid, Mapping):
        return parse_grid(dict(grid), "<grid>"), "<grid>"
    return load_grid(grid), str(grid)
