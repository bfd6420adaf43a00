"""A grid's expansion into runs: every study's cartesian product as RunConfigs,
de-duplicated by config hash, each a :class:`RunSpec` that remembers its studies."""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from harness.config import ENV_PREFIX, RunConfig, make_config
from harness.grids.checks import extras


class GridLike(Protocol):
    """What the expansion reads of a grid (:class:`harness.grids.schema.Grid`)."""

    profile: str
    axes: Any
    studies: Mapping[str, Any]
    overrides: Mapping[str, Any]


def contexts(axes: Mapping[str, list[Any]]) -> Iterator[dict[str, Any]]:
    """No value of ``axes`` first, then every point of their product."""
    yield {}
    if axes:
        for point in itertools.product(*axes.values()):
            yield dict(zip(axes, point, strict=True))


def run_fields(overrides: Mapping[str, Any], assignment: Mapping[str, Any]) -> dict[str, Any]:
    """RunConfig keyword arguments: the overrides, then each axis value (``env.<name>``
    into ``env_options``)."""
    fields = dict(overrides)
    env = dict(fields.get("env_options") or {})
    for key, value in assignment.items():
        if key.startswith(ENV_PREFIX):
            env[key[len(ENV_PREFIX):]] = value
        else:
            fields[key] = value
    if env:
        fields["env_options"] = env
    return fields


def assignments(grid: GridLike) -> Iterator[tuple[str, dict[str, Any]]]:
    """(study, {axis: value}) for every point of every study's product, in order."""
    names = grid.axes.names
    for study_name, study in grid.studies.items():
        slices = [study.values_of(a) or grid.axes.values_of(a) for a in names]
        for point in itertools.product(*slices):
            yield study_name, dict(zip(names, point, strict=True))


def build(grid: GridLike, assignment: Mapping[str, Any]) -> RunConfig:
    fields = dict(assignment)
    algo = fields.pop("algo")
    return make_config(algo, grid.profile, **run_fields(grid.overrides, fields))


@dataclass(frozen=True)
class RunSpec:
    """One run of a grid: its config, the studies it belongs to, the grid's extra axes."""

    config: RunConfig
    studies: tuple[str, ...]
    axes: tuple[str, ...] = ()
    """The grid's extra axes (:func:`grid_axis_fields`), in order."""

    @property
    def config_hash(self) -> str:
        """The run's stable identity (the MLflow tag ``config_hash``)."""
        return self.config.config_hash()

    @property
    def axis_values(self) -> dict[str, str]:
        """This run's value on each extra axis of its grid, as text, in axis order.

        An axis that does not apply to the run's algorithm (``sac_alpha`` for DDPG) is left
        out. For the MLflow tags ``axis.<name>`` (docs/grids.md).
        """
        return {k: str(self.config.value(k)) for k in self.axes if self.config.applies(k)}

    @property
    def run_name(self) -> str:
        """:attr:`RunConfig.run_name` plus ``-<axis>=<value>`` for each extra axis not in it."""
        return self.config.name_with(self.axes)


def grid_axis_fields(grid: GridLike) -> list[str]:
    """The grid's extra axes (beyond algo, strategy, reward, seed), in file order."""
    return list(extras(grid.axes))


def expand(grid: GridLike) -> list[RunSpec]:
    """Every study's cartesian product, de-duplicated by config hash.

    Order is deterministic: studies in file order, then algo, strategy, reward, seed and
    the extra axes in axis order (the last varies fastest); a run shared by several
    studies appears once, where it first appears (``harness.grids.selection`` picks a subset).
    """
    by_hash: dict[str, tuple[RunConfig, list[str]]] = {}
    for study_name, assignment in assignments(grid):
        config = build(grid, assignment)
        entry = by_hash.setdefault(config.config_hash(), (config, []))
        if study_name not in entry[1]:
            entry[1].append(study_name)
    axes = tuple(grid_axis_fields(grid))
    return [RunSpec(config, tuple(studies), axes) for config, studies in by_hash.values()]

