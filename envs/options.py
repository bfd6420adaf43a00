"""The env's options: one frozen, typed record, checked once when it is built.

:class:`EnvOptions` is the schema of ``UR5DynamicObstacleEnv(**options)``: its fields,
their order and their defaults are the env's keyword arguments, and building one runs
every check (a ``ValueError`` naming the field, in one line). :func:`check_options` is
the same check without a PyBullet world. A value is kept as given (an int stays an int):
the env and the scene convert where they use it.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from envs import rewards
from envs.scene import OBSTACLE_HIGH, OBSTACLE_LOW, Vec3

# What an action of 1 means (docs/readings.md): ``urdf`` = each joint's URDF velocity
# limit; ``table1`` = Table 1's "joints action bound [−2π, 2π]" read as ±2π rad/s.
ACTION_SCALES: tuple[str, ...] = ("urdf", "table1")
TABLE1_VELOCITY = 2.0 * math.pi  # rad/s, every joint, under action_scale="table1"
# How the arm moves (docs/environment.md "Arm physics"): ``dynamic`` = velocity motors
# under PyBullet's dynamics sub-steps; ``kinematic`` = the commanded velocity integrated
# within the URDF limits, no stepSimulation.
ARMS: tuple[str, ...] = ("dynamic", "kinematic")
RENDER_MODES: tuple[str | None, ...] = (None, "rgb_array")
# Checked > 0 and >= 0 (finite), in this order.
POSITIVE = ("max_return", "dt", "physics_hz", "obstacle_radius", "target_radius", "guide_gain")
NON_NEGATIVE = ("obstacle_speed", "obstacle_noise", "guide_damping")
CHOICES = (("return_cap", rewards.RETURN_CAP), ("action_scale", ACTION_SCALES), ("arm", ARMS))

Region = tuple[Vec3, Vec3]


@dataclass(frozen=True)
class EnvOptions:
    """Every option of the env (docs/environment.md "Constructor kwargs").

    Derived once: ``n_substeps`` (dt·physics_hz), ``reward_params`` and ``region`` (the
    obstacle's centre box, the default when ``obstacle_region`` is None).
    """

    reward_subset: str = "all"
    max_steps: int = 300
    max_return: float = 200.0
    dt: float = 0.05
    physics_hz: int = 240
    obstacle_speed: float = 0.35
    obstacle_noise: float = 2.0
    obstacle_radius: float = 0.25
    target_radius: float = 0.04
    delta: float = 8.0
    d_ref1: float = 15.0
    p: float = 0.5
    d_ref2: float = 5.0
    guide_gain: float = 0.5
    guide_damping: float = 0.05
    d_target_floor: float = 1.0
    randomize_target: bool = False
    obstacle_enabled: bool = True
    obstacle_region: Region | None = None
    r_time_far: str = "equation"
    return_cap: str = "terminate"
    action_scale: str = "urdf"
    render_mode: str | None = None
    arm: str = "dynamic"
    n_substeps: int = field(init=False, repr=False, compare=False)
    reward_params: rewards.RewardParams = field(init=False, repr=False, compare=False)
    region: Region = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_types(self)
        if self.reward_subset not in rewards.SUBSETS:
            raise ValueError(f"unknown reward_subset {self.reward_subset!r}; "
                             f"choose from {sorted(rewards.SUBSETS)}")
        if self.render_mode not in RENDER_MODES:
            raise ValueError(
                f"unsupported render_mode {self.render_mode!r}; use None or 'rgb_array'")
        if int(self.max_steps) != self.max_steps or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps}")
        for names, ok, bound in ((POSITIVE, _positive, "> 0"),
                                 (NON_NEGATIVE, _non_negative, ">= 0")):
            for name in names:
                if not ok(value := getattr(self, name)):
                    raise ValueError(f"{name} must be a finite number {bound}, got {value}")
        per_step = self.dt * self.physics_hz
        n_sub = round(per_step)
        if n_sub < 1 or abs(n_sub - per_step) > 1e-6:
            raise ValueError(f"dt * physics_hz must be a whole number of sub-steps, got {per_step}")
        for name, choices in CHOICES:
            if (value := getattr(self, name)) not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        params = rewards.RewardParams(self.delta, self.d_ref1, self.p, self.d_ref2,
                                      self.d_target_floor, self.r_time_far)
        object.__setattr__(self, "n_substeps", n_sub)
        object.__setattr__(self, "reward_params", params)
        object.__setattr__(self, "region", _check_region(self.obstacle_region))

    @classmethod
    def of(cls, options: Mapping[str, Any]) -> EnvOptions:
        """Options from keyword arguments; an unknown name is a ``ValueError`` too."""
        for name in options:
            if name not in DEFAULTS:
                raise ValueError(
                    f"unknown env option {name!r}; the env takes {', '.join(DEFAULTS)}")
        return cls(**options)


DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(EnvOptions) if f.init}


def option_defaults() -> dict[str, Any]:
    """Every option of the env and its default (a fresh dict)."""
    return dict(DEFAULTS)


def check_options(**options: Any) -> None:
    """Check env options as the constructor does, without building a PyBullet world.

    Raises ``ValueError`` naming the offending option: an unknown name, a wrong type or a
    bad value (the same messages as ``UR5DynamicObstacleEnv(**options)``).
    """
    EnvOptions.of(options)


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0


def _non_negative(value: float) -> bool:
    return math.isfinite(value) and value >= 0


def _check_types(options: EnvOptions) -> None:
    """Each option with a non-None default must have that default's kind (bool, number, str)."""
    for name, default in DEFAULTS.items():
        value = getattr(options, name)
        if isinstance(default, bool):
            ok, kind = isinstance(value, bool | np.bool_), "a bool"
        elif isinstance(default, numbers.Real):
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
            kind = "a number"
        elif isinstance(default, str):
            ok, kind = isinstance(value, str), "a string"
        else:
            continue
        if not ok:
            raise ValueError(f"{name} must be {kind}, got {value!r}")


def _check_region(region: Any) -> Region:
    """The obstacle's centre box as (low, high) 3-tuples; the default when None."""
    if region is None:
        return OBSTACLE_LOW, OBSTACLE_HIGH
    try:
        arr = np.asarray(region, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (2, 3) or not np.isfinite(arr).all():
        raise ValueError(f"obstacle_region must be ((x, y, z) low, (x, y, z) high), got {region}")
    if np.any(arr[1] < arr[0]):
        raise ValueError(f"obstacle_region high {arr[1].tolist()} is below low {arr[0].tolist()}")
    return tuple(arr[0].tolist()), tuple(arr[1].tolist())
