"""Where a gymnasium env id is looked up, built and probed once (no import of the config).

:func:`env_spec` finds an id in gymnasium's registry after importing :data:`ENV_PACKAGES`
(never importing from the id), :func:`adapted` builds another env than the UR5 one to the
harness's conventions, and :func:`probe` resets it once.

The module sits below both of its users and imports neither: ``harness.config`` (its
``check_env``, run by every ``RunConfig`` validation) and ``harness.training.env_adapter``
(which builds a run's env with :func:`adapted`). The lookup lives here, under the config,
rather than in training behind a checker training would register at import: a config is
then checked the same in every process, ``harness run``'s and a grid's validation
included, which happen before training is imported. It is training code all the same
(``TRAINING_CODE`` in ``harness.store.fingerprint``: the wrappers decide what a learner
sees).
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from harness.contract import short

GUIDE = "guide"
ENV_PACKAGES: tuple[str, ...] = ("envs",)
"""The packages imported to register their env ids before an id is looked up: the
project's own ``envs/``. An env id never names a module to import (``module:Id`` is
refused by ``RunConfig``); a package whose ids a run may use is added here."""


def env_spec(env_id: str) -> EnvSpec:
    """``env_id``'s spec in gymnasium's registry, or ``ValueError`` naming the field.

    The id is looked up, never imported from: only :data:`ENV_PACKAGES` are imported
    (each once), and the spec found is what :func:`adapted` builds, so gymnasium
    does not parse the id again (its ``module:Id`` form imports ``module``).
    """
    for package in ENV_PACKAGES:
        importlib.import_module(package)
    spec = gym.registry.get(env_id)
    if spec is None:
        near = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise ValueError(f"env: {short(env_id)} cannot be made: not a registered gymnasium "
                         f"id{hint}")
    return spec


def adapted(env_id: str, kwargs: dict[str, Any], max_steps: int | None) -> gym.Env:
    """Another env than the UR5 one, wrapped to the harness's conventions, or ValueError."""
    spec = env_spec(env_id)
    if max_steps is not None:
        kwargs = {**kwargs, "max_episode_steps": max_steps}
    try:
        env = gym.make(spec, disable_env_checker=True, **kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"env: {env_id!r} cannot be made: {_line(exc)}") from None
    except (TypeError, ValueError) as exc:  # a keyword its constructor refuses
        raise ValueError(f"env_options: {env_id} refuses them: {_line(exc)}") from None
    except ImportError as exc:
        raise ValueError(f"env: {env_id!r} needs a missing package: {_line(exc)}") from None
    act = env.action_space
    if not isinstance(act, spaces.Box) or len(act.shape) != 1:
        env.close()
        kind = type(act).__name__
        raise ValueError(f"env: {env_id} has a {kind} action space; DDPG, TD3 and SAC need "
                         "a continuous one (a 1-D Box)")
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()):
        env.close()
        raise ValueError(f"env: {env_id}'s action bounds are not finite; they cannot be "
                         "rescaled to [-1, 1]")
    obs = env.observation_space
    if not (isinstance(obs, spaces.Box) and len(obs.shape) == 1):
        env = gym.wrappers.FlattenObservation(env)  # Dict (goal-conditioned) and the like
    if not (np.all(act.low == -1.0) and np.all(act.high == 1.0)):
        ones = np.ones(act.shape, dtype=act.dtype)
        env = gym.wrappers.RescaleAction(env, -ones, ones)
    return env


def _line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


@dataclass(frozen=True)
class EnvProbe:
    """What a first reset of an env shows: its (adapted) dimensions and its guide."""

    obs_dim: int
    act_dim: int
    guide: bool


@lru_cache(maxsize=64)
def probe(env_id: str, options: tuple[tuple[str, Any], ...]) -> EnvProbe:
    """Build ``env_id`` once with ``options`` and reset it (cached per id and options)."""
    env = adapted(env_id, dict(options), None)
    try:
        _obs, info = env.reset(seed=0)
        return EnvProbe(int(env.observation_space.shape[0]), int(env.action_space.shape[0]),
                        GUIDE in info)
    finally:
        env.close()
