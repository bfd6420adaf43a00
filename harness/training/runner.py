"""Train a population (or one configuration, a population of one), recorded in MLflow.

:func:`train_population` is the one entry point: it plans the population
(``harness.training.plan``: members that already have a FINISHED run are skipped, the
population resumes from its checkpoint when there is one), opens one
MLflow run per member (``harness.store.tracking.RunTracker``), runs the
:class:`~harness.training.trainer.Trainer` (for stable-baselines3's ``sb3-*``, the
:class:`~harness.training.peers.PeerTrainer`, a population of one) and ends each member's run
FINISHED, FAILED (its own reason; the others go on) or KILLED (SIGTERM/SIGINT: every
running member, resumable from the last checkpoint); the trainer reports to one
callback (``harness.training.callbacks``), which maps its members to the caller's
configs. :func:`train` is the single-run form.
"""

from __future__ import annotations

import signal
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.config import RunConfig, check_device
from harness.contract import (
    SUMMARY_RETURN,
    SUMMARY_SUCCESS,
    TAG_POPULATION,
    TAG_POPULATION_SIZE,
    TRACEBACK_FILE,
    check_experiment_name,
    stop_signals,
)
from harness.interrupts import Interrupted, interrupt_in
from harness.ownership import Claims, holder
from harness.store.tracking import RunTracker, existing_runs, mark_orphans, resolve_tracking_uri
from harness.training.algos import SHARED_FIELDS
from harness.training.callbacks import Callback, EpisodeHook, OnEpisode
from harness.training.checkpointing import CheckpointRefused, checkpoint, population_key, restore
from harness.training.peers import PeerTrainer, is_peer, require_peers
from harness.training.plan import PopulationPlan, plan_population, refuse
from harness.training.trainer import Member, Trainer


@dataclass(frozen=True)
class TrainResult:
    """How one member's run ended."""

    run_id: str
    status: str  # FINISHED | FAILED | KILLED
    wall_s: float
    reason: str | None = None
    skipped: bool = False  # an identical FINISHED run existed: nothing was trained
    tracking_s: float = 0.0  # wall time spent in MLflow calls


def _interrupt(signum: int, _frame: Any) -> None:
    raise Interrupted(signal.Signals(signum).name)


def _signals_interrupt():  # noqa: ANN202 (a context manager)
    """Turn SIGTERM and SIGINT into :class:`Interrupted` while training (main thread only)."""
    return stop_signals(_interrupt)


def check_population(configs: Sequence[RunConfig]) -> None:
    """Raise ``ValueError`` unless the configs can share one stacked update."""
    if not configs:
        raise ValueError("a population needs at least one configuration")
    first = configs[0]
    if is_peer(first.algo):  # stable-baselines3's: one run, and the extra installed
        require_peers([first.algo])
        if len(configs) > 1:
            raise ValueError(f"algo: a {first.algo} run is a population of one")
    for c in configs[1:]:
        for name in SHARED_FIELDS:
            if getattr(c, name, None) != getattr(first, name, None):
                raise ValueError(f"{name}: members of one population must share it "
                                 f"({getattr(first, name)!r} vs {getattr(c, name)!r})")
    hashes = [c.config_hash() for c in configs]
    if len(set(hashes)) != len(hashes):
        raise ValueError("a population cannot hold the same configuration twice")


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    """The per-run summary metrics of a finished member."""
    returns = np.array([r["return"] for r in rows])
    out = {SUMMARY_SUCCESS: float(np.mean([r["success"] for r in rows])),
           "reached_rate": float(np.mean([r["reached"] for r in rows])),
           SUMMARY_RETURN: float(returns.mean()), "std_return": float(returns.std()),
           "episodes": float(len(rows))}
    return {k: v for k, v in out.items() if v == v}  # NaN: the env has no such outcome


def train(config: RunConfig, *, experiment: str, grid: str | None = None,
          studies: list[str] | None = None, command: str | None = None,
          tracking_uri: str | None = None,
          on_episode: Callable[[int, dict[str, float]], None] | None = None) -> TrainResult:
    """Train one configuration (a population of one); see :func:`train_population`.

    The caller is its own driver (``harness run``): it takes the configuration's claim as
    a grid's driver does (``harness.ownership``), and raises ``ValueError`` when another
    process holds it, so one configuration (and its checkpoint folder) has one owner.
    """
    key = config.config_hash()
    claims = Claims(experiment)
    if not claims.claim([key]):
        who = holder(experiment, key) or "another process"
        raise ValueError(f"{config.run_name}: configuration {key} is being trained by {who} "
                         f"(it holds the claim in {claims.root}); wait for it or stop it")
    hook = None if on_episode is None else (lambda _k, ep, row: on_episode(ep, row))
    try:
        uri = tracking_uri or resolve_tracking_uri()
        return train_population([config], experiment=experiment, grid=grid,
                                studies=[studies or []], command=command,
                                tracking_uri=uri, on_episode=hook,
                                reopen=[_own_killed_run(experiment, key, uri)])[0]
    finally:
        claims.close()


def _own_killed_run(experiment: str, key: str, uri: str) -> str | None:
    """The run a rerun of configuration ``key`` goes on in, as a grid does: its latest
    KILLED run, once the runs whose process is gone are marked KILLED (orphans; the
    caller holds the configuration's claim, so none of its runs is live elsewhere).
    None when it has none (or a FINISHED one: nothing is trained then)."""
    mark_orphans(experiment, uri)
    runs = existing_runs(experiment, uri).get(key, [])
    killed = sorted((r for r in runs if r.status == "KILLED"), key=lambda r: -r.start_time)
    return killed[0].run_id if killed else None


def train_population(configs: Sequence[RunConfig], *, experiment: str, grid: str | None = None,
                     studies: Sequence[Sequence[str]] | None = None, command: str | None = None,
                     tracking_uri: str | None = None,
                     on_episode: EpisodeHook | None = None,
                     run_names: Sequence[str] | None = None,
                     tags: Sequence[dict[str, str]] | None = None,
                     reopen: Sequence[str | None] | None = None,
                     callback: Callback | None = None) -> list[TrainResult]:
    """Train ``configs`` in lock-step; one :class:`TrainResult` per config, in order.

    Raises ``ValueError`` (before anything is recorded) for configs that cannot share a
    population, a bad device, or a checkpoint that cannot be used; never for a failure
    of a run itself. ``on_episode(member, episode, row)`` follows progress and
    ``callback`` every phase (:class:`~harness.training.callbacks.Callback`), both with
    the member's position in ``configs`` (a checkpoint's payload is in trainer order);
    ``run_names`` and ``tags`` (per config) name new MLflow runs and add tags to them;
    ``reopen`` (per config) is a KILLED run that left no checkpoint: a member that starts
    afresh trains in that run again instead of a new one beside it.
    """
    configs = list(configs)
    check_experiment_name(experiment)  # it names folders: never one outside HARNESS_HOME
    check_population(configs)
    check_device(configs[0].device)
    uri = tracking_uri or resolve_tracking_uri()
    t0 = time.time()
    callers = [c for c in (OnEpisode(on_episode) if on_episode else None, callback) if c]
    plan = plan_population(configs, experiment, uri, reopen=reopen)
    kind = PeerTrainer if is_peer(configs[0].algo) else Trainer
    population, trainer = _Population(plan, t0, callers), None
    if plan.state is not None:
        try:  # checked against this population before any run is touched
            trainer = restore(kind, plan.members, plan.state, population)
        except CheckpointRefused as exc:
            plan = refuse(plan, exc, uri)
            population = _Population(plan, t0, callers)
    if plan.nothing_to_train:
        return population.outcome()
    members = plan.members
    for i in plan.opens:
        k = plan.positions[i]
        population.trackers[i] = RunTracker.start(
            members[i], experiment, tracking_uri=uri, grid=grid,
            studies=list(studies[k]) if studies is not None else [], command=command,
            resume_run_id=plan.run_ids[i], run_name=run_names[k] if run_names else None,
            extra_tags={**(tags[k] if tags else {}),
                        TAG_POPULATION: population_key(members),
                        TAG_POPULATION_SIZE: str(len(members))})
    sinks = population.sinks()
    try:
        with _signals_interrupt():
            if trainer is None:  # a fresh population (or one whose restore faulted)
                trainer = (kind.from_checkpoint(members, sinks, plan.state, callback=population)
                           if plan.state else kind.fresh(members, sinks, callback=population))
            else:  # restored before the trackers started: give it their sinks
                trainer.sinks = sinks
            for i in range(len(members)):
                if i not in population.trackers and trainer.members[i].status == "running":
                    trainer.skip(i, "its run ended elsewhere")
            trainer.run()
    except (Interrupted, KeyboardInterrupt) as exc:
        _end_interrupted(population, plan, exc)
    except Exception as exc:
        if (stop := interrupt_in(exc)) is not None:  # a stop another error masked
            _end_interrupted(population, plan, stop)
            return population.outcome()
        # a fault of the population itself: every open member fails
        reason = f"{type(exc).__name__}: {exc}"
        for tracker in population.trackers.values():
            if tracker.status == "RUNNING":
                tracker.log_text(traceback.format_exc(), TRACEBACK_FILE)
        population.end_open("FAILED", reason)
        checkpoint.remove(plan.path)  # a retry starts afresh rather than replaying the failure
    else:
        checkpoint.remove(plan.path)
    return population.outcome()


def _end_interrupted(population: _Population, plan: PopulationPlan,
                     exc: BaseException) -> None:
    """End the open members KILLED: resumable from the checkpoint, if there is one."""
    why = exc or "KeyboardInterrupt"
    population.end_open("KILLED", f"interrupted ({why}); resumable from checkpoint"
                        if plan.path.exists() else f"interrupted ({why}) before its first "
                        "checkpoint; a rerun starts it from episode 0 in this run")


class _Population(Callback):
    """The runner's callback: each member's MLflow run (``trackers``, by trainer index),
    its result (``results``, by caller position) and the population's checkpoint; the
    caller's callbacks hear each phase with the caller's positions."""

    wants_checkpoints = True

    def __init__(self, plan: PopulationPlan, t0: float, callers: Sequence[Callback]) -> None:
        self.plan, self.t0, self.callers = plan, t0, list(callers)
        self.trackers: dict[int, RunTracker] = {}
        self.results: dict[int, TrainResult] = {}

    def sinks(self) -> list[RunTracker | None]:
        """Each trainer member's sink: its tracker, or None when it opened no run."""
        return [self.trackers.get(i) for i in range(len(self.plan.positions))]

    def on_episode_end(self, member: int, episode: int, row: dict[str, float]) -> None:
        """Pass the episode on, at the member's caller position."""
        for caller in self.callers:
            caller.on_episode_end(self.plan.positions[member], episode, row)

    def on_member_end(self, member: int, result: Member) -> None:
        """End the member's run FINISHED (with its summary) or FAILED (its reason)."""
        tracker = self.trackers[member]
        if result.status == "finished":
            tracker.finish("FINISHED",
                           summary={**summary(result.rows), "wall_s": time.time() - self.t0})
        else:
            tracker.finish("FAILED", reason=result.reason)
        k = self.plan.positions[member]
        self.results[k] = TrainResult(tracker.run_id, tracker.status, time.time() - self.t0,
                                      result.reason or None, tracking_s=tracker.log_seconds)
        for caller in self.callers:
            caller.on_member_end(k, result)

    def on_checkpoint(self, payload: dict[str, Any]) -> None:
        """Write the checkpoint: the trainer's state and each member's run id."""
        ids = [self.trackers[i].run_id if i in self.trackers else self.plan.run_ids[i]
               for i in range(len(self.plan.positions))]
        saved = {**payload, "run_ids": ids}  # the file's layout: state, then run_ids
        checkpoint.save(self.plan.path, saved, members=self.plan.hashes)
        for caller in self.callers:
            caller.on_checkpoint(saved)

    def end_open(self, status: str, reason: str) -> None:
        """End every member's run still open ``status`` (KILLED or FAILED) for ``reason``."""
        for i, tracker in self.trackers.items():
            k = self.plan.positions[i]
            if k not in self.results:
                tracker.finish(status, reason=reason)
                self.results[k] = TrainResult(tracker.run_id, status, time.time() - self.t0,
                                              reason, tracking_s=tracker.log_seconds)

    def outcome(self) -> list[TrainResult]:
        """One result per caller config, in the caller's order."""
        out, index = [], self.plan.index
        for k in range(len(self.plan.configs)):
            if k in self.results:
                out.append(self.results[k])
            elif k in self.plan.done:
                out.append(TrainResult(self.plan.done[k], "FINISHED", 0.0, skipped=True))
            else:  # a resumed member whose run had already ended elsewhere
                out.append(TrainResult(self.plan.run_ids[index[k]] or "", "FAILED", 0.0,
                                       "not resumable: its MLflow run is no longer RUNNING "
                                       "or KILLED", skipped=True))
        return out
