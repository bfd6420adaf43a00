"""The one training loop for DDPG, TD3 and SAC (paper Algorithm 1).

Each environment step: the algorithm's exploratory action is blended with the IK guide
(dynamic strategy), executed, stored; once the buffer holds more than one batch, one
gradient update follows. Per episode: metrics to MLflow, a greedy evaluation every
``eval_every`` episodes and a checkpoint every ``checkpoint_every`` episodes, from which
a stopped run resumes exactly.
"""

from __future__ import annotations

import io
import logging
import math
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from harness import checkpoint
from harness.algos import BUILDERS, Algorithm
from harness.config import RunConfig
from harness.env_adapter import EVAL_SEED_OFFSET, OUTCOME_KEYS, TERM_KEYS, make_env
from harness.exploration import ActionSelection
from harness.tracking import RunTracker, existing_runs, resolve_tracking_uri, run_exists

# TorchRL announces every storage it allocates at INFO: one line per run in a grid's output.
logging.getLogger("torchrl").setLevel(logging.WARNING)

# What one transition keeps in the replay buffer (Algorithm 1, line 8).
_STORED = ("observation", "action", ("next", "observation"), ("next", "reward"),
           ("next", "done"), ("next", "terminated"), ("next", "truncated"))


@dataclass(frozen=True)
class TrainResult:
    """How a call to :func:`train` ended."""

    run_id: str
    status: str  # FINISHED | FAILED | KILLED
    wall_s: float
    reason: str | None = None
    skipped: bool = False  # an identical FINISHED run existed: nothing was trained
    tracking_s: float = 0.0  # wall time spent in MLflow calls


class Interrupted(BaseException):
    """SIGTERM/SIGINT arrived: the run ends KILLED, its checkpoint kept for a resume.

    A BaseException, like KeyboardInterrupt: library code that catches ``Exception``
    (MLflow's store re-wraps errors) must not turn a stop into a failure.
    """


def resolve_device(name: str) -> str:
    """``auto`` → cuda when available, else cpu; anything else is checked and returned."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device: {name!r} requested but CUDA is not available")
        index = torch.device(name).index
        if index is not None and index >= torch.cuda.device_count():
            raise ValueError(f"device: {name!r} but only {torch.cuda.device_count()} GPU(s)")
    return name


@contextmanager
def _signals_interrupt() -> Iterator[None]:
    """Turn SIGTERM and SIGINT into :class:`Interrupted` while training (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        raise Interrupted(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def train(config: RunConfig, *, experiment: str, grid: str | None = None,
          studies: list[str] | None = None, command: str | None = None,
          tracking_uri: str | None = None,
          on_episode: Callable[[int, dict[str, float]], None] | None = None) -> TrainResult:
    """Train one configuration to the end, resuming from its checkpoint when there is one.

    Never raises for a failure of the run itself: the run ends FAILED with the reason as
    a tag. ``on_episode(episode, row)`` is called after each episode (progress bars).
    """
    uri = tracking_uri or resolve_tracking_uri()
    t0 = time.time()
    resolve_device(config.device)  # a bad device is the caller's error, not a failed run
    for run in existing_runs(experiment, uri).get(config.config_hash(), []):
        if run.status == "FINISHED":
            return TrainResult(run.run_id, "FINISHED", 0.0, skipped=True)
    path = checkpoint.checkpoint_path(experiment, config)
    try:
        state = checkpoint.load(path)
    except Exception as exc:  # nothing is overwritten: a person decides what to do
        raise ValueError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {exc}); "
                         "move it away to start this run afresh") from exc
    if state and not run_exists(state["run_id"], uri):
        raise ValueError(f"checkpoint {path} belongs to MLflow run {state['run_id']}, which "
                         f"is not in {uri}; move the checkpoint away to start afresh")
    tracker = RunTracker.start(config, experiment, tracking_uri=uri, grid=grid,
                               studies=studies, command=command,
                               resume_run_id=state["run_id"] if state else None)
    try:
        with _signals_interrupt():
            summary = _Loop(config, tracker, path, state, on_episode).run()
    except (Interrupted, KeyboardInterrupt) as exc:
        reason = f"interrupted ({exc or 'KeyboardInterrupt'}); resumable from checkpoint"
        tracker.finish("KILLED", reason=reason)
        return TrainResult(tracker.run_id, "KILLED", time.time() - t0, reason)
    except Exception as exc:  # the run failed; the grid goes on
        reason = f"{type(exc).__name__}: {exc}"
        tracker.log_text(traceback.format_exc(), "traceback.txt")
        tracker.finish("FAILED", reason=reason)
        checkpoint.remove(path)  # a retry starts afresh rather than replaying the failure
        return TrainResult(tracker.run_id, "FAILED", time.time() - t0, reason)
    tracker.finish("FINISHED", summary={**summary, "wall_s": time.time() - t0})
    checkpoint.remove(path)
    return TrainResult(tracker.run_id, "FINISHED", time.time() - t0,
                       tracking_s=tracker.log_seconds)


class _Loop:
    """The live objects of one run, built fresh or restored from a checkpoint."""

    def __init__(self, config: RunConfig, tracker: RunTracker, path: Any,
                 state: dict[str, Any] | None,
                 on_episode: Callable[[int, dict[str, float]], None] | None) -> None:
        self.config, self.tracker, self.path, self.on_episode = config, tracker, path, on_episode
        torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        np.random.seed(config.seed)
        self.device = resolve_device(config.device)
        self.episode = 1 + (state["episode"] if state else 0)
        self.env = make_env(config, seed=config.seed, first_episode=self.episode - 1)
        obs_dim = self.env.observation_spec["observation"].shape[-1]
        # The spec's bounds must live where the actions are computed (noise projection,
        # TD3's target smoothing).
        action_spec = self.env.action_spec.to(self.device)
        self.algo: Algorithm = BUILDERS[config.algo](config, obs_dim, action_spec, self.device)
        self.selection = ActionSelection(config.strategy, config.episodes)
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size, device=self.device),
            batch_size=config.batch_size)
        self.rows: list[dict[str, float]] = []
        self.evals: list[dict[str, float]] = []
        self.updates = 0
        self._rng: dict[str, Any] | None = None
        if state:
            self._restore(state)

    # -- checkpoints ---------------------------------------------------------------
    def _restore(self, state: dict[str, Any]) -> None:
        self.algo.loss.load_state_dict(state["loss"])
        for name, opt in self.algo.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
        self.buffer.load_state_dict(state["buffer"])
        # Checkpoints load onto the CPU and an empty storage adopts the tensors it is given.
        storage = self.buffer.storage
        storage._storage = storage._storage.to(self.device)
        self.rows, self.evals, self.updates = state["rows"], state["evals"], state["updates"]
        self._rng = state["rng"]  # restored once the collector is built (it draws at init)

    def _save(self) -> None:
        self.tracker.flush()  # the store holds every episode the checkpoint covers
        checkpoint.save(self.path, {
            "run_id": self.tracker.run_id, "episode": self.episode,
            "updates": self.updates, "loss": self.algo.loss.state_dict(),
            "optimizers": {n: o.state_dict() for n, o in self.algo.optimizers.items()},
            "buffer": self.buffer.state_dict(), "rows": self.rows, "evals": self.evals,
            "rng": checkpoint.rng_state(),
        })
        self.tracker.heartbeat()

    # -- one update ------------------------------------------------------------------
    def _update(self) -> dict[str, float]:
        self.updates += 1
        batch = self.buffer.sample()
        losses = self.algo.losses(batch, self.updates)
        for name, value in losses.items():
            if not torch.isfinite(value).all():
                raise FloatingPointError(
                    f"non-finite {name} loss ({value.item()}) at update {self.updates}, "
                    f"episode {self.episode}")
        for name in losses:
            self.algo.optimizers[name].zero_grad(set_to_none=True)
        sum(losses.values()).backward()
        for name in losses:
            self.algo.optimizers[name].step()
        if self.algo.target_due(self.updates):
            self.algo.target.step()
        return {name: value.item() for name, value in losses.items()}

    # -- the loop --------------------------------------------------------------------
    def _start_episode(self) -> None:
        self.algo.set_episode(self.episode)
        self.selection.set_episode(self.episode)

    def run(self) -> dict[str, float]:
        """Train until ``config.episodes`` episodes are done; return the summary."""
        cfg = self.config
        policy = TensorDictSequential(self.algo.explore, self.selection)
        collector = Collector(self.env, policy, frames_per_batch=1, total_frames=-1,
                              policy_device=self.device, env_device="cpu",
                              storing_device=self.device, auto_register_policy_transforms=False)
        if self._rng is not None:
            checkpoint.set_rng_state(self._rng)
        acc = _EpisodeAccumulator()
        self._start_episode()
        try:
            for td in collector:
                if self.episode > cfg.episodes:
                    break
                self.buffer.extend(td.select(*_STORED))
                if len(self.buffer) > cfg.batch_size:
                    for _ in range(cfg.updates_per_step):
                        acc.add_losses(self._update())
                acc.add_step(td)
                if bool(td["next", "done"].any()):
                    self._end_episode(acc.finish(td, self.selection.rate,
                                                 self.algo.explore_value()))
                    acc = _EpisodeAccumulator()
                    self.episode += 1
                    if self.episode > cfg.episodes:
                        break
                    self._start_episode()
        finally:
            collector.shutdown()
        self.tracker.log_table(pd.DataFrame(self.rows), "episodes.parquet")
        self.tracker.log_table(pd.DataFrame(self.evals, columns=_EVAL_COLUMNS), "eval.parquet")
        if cfg.gif:
            self.tracker.log_bytes(greedy_gif(self.algo, cfg), "greedy_episode.gif")
        returns = np.array([r["return"] for r in self.rows])
        return {"success_rate": float(np.mean(returns > 0)),
                "reached_rate": float(np.mean([r["reached"] for r in self.rows])),
                "mean_return": float(returns.mean()), "std_return": float(returns.std()),
                "episodes": float(len(self.rows))}

    def _end_episode(self, row: dict[str, float]) -> None:
        cfg, ep = self.config, self.episode
        row = {"episode": ep, **row}
        self.rows.append(row)
        self.tracker.log_metrics(_episode_metrics(row), step=ep)
        if ep % cfg.eval_every == 0 or ep == cfg.episodes:
            result = evaluate(self.algo, cfg)
            self.evals.append({"episode": ep, **result})
            self.tracker.log_metrics({f"eval/{k}": v for k, v in result.items()}, step=ep)
        if ep % cfg.checkpoint_every == 0 and ep < cfg.episodes:
            self._save()
        if self.on_episode is not None:
            self.on_episode(ep, row)


_EVAL_COLUMNS = ["episode", "reached_rate", "success_rate", "return"]


def _episode_metrics(row: dict[str, float]) -> dict[str, float]:
    out = {f"episode/{k}": row[k] for k in ("return", "success", "reached", "collided",
                                            "d_target", "length", "rate", "explore")}
    out["loss/actor"], out["loss/critic"] = row["loss_actor"], row["loss_critic"]
    return out


class _EpisodeAccumulator:
    """Sums over one episode: return, reward terms, losses."""

    def __init__(self) -> None:
        self.length = 0
        self.ret = 0.0
        self.terms = dict.fromkeys(TERM_KEYS, 0.0)
        self.losses: dict[str, list[float]] = {"actor": [], "critic": []}

    def add_step(self, td: Any) -> None:
        nxt = td["next"]
        self.length += 1
        self.ret += float(nxt["reward"].sum())
        for key in TERM_KEYS:
            self.terms[key] += float(nxt[key].sum())

    def add_losses(self, losses: dict[str, float]) -> None:
        for key in ("actor", "critic"):
            if key in losses:
                self.losses[key].append(losses[key])

    def finish(self, td: Any, rate: float, explore: float) -> dict[str, float]:
        nxt = td["next"]
        row = {"return": self.ret, "length": float(self.length), "rate": rate,
               "explore": explore, **{k: float(nxt[k].reshape(-1)[-1]) for k in OUTCOME_KEYS}}
        row["success"] = float(self.ret > 0)  # the paper's metric: the return exceeds 0
        for key, values in self.losses.items():
            row[f"loss_{key}"] = float(np.mean(values)) if values else math.nan
        return {**row, **self.terms}


def _greedy_episodes(algo: Algorithm, config: RunConfig, episodes: int, render: bool = False,
                     callback: Callable[[Any, Any], None] | None = None) -> list[Any]:
    """Roll out the policy alone (no guide, no noise) on the fixed evaluation scenarios.

    Returns one tensordict per episode; ``callback(env, td)`` runs after every step.
    """
    env = make_env(config, seed=config.seed + EVAL_SEED_OFFSET, render=render)
    try:
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            if callback is not None:
                callback(env, None)  # the start pose
            return [env.rollout(config.max_steps, algo.policy, break_when_any_done=True,
                                auto_cast_to_device=True, callback=callback)
                    for _ in range(episodes)]
    finally:
        env.close()


def evaluate(algo: Algorithm, config: RunConfig) -> dict[str, float]:
    """Greedy evaluation: reached rate, success rate and mean return of the policy alone."""
    tds = _greedy_episodes(algo, config, config.eval_episodes)
    returns = np.array([float(td["next", "reward"].sum()) for td in tds])
    return {"reached_rate": float(np.mean([float(td["next", "reached"][-1]) for td in tds])),
            "success_rate": float(np.mean(returns > 0)), "return": float(returns.mean())}


def greedy_gif(algo: Algorithm, config: RunConfig, every: int = 2) -> bytes:
    """One greedy episode rendered headless, every ``every``-th step, as a GIF."""
    import imageio.v3 as iio

    frames: list[np.ndarray] = []
    steps = [0]

    def grab(environment: Any, _td: Any) -> None:
        if steps[0] % every == 0:
            frames.append(environment._env.render())
        steps[0] += 1

    _greedy_episodes(algo, config, 1, render=True, callback=grab)
    buf = io.BytesIO()
    iio.imwrite(buf, np.stack(frames), extension=".gif", duration=50 * every, loop=0)
    return buf.getvalue()
