"""The gymnasium env of a run config, and what the harness reads from it.

The default env is the paper's UR5 task (``envs/``): its IK guide and task-level
outcome travel in gymnasium's ``info``; ``harness.population_env`` reads them into the
members' tensordicts. Any other registered gymnasium id (``RunConfig.env``, looked up
in the registry after importing :data:`ENV_PACKAGES`, never imported from) is built
with ``max_steps`` as its time limit and ``env_options`` as its keyword arguments, then
adapted: a Dict (or any non-flat) observation space is flattened, the actions are
rescaled to [-1, 1] from the Box bounds, and only what it provides is read — the guide
where ``info`` has one, ``reached`` from ``info["is_success"]`` where present (the
goal-conditioned convention); a discrete action space is refused (docs/environment.md).

Episode seeding: the UR5 env draws episode n from ``default_rng([seed, n])`` itself;
any other env's episode n is reset with the seed :func:`episode_seed` derives from
(seed, n), so it too is the same whatever population it runs in, and on resume.
"""

from __future__ import annotations

import difflib
import importlib
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from harness.config import DEFAULT_ENV, GUIDED, PEER_ALGOS, RunConfig
from harness.contract import short

ENV_ID = DEFAULT_ENV
EVAL_SEED_OFFSET = 1_000_003  # evaluation scenarios never coincide with training ones
GUIDE = "guide"
SUCCESS = "is_success"  # the goal-conditioned envs' own success flag
# RunConfig fields that only the UR5 env has (its reward subsets and readings).
UR5_ONLY = ("reward", "r_time_far", "return_cap", "action_scale", "bootstrap_guide",
            "target_clip")
ENV_PACKAGES: tuple[str, ...] = ("envs",)
"""The packages imported to register their env ids before an id is looked up: the
project's own ``envs/``. An env id never names a module to import (``module:Id`` is
refused by ``RunConfig``); a package whose ids a run may use is added here."""


def is_ur5(config: RunConfig) -> bool:
    """Whether ``config`` runs the paper's UR5 env (every UR5-only path applies)."""
    return config.env == DEFAULT_ENV


def make_gym_env(config: RunConfig, render: bool = False) -> gym.Env:
    """The gymnasium env for ``config``, adapted (module docstring).

    The UR5 env's kwargs are :meth:`RunConfig.env_kwargs`: the reward subset, the
    episode length, the env readings (``r_time_far``, ``return_cap``, ``action_scale``)
    and env_options.
    """
    kwargs = config.env_kwargs()
    if render:
        kwargs["render_mode"] = "rgb_array"
    if is_ur5(config):
        import envs  # noqa: F401  (registers the env id)

        return gym.make(ENV_ID, disable_env_checker=True, **kwargs)
    return _adapted(config.env, kwargs, config.max_steps)


def env_spec(env_id: str) -> EnvSpec:
    """``env_id``'s spec in gymnasium's registry, or ``ValueError`` naming the field.

    The id is looked up, never imported from: only :data:`ENV_PACKAGES` are imported
    (each once), and the spec found is what :func:`make_gym_env` builds, so gymnasium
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


def _adapted(env_id: str, kwargs: dict[str, Any], max_steps: int | None) -> gym.Env:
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
    env = _adapted(env_id, dict(options), None)
    try:
        _obs, info = env.reset(seed=0)
        return EnvProbe(int(env.observation_space.shape[0]), int(env.action_space.shape[0]),
                        GUIDE in info)
    finally:
        env.close()


def check_env(config: RunConfig) -> None:
    """Raise ``ValueError`` (naming the field) when ``config`` cannot run on its env.

    The UR5 env is known and not built; another env is looked up in the registry
    (:func:`env_spec`), then probed once (:func:`probe`).
    """
    if config.algo in PEER_ALGOS and config.strategy in GUIDED:
        raise ValueError(f"strategy: {config.algo} has no guided action selection "
                         f"({config.strategy!r}); use 'random'")
    if is_ur5(config):
        return
    env_spec(config.env)
    for name in UR5_ONLY:
        if getattr(config, name) != RunConfig.model_fields[name].default:
            raise ValueError(f"{name}: {getattr(config, name)!r} is a setting of the UR5 env "
                             f"({DEFAULT_ENV}) only; {config.env} has none")
    found = probe(config.env, tuple(sorted(config.env_options.items())))
    if config.strategy in GUIDED and not found.guide:
        raise ValueError(f"strategy: {config.strategy!r} blends in the env's guide "
                         f"(info['{GUIDE}']), and {config.env} gives none; use 'random'")


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of another env's 0-based ``episode`` for a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def reset_episode(env: gym.Env, config: RunConfig, seed: int, episode: int,
                  first: bool) -> tuple[Any, dict[str, Any]]:
    """Reset ``env`` into the 0-based ``episode`` of the stream seeded ``seed``.

    The UR5 env is seeded at the first reset of a stream (``first``) and then continues
    it; any other env is reset with :func:`episode_seed` every time.
    """
    if is_ur5(config):
        if first:
            return env.reset(seed=seed, options={"episode": episode})
        return env.reset()
    return env.reset(seed=episode_seed(seed, episode))


def reached_of(config: RunConfig, info: dict[str, Any]) -> float:
    """The episode's ``reached`` at its last step: the UR5 env's own, else
    ``info["is_success"]``; NaN where the env has neither."""
    if is_ur5(config):
        return float(info["reached"])
    return float(info[SUCCESS]) if SUCCESS in info else math.nan


def outcome_stats(config: RunConfig, info: dict[str, Any], names: tuple[str, ...]) -> list[float]:
    """``names`` (reward terms, then outcomes) read from one step's ``info``.

    The UR5 env gives them all; another env gives ``reached`` at most (NaN: absent).
    """
    if is_ur5(config):
        return [info[name] for name in names]
    return [reached_of(config, info) if name == "reached" else math.nan for name in names]
