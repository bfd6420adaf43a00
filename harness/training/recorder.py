"""A member's record, phase by phase: the one writer of what a run leaves in MLflow.

The TorchRL :class:`~harness.training.trainer.Trainer` and the stable-baselines3
:class:`~harness.training.peers.PeerTrainer` both drive a :class:`Recorder` (BenchMARL's
callbacks are the model): they say *when* (an episode ended, the member finished or
failed), it decides *what* is written — the episode's metrics, the health verdict and
its tags, the greedy evaluation when one is due, the tables, the GIF and ``health.md``.
:class:`EpisodeSums` keeps the per-member sums over the running episode for both.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pandas as pd

from harness.config import RunConfig
from harness.contract import (
    EPISODE_METRIC_NAMES,
    EPISODES_CSV,
    EPISODES_TABLE,
    EVAL_COLUMNS,
    EVAL_CSV,
    EVAL_PREFIX,
    EVAL_TABLE,
    FINAL_EVAL_CSV,
    FINAL_EVAL_PREFIX,
    FINAL_EVAL_TABLE,
    GREEDY_GIF,
    HEALTH_REPORT,
    KEY_PREFIX,
    LEARNER_DIAGNOSTICS,
    LOSS_GROUPS,
    ONSET_PREFIX,
    POLICY_FILES,
    TAG_HEALTH,
    TAG_HEALTH_RULES,
    TAG_NOTE,
    UNHEALTHY,
)
from harness.health.monitor import HealthMonitor
from harness.health.rules import q_bounds
from harness.store.ui_summary import member_note, member_summary
from harness.training.evaluation import Evaluator, Policy, greedy_gif, success_of
from harness.training.final_eval import final_evaluation, summarise
from harness.training.onsets import from_rows
from harness.training.policy_io import (
    ActorSnapshot,
    BestActors,
    Snapshotter,
    describe,
    encode,
    is_new_best,
)
from harness.training.population_env import OUTCOMES, TERMS

# The learner diagnostics of an episode row (means over the member's updates in it;
# docs/mlflow_schema.md). ``grad_*`` are computed by the trainer, the rest by the
# learners; a peer (SB3) has none of them (NaN, never stored).
BEAT_EVERY_S = 20.0  # heartbeats of a population's runs during a final evaluation
DIAGNOSTICS = LEARNER_DIAGNOSTICS
LOSSES = tuple(f"loss_{g}" for g in LOSS_GROUPS)  # the loss columns of an episode row


class MemberSink(Protocol):
    """Where one member's record goes (``harness.store.tracking.RunTracker`` is one)."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None: ...
    def log_table(self, frame: pd.DataFrame, name: str) -> None: ...
    def log_bytes(self, data: bytes, name: str) -> None: ...
    def log_text(self, text: str, name: str) -> None: ...
    def set_tags(self, tags: dict[str, str]) -> None: ...
    def flush(self) -> None: ...
    def heartbeat(self) -> None: ...


@dataclass
class Member:
    """One member's bookkeeping (all of it goes into the checkpoint)."""

    episode: int = 1  # the 1-based episode running now (or next, when paused)
    status: str = "running"  # running | finished | failed | skipped
    reason: str = ""
    rows: list[dict[str, float]] = field(default_factory=list)
    evals: list[dict[str, float]] = field(default_factory=list)


def episode_metrics(row: dict[str, float]) -> dict[str, float]:
    """The per-episode MLflow metrics of an episode row (docs/mlflow_schema.md)."""
    return {name: row[column] for column, name in EPISODE_METRIC_NAMES.items()}


class EpisodeSums:
    """Per-member sums over the running episode: return, length, reward terms, and the
    last step's outcomes (reached, collided, d_target)."""

    LAYOUT = TERMS + OUTCOMES  # the columns of the stats :meth:`add` reads

    def __init__(self, configs: Sequence[RunConfig]) -> None:
        self.configs = list(configs)
        k = len(self.configs)
        self.ret = np.zeros(k)
        self.length = np.zeros(k, dtype=np.int64)
        self.terms = np.zeros((k, len(TERMS)))
        self.last = np.zeros((k, len(OUTCOMES)))

    def add(self, rewards: np.ndarray, stats: np.ndarray, on: np.ndarray) -> None:
        """One step: ``rewards [K]``, ``stats [K, TERMS + OUTCOMES]``, ``on [K]`` (stepped)."""
        stats = np.asarray(stats, dtype=np.float64)
        self.ret[on] += np.asarray(rewards, dtype=np.float64)[on]
        self.length[on] += 1
        self.terms[on] += stats[on, :len(TERMS)]
        self.last[on] = stats[on, len(TERMS):]

    def finish(self, k: int, rate: float, explore: float,
               losses: dict[str, float]) -> dict[str, float]:
        """Member ``k``'s episode row, and its sums reset: return, length, blend rate,
        explore value (σ or α), outcomes, success (:func:`~harness.training.evaluation.success_of`),
        ``losses`` (losses, diagnostics, buffer fill) and the reward terms' sums."""
        ret = float(self.ret[k])
        outcomes = dict(zip(OUTCOMES, map(float, self.last[k]), strict=True))
        row = {"return": ret, "length": float(self.length[k]), "rate": rate,
               "explore": explore, **outcomes,
               "success": success_of(self.configs[k], ret, outcomes["reached"]),
               **losses, **dict(zip(TERMS, map(float, self.terms[k]), strict=True))}
        self.ret[k], self.length[k] = 0.0, 0
        self.terms[k] = 0.0
        return row


class Recorder:
    """The record of K members: one :class:`Member`, sink and health monitor each.

    ``greedy(obs, members)`` is the learned policy alone, for evaluations and the GIF;
    ``snapshot(k)`` member k's actor as it is now, saved as the member's best policy at
    each evaluation that beats every earlier one (and kept in ``best``) and as its final
    policy at its end, when both are played in the final evaluation
    (``harness.training.final_eval``), rebuilt by ``policy_of(k, snapshot)``; none saved
    without ``snapshot``, none played without ``policy_of``. ``unrecorded``: the
    diagnostics the learner never gives, which the health monitor does not expect.
    """

    def __init__(self, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None],
                 members: Sequence[Member], greedy: Policy, *,
                 on_episode: Callable[[int, int, dict[str, float]], None] | None = None,
                 on_member_end: Callable[[int, Member], None] | None = None,
                 snapshot: Snapshotter | None = None, best: BestActors | None = None,
                 policy_of: Callable[[int, ActorSnapshot], Policy] | None = None,
                 unrecorded: Collection[str] = ()) -> None:
        self.configs, self.sinks, self.members = list(configs), list(sinks), list(members)
        self.greedy, self.on_episode, self.on_member_end = greedy, on_episode, on_member_end
        self.snapshot = snapshot
        self.best = best if best is not None else BestActors()
        self.policy_of = policy_of
        self._last_beat = time.monotonic()
        self.health = [HealthMonitor(c, unrecorded) for c in self.configs]
        # A restored member's verdict so far, from its rows; tagged at its next episode,
        # since the monitor that tagged the run before (other code) may have judged otherwise.
        self._retag = [any([monitor.observe(row) for row in member.rows])
                       for monitor, member in zip(self.health, self.members, strict=True)]
        self.evaluator = Evaluator(self.configs)

    def _sink(self, k: int) -> MemberSink:
        sink = self.sinks[k]
        assert sink is not None, f"member {k} has no sink"
        return sink

    def episode_end(self, k: int, row: dict[str, float]) -> str | None:
        """Phase *episode end*: record member ``k``'s episode ``row``
        (:meth:`EpisodeSums.finish`), evaluate when due, call the progress hook.

        Returns why the member must stop (a health rule that stops runs, or a non-finite
        return or α/σ), else None; stopping it is the caller's.
        """
        m, cfg, sink, monitor = self.members[k], self.configs[k], self._sink(k), self.health[k]
        row = {"episode": m.episode, **row}
        m.rows.append(row)
        sink.log_metrics(episode_metrics(row), step=m.episode)
        stop = None
        if monitor.observe(row) or self._retag[k]:  # a rule broke: say so in MLflow now
            sink.set_tags(monitor.tags())
            self._retag[k] = False
            stop = f"health: {monitor.stop_reason}" if monitor.stop_reason else None
        if not all(math.isfinite(row[n]) for n in ("return", "explore")):
            return f"non-finite return or α/σ at episode {m.episode}"
        if m.episode % cfg.eval_every == 0 or m.episode == cfg.episodes:
            result = self.evaluator.evaluate(self.greedy, [k])[k]
            m.evals.append({"episode": m.episode, **result})
            sink.log_metrics({EVAL_PREFIX + n: v for n, v in result.items()}, step=m.episode)
            if monitor.observe_eval(m.evals[-1]):
                sink.set_tags(monitor.tags())
            if is_new_best(m.evals):
                self._save_policy(k, "best")
        if self.on_episode is not None:
            self.on_episode(k, m.episode, row)
        return stop

    def finish(self, k: int) -> None:
        """Phase *member end*, FINISHED: the member's tables, GIF and health verdict."""
        m, cfg, sink = self.members[k], self.configs[k], self._sink(k)
        for frame, table, csv in ((pd.DataFrame(m.rows), EPISODES_TABLE, EPISODES_CSV),
                                  (pd.DataFrame(m.evals, columns=list(EVAL_COLUMNS)),
                                   EVAL_TABLE, EVAL_CSV)):
            sink.log_table(frame, table)
            sink.log_text(frame.to_csv(index=False), csv)  # what the MLflow UI previews
        gif = greedy_gif(self.greedy, cfg, k) if cfg.gif else None
        if gif is not None:
            sink.log_bytes(gif, GREEDY_GIF)
        final = self._save_policy(k, "final")
        if final is not None and self.policy_of is not None and cfg.final_eval_episodes > 0:
            self._final_evaluation(k, final)
        m.status = "finished"
        self._end(k)

    def _final_evaluation(self, k: int, final: ActorSnapshot) -> None:
        """Phase *member end*: the final and best actors on the final-evaluation scenarios,
        the guide and the arm at rest beside them (``harness.training.final_eval``)."""
        cfg, sink, rebuild = self.configs[k], self._sink(k), self.policy_of
        assert rebuild is not None
        actors = {name: rebuild(k, snap) for name, snap in
                  (("final", final), ("best", self.best.get(k))) if snap is not None}
        table = final_evaluation(cfg, actors, cfg.final_eval_episodes, on_episode=self._beat)
        sink.log_table(table, FINAL_EVAL_TABLE)
        sink.log_text(table.to_csv(index=False), FINAL_EVAL_CSV)
        sink.log_metrics({FINAL_EVAL_PREFIX + n: v for n, v in summarise(table).items()},
                         step=self.members[k].episode)

    def _beat(self) -> None:
        """Keep the population's unfinished runs alive while one member is evaluated."""
        now = time.monotonic()
        if now - self._last_beat < BEAT_EVERY_S:
            return
        self._last_beat = now
        for sink, m in zip(self.sinks, self.members, strict=True):
            if sink is not None and m.status == "running":
                sink.heartbeat()

    def fail(self, k: int, reason: str) -> None:
        """Phase *member end*, FAILED (a running member only): its health verdict."""
        m = self.members[k]
        if m.status == "running":
            m.status, m.reason = "failed", reason
            self._end(k)

    def _save_policy(self, k: int, which: str) -> ActorSnapshot | None:
        """Member k's actor now as its ``which`` policy (``policy_<which>.pt`` and its
        JSON), described by its latest evaluation (the one it scored); the snapshot saved
        (None without a snapshotter)."""
        if self.snapshot is None:
            return None
        snap, sink = self.snapshot(k), self._sink(k)
        evals = self.members[k].evals
        pt, meta = POLICY_FILES[which]
        sink.log_bytes(encode(snap), pt)
        sink.log_text(describe(self.configs[k], which, snap, evals[-1] if evals else None), meta)
        if which == "best":
            self.best.keep(k, snap)
        return snap

    def _end(self, k: int) -> None:
        monitor, sink, m = self.health[k], self._sink(k), self.members[k]
        found = from_rows(m.rows, m.evals, q_bounds(self.configs[k])[1])
        tags = monitor.tags()
        key = member_summary(m.rows, m.evals, tags.get(TAG_HEALTH, ""))
        metrics = {**{f"{ONSET_PREFIX}{n}": v for n, v in found.items()},
                   **{f"{KEY_PREFIX}{n}": v for n, v in key.items()}}
        sink.log_metrics({n: v for n, v in metrics.items() if math.isfinite(v)},
                         step=m.episode)
        sink.set_tags({**tags, TAG_NOTE: member_note(
            self.configs[k], m.status.upper(), m.reason, m.episode, key,
            tags.get(TAG_HEALTH_RULES, ""))})
        if tags.get(TAG_HEALTH) == UNHEALTHY:
            sink.log_text(monitor.report_md(), HEALTH_REPORT)
        if self.on_member_end is not None:
            self.on_member_end(k, self.members[k])

    def close(self) -> None:
        """Release the evaluation envs."""
        self.evaluator.close()
