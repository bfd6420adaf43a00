"""stable-baselines3's DDPG, TD3 and SAC, and sb3-contrib's CrossQ, under the harness's
protocol (``algo: sb3-*``).

A peer run is a population of one, driven by :class:`PeerTrainer`, which gives
``harness.training.runner.train_population`` the interface of
:class:`~harness.training.trainer.Trainer` (``harness.training.protocol``; so it is
recorded by the same MLflow writer, with the same tags, params, per-episode metrics,
tables and summary). What is the same as ours: the env factory
(``harness.training.env_adapter.make_gym_env``) and its per-episode seeding, the seed
(SB3's ``seed``: networks, replay sampling, noise), the greedy evaluation on the same
fixed scenarios (``harness.training.evaluation.Evaluator``), and the hyper-parameters,
mapped onto SB3's arguments as :func:`sb3_kwargs` says (the table is in
docs/validation.md).

stable-baselines3 and sb3-contrib are the optional ``peers`` extra; only this module (and
the benchmarks) import them.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from harness.config import CROSSQ_POLICY_DELAY, PEER_ALGOS, PEER_PREFIX, RunConfig, check_device
from harness.training.algos.base import gaussian_noise_schedule
from harness.training.algos.td3 import NOISE_CLIP, POLICY_NOISE
from harness.training.callbacks import Callback
from harness.training.env_adapter import make_gym_env, outcome_stats, reset_episode
from harness.training.policy_io import PEER_KEY, PolicyError, peer_snapshots
from harness.training.population_env import STATS
from harness.training.recorder import DIAGNOSTICS, EpisodeSums, Member, MemberSink, Recorder

INSTALL = "pip install -e '.[peers]'"
# algo → (module, class): each peer's model class, and the library that has it.
MODELS = {"sb3-ddpg": ("stable_baselines3", "DDPG"), "sb3-td3": ("stable_baselines3", "TD3"),
          "sb3-sac": ("stable_baselines3", "SAC"), "sb3-crossq": ("sb3_contrib", "CrossQ")}
# The peers that tune an entropy coefficient α (the rest explore with Gaussian noise σ).
ENTROPY_PEERS = ("sb3-sac", "sb3-crossq")


def is_peer(algo: str) -> bool:
    """Whether ``algo`` is one of stable-baselines3's (``sb3-*``)."""
    return algo in PEER_ALGOS


def require_sb3() -> Any:
    """The ``stable_baselines3`` module, or ``ValueError`` naming the install command."""
    try:
        return importlib.import_module("stable_baselines3")
    except ImportError:
        raise ValueError("algo: the sb3-* algorithms need stable-baselines3, the optional "
                         f"peers extra: {INSTALL}") from None


def require_sb3_contrib() -> Any:
    """The ``sb3_contrib`` module (sb3-crossq's CrossQ), or ``ValueError`` naming the
    install command."""
    try:
        return importlib.import_module("sb3_contrib")
    except ImportError:
        raise ValueError("algo: sb3-crossq needs sb3-contrib, the optional peers extra: "
                         f"{INSTALL}") from None


def require_peers(algos: Sequence[str]) -> None:
    """Raise ``ValueError`` naming the install command unless the libraries that the peers
    among ``algos`` need are installed (sb3-contrib only for sb3-crossq)."""
    modules = {MODELS[a][0] for a in algos if is_peer(a)}
    if modules:
        require_sb3()
    if "sb3_contrib" in modules:
        require_sb3_contrib()


def make_model(config: RunConfig, env: gym.Env, **overrides: Any) -> Any:
    """A fresh peer model of ``config`` on ``env``: :func:`sb3_kwargs`, then ``overrides``."""
    module, name = MODELS[config.algo]
    library = require_sb3_contrib() if module == "sb3_contrib" else require_sb3()
    kwargs = {**sb3_kwargs(config, int(env.action_space.shape[0])), **overrides}
    return getattr(library, name)("MlpPolicy", env, **kwargs)


def greedy_actions(model: Any, obs: np.ndarray) -> np.ndarray:
    """An SB3 model's deterministic actions for ``obs [n, obs]``, clipped to [-1, 1]
    (``predict`` puts the policy in eval mode first: CrossQ's actor normalises with its
    BatchRenorm running statistics, not the batch's)."""
    actions, _ = model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
    return np.clip(actions, -1.0, 1.0)


class EpisodeSeeded(gym.Wrapper):
    """Resets into the harness's seeded episode stream, whatever seed SB3 passes."""

    def __init__(self, env: gym.Env, config: RunConfig, seed: int) -> None:
        super().__init__(env)
        self.config, self.seed_, self.episode = config, seed, 0

    def reset(self, **_: Any) -> tuple[Any, dict[str, Any]]:
        out = reset_episode(self.env, self.config, self.seed_, self.episode,
                            first=self.episode == 0)
        self.episode += 1
        return out


def normal_noise(act_dim: int, sigma: float) -> Any:
    """SB3's Gaussian action noise of scale ``sigma`` (its σ is not public: the schedule
    makes a new one per episode)."""
    from stable_baselines3.common.noise import NormalActionNoise

    return NormalActionNoise(np.zeros(act_dim), np.full(act_dim, sigma))


def peer_policy(config: RunConfig, tensors: dict[str, torch.Tensor]) -> Callable[
        [np.ndarray, Sequence[int]], np.ndarray]:
    """The greedy policy of a saved peer actor (``policy_io.peer_snapshots``'s tensors):
    a fresh stable-baselines3 model of ``config`` with that actor loaded, on the CPU."""
    env = make_gym_env(config)
    try:
        model = make_model(config, env, buffer_size=1, device="cpu")
    finally:
        env.close()
    state = {n.removeprefix(PEER_KEY): t for n, t in tensors.items()}
    try:
        model.actor.load_state_dict(state)
    except RuntimeError as exc:
        raise PolicyError(f"the saved actor is not the one its config builds "
                          f"({str(exc).splitlines()[0][:120]})") from None
    return lambda obs, _members: greedy_actions(model, obs)


def sb3_kwargs(config: RunConfig, act_dim: int) -> dict[str, Any]:
    """SB3's constructor arguments for ``config`` (docs/validation.md, the mapping table).

    Updates start at the same step as ours (once the buffer holds more than one batch:
    ``learning_starts = batch_size``); one update per env step times
    ``updates_per_step``; both actor and critic ``[hidden, hidden]``. CrossQ has no target
    networks (no ``tau``), tunes α always (as torchrl-crossq: it has no ``sac_alpha``) and
    steps the actor and α every :data:`~harness.config.CROSSQ_POLICY_DELAY` updates.
    """
    base, width = config.algo.removeprefix(PEER_PREFIX), [config.hidden, config.hidden]
    kwargs: dict[str, Any] = dict(
        learning_rate=config.lr, buffer_size=config.buffer_size,
        learning_starts=config.batch_size, batch_size=config.batch_size,
        gamma=config.gamma, train_freq=1, gradient_steps=config.updates_per_step,
        policy_kwargs=dict(net_arch=width), device=check_device(config.device),
        seed=config.seed, verbose=0)
    if base == "crossq":  # no tau: no target networks
        # sb3-contrib's widths default to pi [256, 256] and qf [1024, 1024]; ours: hidden
        kwargs.update(policy_kwargs=dict(net_arch=dict(pi=width, qf=list(width))),
                      ent_coef=f"auto_{config.alpha_init}", policy_delay=CROSSQ_POLICY_DELAY)
        return kwargs
    kwargs["tau"] = config.tau
    if base == "sac":
        alpha = config.alpha_init
        kwargs["ent_coef"] = f"auto_{alpha}" if config.sac_alpha == "tuned" else alpha
    else:
        kwargs["action_noise"] = normal_noise(act_dim, gaussian_noise_schedule(config, 1))
    if base == "td3":
        kwargs.update(policy_delay=config.policy_delay, target_policy_noise=POLICY_NOISE,
                      target_noise_clip=NOISE_CLIP)
    return kwargs


class PeerTrainer:
    """One SB3 run as a :class:`~harness.training.protocol.PopulationTrainer` of one.

    Not checkpointed: a stopped peer run starts again from its first episode (its
    callback's :meth:`~harness.training.callbacks.Callback.on_checkpoint` is never called).
    """

    def __init__(self, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None], *,
                 callback: Callback | None = None) -> None:
        if len(configs) != 1:
            raise ValueError(f"algo: a {configs[0].algo} run is a population of one")
        self.cfg, self.sinks = configs[0], list(sinks)
        self.callback = callback if callback is not None else Callback()
        self.members = [Member()]
        self.sigma = gaussian_noise_schedule(self.cfg, 1)  # the exploration σ of DDPG/TD3

    @classmethod
    def fresh(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None], *,
              callback: Callback | None = None) -> PeerTrainer:
        """A peer run at its first episode."""
        return cls(configs, sinks, callback=callback)

    @classmethod
    def from_checkpoint(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None],
                        state: dict[str, Any], *,
                        callback: Callback | None = None) -> PeerTrainer:
        """Peer runs have no checkpoint."""
        raise ValueError("a peer (sb3-*) run has no checkpoint; move it away")

    def state_dict(self) -> dict[str, Any]:
        """Peer runs have no checkpoint (SB3's model is not saved mid-run)."""
        raise ValueError("a peer (sb3-*) run has no checkpoint")

    def skip(self, member: int, reason: str) -> None:
        """Leave the run out (it ended elsewhere)."""
        self.members[member].status, self.members[member].reason = "skipped", reason

    def run(self) -> list[Member]:
        """Train to the last episode (or stop at a non-finite loss); return the member."""
        if self.members[0].status != "running":
            return self.members
        require_sb3()
        from stable_baselines3.common.callbacks import BaseCallback

        cfg = self.cfg
        torch.set_num_threads(cfg.threads)
        self.model = make_model(cfg, EpisodeSeeded(make_gym_env(cfg), cfg, cfg.seed))
        self.recorder = Recorder([cfg], self.sinks[:1], self.members, self._greedy,
                                 on_episode=self.callback.on_episode_end,
                                 on_member_end=self.callback.on_member_end,
                                 snapshot=peer_snapshots(self.model),
                                 policy_of=lambda _k, snap: peer_policy(cfg, snap.tensors))
        self.sums = EpisodeSums([cfg])
        peer = self

        class _Episodes(BaseCallback):
            def _on_step(self) -> bool:
                return peer._on_step(self.locals)

        try:
            self.model.learn(total_timesteps=cfg.episodes * cfg.max_steps,
                             callback=_Episodes(), log_interval=10**9, progress_bar=False)
        finally:
            self.model.get_env().close()
            self.recorder.close()
        m = self.members[0]
        if m.status == "running":  # fewer steps than episodes × max_steps cannot happen
            self.recorder.fail(0, f"stopped at episode {m.episode}")
        return self.members

    # -- per step, per episode ------------------------------------------------------------
    def _greedy(self, obs: np.ndarray, _members: Sequence[int]) -> np.ndarray:
        return greedy_actions(self.model, obs)

    def _explore(self) -> float:
        model = self.model
        if self.cfg.algo in ENTROPY_PEERS:
            if getattr(model, "log_ent_coef", None) is not None:
                return float(model.log_ent_coef.detach().exp().item())
            return float(model.ent_coef_tensor.item())
        return self.sigma

    def _on_step(self, local: dict[str, Any]) -> bool:
        stats = outcome_stats(self.cfg, local["infos"][0], STATS)
        self.sums.add(np.asarray(local["rewards"][:1]), np.asarray(stats)[None],
                      np.ones(1, dtype=bool))
        if not local["dones"][0]:
            return True
        self._end_episode()
        return self.members[0].status == "running"

    def _losses(self) -> dict[str, float]:
        values = self.model.logger.name_to_value
        out = {"loss_actor": float(values.get("train/actor_loss", math.nan)),
               "loss_critic": float(values.get("train/critic_loss", math.nan))}
        out.update({k: math.nan for k in DIAGNOSTICS})
        out["buffer_fill"] = self.model.replay_buffer.size() / self.model.replay_buffer.buffer_size
        return out

    def _end_episode(self) -> None:
        m, cfg = self.members[0], self.cfg
        row = self.sums.finish(0, 1.0, self._explore(), self._losses())
        stop = self.recorder.episode_end(0, row)
        if stop:
            self.recorder.fail(0, stop)
            return
        if m.episode >= cfg.episodes:
            self.recorder.finish(0)
            return
        m.episode += 1
        if cfg.algo not in ENTROPY_PEERS:  # ours' per-episode σ schedule: a fresh noise of
            self.sigma = gaussian_noise_schedule(cfg, m.episode)  # that σ (the same draws)
            self.model.action_noise = normal_noise(self.model.action_space.shape[0],
                                                   self.sigma)
