"""The grid YAML's schema and its validation (:class:`Grid`, :class:`Axes`, :class:`Study`).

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
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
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

from harness.config import (
    ENV_PREFIX,
    PEER_ALGOS,
    PROFILES,
    check_device,
    error_message,
    make_config,
)
from harness.contract import ECHO_MAX, EXPERIMENT_NAME_MAX, check_experiment_name, short
from harness.grids.checks import (
    check_list,
    check_on_axis,
    check_values,
    env_key_problem,
    extra_key_problem,
    extras,
    invalid,
    with_strategy,
)
from harness.grids.expansion import assignments, build, contexts, run_fields

AXES: tuple[str, ...] = ("algo", "strategy", "reward", "seed")
"""The axes of every grid, in expansion order; a grid's extra axes (any other hashed
RunConfig field, or ``env.<option>``) follow them in file order."""


# Fields that the axes (and the grid's profile) set; an override may not touch them.
_AXIS_FIELDS = frozenset({*AXES, "profile"})
# Matched in full (re.fullmatch): "$" would let a trailing newline through.
_NAME_RE = re.compile(rf"[a-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
_STUDY_RE = re.compile(rf"[A-Za-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
MAX_RUNS = 10_000
"""Most runs a grid may expand to, counted over its studies before any is built."""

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
            check_values(axis, getattr(self, axis), f"axes.{axis}")
        for key, values in extras(self).items():
            problem = extra_key_problem(key)
            if problem:
                raise invalid(f"axes.{key}", problem)
            check_list(values, f"axes.{key}")
        return self

    @property
    def names(self) -> tuple[str, ...]:
        """Every axis of the grid, in expansion order."""
        return (*AXES, *extras(self))

    def values_of(self, axis: str) -> list[Any]:
        """The values of one axis, as written in the grid."""
        return getattr(self, axis) if axis in AXES else extras(self)[axis]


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
        return getattr(self, axis) if axis in AXES else extras(self).get(axis)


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
            raise invalid("name",
                          f"{short(value)} must match [a-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
        return check_experiment_name(value, "name")  # the rule of every experiment name

    @field_validator("profile")
    @classmethod
    def _profile(cls, value: str) -> str:
        if value not in PROFILES:
            raise invalid("profile", f"{short(value)} is not one of {', '.join(PROFILES)}")
        return value

    @model_validator(mode="after")
    def _semantics(self) -> Grid:
        if not self.studies:
            raise invalid("studies", "at least one study is needed")
        self._check_size()
        if set(self.axes.algo) & set(PEER_ALGOS):
            from harness.training.peers import require_peers

            try:
                require_peers(self.axes.algo)
            except ValueError as exc:
                raise invalid("axes.algo", str(exc).removeprefix("algo: ")) from None
        self._check_overrides()
        on_axes = {key: self._checked_values(key, values, f"axes.{key}")
                   for key, values in extras(self.axes).items()}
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
                raise invalid(f"studies.{study_name}", f"the grid expands to more than "
                             f"{MAX_RUNS:,} runs (counted up to this study)")

    def _check_overrides(self) -> None:
        """No override of an axis or the profile; the overrides make a RunConfig per algo."""
        extra = extras(self.axes)
        for key in self.overrides:
            if key in _AXIS_FIELDS:
                raise invalid(f"overrides.{key}", "is set by the grid's axes/profile, not here")
            if key in extra:
                raise invalid(f"overrides.{key}", f"is on axes.{key}; give it in one place")
        env = self.overrides.get("env_options")
        for name in env if isinstance(env, dict) else ():
            if f"{ENV_PREFIX}{name}" in extra:
                raise invalid(f"overrides.env_options.{name}",
                             f"is on axes.{ENV_PREFIX}{name}; give it in one place")
        for name in env if isinstance(env, dict) else ():
            problem = env_key_problem(name) if isinstance(name, str) else "unknown key"
            if problem:
                raise invalid(f"overrides.env_options.{name}", problem)
        for algo in self.axes.algo:
            try:  # with a strategy of the axis: a peer, or an env with no guide, is random only
                config = with_strategy(self.axes.strategy, lambda s, a=algo: make_config(
                    a, self.profile, **{**self.overrides, "strategy": s}))
            except ValidationError as exc:
                err = exc.errors()[0]
                field = ".".join(str(p) for p in err["loc"])
                where = f"overrides.{field}" if field else "overrides"
                if err["type"] == "extra_forbidden":
                    raise invalid(where, "unknown RunConfig field") from None
                raise invalid(where, error_message(err)) from None
        try:  # the device must exist here (cuda without CUDA fails every run otherwise)
            check_device(config.device)
        except ValueError as exc:
            raise invalid("overrides.device", str(exc).removeprefix("device: ")) from None

    def _checked_values(self, key: str, values: list[Any], where: str) -> list[Any]:
        """An extra axis's (or a study's slice of it) values as RunConfig holds them.

        Each value is checked by building a RunConfig with it for every algo of the grid;
        duplicates are found among the converted values (``1e-3`` and ``0.001`` collide).
        """
        converted = [self._value_of(key, value, f"{where}[{i}]")
                     for i, value in enumerate(check_list(values, where))]
        check_values(key, converted, where)
        return converted

    def _value_of(self, key: str, value: Any, where: str) -> Any:
        """``value`` of axis ``key`` as RunConfig holds it, or an error at ``where``.

        The value is refused when, for some algo of the grid, no run with it builds: alone
        or with any values of the other extra axes (``env.dt: [0.03]`` needs
        ``env.physics_hz: [100]``). The error is the one the value gives alone.
        """
        others = {k: v for k, v in extras(self.axes).items() if k != key}
        others["strategy"] = self.axes.strategy  # sb3-* and guide-less envs: random only
        config = None
        for algo in self.axes.algo:
            first: Mapping[str, Any] | None = None
            for context in contexts(others):
                try:
                    config = make_config(algo, self.profile, **run_fields(
                        self.overrides, {**context, key: value}))
                    break
                except ValidationError as exc:
                    first = first or exc.errors()[0]
            else:
                assert first is not None
                raise invalid(where, error_message(first))
        assert config is not None  # axes.algo is never empty
        return config.value(key)

    def _check_study(self, name: str, study: Study, on_axes: dict[str, list[Any]]) -> None:
        """A study's name, and each of its values on its axis."""
        if not _STUDY_RE.fullmatch(name):  # match() took "t4,t5": two studies in a tag
            raise invalid(f"studies.{name}", "a study name must match "
                         f"[A-Za-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
        for axis in AXES:
            values = getattr(study, axis)
            if values is not None:
                where = f"studies.{name}.{axis}"
                check_values(axis, values, where)
                check_on_axis(values, getattr(self.axes, axis), axis, where)
        for key, values in extras(study).items():
            where = f"studies.{name}.{key}"
            if key not in on_axes:
                problem = extra_key_problem(key)
                raise invalid(where, problem or f"is not an axis of this grid "
                             f"({', '.join(self.axes.names)})")
            converted = self._checked_values(key, values, where)
            check_on_axis(converted, on_axes[key], key, where)

    def _check_combinations(self) -> None:
        """Every run of the grid must build (e.g. two env axes that only fail together)."""
        for _, assignment in assignments(self):
            try:
                build(self, assignment)
            except ValidationError as exc:
                combo = ", ".join(f"{k}={str(v)[:ECHO_MAX]}" for k, v in assignment.items())
                raise invalid("axes", f"the combination {combo} is invalid: "
                             f"{error_message(exc.errors()[0])}") from None

