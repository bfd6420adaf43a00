"""Ablation grids as data: the YAML schema, its validation and its expansion into runs.

A grid file names an experiment, a budget profile, the axes of the ablation and the
studies (slices of the axes) that the report needs::

    name: quick
    profile: quick
    axes:
      algo: [ddpg, td3, sac]
      strategy: [random, dynamic]
      reward: [all, target_obstacle, energy_time]
      seed: [0, 1, 2]
    studies:
      table4: {reward: [all]}
      table5: {strategy: [dynamic]}
    overrides: {}

Every study's cartesian product becomes :class:`~harness.config.RunConfig` objects,
de-duplicated by :meth:`~harness.config.RunConfig.config_hash`; each resulting
:class:`RunSpec` remembers which studies it belongs to. Loading is all-or-nothing:
:func:`load_grid` raises :class:`GridError` (one line, naming the field or the YAML
line) before anything is run or recorded.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from harness.config import (
    ALGOS,
    PROFILES,
    REWARD_SUBSETS,
    STRATEGIES,
    RunConfig,
    make_config,
)

AXES: tuple[str, ...] = ("algo", "strategy", "reward", "seed")
"""The axes of every grid, in expansion order."""

_ALLOWED: dict[str, tuple[str, ...]] = {
    "algo": ALGOS,
    "strategy": STRATEGIES,
    "reward": REWARD_SUBSETS,
}
# Fields that the axes (and the grid's profile) set; an override may not touch them.
_AXIS_FIELDS = frozenset({*AXES, "profile"})
_NAME_RE = re.compile(r"^[a-z0-9_-]+$")
_STUDY_RE = re.compile(r"^[A-Za-z0-9_-]+$")


class GridError(ValueError):
    """A grid that cannot be run. ``str()`` is one line naming the file and the field."""

    def __init__(self, message: str, source: str | None = None) -> None:
        self.message = " ".join(message.split())
        self.source = source
        super().__init__(f"{source}: {self.message}" if source else self.message)


def _error(where: str, message: str, **ctx: Any) -> PydanticCustomError:
    """A validation error whose location is ``where`` (dotted, relative to the grid)."""
    return PydanticCustomError("grid", message, {"where": where, **ctx})


def _check_values(axis: str, values: list[Any], prefix: str) -> None:
    """Membership (for the named axes) and uniqueness of one list of axis values."""
    seen: dict[Any, int] = {}
    allowed = _ALLOWED.get(axis)
    for i, value in enumerate(values):
        if allowed is not None and value not in allowed:
            raise _error(f"{prefix}[{i}]", f"{value!r} is not one of {', '.join(allowed)}")
        if value in seen:
            first = seen[value]
            raise _error(f"{prefix}[{i}]", f"duplicate value {value!r} (already at [{first}])")
        seen[value] = i


Seed = Annotated[StrictInt, Field(ge=0)]


class Axes(BaseModel):
    """The values each axis of the ablation takes (each list non-empty, no duplicates)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algo: list[StrictStr] = Field(min_length=1, description="algorithms: ddpg, td3, sac")
    strategy: list[StrictStr] = Field(min_length=1, description="action selection strategies")
    reward: list[StrictStr] = Field(min_length=1, description="reward subsets of Eq. 6")
    seed: list[Seed] = Field(min_length=1, description="seeds (non-negative integers)")

    @model_validator(mode="after")
    def _values(self) -> Axes:
        for axis in AXES:
            _check_values(axis, getattr(self, axis), f"axes.{axis}")
        return self


class Study(BaseModel):
    """A slice of the axes; an axis left out takes all of the grid's values."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algo: list[StrictStr] | None = Field(None, min_length=1)
    strategy: list[StrictStr] | None = Field(None, min_length=1)
    reward: list[StrictStr] | None = Field(None, min_length=1)
    seed: list[Seed] | None = Field(None, min_length=1)


class Grid(BaseModel):
    """One ablation grid: experiment name, profile, axes, studies and overrides."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: StrictStr = Field(description="MLflow experiment name, [a-z0-9_-]+")
    profile: StrictStr = Field(description="budget profile: smoke, quick or paper")
    axes: Axes
    studies: dict[StrictStr, Study] = Field(
        default_factory=lambda: {"full": Study()},
        description="study name -> slice of the axes (default: one study 'full', all axes)",
    )
    overrides: dict[StrictStr, Any] = Field(
        default_factory=dict, description="RunConfig field overrides applied to every run"
    )

    @field_validator("name")
    @classmethod
    def _name(cls, value: str) -> str:
        if not _NAME_RE.match(value):
            raise _error("name", f"{value!r} must match [a-z0-9_-]+")
        return value

    @field_validator("profile")
    @classmethod
    def _profile(cls, value: str) -> str:
        if value not in PROFILES:
            raise _error("profile", f"{value!r} is not one of {', '.join(PROFILES)}")
        return value

    @model_validator(mode="after")
    def _semantics(self) -> Grid:
        if not self.studies:
            raise _error("studies", "at least one study is needed")
        for study_name, study in self.studies.items():
            if not _STUDY_RE.match(study_name):
                raise _error(f"studies.{study_name}", "a study name must match [A-Za-z0-9_-]+")
            for axis in AXES:
                values = getattr(study, axis)
                if values is None:
                    continue
                where = f"studies.{study_name}.{axis}"
                _check_values(axis, values, where)
                on_axis = getattr(self.axes, axis)
                for i, value in enumerate(values):
                    if value not in on_axis:
                        raise _error(
                            f"{where}[{i}]",
                            f"{value!r} is not on axes.{axis} ({', '.join(map(str, on_axis))})",
                        )
        for key in self.overrides:
            if key in _AXIS_FIELDS:
                raise _error(f"overrides.{key}", "is set by the grid's axes/profile, not here")
        try:
            make_config(self.axes.algo[0], self.profile, **self.overrides)
        except ValidationError as exc:
            err = exc.errors()[0]
            field = ".".join(str(p) for p in err["loc"]) or "?"
            if err["type"] == "extra_forbidden":
                raise _error(f"overrides.{field}", "unknown RunConfig field") from None
            raise _error(
                f"overrides.{field}", f"{err['msg']} (got {err.get('input')!r})"
            ) from None
        return self


@dataclass(frozen=True)
class RunSpec:
    """One run of a grid: its config and the studies it belongs to."""

    config: RunConfig
    studies: tuple[str, ...]

    @property
    def config_hash(self) -> str:
        """The run's stable identity (the MLflow tag ``config_hash``)."""
        return self.config.config_hash()

    @property
    def run_name(self) -> str:
        """``<algo>-<strategy>-<reward>-s<seed>``."""
        return self.config.run_name


def expand(grid: Grid) -> list[RunSpec]:
    """Every study's cartesian product, de-duplicated by config hash.

    Order is deterministic: studies in file order, then algo, strategy, reward, seed in
    axis order; a run shared by several studies appears once, where it first appears.
    """
    by_hash: dict[str, tuple[RunConfig, list[str]]] = {}
    for study_name, study in grid.studies.items():
        slices = [getattr(study, a) or getattr(grid.axes, a) for a in AXES]
        for algo, strategy, reward, seed in itertools.product(*slices):
            config = make_config(
                algo, grid.profile, strategy=strategy, reward=reward, seed=seed,
                **grid.overrides,
            )
            key = config.config_hash()
            entry = by_hash.setdefault(key, (config, []))
            if study_name not in entry[1]:
                entry[1].append(study_name)
    return [RunSpec(config, tuple(studies)) for config, studies in by_hash.values()]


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
    return f"{err['msg']} (got {err.get('input')!r})"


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
    """Read a grid YAML file (``yaml.safe_load``) and validate it fully."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GridError("no such file", source) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GridError(f"cannot read: {exc}", source) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "YAML"
        raise GridError(f"{where}: invalid YAML: {problem}", source) from None
    return parse_grid(data, source)


def load(grid: str | Path | Grid | Mapping[str, Any]) -> tuple[Grid, str]:
    """A grid from a path, a mapping or a :class:`Grid`, with a label for messages."""
    if isinstance(grid, Grid):
        return grid, grid.name
    if isinstance(grid, Mapping):
        return parse_grid(dict(grid), "<grid>"), "<grid>"
    return load_grid(grid), str(grid)
