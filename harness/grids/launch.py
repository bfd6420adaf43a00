"""Run a grid: plan against MLflow (resume), pack into populations, fan out, summarise.

The walk of one invocation: :func:`harness.grids.request.prepare` loads the grid, parses
its selection and checks the arguments once; :func:`launch` takes that
:class:`~harness.grids.request.GridRequest`. It creates the MLflow store and experiment
(sqlite races when workers open a fresh database at once), marks orphans (runs left
RUNNING by a dead process) KILLED, claims what it will train (``harness.ownership``:
one owner per configuration; on a Ray cluster also in the cluster's registry,
``harness.grids.ray_claims``; what another driver holds is "running elsewhere"), skips
every configuration that already has a FINISHED run, packs the rest into populations
(``harness.grids.planning.pack``) and hands them to a pool (``harness.grids.pools``,
built only by :class:`_PoolSlot`), at most ``workers`` at a time
(:mod:`harness.grids.run_loop`), under one parent MLflow "grid run" for the invocation
(:mod:`harness.grids.grid_run`). A population resumes from its checkpoint when it has
one. One failing run does not stop the grid; the exit code is 0 only when every run of
the grid has FINISHED. What it prints is :mod:`harness.grids.launch_texts` and
:mod:`harness.grids.progress`.

SIGTERM or SIGINT (Ctrl-C) of the driver stops it in order (:class:`~harness.grids.
run_loop.Stop`): nothing more is started, the runs in flight end KILLED, the driver
prints the summary and exits 1.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, cast

from harness.contract import (
    AXIS_TAG_PREFIX,
    TAG_GRID_RUN,
    TAG_PARENT_RUN,
    harness_home,
    stop_signals,
)
from harness.grids import launch_texts as texts
from harness.grids.grid import Grid, GridError
from harness.grids.grid_run import close_grid_run, end_left_runs, open_grid_run
from harness.grids.launch_texts import Outcome
from harness.grids.planning import pack, plan
from harness.grids.pools import Job, LocalPool, Pool, RayPool
from harness.grids.request import Backend, GridRequest, prepare
from harness.grids.run_loop import Stop, run_all
from harness.ownership import Claims
from harness.store.state_uri import STATE_URI_ENV, resolved_state_uri

__all__ = ["Backend", "GridRequest", "launch", "run_grid"]


def run_grid(grid_path_or_obj: str | Path | Grid | Mapping[str, Any], *,
             workers: int | None = None, backend: Backend = "local", dry_run: bool = False,
             ray_address: str | None = None, stale_after_s: float = 120.0,
             tracking_uri: str | None = None, command: str | None = None,
             progress: bool = True, population: int | str | None = "auto",
             studies: list[str] | None = None, where: list[str] | None = None,
             export: str | Path | None = None, export_left_out: Iterable[str] = (),
             max_hours: float | None = None) -> int:
    """Run (or with ``dry_run`` only list) every run of a grid, or only those of its
    ``studies`` and ``where`` (``AXIS=VALUE`` texts; :mod:`harness.grids.selection`); return
    the exit code.

    ``population``: members per population (an int), ``auto`` (chosen for the workers by
    the cost model) or None (same as auto). ``export``: a folder that each population's
    FINISHED runs are added to (``harness export``), leaving out ``export_left_out``.
    ``max_hours``: no population is packed that the cost model estimates longer
    (``harness.grids.planning.pack``'s ``max_s``), so each can finish inside a sitting.
    0: every run of the grid is FINISHED; 1: some
    run failed, was killed (a SIGTERM/SIGINT of the driver included) or is still running
    elsewhere; 2: the grid (or an argument) is invalid, nothing was touched.
    """
    try:
        request = prepare(grid_path_or_obj, studies=studies or (), where=where or (),
                          workers=workers, backend=backend, population=population,
                          stale_after_s=stale_after_s, ray_address=ray_address,
                          dry_run=dry_run, export=export, export_left_out=export_left_out,
                          max_hours=max_hours)
    except GridError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return launch(request, tracking_uri=tracking_uri, command=command, progress=progress)


class _NoPool(Exception):
    """The pool could not be built (e.g. no Ray cluster at the address given)."""


class _PoolSlot:
    """The pool of one invocation, built here only, once: at the start for a local pool
    (its workers import torch & co. while the driver creates the store and plans) and for
    a Ray cluster (its registry holds the claims across hosts); a local Ray only once
    there is work to do (:meth:`get`)."""

    def __init__(self, request: GridRequest, stop: Stop) -> None:
        self.request, self.stop = request, stop
        self.pool: Pool | None = None

    @property
    def early(self) -> bool:
        return self.request.backend == "local" or bool(self.request.ray_address)

    def get(self) -> Pool:
        if self.pool is None:
            r = self.request
            if r.backend == "ray":
                try:
                    pool: Pool = RayPool(r.workers, r.ray_address, hold=bool(r.ray_address))
                except Exception as exc:  # e.g. no Ray cluster at the address given
                    raise _NoPool(f"backend ray: {type(exc).__name__}: {exc}") from exc
            else:
                pool = LocalPool(r.n_workers)
                pool.warm()
            self.pool = self.stop.pool = pool
        return self.pool


def launch(request: GridRequest, *, tracking_uri: str | None = None,
           command: str | None = None, progress: bool = True,
           on_start: Callable[[], None] | None = None) -> int:
    """Run (or list) a prepared grid: :func:`run_grid` once the grid and arguments are
    valid; the same exit codes. ``on_start`` is called once the store holds the grid's
    experiment and the plan is made (``harness grid`` prints the UI link then)."""
    try:  # HARNESS_STATE_URI (--state-uri): a scheme fsspec does not know is refused here
        resolved_state_uri()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from harness.store import tracking
    from harness.store.archive import ArchiveError, ExportAfterPopulation

    grid = request.grid
    uri = tracking_uri or tracking.resolve_tracking_uri()
    try:  # a folder that is not an export of this grid: before anything is created
        after = (None if request.export is None or request.dry_run else
                 ExportAfterPopulation(grid.name, request.export, uri,
                                       request.export_left_out))
    except ArchiveError as exc:
        print(f"error: --export: {exc}", file=sys.stderr)
        return 2
    if request.dry_run:
        return _dry_run(request, uri)
    stop = Stop()
    slot = _PoolSlot(request, stop)
    claims: Claims | None = None
    with stop_signals(stop):
        try:
            if request.backend == "ray" and request.ray_address:
                from harness.grids.ray_claims import RayClaims

                claims = RayClaims(grid.name, cast(RayPool, slot.get()).ray)
            else:
                claims = Claims(grid.name)
                if slot.early:
                    slot.get()
            return _plan_and_run(request, slot, uri, claims, stop, after,
                                 command or shlex.join(sys.argv), progress, on_start)
        except _NoPool as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        finally:
            if slot.pool is not None:
                slot.pool.close()  # a no-op when the run closed it already
            if claims is not None:
                claims.close()  # only now: the workers are gone
            if isinstance(slot.pool, RayPool):
                slot.pool.shutdown()  # after the registry's claims are released


def _dry_run(request: GridRequest, uri: str) -> int:
    """Print the plan and the estimate; read-only: a store that does not exist is not
    created."""
    grid, n_workers = request.grid, request.n_workers
    try:
        planned, orphans = plan(grid, uri, request.stale_after_s, dry_run=True,
                                selection=request.selection)
    except Exception as exc:
        return texts.store_error(uri, exc)
    todo = [p.spec for p in planned if p.action in ("start", "resume")]
    populations = pack(grid.name, todo, request.k, n_workers, [p.spec for p in planned],
                       request.max_s)
    print(texts.plan_text(grid, planned, orphans, populations))
    print(texts.estimate_text(grid, planned, populations, request.k, n_workers,
                              request.max_s))
    return 0


def _plan_and_run(request: GridRequest, slot: _PoolSlot, uri: str, claims: Claims,
                  stop: Stop, after: Callable[[Iterable[str]], str] | None, command: str,
                  progress: bool, on_start: Callable[[], None] | None = None) -> int:
    """Plan (claims taken), run what is to do on the pool, summarise: the exit code."""
    from harness.store import tracking
    from harness.store.storage import first_storage_line

    grid, on_cluster = request.grid, request.backend == "ray" and bool(request.ray_address)
    if on_cluster and uri.startswith("sqlite:"):
        print(f"warning: the Ray workers log to {uri}: on a multi-node cluster set "
              "MLFLOW_TRACKING_URI to a tracking server every node can reach",
              file=sys.stderr)
    state = resolved_state_uri()
    if on_cluster and state is None:
        print(f"warning: checkpoints go to {harness_home() / 'checkpoints'} of the node "
              "that trains: on nodes with their own disks set --state-uri (or "
              "HARNESS_STATE_URI) to a folder or store every node can reach "
              "(docs/cluster.md)", file=sys.stderr)
    try:  # the store is created (if need be, under a file lock), claims taken, then read
        tracking.ensure_experiment(grid.name, uri)
        planned, orphans = plan(grid, uri, request.stale_after_s, dry_run=False,
                                claims=claims, selection=request.selection)
    except Exception as exc:
        return texts.store_error(uri, exc)
    if on_start is not None:
        on_start()
    if orphans:
        print(f"marked {len(orphans)} orphan run(s) KILLED: {', '.join(orphans)}",
              file=sys.stderr)
    outcomes = {p.spec.config_hash: Outcome(p.spec, "FINISHED", reason="done earlier",
                                            run_id=p.run_id)
                for p in planned if p.action == "done"}
    for p in planned:
        if p.action == "busy":
            why = f"claimed by {p.holder}" if p.holder else "live process"
            outcomes[p.spec.config_hash] = Outcome(
                p.spec, "RUNNING", reason=f"running elsewhere ({why}); skipped",
                run_id=p.run_id)
    todo = [p.spec for p in planned if p.action in ("start", "resume")]
    parent, full, left = "", None, 0
    if todo and not stop.signum:
        pool = slot.get()
        populations = pack(grid.name, todo, request.k, pool.workers,
                           [p.spec for p in planned], request.max_s)
        parent = open_grid_run(grid, uri, command, request.source, texts.plan_text(
            grid, planned, orphans, populations, marked=True))
        reopen = {p.spec.config_hash: p.run_id for p in planned if p.action == "resume"}
        # With a state store the workers keep nothing durable on their node: its own
        # HARNESS_HOME stays theirs (scratch); without one, the driver's is passed on.
        env = {"MLFLOW_TRACKING_URI": uri,
               **({STATE_URI_ENV: state} if state else {"HARNESS_HOME": str(harness_home())})}
        links = {TAG_PARENT_RUN: parent, TAG_GRID_RUN: parent} if parent else {}
        jobs = [Job(configs=[s.config.model_dump() for s in p.specs],
                    studies=[list(s.studies) for s in p.specs], experiment=grid.name,
                    grid=grid.name, command=command, tracking_uri=uri, env=env,
                    names=[s.run_name for s in p.specs],
                    tags=[{**{AXIS_TAG_PREFIX + a: v for a, v in s.axis_values.items()},
                           **links}
                          for s in p.specs],
                    reopen=[reopen.get(s.config_hash) for s in p.specs])
                for p in populations]
        died = run_all(grid, pool, populations, jobs, outcomes, uri, progress, stop, parent,
                       after)
        full = first_storage_line(o.reason for o in outcomes.values())
        if died or full:
            # A worker died, the driver was stopped or the store refused a write: leave
            # no run RUNNING in the store (the workers are gone now).
            full, left = end_left_runs(grid.name, uri, request.stale_after_s, full,
                                       outcomes)
    for spec in todo:  # stopped before they started
        outcomes.setdefault(spec.config_hash, Outcome(spec, "KILLED", reason="interrupted "
                                                      "before it started"))
    ordered = [outcomes[p.spec.config_hash] for p in planned]
    text = texts.summary_text(grid, ordered)
    print(text)
    if parent:
        closing = close_grid_run(parent, uri, text, ordered, bool(stop.signum))
        if closing is not None:  # the grid run is left RUNNING, for the next start to mark
            full, left = full or closing, left + 1
    if full:
        print(f"error: {texts.storage_line(full, ordered, left)}", file=sys.stderr)
    return 0 if all(o.status == "FINISHED" for o in ordered) else 1
