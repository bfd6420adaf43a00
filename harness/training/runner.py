"""Train a population (or one configuration, a population of one), recorded in MLflow.

:func:`train_population` is the one entry point: it skips members that already have a
FINISHED run, resumes from the population's checkpoint when there is one, opens one
MLflow run per member (``harness.store.tracking.RunTracker``), runs the
:class:`~harness.training.trainer.Trainer` (for stable-baselines3's ``sb3-*``, the
:class:`~harness.training.peers.PeerTrainer`, a population of one) and ends each member's run
FINISHED, FAILED (its own reason; the others go on) or KILLED (SIGTERM/SIGINT: every
running member, resumable from the last checkpoint). :func:`train` is the single-run form.
"""

from __future__ import annotations

import signal
import sys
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
from harness.interrupts import Interrupted
from harness.ownership import Claims, holder
from harness.store.tracking import (
    RunTracker,
    existing_runs,
    mark_orphans,
    resolve_tracking_uri,
    run_status,
)
from harness.training import checkpoint
from harness.training.algos import SHARED_FIELDS
from harness.training.peers import PeerTrainer, is_peer, require_sb3
from harness.training.resume import load_checked, restore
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
        require_sb3()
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
                     on_episode: Callable[[int, int, dict[str, float]], None] | None = None,
                     run_names: Sequence[str] | None = None,
                     tags: Sequence[dict[str, str]] | None = None,
                     reopen: Sequence[str | None] | None = None) -> list[TrainResult]:
    """Train ``configs`` in lock-step; one :class:`TrainResult` per config, in order.

    Raises ``ValueError`` (before anything is recorded) for configs that cannot share a
    population, a bad device, or a checkpoint that cannot be used; never for a failure
    of a run itself. ``on_episode(member, episode, row)`` follows progress;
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
    found = existing_runs(experiment, uri)
    done = {}
    for k, c in enumerate(configs):
        for run in found.get(c.config_hash(), []):
            if run.status == "FINISHED":
                done[k] = TrainResult(run.run_id, "FINISHED", 0.0, skipped=True)
    path = checkpoint.checkpoint_path(experiment, configs)
    studies = list(studies) if studies is not None else [[] for _ in configs]
    kwargs: dict[str, Any] = {}
    try:
        state = load_checked(path, uri, experiment, configs)
        # Checked against this population before any run is touched.
        trainer = restore(path, configs, state, kwargs) if state else None
    except checkpoint.CheckpointRefused as exc:
        aside = checkpoint.move_aside(path, str(exc))
        print(f"warning: checkpoint {path} refused: {exc}; kept as {aside.name}; the "
              f"population of {len(configs)} starts from episode 0", file=sys.stderr,
              flush=True)
        state = trainer = None
    if state is None:  # a fresh population leaves out what is done
        todo = [k for k in range(len(configs)) if k not in done]
    else:
        todo = list(range(len(configs)))
    if not [k for k in todo if k not in done]:
        return [done[k] for k in range(len(configs))]
    members = [configs[k] for k in todo]
    if state is None:
        path = checkpoint.checkpoint_path(experiment, members)
    if state:
        run_ids = state["run_ids"]
    else:  # a run to reopen only while it is still KILLED (or an orphan's RUNNING)
        run_ids = [reopen[k] if reopen and run_status(reopen[k], uri) in ("RUNNING", "KILLED")
                   else None for k in todo]
    trackers: dict[int, RunTracker] = {}
    results: dict[int, TrainResult] = {}

    def save(payload: dict[str, Any]) -> None:
        ids = [trackers[i].run_id if i in trackers else run_ids[i] for i in range(len(members))]
        checkpoint.save(path, {**payload, "run_ids": ids},
                        members=[c.config_hash() for c in members])

    def member_end(i: int, m: Member) -> None:
        tracker = trackers[i]
        if m.status == "finished":
            tracker.finish("FINISHED", summary={**summary(m.rows), "wall_s": time.time() - t0})
        else:
            tracker.finish("FAILED", reason=m.reason)
        results[i] = TrainResult(tracker.run_id, tracker.status, time.time() - t0,
                                 m.reason or None, tracking_s=tracker.log_seconds)

    hook = None if on_episode is None else (lambda i, ep, row: on_episode(todo[i], ep, row))
    kwargs.update(save=save, on_episode=hook, on_member_end=member_end)
    if trainer is not None:  # restored before the hooks existed
        trainer.barrier.save, trainer.on_episode = save, hook
        trainer.on_member_end = member_end
    for i, k in enumerate(todo):
        if k in done or (state and run_status(run_ids[i], uri) not in ("RUNNING", "KILLED")):
            continue
        trackers[i] = RunTracker.start(
            members[i], experiment, tracking_uri=uri, grid=grid, studies=list(studies[k]),
            command=command, resume_run_id=run_ids[i],
            run_name=run_names[k] if run_names else None,
            extra_tags={**(tags[k] if tags else {}),
                        TAG_POPULATION: checkpoint.population_key(members),
                        TAG_POPULATION_SIZE: str(len(members))})
    sinks = [trackers.get(i) for i in range(len(members))]
    try:
        with _signals_interrupt():
            if trainer is None:  # a fresh population (peers never have a checkpoint)
                kind = PeerTrainer if is_peer(members[0].algo) else Trainer
                trainer = (kind.from_checkpoint(members, sinks, state, **kwargs) if state
                           else kind.fresh(members, sinks, **kwargs))
            else:  # restored before the trackers started: give it their sinks
                trainer.sinks = sinks
            for i in range(len(members)):
                if i not in trackers and trainer.members[i].status == "running":
                    trainer.skip(i, "its run ended elsewhere")
            trainer.run()
    except (Interrupted, KeyboardInterrupt) as exc:
        reason = (f"interrupted ({exc or 'KeyboardInterrupt'}); resumable from checkpoint"
                  if path.exists() else f"interrupted ({exc or 'KeyboardInterrupt'}) before "
                  "its first checkpoint; a rerun starts it from episode 0 in this run")
        _end_open(trackers, results, "KILLED", reason, t0)
    except Exception as exc:  # a fault of the population itself: every open member fails
        reason = f"{type(exc).__name__}: {exc}"
        for tracker in trackers.values():
            if tracker.status == "RUNNING":
                tracker.log_text(traceback.format_exc(), TRACEBACK_FILE)
        _end_open(trackers, results, "FAILED", reason, t0)
        checkpoint.remove(path)  # a retry starts afresh rather than replaying the failure
    else:
        checkpoint.remove(path)
    out = []
    for k in range(len(configs)):
        i = todo.index(k) if k in todo else None
        if i is not None and i in results:
            out.append(results[i])
        elif k in done:
            out.append(done[k])
        else:  # a resumed member whose run had already ended elsewhere
            out.append(TrainResult(run_ids[i] or "", "FAILED", 0.0, "not resumable: its "
                                   "MLflow run is no longer RUNNING or KILLED", skipped=True))
    return out


def _end_open(trackers: dict[int, RunTracker], results: dict[int, TrainResult], status: str,
              reason: str, t0: float) -> None:
    for i, tracker in trackers.items():
        if i not in results:
            tracker.finish(status, reason=reason)
            results[i] = TrainResult(tracker.run_id, status, time.time() - t0, reason,
                                     tracking_s=tracker.log_seconds)
