"""Run a grid: plan against MLflow (resume), fan out on a local pool or on Ray, summarise.

The driver validates the grid fully, then creates the MLflow store and experiment (sqlite
races when workers open a fresh database at once), marks orphans (runs left RUNNING by a
dead process) as KILLED, skips every configuration that already has a FINISHED run, and
hands the rest to the workers, at most ``workers`` at a time. Each worker calls
:func:`harness.train.train`, which resumes from a checkpoint when there is one. One
failing run does not stop the grid; the exit code is 0 only when every run of the grid
has FINISHED.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import multiprocessing.util
import os
import shlex
import sys
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from harness.grid import Grid, GridError, RunSpec, expand, load

Backend = Literal["local", "ray"]
_REPO_ROOT = str(Path(__file__).resolve().parent.parent)
_ONE_THREAD = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass
class Planned:
    """One run of the grid and what the launcher will do with it."""

    spec: RunSpec
    action: Literal["start", "resume", "done", "busy"]
    run_id: str = ""  # the FINISHED run (done), the orphan (resume) or the live run (busy)


@dataclass
class Outcome:
    """How one run of the grid ended (for the summary table and the exit code)."""

    spec: RunSpec
    status: str
    wall_s: float | None = None
    reason: str = ""
    run_id: str = ""


# --------------------------------------------------------------------------- workers


def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one configuration in this (worker) process; never raises for a failed run.

    ``payload`` holds the config (as a dict), experiment, grid, studies, command, the
    resolved tracking URI and the environment variables the worker must see.
    """
    os.environ.update(payload["env"])
    for var in _ONE_THREAD:  # before numpy/torch load: one core per run, no oversubscription
        os.environ.setdefault(var, "1")
    _exit_fast_when_done()
    t0 = time.time()
    try:
        import torch

        torch.set_num_threads(1)
        from harness.config import RunConfig
        from harness.train import train

        result = train(
            RunConfig(**payload["config"]),
            experiment=payload["experiment"],
            grid=payload["grid"],
            studies=list(payload["studies"]),
            command=payload["command"],
            tracking_uri=payload["tracking_uri"],
        )
        return {"status": result.status, "wall_s": result.wall_s,
                "reason": result.reason or "", "run_id": result.run_id or ""}
    except Exception as exc:  # a bug outside train's own guard: still one failed run
        return {"status": "FAILED", "wall_s": time.time() - t0,
                "reason": f"{type(exc).__name__}: {exc}", "run_id": ""}


_FAST_EXIT: list[bool] = []


def _exit_fast_when_done() -> None:
    """In a pool worker: skip the interpreter teardown (torch & co., ~1.5 s) at exit.

    A spawned child ends with ``sys.exit``; multiprocessing runs its finalizers first
    (the result queue is flushed at priority -5), then this one ends the process.
    """
    if not _FAST_EXIT and multiprocessing.parent_process() is not None:
        multiprocessing.util.Finalize(None, os._exit, args=(0,), exitpriority=-100)
        _FAST_EXIT.append(True)


def warm_up() -> int:
    """Import what a run needs (torch, TorchRL, PyBullet, MLflow) in this worker; its pid."""
    for var in _ONE_THREAD:
        os.environ.setdefault(var, "1")
    _exit_fast_when_done()
    import harness.train  # noqa: F401

    return os.getpid()


class _LocalPool:
    """A spawn process pool that is rebuilt when a worker dies abruptly."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.pool = self._new()
        self.current: set[cf.Future] = set()  # futures of the pool now in use

    def _new(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def warm(self) -> None:
        """Start every worker on its imports now (while the driver sets MLflow up)."""
        for _ in range(self.workers):
            self.pool.submit(warm_up)

    def submit(self, payload: dict[str, Any]) -> cf.Future:
        try:
            future = self.pool.submit(execute_run, payload)
        except BrokenProcessPool:  # broke while idle (a worker was killed): start afresh
            self.pool, self.current = self._new(), set()
            future = self.pool.submit(execute_run, payload)
        self.current.add(future)
        return future

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future) -> dict[str, Any]:
        try:
            return handle.result()
        except BrokenProcessPool:
            # Every run in flight is lost with the pool; the queue is still ours.
            if handle in self.current:
                # Joins the broken pool: its other workers are gone (or have ended their
                # runs KILLED on SIGTERM) before anything is planned or marked again.
                self.pool.shutdown(wait=True, cancel_futures=True)
                self.pool, self.current = self._new(), set()
            return {"status": "FAILED", "worker_died": True, "reason": "worker process died "
                    "(killed or out of memory); a rerun of the grid resumes it"}
        except Exception as exc:
            return {"status": "FAILED", "reason": f"{type(exc).__name__}: {exc}"}

    def close(self, wait: bool = True) -> None:
        self.pool.shutdown(wait=wait, cancel_futures=True)


class _RayPool:
    """One ``@ray.remote(num_cpus=1)`` task per run, on a local Ray or a named cluster."""

    def __init__(self, workers: int | None, address: str | None) -> None:
        import logging

        import ray

        self.ray = ray
        self.owned = not ray.is_initialized()
        if self.owned:
            kwargs: dict[str, Any] = dict(include_dashboard=False, logging_level=logging.WARNING)
            if address:
                ray.init(address=address, **kwargs)
            else:
                # Workers import the harness from this checkout even when it isn't installed.
                path = os.environ.get("PYTHONPATH")
                kwargs["runtime_env"] = {"env_vars": {
                    "PYTHONPATH": _REPO_ROOT + (os.pathsep + path if path else "")}}
                ray.init(num_cpus=workers or os.cpu_count() or 1, **kwargs)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or max(cpus, 1)
        self.task = ray.remote(num_cpus=1, max_retries=0)(execute_run)

    def submit(self, payload: dict[str, Any]) -> Any:
        return self.task.remote(payload)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return done

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return self.ray.get(handle)
        except Exception as exc:  # WorkerCrashedError, TaskCancelledError, ...
            died = isinstance(exc, self.ray.exceptions.WorkerCrashedError)
            return {"status": "FAILED", "worker_died": died,
                    "reason": f"{type(exc).__name__}: {exc}"}

    def close(self, wait: bool = True) -> None:
        if self.owned:
            self.ray.shutdown()


# --------------------------------------------------------------------------- planning


def plan(grid: Grid, tracking_uri: str, stale_after_s: float,
         dry_run: bool) -> tuple[list[Planned], list[str]]:
    """What to do with each run of the grid, and the orphans (marked unless ``dry_run``).

    Read-only when ``dry_run``: a store that does not exist is not created.
    """
    from harness import tracking

    orphans = tracking.mark_orphans(grid.name, tracking_uri, stale_after_s=stale_after_s,
                                    dry_run=dry_run)
    runs = tracking.existing_runs(grid.name, tracking_uri)
    planned = []
    for spec in expand(grid):
        found = runs.get(spec.config_hash, [])
        finished = [r for r in found if r.status == "FINISHED"]
        live = [r for r in found if r.status == "RUNNING" and r.run_id not in orphans]
        dead = [r for r in found if r.run_id in orphans]
        if finished:
            planned.append(Planned(spec, "done", finished[0].run_id))
        elif live:
            planned.append(Planned(spec, "busy", live[0].run_id))
        elif dead:
            planned.append(Planned(spec, "resume", dead[0].run_id))
        else:
            planned.append(Planned(spec, "start"))
    return planned, orphans


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _print_plan(grid: Grid, planned: list[Planned], orphans: list[str]) -> None:
    labels = {"start": "would start", "resume": "would resume (orphan)",
              "done": "done (FINISHED)", "busy": "running elsewhere (skipped)"}
    rows = [[p.spec.run_name, p.spec.config_hash, ",".join(p.spec.studies),
             labels[p.action], p.run_id] for p in planned]
    print(_table(rows, ["run", "config_hash", "studies", "action", "mlflow run"]))
    todo = sum(p.action in ("start", "resume") for p in planned)
    done = sum(p.action == "done" for p in planned)
    print(f"grid {grid.name}: {len(planned)} runs: {done} done, {todo} to run, "
          f"{len(orphans)} orphan(s) would be marked KILLED"
          + (f" ({', '.join(orphans)})" if orphans else ""))


def _print_summary(grid: Grid, outcomes: list[Outcome]) -> None:
    rows = [[o.spec.run_name, o.spec.config_hash, o.status,
             "-" if o.wall_s is None else f"{o.wall_s:.1f}", o.reason.splitlines()[0][:100]
             if o.reason else ""] for o in outcomes]
    print(_table(rows, ["run", "config_hash", "status", "wall_s", "reason"]))
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    print(f"grid {grid.name}: {len(outcomes)} runs: "
          + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))


# --------------------------------------------------------------------------- running


def _schedule(pool: _LocalPool | _RayPool, payloads: list[dict[str, Any]], workers: int,
              on_start: Callable[[int], None], on_done: Callable[[int, dict], None]) -> None:
    """Keep at most ``workers`` runs in flight; call back as runs start and end."""
    queue = deque(range(len(payloads)))
    inflight: dict[Any, int] = {}
    while queue or inflight:
        while queue and len(inflight) < workers:
            i = queue.popleft()
            inflight[pool.submit(payloads[i])] = i
            on_start(len(inflight))
        for handle in pool.wait(list(inflight), timeout=1.0):
            i = inflight.pop(handle)
            on_done(i, pool.result(handle))
            on_start(len(inflight))


def run_grid(grid_path_or_obj: str | Path | Grid | Mapping[str, Any], *,
             workers: int | None = None, backend: Backend = "local", dry_run: bool = False,
             ray_address: str | None = None, stale_after_s: float = 120.0,
             tracking_uri: str | None = None, command: str | None = None,
             progress: bool = True) -> int:
    """Run (or with ``dry_run`` only list) every run of a grid; return the exit code.

    0: every run of the grid is FINISHED; 1: some run failed, was killed or is still
    running elsewhere; 2: the grid (or an argument) is invalid, nothing was touched.
    """
    try:
        grid, _ = load(grid_path_or_obj)
    except GridError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if backend not in ("local", "ray"):
        print(f"error: backend: {backend!r} is not one of local, ray", file=sys.stderr)
        return 2
    if workers is not None and workers < 1:
        print(f"error: workers: must be at least 1 (got {workers})", file=sys.stderr)
        return 2
    if not stale_after_s > 0:
        print(f"error: stale-after: must be > 0 seconds (got {stale_after_s})", file=sys.stderr)
        return 2
    from harness import tracking

    uri = tracking_uri or tracking.resolve_tracking_uri()
    try:
        planned, orphans = plan(grid, uri, stale_after_s, dry_run=True)  # read-only
    except Exception as exc:  # an unreachable tracking server, a foreign database, ...
        print(f"error: tracking store {uri}: {type(exc).__name__}: {exc}".splitlines()[0],
              file=sys.stderr)
        return 2
    if dry_run:
        _print_plan(grid, planned, orphans)
        return 0
    pool: _LocalPool | _RayPool | None = None
    n_todo = sum(p.action in ("start", "resume") for p in planned)
    if n_todo and backend == "local":
        # Workers import torch & co. while the driver creates the store and plans.
        pool = _LocalPool(min(workers or os.cpu_count() or 1, n_todo))
        pool.warm()
    try:
        return _launch(grid, pool, uri, workers=workers, backend=backend,
                       ray_address=ray_address, stale_after_s=stale_after_s,
                       command=command, progress=progress)
    finally:
        if pool is not None:
            pool.close()  # a no-op when the run closed it already


# Relative cost of one env step with its update, measured at the quick and paper
# profiles (docs/profiles.md): SAC updates four networks and samples its policy twice.
_STEP_COST = {"ddpg": 1.0, "td3": 1.0, "sac": 1.7}


def _expected_cost(spec: RunSpec) -> float:
    """Relative wall time of a run, for scheduling the longest ones first."""
    cfg = spec.config
    return _STEP_COST.get(cfg.algo, 1.0) * cfg.episodes * cfg.max_steps * cfg.updates_per_step


def _launch(grid: Grid, pool: _LocalPool | _RayPool | None, uri: str, *,
            workers: int | None, backend: Backend, ray_address: str | None,
            stale_after_s: float, command: str | None, progress: bool) -> int:
    """:func:`run_grid` once the grid is valid (and the local pool, if any, warming up)."""
    from harness import tracking

    if backend == "ray" and ray_address and uri.startswith("sqlite:"):
        print(f"warning: the Ray workers log to {uri}: on a multi-node cluster set "
              "MLFLOW_TRACKING_URI to a tracking server every node can reach",
              file=sys.stderr)
    tracking.ensure_experiment(grid.name, uri)
    planned, orphans = plan(grid, uri, stale_after_s, dry_run=False)
    if orphans:
        print(f"marked {len(orphans)} orphan run(s) KILLED: {', '.join(orphans)}",
              file=sys.stderr)
    outcomes = {p.spec.config_hash: Outcome(p.spec, "FINISHED", reason="done earlier",
                                            run_id=p.run_id)
                for p in planned if p.action == "done"}
    for p in planned:
        if p.action == "busy":
            outcomes[p.spec.config_hash] = Outcome(
                p.spec, "RUNNING", reason="running elsewhere (live process); skipped",
                run_id=p.run_id)
    todo = sorted((p.spec for p in planned if p.action in ("start", "resume")),
                  key=_expected_cost, reverse=True)  # longest first: the pool drains evenly
    if todo:
        if pool is None:
            try:
                pool = (_RayPool(workers, ray_address) if backend == "ray"
                        else _LocalPool(min(workers or os.cpu_count() or 1, len(todo))))
            except Exception as exc:  # e.g. no Ray cluster at the address given
                print(f"error: backend {backend}: {type(exc).__name__}: {exc}",
                      file=sys.stderr)
                return 2
        env = {"MLFLOW_TRACKING_URI": uri, "HARNESS_HOME": str(tracking.harness_home())}
        payloads = [{
            "config": s.config.model_dump(), "experiment": grid.name, "grid": grid.name,
            "studies": list(s.studies), "command": command or shlex.join(sys.argv),
            "tracking_uri": uri, "env": env,
        } for s in todo]
        if _run_all(grid, pool, todo, payloads, outcomes, len(planned), progress):
            # A worker died: leave its run KILLED in the store, not RUNNING.
            tracking.mark_orphans(grid.name, uri, stale_after_s=stale_after_s)
    ordered = [outcomes[p.spec.config_hash] for p in planned]
    _print_summary(grid, ordered)
    return 0 if all(o.status == "FINISHED" for o in ordered) else 1


def _run_all(grid: Grid, pool: _LocalPool | _RayPool, todo: list[RunSpec],
             payloads: list[dict[str, Any]], outcomes: dict[str, Outcome], total: int,
             progress: bool) -> bool:
    """Schedule ``todo`` on ``pool`` with a tqdm bar on stderr; fill ``outcomes``.

    Returns whether a worker process died (its run is then an orphan in the store).
    """
    from tqdm import tqdm

    workers = min(pool.workers, len(todo))
    failed = 0
    died = False
    bar = tqdm(total=total, initial=total - len(todo), desc=f"grid {grid.name}", unit="run",
               file=sys.stderr, disable=not progress, dynamic_ncols=True)

    def on_start(running: int) -> None:
        bar.set_postfix(running=running, failed=failed, refresh=True)

    def on_done(i: int, result: dict[str, Any]) -> None:
        nonlocal failed, died
        died = died or bool(result.get("worker_died"))
        spec = todo[i]
        outcome = Outcome(spec, str(result.get("status", "FAILED")), result.get("wall_s"),
                          str(result.get("reason") or ""), str(result.get("run_id") or ""))
        outcomes[spec.config_hash] = outcome
        failed += outcome.status != "FINISHED"
        bar.update(1)
        if outcome.status != "FINISHED":
            bar.write(f"{spec.run_name}: {outcome.status}: {outcome.reason.splitlines()[0]}"
                      if outcome.reason else f"{spec.run_name}: {outcome.status}",
                      file=sys.stderr)

    interrupted = False
    try:
        _schedule(pool, payloads, workers, on_start, on_done)
    except KeyboardInterrupt:
        interrupted = True
        bar.write("interrupted: the runs in flight are left for a rerun to resume",
                  file=sys.stderr)
        for spec in todo:
            outcomes.setdefault(spec.config_hash, Outcome(spec, "KILLED", reason="interrupted"))
    finally:
        bar.close()
        pool.close(wait=not interrupted)
    return died


# --------------------------------------------------------------------------- CLI


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line: ``error: <message>`` (exit 2)."""

    def error(self, message: str) -> Any:
        self.exit(2, f"error: {self.prog}: {message}\n")


def build_parser(prog: str = "harness grid") -> argparse.ArgumentParser:
    """The ``harness grid`` argument parser."""
    p = _Parser(prog=prog, description="Run an ablation grid (resumable).")
    p.add_argument("file", metavar="FILE", help="grid YAML, e.g. ablations/quick.yaml")
    p.add_argument("--workers", type=int, default=None,
                   help="runs in parallel (default: CPU count; on Ray: the cluster's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster address (e.g. auto, ray://host:10001); default local Ray")
    p.add_argument("--dry-run", action="store_true",
                   help="list what would run, what is done and the orphans; change nothing")
    p.add_argument("--stale-after", type=float, default=120.0, metavar="SECONDS",
                   help="a RUNNING run of another host is an orphan after this heartbeat age")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main_grid(argv: list[str]) -> int:
    """``harness grid FILE [...]``: parse ``argv`` and :func:`run_grid`; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line error
        return int(exc.code or 0)
    tail = sys.argv[-len(argv):] if argv else []
    command = shlex.join(sys.argv) if argv and tail == list(argv) else shlex.join(
        ["harness", "grid", *argv])
    return run_grid(args.file, workers=args.workers, backend=args.backend,
                    dry_run=args.dry_run, ray_address=args.ray_address,
                    stale_after_s=args.stale_after, command=command,
                    progress=not args.no_progress)
