"""Run a grid: plan against MLflow (resume), pack into populations, fan out, summarise.

The driver validates the grid fully, then creates the MLflow store and experiment (sqlite
races when workers open a fresh database at once), marks orphans (runs left RUNNING by a
dead process) KILLED, claims what it will train (``harness.ownership``: one owner per
configuration; on a Ray cluster also in the cluster's registry, ``harness.grids.ray_claims``;
what another driver holds is "running elsewhere"), skips every
configuration that already has a FINISHED run, packs the rest into populations
(``harness.grids.planning.pack``) and hands them to a pool (``harness.grids.pools``), at most
``workers`` at a time, under one parent MLflow "grid run" for the invocation. A
population resumes from its checkpoint when it has one. One failing run does not stop
the grid; the exit code is 0 only when every run of the grid has FINISHED.

SIGTERM or SIGINT (Ctrl-C) of the driver stops it in order: nothing more is started, the
workers get one SIGTERM (their runs end KILLED, resumable from their last checkpoint),
the driver waits for them, prints the summary and exits 1. A second signal kills the
workers at once (their runs are orphans for the next grid to mark KILLED).

Longer than 300 lines because the driver's plan and estimate texts, scheduling, signal
handling, export and summary are still one module; issue 25 splits them.
"""

from __future__ import annotations

import os
import shlex
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from mlflow.exceptions import MlflowException

from harness.contract import (
    AXIS_TAG_PREFIX,
    COMMAND_FILE,
    GRID_FILE,
    PLAN_FILE,
    SUMMARY_FILE,
    TAG_GRID_RUN,
    TAG_HEARTBEAT,
    TAG_PARENT_RUN,
    harness_home,
    recorded_episodes,
    stop_signals,
)
from harness.grids.grid import Grid, GridError, RunSpec, check_stale_after, load
from harness.grids.planning import Planned, Population, pack, plan
from harness.grids.pools import Job, JobResult, LocalPool, Pool, RayPool
from harness.grids.selection import Selection, parse_selection
from harness.ownership import Claims
from harness.store.state_uri import STATE_URI_ENV, resolved_state_uri

Backend = Literal["local", "ray"]


@dataclass
class Outcome:
    """How one run of the grid ended (for the summary table and the exit code)."""

    spec: RunSpec
    status: str
    wall_s: float | None = None
    reason: str = ""
    run_id: str = ""


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _label(p: Planned, orphans: list[str], real: bool = False) -> str:
    """The action column: what a dry run would do, or (``real``) what the grid did."""
    at = ("" if p.episodes_done is None
          else f", episode {p.episodes_done}/{p.spec.config.episodes}")
    if p.action == "resume":
        verb = "resumed" if real else "would resume"
        return f"{verb} ({'orphan' if p.run_id in orphans else 'KILLED'}{at})"
    if p.action == "busy":
        return ("running elsewhere (skipped" + (f"{at})" if at else ")")
                + (f" claimed by {p.holder}" if p.holder else ""))
    return {"start": "started" if real else "would start", "done": "done (FINISHED)"}[p.action]


def _plan_text(grid: Grid, planned: list[Planned], orphans: list[str],
               populations: list[Population], marked: bool = False) -> str:
    """The plan table and its summary line: a dry run's (what would be done) or, when
    ``marked``, a real grid's ``plan.txt`` (what was started, orphans marked)."""
    where = {s.config_hash: f"P{i}" for i, p in enumerate(populations) for s in p.specs}
    rows = [[p.spec.run_name, p.spec.config_hash, ",".join(p.spec.studies),
             _label(p, orphans, marked), where.get(p.spec.config_hash, "-") if p.action in
             ("start", "resume") else "-", p.run_id] for p in planned]
    table = _table(rows, ["run", "config_hash", "studies", "action", "population",
                          "mlflow run"])
    todo = sum(p.action in ("start", "resume") for p in planned)
    done = sum(p.action == "done" for p in planned)
    busy = [p for p in planned if p.action == "busy"]
    busy_text = ""
    if busy:  # how far the runs of other drivers have come (their progress tags)
        got = sum(p.episodes_done or 0 for p in busy)
        total = sum(p.spec.config.episodes for p in busy)
        busy_text = f"{len(busy)} running elsewhere ({got:,} of {total:,} episodes), "
    return (f"{table}\ngrid {grid.name}: {len(planned)} runs: {done} done, {todo} "
            f"{'started' if marked else 'to run'} in "
            f"{len(populations)} population(s) "
            f"({', '.join(p.label for p in populations) or 'none'}), "
            + busy_text
            + f"{len(orphans)} orphan(s) {'marked' if marked else 'would be marked'} KILLED"
            + (f" ({', '.join(orphans)})" if orphans else ""))


def _reason_cell(reason: str) -> str:
    """A reason's first line, cut to 100 characters; a storage failure's whole (its cause
    comes last: ``the MLflow store … cannot be written: database or disk is full``)."""
    from harness.store.storage import reason_line

    full = reason_line(reason)
    return full if full is not None else reason.splitlines()[0][:100] if reason else ""


def _summary_text(grid: Grid, outcomes: list[Outcome]) -> str:
    rows = [[o.spec.run_name, o.spec.config_hash, o.status,
             "-" if o.wall_s is None else f"{o.wall_s:.1f}", _reason_cell(o.reason)]
            for o in outcomes]
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    return (_table(rows, ["run", "config_hash", "status", "wall_s", "reason"])
            + f"\ngrid {grid.name}: {len(outcomes)} runs: "
            + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))


class _Stop:
    """The driver's SIGTERM/SIGINT handler: the first stops in order, a second at once."""

    def __init__(self) -> None:
        self.signum = 0
        self.pool: Pool | None = None

    def __call__(self, signum: int, _frame: Any) -> None:
        if self.signum:
            if self.pool is not None:
                self.pool.interrupt(hard=True)
            os._exit(128 + signum)
        self.signum = signum
        print(f"{signal.Signals(signum).name}: stopping: the runs in flight end KILLED "
              "(resumable); again to kill them now", file=sys.stderr)
        if self.pool is not None:
            self.pool.interrupt()


def _handle_signals(stop: _Stop):  # noqa: ANN202 (a context manager)
    return stop_signals(stop)


def _schedule(pool: Pool, jobs: list[Job], workers: int, on_done: Callable[[int, JobResult],
              None], on_tick: Callable[[int], None], stop: _Stop | None = None) -> None:
    """Keep at most ``workers`` jobs in flight; call back as jobs end and every second.

    Once ``stop`` has caught a signal nothing more is submitted; the jobs in flight are
    waited for (they end their runs KILLED).
    """
    queue = deque(range(len(jobs)))
    inflight: dict[Any, int] = {}
    while (queue and not (stop and stop.signum)) or inflight:
        while queue and len(inflight) < workers and not (stop and stop.signum):
            i = queue.popleft()
            inflight[pool.submit(jobs[i])] = i
        for handle in pool.wait(list(inflight), timeout=1.0):
            i = inflight.pop(handle)
            on_done(i, pool.result(handle, jobs[i]))
        on_tick(len(inflight))


def _check_args(backend: str, workers: int | None, population: int | str | None,
                stale_after_s: float) -> str | None:
    if backend not in ("local", "ray"):
        return f"backend: {backend!r} is not one of local, ray"
    if workers is not None and workers < 1:
        return f"workers: must be at least 1 (got {workers})"
    if population is not None and population != "auto" and (
            not isinstance(population, int) or population < 1):
        return f"population: must be a positive integer or auto (got {population!r})"
    try:
        check_stale_after(stale_after_s)
    except GridError as exc:
        return str(exc).removeprefix("--")
    return None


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
        grid, _ = load(grid_path_or_obj)
        selection = parse_selection(grid, studies or (), where or ())
    except GridError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    problem = _check_args(backend, workers, population, stale_after_s)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:  # HARNESS_STATE_URI (--state-uri): a scheme fsspec does not know is refused here
        resolved_state_uri()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from harness.store import tracking
    from harness.store.archive import ArchiveError, ExportAfterPopulation

    uri = tracking_uri or tracking.resolve_tracking_uri()
    try:  # a folder that is not an export of this grid: before anything is created
        after = (None if export is None or dry_run else
                 ExportAfterPopulation(grid.name, Path(export), uri, export_left_out))
    except ArchiveError as exc:
        print(f"error: --export: {exc}", file=sys.stderr)
        return 2
    k = None if population in (None, "auto") else int(population)
    max_s = None if max_hours is None else max_hours * 3600.0
    n_workers = workers or (os.cpu_count() or 1)
    if dry_run:  # read-only: a store that does not exist is not created
        try:
            planned, orphans = plan(grid, uri, stale_after_s, dry_run=True,
                                   selection=selection)
        except Exception as exc:
            return _store_error(uri, exc)
        todo = [p.spec for p in planned if p.action in ("start", "resume")]
        populations = pack(grid.name, todo, k, n_workers, [p.spec for p in planned], max_s)
        print(_plan_text(grid, planned, orphans, populations))
        print(_estimate_text(grid, planned, populations, k, n_workers, max_s))
        return 0
    stop = _Stop()
    claims: Claims | None = None
    pool: Pool | None = None
    with _handle_signals(stop):
        try:
            if backend == "ray" and ray_address:
                # A cluster: join it first, its registry holds the claims across hosts.
                try:
                    pool = stop.pool = RayPool(workers, ray_address, hold=True)
                except Exception as exc:  # e.g. no Ray cluster at the address given
                    print(f"error: backend ray: {type(exc).__name__}: {exc}", file=sys.stderr)
                    return 2
                from harness.grids.ray_claims import RayClaims

                claims = RayClaims(grid.name, pool.ray)
            else:
                claims = Claims(grid.name)
                # Workers import torch & co. while the driver creates the store and plans.
                pool = stop.pool = LocalPool(n_workers) if backend == "local" else None
            if isinstance(pool, LocalPool):
                pool.warm()
            return _launch(grid, pool, uri, k=k, workers=workers, backend=backend,
                           ray_address=ray_address, stale_after_s=stale_after_s,
                           command=command or shlex.join(sys.argv), progress=progress,
                           claims=claims, stop=stop, source=grid_path_or_obj,
                           selection=selection, after=after, max_s=max_s)
        finally:
            if pool is not None:
                pool.close()  # a no-op when the run closed it already
            if claims is not None:
                claims.close()  # only now: the workers are gone
            if isinstance(pool, RayPool):
                pool.shutdown()  # after the registry's claims are released


#: Where committed exports live: ``exports/<grid name>/`` of this checkout.
EXPORTS_DIR = Path(__file__).resolve().parents[2] / "exports"
HOURS_WARNING_S = 3600.0  # a dry run warns when the grid's rest takes longer here


def _export_line(grid: Grid, hashes: set[str]) -> str:
    """How many of the grid's runs the committed export ``exports/<name>/`` holds."""
    from harness.store.manifest import MANIFEST, ArchiveError, read_manifest

    folder = EXPORTS_DIR / grid.name
    with suppress(ValueError):  # shown as the command a user types in the checkout
        folder = folder.relative_to(Path.cwd())
    if not (folder / MANIFEST).is_file():
        return f"export: none committed ({folder} has no {MANIFEST})"
    try:
        manifest = read_manifest(folder)
    except ArchiveError as exc:
        return f"export: {folder}: unreadable ({exc})"
    held = len(hashes & {e.config_hash for e in manifest.runs})
    return (f"export: {folder} holds {held} of the grid's {len(hashes)} runs "
            f"(`harness import {folder}` adds them to the store; `harness grid` does not)")


def _estimate_text(grid: Grid, planned: list[Planned], populations: list[Population],
                   k: int | None, workers: int, max_s: float | None = None) -> str:
    """Member-steps and the estimated wall time per study and for the grid's rest, the
    longest population against ``max_s`` when given, the committed export's count, and
    a warning when the rest is hours or days of work."""
    from harness.grids.planning import MACHINE_FACTOR, estimate_s, member_steps

    todo = [p.spec for p in planned if p.action in ("start", "resume")]
    every = [p.spec for p in planned]
    lines = [f"estimate: the cost model (harness/grids/planning.py) × {MACHINE_FACTOR:g}, the "
             f"slowdown measured on this 2-core machine (docs/profiles.md), on {workers} "
             "worker(s):"]
    for name in grid.studies:
        mine = [s for s in todo if name in s.studies]
        steps = member_steps([s.config for s in every if name in s.studies])
        costs = [p.cost for p in pack(grid.name, mine, k, workers, every)] if mine else []
        lines.append(f"  study {name}: {member_steps([s.config for s in mine]):,} of "
                     f"{steps:,} member-steps to do, ≈ {_duration(estimate_s(costs, workers))}"
                     " alone")
    total = estimate_s([p.cost for p in populations], workers)
    lines.append(f"  grid {grid.name}: {member_steps([s.config for s in todo]):,} "
                 f"member-steps to do in {len(populations)} population(s), "
                 f"≈ {_duration(total)}")
    if max_s is not None and populations:
        longest = max(populations, key=lambda p: p.cost)
        over = [p for p in populations if p.cost * MACHINE_FACTOR > max_s]
        lines.append(f"  --max-hours {max_s / 3600:g}: the longest population "
                     f"({longest.label}) ≈ {_duration(longest.cost * MACHINE_FACTOR)}"
                     + (f"; {len(over)} population(s) cannot fit, even as single runs "
                        "or resumed as checkpointed" if over else
                        ": every population fits"))
    lines.append(_export_line(grid, {s.config_hash for s in every}))
    if total >= HOURS_WARNING_S:
        scale = "days" if total >= 86400 else "hours"
        lines.append(f"warning: the rest of grid {grid.name} is {scale} of work on this "
                     f"machine (≈ {_duration(total)} on {workers} worker(s)); see "
                     "docs/profiles.md for a cluster or a smaller profile")
    return "\n".join(lines)


def _store_error(uri: str, exc: Exception) -> int:
    """An unreachable tracking server, a foreign database, ...: one line, exit 2; a store
    that cannot be created or written (disk full, read-only): one line naming the cause,
    exit 1 (nothing is wrong with the grid)."""
    from harness.store.storage import storage_error

    full = storage_error(exc, f"{harness_home()} (HARNESS_HOME)")
    if full is not None:
        print(f"error: {full}", file=sys.stderr)
        return 1
    print(f"error: tracking store {uri}: {type(exc).__name__}: {exc}".splitlines()[0],
          file=sys.stderr)
    return 2


def _grid_text(source: Any, grid: Grid) -> str:
    """The grid file as given (a path), else the grid as YAML."""
    if isinstance(source, str | Path):
        return Path(source).read_text(encoding="utf-8")
    return yaml.safe_dump(grid.model_dump(), sort_keys=False)


def _launch(grid: Grid, pool: Pool | None, uri: str, *, k: int | None, workers: int | None,
            backend: Backend, ray_address: str | None, stale_after_s: float,
            command: str, progress: bool, claims: Claims, stop: _Stop, source: Any,
            selection: Selection,
            after: Callable[[Iterable[str]], str] | None = None,
            max_s: float | None = None) -> int:
    """:func:`run_grid` once the grid is valid (and the local pool, if any, warming up)."""
    from harness.store import tracking
    from harness.store.storage import first_storage_line

    if backend == "ray" and ray_address and uri.startswith("sqlite:"):
        print(f"warning: the Ray workers log to {uri}: on a multi-node cluster set "
              "MLFLOW_TRACKING_URI to a tracking server every node can reach",
              file=sys.stderr)
    state = resolved_state_uri()
    if backend == "ray" and ray_address and state is None:
        print(f"warning: checkpoints go to {harness_home() / 'checkpoints'} of the node "
              "that trains: on nodes with their own disks set --state-uri (or "
              "HARNESS_STATE_URI) to a folder or store every node can reach "
              "(docs/cluster.md)", file=sys.stderr)
    try:  # the store is created (if need be, under a file lock), claims taken, then read
        tracking.ensure_experiment(grid.name, uri)
        planned, orphans = plan(grid, uri, stale_after_s, dry_run=False, claims=claims,
                                selection=selection)
    except Exception as exc:
        return _store_error(uri, exc)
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
        if pool is None:
            try:
                pool = stop.pool = (RayPool(workers, ray_address) if backend == "ray"
                                    else LocalPool(workers or os.cpu_count() or 1))
            except Exception as exc:  # e.g. no Ray cluster at the address given
                print(f"error: backend {backend}: {type(exc).__name__}: {exc}",
                      file=sys.stderr)
                return 2
        populations = pack(grid.name, todo, k, pool.workers, [p.spec for p in planned],
                           max_s)
        parent = _open_grid_run(grid, uri, command, source,
                                _plan_text(grid, planned, orphans, populations, marked=True))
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
        died = _run_all(grid, pool, populations, jobs, outcomes, uri, progress, stop, parent,
                        after)
        full = first_storage_line(o.reason for o in outcomes.values())
        if died or full:
            # A worker died, the driver was stopped or the store refused a write: leave
            # no run RUNNING in the store (the workers are gone now).
            full, left = _end_left_runs(grid.name, uri, stale_after_s, full, outcomes)
    for spec in todo:  # stopped before they started
        outcomes.setdefault(spec.config_hash, Outcome(spec, "KILLED", reason="interrupted "
                                                      "before it started"))
    ordered = [outcomes[p.spec.config_hash] for p in planned]
    text = _summary_text(grid, ordered)
    print(text)
    if parent:
        closing = _close_grid_run(parent, uri, text, ordered, bool(stop.signum))
        if closing is not None:  # the grid run is left RUNNING, for the next start to mark
            full, left = full or closing, left + 1
    if full:
        print(f"error: {_storage_line(full, ordered, left)}", file=sys.stderr)
    return 0 if all(o.status == "FINISHED" for o in ordered) else 1


def _end_left_runs(experiment: str, uri: str, stale_after_s: float, full: str | None,
                   outcomes: dict[str, Outcome]) -> tuple[str | None, int]:
    """Mark KILLED the runs left RUNNING by a dead process (a worker, or one whose store
    refused a write; reason: the storage error ``full`` when there is one) and read them
    so in ``outcomes``. Returns the storage error (``full``, or the one that kept the
    marking from the store) and how many runs it left RUNNING (orphans for the next
    start to mark)."""
    from harness.store import tracking
    from harness.store.runs import ORPHAN_REASON
    from harness.store.storage import StorageError

    reason = f"{full}; a rerun resumes it" if full else ORPHAN_REASON
    try:
        marked = set(tracking.mark_orphans(experiment, uri, stale_after_s=stale_after_s,
                                           reason=reason))
    except StorageError as exc:
        try:
            left = len(tracking.mark_orphans(experiment, uri, stale_after_s=stale_after_s,
                                             dry_run=True))
        except Exception:  # noqa: BLE001 (not even readable: say what is known)
            left = 0
        return full or str(exc), left
    for key, o in outcomes.items():
        if o.run_id in marked:
            outcomes[key] = Outcome(o.spec, "KILLED", o.wall_s, o.reason, o.run_id)
    return full, 0


def _storage_line(full: str, outcomes: list[Outcome], left: int) -> str:
    """The grid's one line for a store that refused writes: the cause, what it left and
    what to do."""
    undone = sum(o.status != "FINISHED" for o in outcomes)
    stuck = f", {left} left RUNNING (the next start marks them KILLED)" if left else ""
    return (f"{full}; {undone} of {len(outcomes)} run(s) not FINISHED{stuck}; free space "
            "(or make the store writable) and run the grid again")


def _open_grid_run(grid: Grid, uri: str, command: str, source: Any, plan_text: str) -> str:
    """The parent run of this invocation, holding the grid file and the plan ("" on error)."""
    from harness.store import tracking

    run_id = ""
    try:
        name = f"grid-{grid.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_id = tracking.start_grid_run(grid.name, name, command, uri)
        mlflow_client = tracking.client(uri)
        mlflow_client.log_text(run_id, _grid_text(source, grid), GRID_FILE)
        mlflow_client.log_text(run_id, plan_text + "\n", PLAN_FILE)
        mlflow_client.log_text(run_id, command + "\n", COMMAND_FILE)
    except Exception as exc:  # the grid still runs; only its parent run (or files) missing
        what = f"grid run {run_id} lacks its files" if run_id else "no grid run in MLflow"
        print(f"warning: {what}: {type(exc).__name__}: {exc}".splitlines()[0],
              file=sys.stderr)
    return run_id  # once created, it is ended at the end like any


def _close_grid_run(run_id: str, uri: str, summary_text: str, outcomes: list[Outcome],
                    stopped: bool) -> str | None:
    """End the grid run with its summary; its status is set even when the store cannot
    take the summary. Returns the storage error (one line) that left it RUNNING, if one
    did; any other error is a warning."""
    from harness.store import tracking, ui_summary
    from harness.store.storage import StorageError

    status = ("KILLED" if stopped or any(o.status == "KILLED" for o in outcomes)
              else "FINISHED" if all(o.status in ("FINISHED", "RUNNING") for o in outcomes)
              else "FAILED")
    try:
        mlflow_client = tracking.client(uri)
        try:
            mlflow_client.log_text(run_id, summary_text + "\n", SUMMARY_FILE)
            ui_summary.log_grid_summary(mlflow_client, run_id, [o.run_id for o in outcomes])
        except StorageError:  # the summary is printed; the status matters more
            pass
        mlflow_client.set_terminated(run_id, status=status)
    except StorageError as exc:
        return str(exc)
    except Exception as exc:
        print(f"warning: grid run {run_id}: {type(exc).__name__}: {exc}".splitlines()[0],
              file=sys.stderr)
    return None


#: A plain progress line this often (seconds) when stderr is not a terminal (CI, nohup).
PLAIN_EVERY_S = 15.0
#: The bar's width on a terminal whose width is not known.
FIXED_WIDTH = 100


def _duration(seconds: float) -> str:
    """``42s``, ``3m05s``, ``2h07m``, ``3d04h``."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def _episodes_by_run(experiment: str, hashes: set[str], uri: str) -> dict[str, int]:
    """Config hash → episodes recorded by its newest run (its ``progress`` tag)."""
    from harness.store import tracking

    out = {}
    for key, runs in tracking.existing_runs(experiment, uri).items():
        if key in hashes and runs:
            out[key] = recorded_episodes(max(runs, key=lambda r: r.start_time).tags)
    return out


class _Progress:
    """The grid's progress on stderr: a tqdm bar on a terminal (its width, else
    :data:`FIXED_WIDTH`), else a plain line every :data:`PLAIN_EVERY_S` seconds.

    Both show episodes done, ep/s (from the first second: episodes since the start over
    the time since the start) and an ETA: the remaining cost of each population
    (:func:`harness.grids.planning.population_cost` × the fraction of its episodes not yet
    done), spread over the workers (:func:`harness.grids.planning.makespan`), times how much
    slower than the model this grid runs: measured (the model's work done since the
    start over the wall time, per busy worker) once any is done, before that
    :data:`harness.grids.planning.MACHINE_FACTOR`.
    """

    def __init__(self, desc: str, populations: list[Population], workers: int,
                 enabled: bool, every_s: float = PLAIN_EVERY_S) -> None:
        self.desc, self.workers, self.enabled, self.every_s = desc, workers, enabled, every_s
        self.populations = populations
        self.total = sum(s.config.episodes for p in populations for s in p.specs)
        self.episodes: dict[str, int] = {}
        self.ended: set[int] = set()  # populations whose job returned (any status)
        self._start: dict[str, int] | None = None  # episodes at the first poll (resumed)
        self.t0, self._printed = time.time(), 0.0
        self.bar: Any = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            try:  # a terminal may report 0 x 0: tqdm then draws nothing at all
                size = os.get_terminal_size(sys.stderr.fileno())
            except (OSError, ValueError):
                size = os.terminal_size((0, 0))
            self.bar = tqdm(total=self.total, desc=desc, unit="ep", file=sys.stderr,
                            ncols=size.columns or FIXED_WIDTH, nrows=size.lines or 24,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                            "{n_fmt}/{total_fmt} ep [{elapsed}{postfix}]")

    def _fractions(self, episodes: Mapping[str, int]) -> list[float]:
        """The share of each population's episodes in ``episodes``."""
        return [min(1.0, sum(episodes.get(s.config_hash, 0) for s in p.specs)
                    / max(1, sum(s.config.episodes for s in p.specs)))
                for p in self.populations]

    def rate(self) -> float:
        """Episodes a second since the start (0.0 before the first)."""
        start = self._start or {}
        got = sum(n - start.get(k, 0) for k, n in self.episodes.items())
        return max(0, got) / max(1.0, time.time() - self.t0)

    def eta_s(self) -> float:
        """Seconds left by the cost model, calibrated by the rate measured so far."""
        from harness.grids.planning import MACHINE_FACTOR, makespan

        now, before = self._fractions(self.episodes), self._fractions(self._start or {})
        done = sum(p.cost * (f - b) for p, f, b in zip(self.populations, now, before,
                                                        strict=True))
        left = [p.cost * (1.0 - f) for i, (p, f) in enumerate(zip(self.populations, now,
                                                                  strict=True))
                if f < 1.0 and i not in self.ended]  # an ended population has none left
        busy = min(self.workers, len(left) or 1)
        elapsed = time.time() - self.t0
        factor = busy * elapsed / done if done > 0 and elapsed > 5 else MACHINE_FACTOR
        return makespan(left, self.workers) * factor

    def show(self, extra: str, force: bool = False) -> None:
        """Refresh the bar, or print a plain line when one is due (or ``force``)."""
        if not self.enabled:
            return
        if self._start is None:
            self._start = dict(self.episodes)
        n = sum(self.episodes.values())
        stats = f"{self.rate():.2f} ep/s, ETA {_duration(self.eta_s())}, {extra}"
        if self.bar is not None:
            self.bar.n = n
            self.bar.set_postfix_str(stats, refresh=True)
            return
        if force or time.time() - self._printed >= self.every_s:
            self._printed = time.time()
            pct = 100.0 * n / max(1, self.total)
            print(f"{self.desc}: {n}/{self.total} ep ({pct:.0f}%), elapsed "
                  f"{_duration(time.time() - self.t0)}, {stats}", file=sys.stderr, flush=True)

    def write(self, line: str) -> None:
        """A message line that does not break the bar."""
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """End the bar (the last plain line is the caller's ``show(force=True)``)."""
        if self.bar is not None:
            self.bar.close()


def _run_all(grid: Grid, pool: Pool, populations: list[Population], jobs: list[Job],
             outcomes: dict[str, Outcome], uri: str, progress: bool, stop: _Stop,
             parent: str, after: Callable[[Iterable[str]], str] | None = None) -> bool:
    """Run the jobs with a progress bar (episodes, from the store); fill ``outcomes``;
    call ``after`` with the config hashes of each population's FINISHED runs.

    Returns whether a worker process died or the driver was stopped (its runs may then
    be orphans in the store).
    """
    from harness.store import tracking

    todo = [s for p in populations for s in p.specs]
    failed = finished = 0
    died = False
    bar = _Progress(f"grid {grid.name}", populations, pool.workers, progress)
    last_poll, last_beat = [0.0], [time.time()]

    def on_tick(running: int, force: bool = False) -> None:
        # Both are best effort: a store busy for longer than sqlite's timeout (another
        # process holding its write lock) must not end the driver and orphan its workers.
        if parent and time.time() - last_beat[0] > 30:  # the grid run is alive (other hosts)
            last_beat[0] = time.time()
            with suppress(MlflowException):
                tracking.client(uri).set_tag(parent, TAG_HEARTBEAT, f"{time.time():.1f}")
        if not progress or (not force and time.time() - last_poll[0] < 5.0):
            return
        last_poll[0] = time.time()
        with suppress(MlflowException):
            bar.episodes = _episodes_by_run(grid.name, {s.config_hash for s in todo}, uri)
        bar.show(f"populations {running}, runs {finished}/{len(todo)} done, {failed} failed",
                 force=force)

    def on_done(i: int, result: JobResult) -> None:
        nonlocal failed, died, finished
        died = died or result.worker_died
        bar.ended.add(i)
        for spec, member in zip(populations[i].specs, result.members, strict=True):
            outcomes[spec.config_hash] = Outcome(spec, member.status, member.wall_s,
                                                 member.reason, member.run_id)
            finished += 1
            failed += member.status != "FINISHED"
            if member.status != "FINISHED":
                bar.write(f"{spec.run_name}: {member.status}: {member.reason.splitlines()[0]}"
                          if member.reason else f"{spec.run_name}: {member.status}")
        if after is not None:
            line = after([s.config_hash for s, m in zip(populations[i].specs, result.members,
                                                         strict=True) if m.status == "FINISHED"])
            if line:
                bar.write(line)

    interrupted = False
    try:
        _schedule(pool, jobs, min(pool.workers, len(jobs)), on_done, on_tick, stop)
    except KeyboardInterrupt:  # no handler (not the main thread): leave them for a rerun
        interrupted = True
        bar.write("interrupted: the populations in flight are left for a rerun to resume")
        for spec in todo:
            outcomes.setdefault(spec.config_hash, Outcome(spec, "KILLED", reason="interrupted"))
    finally:
        if not interrupted:
            on_tick(0, force=True)
        bar.close()
        pool.close(wait=not interrupted)
    return died or interrupted or bool(stop.signum)
