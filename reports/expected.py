"""What a grid expects of the store: one :class:`Expected` per configuration it expands to.

The reader (:func:`reports.fetch.list_runs`) labels the runs with it and
:mod:`reports.completeness` counts what is missing against it; below both, so that
neither imports the other's room.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Expected:
    """One configuration the grid expects: its run name and config hash."""

    run_name: str
    config_hash: str
    studies: tuple[str, ...] = ()
    #: (axis name, value) for each extra axis of the grid that applies to the run
    axis_values: tuple[tuple[str, str], ...] = ()


def expected_runs(grid: str | Path | Any) -> list[Expected]:
    """The configurations of a grid (a path, a mapping or a ``harness.grids.grid.Grid``), in
    :func:`harness.grids.grid.expand` order. Raises ``harness.grids.grid.GridError`` (a
    ``ValueError``) on an invalid grid."""
    from harness.grids.grid import expand, load  # the grid's own expansion: one copy of it

    return [Expected(s.run_name, s.config_hash, tuple(s.studies),
                     tuple(s.axis_values.items())) for s in expand(load(grid)[0])]
