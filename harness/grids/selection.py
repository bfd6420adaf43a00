"""Which runs of a grid one ``harness grid`` invocation takes: ``--study`` and ``--where``.

``--study NAME`` keeps the runs of a study; ``--where AXIS=VALUE`` keeps the runs whose
value on an axis of the grid is VALUE. Several ``--where`` on one axis are alternatives
(``--where seed=0 --where seed=1``), on different axes all must hold, and both options
together keep the runs that pass both. A run keeps its config hash, name and studies:
a selection only says which runs of the whole grid to do now, so a later invocation of
the whole grid finds them done. Bad input is a :class:`~harness.grids.grid.GridError` naming
the option, before anything is created.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

from harness.contract import short
from harness.grids.grid import Grid, GridError, RunSpec, check_studies, expand


@dataclass(frozen=True)
class Selection:
    """The studies (any of them) and the axis values (per axis, any of them) to keep."""

    studies: tuple[str, ...] = ()
    where: tuple[tuple[str, tuple[Any, ...]], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.studies or self.where)

    def keeps(self, spec: RunSpec) -> bool:
        """Whether ``spec`` is selected. An axis that does not apply to the run's algorithm
        (``sac_alpha`` for DDPG) matches no value: ``--where sac_alpha=tuned`` is SAC only."""
        if self.studies and not set(spec.studies) & set(self.studies):
            return False
        return all(spec.config.applies(axis) and spec.config.value(axis) in values
                   for axis, values in self.where)

    def specs(self, grid: Grid) -> list[RunSpec]:
        """The selected runs of ``grid``, in the grid's order."""
        return [s for s in expand(grid) if self.keeps(s)]


def parse_selection(grid: Grid, studies: Collection[str] = (),
                    where: Sequence[str] = ()) -> Selection:
    """A :class:`Selection` from ``--study`` names and ``--where AXIS=VALUE`` texts; a
    :class:`GridError` naming the first bad one (an unknown study or axis, a value the
    axis does not take, or a selection that keeps no run)."""
    check_studies(grid, studies)
    chosen: dict[str, list[Any]] = {}
    for text in where:
        axis, sep, raw = text.partition("=")
        axis, raw = axis.strip(), raw.strip()
        if not sep or not axis or not raw:
            raise GridError(f"--where {short(text)}: expected AXIS=VALUE, e.g. algo=sac")
        if axis not in grid.axes.names:
            raise GridError(f"--where {short(text)}: {short(axis)} is not an axis of grid "
                            f"{grid.name} ({', '.join(grid.axes.names)})")
        values = grid.axes.values_of(axis)
        value = next((v for v in values if _same(v, raw)), None)
        if value is None:
            raise GridError(f"--where {short(text)}: {short(raw)} is not a value of axis "
                            f"{axis} ({', '.join(str(v) for v in values)})")
        if value not in chosen.setdefault(axis, []):
            chosen[axis].append(value)
    selection = Selection(tuple(studies), tuple((a, tuple(v)) for a, v in chosen.items()))
    if selection and not selection.specs(grid):
        raise GridError(f"{describe(selection)}: no run of grid {grid.name} is selected")
    return selection


def describe(selection: Selection) -> str:
    """The selection as the options that make it, e.g. ``--study table4 --where seed=0``."""
    parts = [f"--study {s}" for s in selection.studies]
    parts += [f"--where {axis}={v}" for axis, values in selection.where for v in values]
    return " ".join(parts)


def _same(value: Any, text: str) -> bool:
    """Whether the command-line ``text`` names the axis value ``value`` (``4e-4`` names
    0.0004, ``true`` names True)."""
    if isinstance(value, bool):
        return text.lower() == str(value).lower()
    if isinstance(value, int | float):
        try:
            return math.isclose(float(text), value, rel_tol=1e-12)
        except ValueError:
            return False
    return str(value) == text
