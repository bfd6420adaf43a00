"""The checks of a grid's values: membership and uniqueness of an axis's values, which
keys may be extra axes (a hashed RunConfig field or an env option), and the one-line
validation error they raise at a dotted place of the grid (``axes.seed[2]``)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticCustomError

from harness.config import (
    ALGOS,
    ENV_PREFIX,
    ENV_RESERVED,
    NOT_HASHED,
    PEER_ALGOS,
    REWARD_SUBSETS,
    STRATEGIES,
    RunConfig,
    env_module,
)
from harness.contract import ECHO_MAX, short

ALLOWED: dict[str, tuple[str, ...]] = {
    "algo": ALGOS + PEER_ALGOS,  # sb3-*: stable-baselines3's (harness/training/peers.py)
    "strategy": STRATEGIES,
    "reward": REWARD_SUBSETS,
}
# Fields that the axes (and the grid's profile) set; an override may not touch them.
# Why a RunConfig field cannot be an extra axis.
NOT_EXTRA_AXES: dict[str, str] = {
    "profile": "is set by the grid's profile key, not an axis",
    "env_options": "give each env option as its own axis, env.<name>",
    **{f: "does not change what a run computes (not in the config hash); set it in overrides"
       for f in NOT_HASHED},
}


def invalid(where: str, message: str, **ctx: Any) -> PydanticCustomError:
    """A validation error whose location is ``where`` (dotted, relative to the grid)."""
    return PydanticCustomError("grid", message, {"where": where, **ctx})


def check_values(axis: str, values: list[Any], prefix: str) -> None:
    """Membership (for the named axes) and uniqueness of one list of axis values."""
    seen: dict[Any, int] = {}
    allowed = ALLOWED.get(axis)
    for i, value in enumerate(values):
        if allowed is not None and value not in allowed:
            raise invalid(f"{prefix}[{i}]", f"{short(value)} is not one of {', '.join(allowed)}")
        if value in seen:
            first = seen[value]
            raise invalid(f"{prefix}[{i}]",
                          f"duplicate value {short(value)} (already at [{first}])")
        seen[value] = i


def extra_key_problem(key: Any) -> str | None:
    """Why ``key`` cannot be an extra axis (beyond :data:`AXES`), or None if it can."""
    if not isinstance(key, str):
        return "unknown key"
    if key.startswith(ENV_PREFIX):
        return env_key_problem(key[len(ENV_PREFIX):])
    if key not in RunConfig.model_fields:
        return "unknown key"
    return NOT_EXTRA_AXES.get(key)


def env_key_problem(name: str) -> str | None:
    """Why ``env.<name>`` cannot be an axis, or None: its name must be a constructor kwarg."""
    if name in ENV_RESERVED:
        field = ENV_RESERVED[name]
        return (f"is set by the RunConfig field {field!r}; use axes.{field}" if field
                else "is set by the harness, not an axis")
    if name not in env_module().option_defaults():  # imports PyBullet; starts nothing
        return f"unknown env option {name!r} (see docs/environment.md)"
    return None


def check_list(values: Any, where: str) -> list[Any]:
    """An extra axis's (or study's) values must be a non-empty list."""
    if not isinstance(values, list):
        raise invalid(where, f"Input should be a valid list (got {short(values)})")
    if not values:
        raise invalid(where, "must not be empty")
    return values


def extras(model: BaseModel) -> dict[str, list[Any]]:
    """A model's keys beyond its declared fields, in file order."""
    return dict(model.model_extra or {})



def with_strategy(strategies: list[str], build: Any) -> Any:
    """``build(strategy)`` for the first strategy it accepts; else the first one's error."""
    first: ValidationError | None = None
    for strategy in strategies:
        try:
            return build(strategy)
        except ValidationError as exc:
            first = first or exc
    assert first is not None  # axes.strategy is never empty
    raise first


def check_on_axis(values: list[Any], on_axis: list[Any], axis: str, where: str) -> None:
    for i, value in enumerate(values):
        if value not in on_axis:
            raise invalid(
                f"{where}[{i}]", f"{short(value)} is not on axes.{axis} ({listing(on_axis)})"
            )


def listing(values: list[Any], most: int = 8) -> str:
    """The first ``most`` values, as text, for a message."""
    text = ", ".join(str(v)[:ECHO_MAX] for v in values[:most])
    return text + (f", … ({len(values)} in all)" if len(values) > most else "")

