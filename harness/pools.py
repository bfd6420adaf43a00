"""Where populations run: a local spawn process pool or Ray, behind one interface.

Both take a :class:`Job` (the members' configs and what to record them under) and give
back a :class:`JobResult` with one :class:`MemberOutcome` per member, also when the
worker died (every member then reads FAILED with ``worker_died``).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

_REPO_ROOT = str(Path(__file__).resolve().parent.parent)
_ONE_THREAD = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class Job:
    """One population to train: member configs (as dicts) and their studies."""

    configs: list[dict[str, Any]]
    studies: list[list[str]]
    experiment: str
    grid: str
    command: str
    tracking_uri: str
    env: dict[str, str] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)  # MLflow run names (grid's, axes shown)
    tags: list[dict[str, str]] = field(default_factory=list)  # per member, e.g. axis.<name>


@dataclass(frozen=True)
class MemberOutcome:
    """How one member's run ended."""

    status: str
    wall_s: float | None = None
    reason: str = ""
    run_id: str = ""


@dataclass(frozen=True)
class JobResult:
    """A population's members' outcomes, in the job's order."""

    members: list[MemberOutcome]
    worker_died: bool = False


def execute_job(job: Job) -> JobResult:
    """Train one population in this (worker) process; never raises for a failed run."""
    os.environ.update(job.env)
    for var in _ONE_THREAD:  # before numpy/torch load: one core per process
        os.environ.setdefault(var, "1")
    t0 = time.time()
    try:
        import torch

        torch.set_num_threads(1)
        from harness.config import RunConfig
        from harness.train import train_population

        results = train_population(
            [RunConfig(**c) for c in job.configs], experiment=job.experiment, grid=job.grid,
            studies=job.studies, command=job.command, tracking_uri=job.tracking_uri,
            run_names=job.names or None, tags=job.tags or None)
        return JobResult([MemberOutcome(r.status, r.wall_s, r.reason or "", r.run_id)
                          for r in results])
    except Exception as exc:  # a bug outside train's own guard: every member failed
        reason = f"{type(exc).__name__}: {exc}"
        return JobResult([MemberOutcome("FAILED", time.time() - t0, reason)
                          for _ in job.configs])


def warm_up() -> int:
    """Import what a population needs (torch, TorchRL, PyBullet, MLflow); this pid."""
    for var in _ONE_THREAD:
        os.environ.setdefault(var, "1")
    import harness.train  # noqa: F401

    return os.getpid()


def died(job: Job, reason: str) -> JobResult:
    """The result of a job whose worker process died."""
    return JobResult([MemberOutcome("FAILED", reason=reason) for _ in job.configs],
                     worker_died=True)


class Pool(Protocol):
    """What the launcher needs of a pool."""

    workers: int

    def submit(self, job: Job) -> Any: ...
    def wait(self, handles: list[Any], timeout: float) -> list[Any]: ...
    def result(self, handle: Any, job: Job) -> JobResult: ...
    def close(self, wait: bool = True) -> None: ...


class LocalPool:
    """A spawn process pool, rebuilt when a worker dies abruptly."""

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

    def submit(self, job: Job) -> cf.Future:
        try:
            future = self.pool.submit(execute_job, job)
        except BrokenProcessPool:  # broke while idle (a worker was killed): start afresh
            self.pool, self.current = self._new(), set()
            future = self.pool.submit(execute_job, job)
        self.current.add(future)
        return future

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future, job: Job) -> JobResult:
        try:
            return handle.result()
        except BrokenProcessPool:
            if handle in self.current:
                # Join the broken pool: its other workers are gone (or have ended their
                # runs KILLED on SIGTERM) before anything is planned or marked again.
                self.pool.shutdown(wait=True, cancel_futures=True)
                self.pool, self.current = self._new(), set()
            return died(job, "worker process died (killed or out of memory); a rerun of "
                             "the grid resumes it")
        except Exception as exc:
            return JobResult([MemberOutcome("FAILED", reason=f"{type(exc).__name__}: {exc}")
                              for _ in job.configs])

    def close(self, wait: bool = True) -> None:
        self.pool.shutdown(wait=wait, cancel_futures=True)


class RayPool:
    """One ``@ray.remote(num_cpus=1)`` task per population, on a local Ray or a cluster."""

    def __init__(self, workers: int | None, address: str | None) -> None:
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
        self.task = ray.remote(num_cpus=1, max_retries=0)(_ray_job)

    def submit(self, job: Job) -> Any:
        return self.task.remote(asdict(job))

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return done

    def result(self, handle: Any, job: Job) -> JobResult:
        try:
            return self.ray.get(handle)
        except Exception as exc:  # WorkerCrashedError, TaskCancelledError, ...
            if isinstance(exc, self.ray.exceptions.WorkerCrashedError):
                return died(job, f"{type(exc).__name__}: {exc}")
            return JobResult([MemberOutcome("FAILED", reason=f"{type(exc).__name__}: {exc}")
                              for _ in job.configs])

    def close(self, wait: bool = True) -> None:
        if self.owned:
            self.ray.shutdown()


def _ray_job(job: dict[str, Any]) -> JobResult:
    return execute_job(Job(**job))
