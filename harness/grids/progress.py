"""The grid's progress line on stderr: episodes done (read from the store), ep/s and an
ETA by the cost model, calibrated by the rate measured so far."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from typing import Any

from harness.contract import recorded_episodes
from harness.durations import duration
from harness.grids.planning import Population

#: A plain progress line this often (seconds) when stderr is not a terminal (CI, nohup).
PLAIN_EVERY_S = 15.0
#: The bar's width on a terminal whose width is not known.
FIXED_WIDTH = 100


def episodes_by_run(experiment: str, hashes: set[str], uri: str
                    ) -> dict[str, tuple[int, str]]:
    """Config hash → (episodes recorded by its newest run (its ``progress`` tag), that
    run's status)."""
    from harness.store import tracking

    out = {}
    for key, runs in tracking.existing_runs(experiment, uri).items():
        if key in hashes and runs:
            newest = max(runs, key=lambda r: r.start_time)
            out[key] = (recorded_episodes(newest.tags), newest.status)
    return out


class Progress:
    """The grid's progress on stderr: a tqdm bar on a terminal (its width, else
    :data:`FIXED_WIDTH`), else a plain line every :data:`PLAIN_EVERY_S` seconds.

    Both show episodes done, ep/s (from the first second: episodes since the start over
    the time since the start) and an ETA: the remaining cost of each population
    (:func:`harness.grids.planning.population_cost` × the fraction of its episodes not yet
    done), spread over the workers (:func:`harness.grids.planning.makespan`), times how much
    slower than the model this grid runs: measured (the model's work done since the
    start over the wall time, per busy worker) once any is done, before that
    :data:`harness.grids.planning.MACHINE_FACTOR`. A member that FAILED while its
    population trains on (a diverged learner) has no episodes left: the total and its
    population's share count only the episodes it played.
    """

    def __init__(self, desc: str, populations: list[Population], workers: int,
                 enabled: bool, every_s: float = PLAIN_EVERY_S) -> None:
        self.desc, self.workers, self.enabled, self.every_s = desc, workers, enabled, every_s
        self.populations = populations
        self.episodes: dict[str, int] = {}
        self.failed: set[str] = set()  # config hashes whose run FAILED (no episodes left)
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

    def update(self, states: Mapping[str, tuple[int, str]]) -> None:
        """Take :func:`episodes_by_run`'s reading: episodes so far and the failed runs."""
        self.episodes = {k: n for k, (n, _) in states.items()}
        self.failed = {k for k, (_, status) in states.items() if status == "FAILED"}
        if self.bar is not None:
            self.bar.total = self.total

    def _target(self, config_hash: str, episodes: int) -> int:
        """The episodes a member will have played: its config's, or those it played
        before it FAILED."""
        return self.episodes.get(config_hash, 0) if config_hash in self.failed else episodes

    @property
    def total(self) -> int:
        """Episodes the grid's populations will play (a failed member's played only)."""
        return sum(self._target(s.config_hash, s.config.episodes)
                   for p in self.populations for s in p.specs)

    def failed_in_flight(self) -> int:
        """Members that FAILED in populations still training."""
        return sum(s.config_hash in self.failed for i, p in enumerate(self.populations)
                   if i not in self.ended for s in p.specs)

    def _fractions(self, episodes: Mapping[str, int]) -> list[float]:
        """The share of each population's episodes in ``episodes``."""
        return [min(1.0, sum(episodes.get(s.config_hash, 0) for s in p.specs)
                    / max(1, sum(s.config.episodes for s in p.specs)))
                for p in self.populations]

    def _left(self) -> list[float]:
        """The share of each population's episodes still to play (none for a failed
        member: it plays no more)."""
        return [sum(max(0, self._target(s.config_hash, s.config.episodes)
                        - self.episodes.get(s.config_hash, 0)) for s in p.specs)
                / max(1, sum(s.config.episodes for s in p.specs))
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
        left = [p.cost * f for i, (p, f) in enumerate(zip(self.populations, self._left(),
                                                          strict=True))
                if f > 0.0 and i not in self.ended]  # an ended population has none left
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
        stats = f"{self.rate():.2f} ep/s, ETA {duration(self.eta_s())}, {extra}"
        if self.bar is not None:
            self.bar.n = n
            self.bar.set_postfix_str(stats, refresh=True)
            return
        if force or time.time() - self._printed >= self.every_s:
            self._printed = time.time()
            pct = 100.0 * n / max(1, self.total)
            print(f"{self.desc}: {n}/{self.total} ep ({pct:.0f}%), elapsed "
                  f"{duration(time.time() - self.t0)}, {stats}", file=sys.stderr, flush=True)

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
