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
      r_time_far: [equation, prose]   # any other RunConfig field, or env.<option>
    studies:
      table4: {reward: [all]}
      table5: {strategy: [dynamic]}
    overrides: {}

Beyond the four axes every grid has, ``axes`` may name any other RunConfig field that
enters the config hash, and any env option as ``env.<name>`` (checked against the env
constructor's signature, without building a PyBullet world). Every study's cartesian
product becomes :class:`~harness.config.RunConfig` objects,
de-duplicated by :meth:`~harness.config.RunConfig.config_hash`; each resulting
:class:`RunSpec` remembers which studies it belongs to. Loading is all-or-nothing:
:func:`load_grid` raises :class:`GridError` (one line, naming the field or the YAML
line) before anything is run or recorded.

Longer than 300 lines because the grid's schema, validation and expansion are still one
module; issue 25 splits them.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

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

from harness import strict_yaml
from harness.config import (
    ALGOS,
    ENV_PREFIX,
    ENV_RESERVED,
    NOT_HASHED,
    PEER_ALGOS,
    PROFILES,
    REWARD_SUBSETS,
    STRATEGIES,
    RunConfig,
    check_device,
    env_module,
    error_message,
    make_config,
)
from harness.contract import ECHO_MAX, EXPERIMENT_NAME_MAX, check_experiment_name, short

AXES: tuple[str, ...] = ("algo", "strategy", "reward", "seed")
"""The axes of every grid, in expansion order; a grid's extra axes (any other hashed
RunConfig field, or ``env.<option>``) follow them in file order."""

_ALLOWED: dict[str, tuple[str, ...]] = {
    "algo": ALGOS + PEER_ALGOS,  # sb3-*: stable-baselines3's (harness/training/peers.py)
    "strategy": STRATEGIES,
    "reward": REWARD_SUBSETS,
}
# Fields that the axes (and the grid's profile) set; an override may not touch them.
_AXIS_FIELDS = frozenset({*AXES, "profile"})
_NOT_EXTRA_AXES: dict[str, str] = {
    "profile": "is set by the grid's profile key, not an axis",
    "env_options": "give each env option as its own axis, env.<name>",
    **{f: "does not change what a run computes (not in the config hash); set it in overrides"
       for f in NOT_HASHED},
}
# Matched in full (re.fullmatch): "$" would let a trailing newline through.
_NAME_RE = re.compile(rf"[a-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
_STUDY_RE = re.compile(rf"[A-Za-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
MAX_RUNS = 10_000
"""Most runs a grid may expand to, counted over its studies before any is built."""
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


def _error(where: str, message: str, **ctx: Any) -> PydanticCustomError:
    """A validation error whose location is ``where`` (dotted, relative to the grid)."""
    return PydanticCustomError("grid", message, {"where": where, **ctx})


def _check_values(axis: str, values: list[Any], prefix: str) -> None:
    """Membership (for the named axes) and uniqueness of one list of axis values."""
    seen: dict[Any, int] = {}
    allowed = _ALLOWED.get(axis)
    for i, value in enumerate(values):
        if allowed is not None and value not in allowed:
            raise _error(f"{prefix}[{i}]", f"{short(value)} is not one of {', '.join(allowed)}")
        if value in seen:
            first = seen[value]
            raise _error(f"{prefix}[{i}]", f"duplicate value {short(value)} (already at [{first}])")
        seen[value] = i


def _extra_key_problem(key: Any) -> str | None:
    """Why ``key`` cannot be an extra axis (beyond :data:`AXES`), or None if it can."""
    if not isinstance(key, str):
        return "unknown key"
    if key.startswith(ENV_PREFIX):
        return _env_key_problem(key[len(ENV_PREFIX):])
    if key not in RunConfig.model_fields:
        return "unknown key"
    return _NOT_EXTRA_AXES.get(key)


def _env_key_problem(name: str) -> str | None:
    """Why ``env.<name>`` cannot be an axis, or None: its name must be a constructor kwarg."""
    if name in ENV_RESERVED:
        field = ENV_RESERVED[name]
        return (f"is set by the RunConfig field {field!r}; use axes.{field}" if field
                else "is set by the harness, not an axis")
    if name not in env_module().option_defaults():  # imports PyBullet; starts nothing
        return f"unknown env option {name!r} (see docs/environment.md)"
    return None


def _check_list(values: Any, where: str) -> list[Any]:
    """An extra axis's (or study's) values must be a non-empty list."""
    if not isinstance(values, list):
        raise _error(where, f"Input should be a valid list (got {short(values)})")
    if not values:
        raise _error(where, "must not be empty")
    return values


def _extra(model: BaseModel) -> dict[str, list[Any]]:
    """A model's keys beyond its declared fields, in file order."""
    return dict(model.model_extra or {})


Seed = Annotated[StrictInt, Field(ge=0, lt=2**32)]


class Axes(BaseModel):
    """The values each axis of the ablation takes (each list non-empty, no duplicates).

    Keys beyond the four declared ones are the grid's extra axes (see :data:`AXES`); their
    values are checked against RunConfig by :class:`Grid`, which knows the profile.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    algo: list[StrictStr] = Field(min_length=1, description="algorithms: ddpg, td3, sac")
    strategy: list[StrictStr] = Field(min_length=1, description="action selection strategies")
    reward: list[StrictStr] = Field(min_length=1, description="reward subsets of Eq. 6")
    seed: list[Seed] = Field(min_length=1, description="seeds (integers in [0, 2**32 - 1])")

    @model_validator(mode="after")
    def _values(self) -> Axes:
        for axis in AXES:
            _check_values(axis, getattr(self, axis), f"axes.{axis}")
        for key, values in _extra(self).items():
            problem = _extra_key_problem(key)
            if problem:
                raise _error(f"axes.{key}", problem)
            _check_list(values, f"axes.{key}")
        return self

    @property
    def names(self) -> tuple[str, ...]:
        """Every axis of the grid, in expansion order."""
        return (*AXES, *_extra(self))

    def values_of(self, axis: str) -> list[Any]:
        """The values of one axis, as written in the grid."""
        return getattr(self, axis) if axis in AXES else _extra(self)[axis]


class Study(BaseModel):
    """A slice of the axes; an axis left out takes all of the grid's values.

    Keys beyond the four declared ones slice the grid's extra axes (checked by :class:`Grid`).
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    algo: list[StrictStr] | None = Field(None, min_length=1)
    strategy: list[StrictStr] | None = Field(None, min_length=1)
    reward: list[StrictStr] | None = Field(None, min_length=1)
    seed: list[Seed] | None = Field(None, min_length=1)

    def values_of(self, axis: str) -> list[Any] | None:
        """This study's values of one axis, or None where it takes all of them."""
        return getattr(self, axis) if axis in AXES else _extra(self).get(axis)


class Grid(BaseModel):
    """One ablation grid: experiment name, profile, axes, studies and overrides."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: StrictStr = Field(description="MLflow experiment name, [a-z0-9_-]{1,64}")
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
        if not _NAME_RE.fullmatch(value):
            raise _error("name", f"{short(value)} must match [a-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
        return check_experiment_name(value, "name")  # the rule of every experiment name

    @field_validator("profile")
    @classmethod
    def _profile(cls, value: str) -> str:
        if value not in PROFILES:
            raise _error("profile", f"{short(value)} is not one of {', '.join(PROFILES)}")
        return value

    @model_validator(mode="after")
    def _semantics(self) -> Grid:
        if not self.studies:
            raise _error("studies", "at least one study is needed")
        self._check_size()
        if set(self.axes.algo) & set(PEER_ALGOS):
            from harness.training.peers import require_sb3

            try:
                require_sb3()
            except ValueError as exc:
                raise _error("axes.algo", str(exc).removeprefix("algo: ")) from None
        self._check_overrides()
        on_axes = {key: self._checked_values(key, values, f"axes.{key}")
                   for key, values in _extra(self.axes).items()}
        for study_name, study in self.studies.items():
            self._check_study(study_name, study, on_axes)
        self._check_combinations()
        return self

    def _check_size(self) -> None:
        """At most :data:`MAX_RUNS` runs, counted from the list lengths (nothing is built)."""
        sizes = {a: len(self.axes.values_of(a)) for a in self.axes.names}
        total = 0
        for study_name, study in self.studies.items():
            total += math.prod(len(v) if isinstance(v := study.values_of(a), list) else n
                               for a, n in sizes.items())
            if total > MAX_RUNS:
                raise _error(f"studies.{study_name}", f"the grid expands to more than "
                             f"{MAX_RUNS:,} runs (counted up to this study)")

    def _check_overrides(self) -> None:
        """No override of an axis or the profile; the overrides make a RunConfig per algo."""
        extra = _extra(self.axes)
        for key in self.overrides:
            if key in _AXIS_FIELDS:
                raise _error(f"overrides.{key}", "is set by the grid's axes/profile, not here")
            if key in extra:
                raise _error(f"overrides.{key}", f"is on axes.{key}; give it in one place")
        env = self.overrides.get("env_options")
        for name in env if isinstance(env, dict) else ():
            if f"{ENV_PREFIX}{name}" in extra:
                raise _error(f"overrides.env_options.{name}",
                             f"is on axes.{ENV_PREFIX}{name}; give it in one place")
        for name in env if isinstance(env, dict) else ():
            problem = _env_key_problem(name) if isinstance(name, str) else "unknown key"
            if problem:
                raise _error(f"overrides.env_options.{name}", problem)
        for algo in self.axes.algo:
            try:  # with a strategy of the axis: a peer, or an env with no guide, is random only
                config = _with_strategy(self.axes.strategy, lambda s, a=algo: make_config(
                    a, self.profile, **{**self.overrides, "strategy": s}))
            except ValidationError as exc:
                err = exc.errors()[0]
                field = ".".join(str(p) for p in err["loc"])
                where = f"overrides.{field}" if field else "overrides"
                if err["type"] == "extra_forbidden":
                    raise _error(where, "unknown RunConfig field") from None
                raise _error(where, error_message(err)) from None
        try:  # the device must exist here (cuda without CUDA fails every run otherwise)
            check_device(config.device)
        except ValueError as exc:
            raise _error("overrides.device", str(exc).removeprefix("device: ")) from None

    def _checked_values(self, key: str, values: list[Any], where: str) -> list[Any]:
        """An extra axis's (or a study's slice of it) values as RunConfig holds them.

        Each value is checked by building a RunConfig with it for every algo of the grid;
        duplicates are found among the converted values (``1e-3`` and ``0.001`` collide).
        """
        converted = [self._value_of(key, value, f"{where}[{i}]")
                     for i, value in enumerate(_check_list(values, where))]
        _check_values(key, converted, where)
        return converted

    def _value_of(self, key: str, value: Any, where: str) -> Any:
        """``value`` of axis ``key`` as RunConfig holds it, or an error at ``where``.

        The value is refused when, for some algo of the grid, no run with it builds: alone
        or with any values of the other extra axes (``env.dt: [0.03]`` needs
        ``env.physics_hz: [100]``). The error is the one the value gives alone.
        """
        others = {k: v for k, v in _extra(self.axes).items() if k != key}
        others["strategy"] = self.axes.strategy  # sb3-* and guide-less envs: random only
        config = None
        for algo in self.axes.algo:
            first: Mapping[str, Any] | None = None
            for context in _contexts(others):
                try:
                    config = make_config(algo, self.profile, **_run_fields(
                        self.overrides, {**context, key: value}))
                    break
                except ValidationError as exc:
                    first = first or exc.errors()[0]
            else:
                assert first is not None
                raise _error(where, error_message(first))
        assert config is not None  # axes.algo is never empty
        return config.value(key)

    def _check_study(self, name: str, study: Study, on_axes: dict[str, list[Any]]) -> None:
        """A study's name, and each of its values on its axis."""
        if not _STUDY_RE.fullmatch(name):  # match() took "t4,t5": two studies in a tag
            raise _error(f"studies.{name}", "a study name must match "
                         f"[A-Za-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
        for axis in AXES:
            values = getattr(study, axis)
            if values is not None:
                where = f"studies.{name}.{axis}"
                _check_values(axis, values, where)
                _check_on_axis(values, getattr(self.axes, axis), axis, where)
        for key, values in _extra(study).items():
            where = f"studies.{name}.{key}"
            if key not in on_axes:
                problem = _extra_key_problem(key)
                raise _error(where, problem or f"is not an axis of this grid "
                             f"({', '.join(self.axes.names)})")
            converted = self._checked_values(key, values, where)
            _check_on_axis(converted, on_axes[key], key, where)

    def _check_combinations(self) -> None:
        """Every run of the grid must build (e.g. two env axes that only fail together)."""
        for _, assignment in _assignments(self):
            try:
                _build(self, assignment)
            except ValidationError as exc:
                combo = ", ".join(f"{k}={str(v)[:ECHO_MAX]}" for k, v in assignment.items())
                raise _error("axes", f"the combination {combo} is invalid: "
                             f"{error_message(exc.errors()[0])}") from None


def _with_strategy(strategies: list[str], build: Any) -> Any:
    """``build(strategy)`` for the first strategy it accepts; else the first one's error."""
    first: ValidationError | None = None
    for strategy in strategies:
        try:
            return build(strategy)
        except ValidationError as exc:
            first = first or exc
    assert first is not None  # axes.strategy is never empty
    raise first


def _check_on_axis(values: list[Any], on_axis: list[Any], axis: str, where: str) -> None:
    for i, value in enumerate(values):
        if value not in on_axis:
            raise _error(
                f"{where}[{i}]", f"{short(value)} is not on axes.{axis} ({_listing(on_axis)})"
            )


def _listing(values: list[Any], most: int = 8) -> str:
    """The first ``most`` values, as text, for a message."""
    text = ", ".join(str(v)[:ECHO_MAX] for v in values[:most])
    return text + (f", … ({len(values)} in all)" if len(values) > most else "")


def _contexts(axes: Mapping[str, list[Any]]) -> Iterator[dict[str, Any]]:
    """No value of ``axes`` first, then every point of their product."""
    yield {}
    if axes:
        for point in itertools.product(*axes.values()):
            yield dict(zip(axes, point, strict=True))


def _run_fields(overrides: Mapping[str, Any], assignment: Mapping[str, Any]) -> dict[str, Any]:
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


def _assignments(grid: Grid) -> Iterator[tuple[str, dict[str, Any]]]:
    """(study, {axis: value}) for every point of every study's product, in order."""
    names = grid.axes.names
    for study_name, study in grid.studies.items():
        slices = [study.values_of(a) or grid.axes.values_of(a) for a in names]
        for point in itertools.product(*slices):
            yield study_name, dict(zip(names, point, strict=True))


def _build(grid: Grid, assignment: Mapping[str, Any]) -> RunConfig:
    fields = dict(assignment)
    algo = fields.pop("algo")
    return make_config(algo, grid.profile, **_run_fields(grid.overrides, fields))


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


def grid_axis_fields(grid: Grid) -> list[str]:
    """The grid's extra axes (beyond algo, strategy, reward, seed), in file order."""
    return list(_extra(grid.axes))


def expand(grid: Grid) -> list[RunSpec]:
    """Every study's cartesian product, de-duplicated by config hash.

    Order is deterministic: studies in file order, then algo, strategy, reward, seed and
    the extra axes in axis order (the last varies fastest); a run shared by several
    studies appears once, where it first appears (``harness.grids.selection`` picks a subset).
    """
    by_hash: dict[str, tuple[RunConfig, list[str]]] = {}
    for study_name, assignment in _assignments(grid):
        config = _build(grid, assignment)
        entry = by_hash.setdefault(config.config_hash(), (config, []))
        if study_name not in entry[1]:
            entry[1].append(study_name)
    axes = tuple(grid_axis_fields(grid))
    return [RunSpec(config, tuple(studies), axes) for config, studies in by_hash.values()]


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
    return f"{err['msg']} (got {short(err.get('input'))})"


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
