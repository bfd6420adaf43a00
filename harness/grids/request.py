"""One ``harness grid`` invocation as the launcher takes it: the grid loaded once, its
``--study`` / ``--where`` selection parsed once and the arguments checked once
(:func:`prepare`), then passed down whole (:class:`GridRequest`).

The command line calls :func:`prepare` before it imports the launcher (torch, MLflow,
Ray: a refusal stays fast); :func:`harness.grids.launch.run_grid`, the Python API, calls
it for its keyword arguments. Bad input is a :class:`~harness.grids.grid.GridError`
naming the option (or the file and the field), before anything is created.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from harness.grids.grid import (
    Grid,
    GridError,
    check_export_dir,
    check_stale_after,
    check_workers,
    load,
)
from harness.grids.selection import Selection, parse_selection

Backend = Literal["local", "ray"]


@dataclass(frozen=True)
class GridRequest:
    """A grid to run (or with ``dry_run`` to list), valid, with what the invocation asks.

    ``source``: the grid as given (a path: the grid run records the file's text; a
    mapping or a :class:`Grid`: recorded as YAML). ``k``: members per population (None:
    chosen for the workers by the cost model). ``max_s``: no population is packed that
    the cost model estimates longer (``harness.grids.planning.pack``'s ``max_s``).
    """

    grid: Grid
    source: Any
    selection: Selection
    backend: Backend = "local"
    workers: int | None = None
    k: int | None = None
    stale_after_s: float = 120.0
    ray_address: str | None = None
    dry_run: bool = False
    export: Path | None = None
    export_left_out: tuple[str, ...] = ()
    max_s: float | None = None

    @property
    def n_workers(self) -> int:
        """The workers asked for, else this machine's CPU count."""
        return self.workers or (os.cpu_count() or 1)


def check_arguments(backend: str, workers: int | None, population: int | str | None,
                    stale_after_s: float, export: str | Path | None) -> None:
    """GridError naming the first bad option: ``--backend``, ``--workers`` (at least 1,
    at most :func:`harness.grids.grid.workers_cap`), ``--population`` (a positive
    integer, ``auto`` or None), ``--stale-after`` and ``--export`` (a folder that can be
    written; None for a dry run)."""
    if backend not in ("local", "ray"):
        raise GridError(f"--backend: {backend!r} is not one of local, ray")
    check_workers(workers, backend)
    if population is not None and population != "auto" and (
            not isinstance(population, int) or population < 1):
        raise GridError(f"--population: must be a positive integer or auto (got "
                        f"{population!r})")
    check_stale_after(stale_after_s)
    check_export_dir(None if export is None else str(export))


def prepare(source: str | Path | Grid | Mapping[str, Any], *,
            studies: Collection[str] = (), where: Sequence[str] = (),
            workers: int | None = None, backend: str = "local",
            population: int | str | None = "auto", stale_after_s: float = 120.0,
            ray_address: str | None = None, dry_run: bool = False,
            export: str | Path | None = None, export_left_out: Iterable[str] = (),
            max_hours: float | None = None) -> GridRequest:
    """The arguments checked, then the grid loaded and its selection parsed: the one
    :class:`GridRequest` of an invocation; a :class:`GridError` for the first problem."""
    check_arguments(backend, workers, population, stale_after_s,
                    None if dry_run else export)
    grid, _ = load(source)
    selection = parse_selection(grid, studies, where)
    return GridRequest(
        grid=grid, source=source, selection=selection,
        backend="ray" if backend == "ray" else "local", workers=workers,
        k=None if population in (None, "auto") else int(population),
        stale_after_s=stale_after_s, ray_address=ray_address, dry_run=dry_run,
        export=None if export is None else Path(export),
        export_left_out=tuple(export_left_out),
        max_s=None if max_hours is None else max_hours * 3600.0)
