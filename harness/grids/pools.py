"""Where populations run: a local spawn process pool or Ray, behind one interface.

Both take a :class:`Job` (the members' configs and what to record them under) and give
back a :class:`JobResult` with one :class:`MemberOutcome` per member, also when the
worker died (every member then reads FAILED with ``worker_died``).

The driver owns its local workers (:func:`_worker_init`): each gets the parent-death
signal SIGTERM (Linux ``prctl``), plus a thread that watches the parent pid (other
systems, and a backstop), so a driver killed even with kill -9 leaves no worker behind:
a worker in a run ends it KILLED (its last checkpoint kept) and exits within
``_ORPHAN_GRACE_S``; an idle one exits at once. Workers are in their own process group:
a Ctrl-C in the terminal reaches the driver only, which then stops them with one
SIGTERM each (:meth:`LocalPool.interrupt`; the pool's processes are known through the
spawn context that creates them, :class:`_RecordingContext`).

Ray is started or joined with ``RAY_raylet_start_wait_time_s`` raised
(:data:`RAY_START_WAIT_S`): Ray gives a starting node's raylet 30 s to register with the
GCS, which a loaded machine can exceed (docs/cluster.md, "Ray start-up under load").

Longer than 300 lines because the two backends (the local spawn pool and Ray) and the
workers' orphan handling share one job protocol, kept in one place.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from harness.interrupts import Interrupted

_REPO_ROOT = str(Path(__file__).resolve().parents[2])
_ONE_THREAD = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_PR_SET_PDEATHSIG = 1
_ORPHAN_GRACE_S = 10.0  # a worker whose driver died: time to end its runs KILLED
#: Seconds Ray waits for a starting node's raylet to register (its default: 30).
RAY_START_WAIT_S = "120"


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
    reopen: list[str | None] = field(default_factory=list)  # per member: a KILLED run to reuse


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


class _Worker:
    """State of a pool worker process (set by :func:`_worker_init`)."""

    parent = 0  # the driver's pid
    in_job = False
    stopping = False  # SIGTERM arrived: start nothing more


def _set_pdeathsig() -> bool:
    """Ask Linux to send SIGTERM to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _on_term(signum: int, _frame: Any) -> None:
    """A worker's SIGTERM outside training (training installs its own handler)."""
    if _Worker.stopping:
        return  # one stop is enough; a second signal must not break the KILLED ending
    _Worker.stopping = True
    if _Worker.in_job:
        raise Interrupted(signal.Signals(signum).name)
    if os.getppid() != _Worker.parent:
        os._exit(128 + signum)
    # Idle, the driver alive: it stops this worker itself (shutdown of the pool).


def _watch_parent(signal_it: bool) -> None:
    while os.getppid() == _Worker.parent:
        time.sleep(0.5)
    if signal_it:  # no parent-death signal on this system: send it ourselves
        os.kill(os.getpid(), signal.SIGTERM)
    deadline = time.time() + _ORPHAN_GRACE_S
    while _Worker.in_job and time.time() < deadline:  # let the run end KILLED
        time.sleep(0.2)
    os._exit(1)


def _worker_init(parent: int) -> None:
    """Tie this worker's life to the driver's (``parent``); see the module docstring."""
    _Worker.parent = parent
    os.setpgid(0, 0)  # a terminal's Ctrl-C goes to the driver, which stops us in order
    signal.signal(signal.SIGTERM, _on_term)
    signal.signal(signal.SIGINT, _on_term)
    has_signal = _set_pdeathsig()
    if os.getppid() != parent:  # the driver died before the signal was asked for
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(not has_signal,), daemon=True,
                     name="watch-driver").start()


def _killed(job: Job, reason: str) -> JobResult:
    return JobResult([MemberOutcome("KILLED", reason=reason) for _ in job.configs])


def execute_job(job: Job) -> JobResult:
    """Train one population in this (worker) process; never raises for a failed run."""
    _Worker.in_job = True
    try:
        if _Worker.stopping:
            return _killed(job, "interrupted before it started")
        result = _execute(job)
        if any(m.status == "KILLED" for m in result.members):  # training caught a signal
            _Worker.stopping = True  # so a job queued behind this one is not started
        return result
    except KeyboardInterrupt:
        return _killed(job, "interrupted before training began")
    except Interrupted as exc:  # a SIGTERM outside training's own handler
        return _killed(job, f"interrupted ({exc}) before training began")
    finally:
        _Worker.in_job = False


def _execute(job: Job) -> JobResult:
    os.environ.update(job.env)
    for var in _ONE_THREAD:  # before numpy/torch load: one core per process
        os.environ.setdefault(var, "1")
    t0 = time.time()
    try:
        _quiet_pybullet()
        import torch

        torch.set_num_threads(1)
        from harness.config import RunConfig
        from harness.training.runner import train_population

        results = train_population(
            [RunConfig(**c) for c in job.configs], experiment=job.experiment, grid=job.grid,
            studies=job.studies, command=job.command, tracking_uri=job.tracking_uri,
            run_names=job.names or None, tags=job.tags or None, reopen=job.reopen or None)
        return JobResult([MemberOutcome(r.status, r.wall_s, r.reason or "", r.run_id)
                          for r in results])
    except Exception as exc:  # outside train's own guard: a bug, or a store refusing writes
        return JobResult(_after_fault(job, exc, time.time() - t0))


def _after_fault(job: Job, exc: Exception, wall_s: float) -> list[MemberOutcome]:
    """The members' outcomes when training raised: the runs this worker left RUNNING are
    ended KILLED (where the store can take it; else they are orphans for the next start)
    and each member reads as its run stands in the store (a member that had FINISHED
    before the fault is FINISHED), with the fault's one-line reason."""
    from harness.store.runs import end_own_runs, existing_runs
    from harness.store.storage import StorageError, storage_error

    full = storage_error(exc, "the store")
    reason = str(full) if full is not None else f"{type(exc).__name__}: {exc}"
    shown = f"{StorageError.__name__}: {reason}" if full is not None else reason
    ended = set(end_own_runs(job.experiment, f"{reason}; a rerun resumes it",
                             job.tracking_uri))
    try:
        from harness.config import RunConfig

        hashes = [RunConfig(**c).config_hash() for c in job.configs]
        runs = existing_runs(job.experiment, job.tracking_uri)
    except Exception:  # noqa: BLE001 (the store cannot be read: every member failed)
        return [MemberOutcome("FAILED", wall_s, shown) for _ in job.configs]
    out = []
    for key in hashes:
        newest = max(runs.get(key, []), key=lambda r: r.start_time, default=None)
        if newest is None:
            out.append(MemberOutcome("FAILED", wall_s, shown))
        elif newest.status == "FINISHED":
            out.append(MemberOutcome("FINISHED", None, "", newest.run_id))
        else:
            status = "KILLED" if newest.run_id in ended or newest.status == "KILLED" else "FAILED"
            out.append(MemberOutcome(status, wall_s, shown, newest.run_id))
    return out


def _quiet_pybullet() -> None:
    """Import PyBullet (through ``envs.env``) once per process with its banner silenced:
    ``pybullet build time: …`` on fd 2 would break the driver's progress line."""
    from harness.config import env_module

    env_module()


def warm_up() -> int:
    """Import what a population needs (torch, TorchRL, PyBullet, MLflow); this pid."""
    for var in _ONE_THREAD:
        os.environ.setdefault(var, "1")
    _quiet_pybullet()
    import harness.training.runner  # noqa: F401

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
    def interrupt(self, hard: bool = False) -> None: ...
    def close(self, wait: bool = True) -> None: ...


class _RecordingContext:
    """The spawn context, remembering the processes it creates: a ProcessPoolExecutor
    creates its workers through its context's ``Process``, so the pool's workers are
    known without reading the executor's private state."""

    def __init__(self) -> None:
        self._ctx = multiprocessing.get_context("spawn")
        self.processes: list[Any] = []

    def Process(self, *args: Any, **kwargs: Any) -> Any:  # noqa: N802 (the context's API)
        """A spawn process, remembered (the dead ones are forgotten as new ones come)."""
        proc = self._ctx.Process(*args, **kwargs)
        self.processes = [p for p in self.processes if p.pid is None or p.is_alive()]
        self.processes.append(proc)
        return proc

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctx, name)


class LocalPool:
    """A spawn process pool, rebuilt when a worker dies abruptly."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.pool = self._new()
        self.current: set[cf.Future] = set()  # futures of the pool now in use

    def _new(self) -> cf.ProcessPoolExecutor:
        self.context = _RecordingContext()
        return cf.ProcessPoolExecutor(self.workers, mp_context=self.context,  # type: ignore[arg-type]
                                      initializer=_worker_init, initargs=(os.getpid(),))

    def pids(self) -> list[int]:
        """The worker processes alive now."""
        return [p.pid for p in self.context.processes if p.pid is not None and p.is_alive()]

    def interrupt(self, hard: bool = False) -> None:
        """Stop the workers: SIGTERM (their runs end KILLED), or SIGKILL when ``hard``."""
        for pid in self.pids():
            try:
                os.kill(pid, signal.SIGKILL if hard else signal.SIGTERM)
            except ProcessLookupError:
                pass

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

    def __init__(self, workers: int | None, address: str | None, hold: bool = False) -> None:
        import ray

        self.ray, self.hold = ray, hold  # hold: close() keeps Ray up until shutdown()
        self.owned = not ray.is_initialized()
        # Read by Ray's C++ GCS client when it first waits for a node (the raylet this
        # ray.init starts, or the driver's own node): 30 s by default.
        os.environ.setdefault("RAY_raylet_start_wait_time_s", RAY_START_WAIT_S)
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
        self.inflight: set[Any] = set()

    def submit(self, job: Job) -> Any:
        ref = self.task.remote(asdict(job))
        self.inflight.add(ref)
        return ref

    def interrupt(self, hard: bool = False) -> None:
        """Cancel the tasks in flight (KeyboardInterrupt in each: its runs end KILLED)."""
        for ref in list(self.inflight):
            self.ray.cancel(ref, force=hard)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return done

    def result(self, handle: Any, job: Job) -> JobResult:
        self.inflight.discard(handle)
        try:
            return self.ray.get(handle)
        except Exception as exc:  # WorkerCrashedError, TaskCancelledError, ...
            if isinstance(exc, self.ray.exceptions.TaskCancelledError):
                return _killed(job, "interrupted (task cancelled)")
            lost = (self.ray.exceptions.WorkerCrashedError, self.ray.exceptions.NodeDiedError,
                    self.ray.exceptions.LocalRayletDiedError)
            if isinstance(exc, lost):  # its runs are left RUNNING: orphans to mark, resume
                return died(job, "worker process died (killed, out of memory or its node "
                                 f"lost); a rerun of the grid resumes it: {type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else ''}")
            return JobResult([MemberOutcome("FAILED", reason=f"{type(exc).__name__}: {exc}")
                              for _ in job.configs])

    def close(self, wait: bool = True) -> None:
        if self.owned and not self.hold:
            self.ray.shutdown()

    def shutdown(self) -> None:
        """Disconnect from (or stop) the Ray this pool started, also when it was held."""
        if self.owned:
            self.ray.shutdown()


def _ray_job(job: dict[str, Any]) -> JobResult:
    return execute_job(Job(**job))
