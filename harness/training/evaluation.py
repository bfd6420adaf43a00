"""Greedy evaluation and the GIF: the learned policy alone (no guide, no noise).

Evaluation scenarios are fixed per member: episode e of an evaluation is drawn from
``default_rng([seed + EVAL_SEED_OFFSET, e])``, apart from every training episode, and is
the same at every evaluation, so evaluations of one run are comparable over training.
What counts as a success is decided by one function (:func:`success_of`) for training
rows and evaluations alike: the paper's (``envs.rewards.succeeded``) on the UR5 env; on
another env, the env's own ``reached`` (``info["is_success"]``), NaN where it has none.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from envs.rewards import TERMS, succeeded
from harness.config import RunConfig
from harness.training.env_adapter import (
    EVAL_SEED_OFFSET,
    GUIDE,
    is_ur5,
    make_gym_env,
    outcome_stats,
    reached_of,
    reset_episode,
)

#: the UR5 env's per-step reward terms in ``info`` (``r_target``, …), summed per episode
TERM_KEYS = tuple(f"r_{t}" for t in TERMS)


@dataclass(frozen=True)
class Played:
    """Greedy episodes of one member: one row per episode (``return``, ``reached``,
    ``collided``, ``steps``, ``success``; on the UR5 env also each reward term's sum over
    the episode, :data:`TERM_KEYS`, before the subset and the cap, and ``closest_cm``, the
    closest the end effector came to the target, from :meth:`Evaluator.play`) and the
    means an evaluation logs
    (``reached_rate``, ``success_rate``, ``return``)."""

    rows: list[dict[str, float]]
    means: dict[str, float]


Policy = Callable[[np.ndarray, Sequence[int]], np.ndarray]  # (obs [n, obs], members) → [n, act]
GUIDE_ALONE: Policy | None = None
"""The policy argument of :meth:`Evaluator._play` that executes the env's guide alone."""


def at_rest(obs: np.ndarray, members: Sequence[int], act_dim: int) -> np.ndarray:
    """The action 0 for every row: in the [-1, 1] action scale, the centre of the env's
    action box (joint velocities 0 for the UR5: an arm held still)."""
    return np.zeros((len(obs), act_dim), dtype=np.float32)


def success_of(config: RunConfig, episode_return: float, reached: float) -> float:
    """An episode's success, for training rows and evaluations alike: the paper's
    (:func:`envs.rewards.succeeded`, return > 0) on the UR5 env, else the env's own
    ``reached`` (NaN where it has none)."""
    return float(succeeded(episode_return)) if is_ur5(config) else float(reached)


class Evaluator:
    """One evaluation env per member, built on first use and kept for the run."""

    def __init__(self, configs: Sequence[RunConfig]) -> None:
        self.configs = list(configs)
        self._envs: dict[int, gym.Env] = {}
        self._baselines: dict[int, dict[str, float]] = {}

    def _env(self, member: int) -> gym.Env:
        if member not in self._envs:
            self._envs[member] = make_gym_env(self.configs[member])
        return self._envs[member]

    def baselines(self, member: int) -> dict[str, float]:
        """What two fixed policies score on the member's evaluation scenarios, computed
        once, in envs of their own (the evaluation env's state, hence the greedy
        evaluations, are untouched): ``rest_return``, an arm at rest (:func:`at_rest`), the
        health rule ``worse_than_rest``'s baseline; and ``guide_return``,
        ``guide_reached_rate``, ``guide_success_rate``, the env's guide acting alone (rate
        0; NaN where the env gives no guide), what the policy is measured against."""
        if member not in self._baselines:
            env = make_gym_env(self.configs[member])
            try:
                dim = int(np.prod(env.action_space.shape))
                rest = self._play(lambda obs, ms: at_rest(obs, ms, dim), [member],
                                  {member: env})[member]
                guide = self._play(GUIDE_ALONE, [member], {member: env})[member]
            finally:
                env.close()
            self._baselines[member] = {"rest_return": rest["return"],
                                       **{f"guide_{k}": v for k, v in guide.items()}}
        return self._baselines[member]

    def evaluate(self, policy: Policy, members: Sequence[int]) -> dict[int, dict[str, float]]:
        """Greedy episodes for ``members`` in lock-step; per member reached/success/return
        and the baselines (:meth:`baselines`)."""
        out = self._play(policy, members, {m: self._env(m) for m in members})
        for m, result in out.items():
            result.update(self.baselines(m))
        return out

    def play(self, policy: Policy | None, members: Sequence[int], episodes: int | None = None,
             offset: int = EVAL_SEED_OFFSET,
             on_episode: Callable[[int], None] | None = None) -> dict[int, Played]:
        """Greedy episodes for ``members`` in lock-step (the first ``episodes`` scenarios of
        the stream ``seed + offset``; default the config's ``eval_episodes`` of the
        evaluation scenarios): each episode's outcomes and their means, the numbers
        :meth:`evaluate` reports (``harness replay``). ``policy`` :data:`GUIDE_ALONE` plays
        the env's guide; ``on_episode(e)`` is called after each episode."""
        return self._episodes(policy, members, {m: self._env(m) for m in members}, episodes,
                              breakdown=True, offset=offset, on_episode=on_episode)

    def _play(self, policy: Policy | None, members: Sequence[int], by_member: dict[int, gym.Env]
              ) -> dict[int, dict[str, float]]:
        return {m: played.means for m, played in
                self._episodes(policy, members, by_member).items()}

    def _episodes(self, policy: Policy | None, members: Sequence[int],
                  by_member: dict[int, gym.Env], episodes: int | None = None,
                  breakdown: bool = False, offset: int = EVAL_SEED_OFFSET,
                  on_episode: Callable[[int], None] | None = None) -> dict[int, Played]:
        """The episodes' rows and means; ``breakdown`` adds each UR5 row's term sums and
        closest approach (:class:`Played`; only :meth:`play` reads them, so training's
        evaluations skip the work)."""
        members = list(members)
        if episodes is None:
            episodes = self.configs[members[0]].eval_episodes
        returns = np.zeros((len(members), episodes))
        reached = np.zeros((len(members), episodes))
        collided = np.zeros((len(members), episodes))
        steps = np.zeros((len(members), episodes), dtype=np.int64)
        # Where the return came from (UR5 env): each term's sum and the closest approach
        terms = np.zeros((len(members), episodes, len(TERM_KEYS)))
        closest = np.full((len(members), episodes), math.inf)
        for e in range(episodes):
            envs = [by_member[m] for m in members]
            starts = [reset_episode(env, self.configs[m], self.configs[m].seed + offset,
                                    e, first=True)
                      for env, m in zip(envs, members, strict=True)]
            obs = np.stack([o for o, _ in starts])
            infos = [info for _, info in starts]
            if policy is GUIDE_ALONE and any(GUIDE not in info for info in infos):
                nan = math.nan
                return {m: Played([], {"return": nan, "reached_rate": nan, "success_rate": nan})
                        for m in members}
            live = np.ones(len(members), dtype=bool)
            while live.any():
                idx = np.flatnonzero(live)
                if policy is GUIDE_ALONE:
                    actions = np.stack([infos[i][GUIDE] for i in idx])
                else:
                    actions = policy(obs[idx], [members[i] for i in idx])
                for j, i in enumerate(idx):
                    obs[i], r, term, trunc, info = envs[i].step(actions[j])
                    infos[i] = info
                    returns[i, e] += r
                    steps[i, e] += 1
                    if breakdown and "d_target" in info:
                        terms[i, e] += [info[key] for key in TERM_KEYS]
                        closest[i, e] = min(closest[i, e], info["d_target"])
                    if term or trunc:
                        live[i] = False
                        cfg = self.configs[members[i]]
                        reached[i, e] = reached_of(cfg, info)
                        collided[i, e] = outcome_stats(cfg, info, ("collided",))[0]
            if on_episode is not None:
                on_episode(e)
        out = {}
        for i, m in enumerate(members):
            cfg = self.configs[m]
            success = [success_of(cfg, r, d) for r, d in zip(returns[i], reached[i], strict=True)]
            rows = [{"return": float(returns[i, e]), "reached": float(reached[i, e]),
                     "collided": float(collided[i, e]), "steps": int(steps[i, e]),
                     "success": success[e],
                     **({} if math.isinf(closest[i, e]) else {
                         **dict(zip(TERM_KEYS, terms[i, e].tolist(), strict=True)),
                         "closest_cm": 100.0 * float(closest[i, e])})}
                    for e in range(episodes)]
            means = {"reached_rate": float(reached[i].mean()),
                     "success_rate": float(np.mean(success)), "return": float(returns[i].mean())}
            out[m] = Played(rows, means)
        return out

    def close(self) -> None:
        """Release the evaluation envs' PyBullet clients."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()


GIF_WIDTH = 640
"""The least width of the GIF: a smaller render (the UR5 env's 320 × 240) is enlarged by
the whole factor that reaches it (nearest pixel; 640 × 480, twice the file size), so the
MLflow UI shows it readable."""


def greedy_gif(policy: Policy, config: RunConfig, member: int, every: int = 2) -> bytes | None:
    """The first evaluation scenario played greedily, rendered headless every ``every`` steps
    (enlarged to :data:`GIF_WIDTH`).

    None when another env than the UR5 one cannot render here (a missing renderer, such
    as pygame for gymnasium's classic-control envs): the run goes on without its GIF.
    """
    import imageio.v3 as iio

    env = make_gym_env(config, render=True)
    try:
        obs, _ = reset_episode(env, config, config.seed + EVAL_SEED_OFFSET, 0, first=True)
        try:
            frames = [env.render()]
        except (gym.error.DependencyNotInstalled, ImportError):
            if is_ur5(config):
                raise
            return None
        for step in range(1, config.max_steps + 1):
            obs, _r, term, trunc, _info = env.step(policy(obs[None], [member])[0])
            if step % every == 0:
                frames.append(env.render())
            if term or trunc:
                break
    finally:
        env.close()
    buf = io.BytesIO()
    video = np.stack(frames)
    scale = max(1, -(-GIF_WIDTH // video.shape[2]))
    video = video.repeat(scale, axis=1).repeat(scale, axis=2)
    iio.imwrite(buf, video, extension=".gif", duration=50 * every, loop=0)
    return buf.getvalue()
