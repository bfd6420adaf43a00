"""The run loop of a grid: its populations' jobs on the pool, at most ``workers`` in
flight, with the progress line, the grid run's heartbeat and the driver's stop.

SIGTERM or SIGINT (Ctrl-C) of the driver (:class:`Stop`) stops it in order: nothing more
is started, the workers get one SIGTERM (their runs end KILLED, resumable from their
last checkpoint), the driver waits for them. A second signal kills the workers at once
(their runs are orphans for the next grid to mark KILLED).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from contextlib import suppress
from typing import Any

from mlflow.exceptions import MlflowException

from harness.contract import TAG_HEARTBEAT
from harness.grids import progress as progress_line
from harness.grids.grid import Grid
from harness.grids.launch_texts import Outcome
from harness.grids.planning import Population
from harness.grids.pools import Job, JobResult, Pool


class Stop:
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


def schedule(pool: Pool, jobs: list[Job], workers: int, on_done: Callable[[int, JobResult],
             None], on_tick: Callable[[int], None], stop: Stop | None = None) -> None:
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


def run_all(grid: Grid, pool: Pool, populations: list[Population], jobs: list[Job],
            outcomes: dict[str, Outcome], uri: str, progress: bool, stop: Stop,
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
    bar = progress_line.Progress(f"grid {grid.name}", populations, pool.workers, progress)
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
            bar.update(progress_line.episodes_by_run(
                grid.name, {s.config_hash for s in todo}, uri))
        bar.show(f"populations {running}, runs {finished}/{len(todo)} done, "
                 f"{failed + bar.failed_in_flight()} failed", force=force)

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
        schedule(pool, jobs, min(pool.workers, len(jobs)), on_done, on_tick, stop)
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
