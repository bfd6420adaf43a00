"""What the report is missing: the grid's expected configurations against the store.

A grid expands (:func:`harness.grids.grid.expand`) to configurations identified by their
config hash (the MLflow tag ``config_hash``). A configuration is *finished* when the
store holds a FINISHED run with its hash, *missing* otherwise (no run at all, or only
FAILED, KILLED or RUNNING ones). The report is *complete* when nothing is missing
(exit status 0 of ``harness report``), else :data:`EXIT_INCOMPLETE`. Unhealthy runs and
failed attempts are counted beside it, but do not make a report incomplete.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import pandas as pd

from reports.exit_codes import EXIT_INCOMPLETE
from reports.expected import Expected, expected_runs
from reports.tables import Table

# Expected and expected_runs live below the reader (reports.expected) and are named here
# too, beside what is counted against them.
__all__ = ["Completeness", "Expected", "Missing", "check", "expected_runs", "stderr_lines",
           "summary", "table"]

#: missing run names printed on stderr before "... and N more"
STDERR_NAMES = 20


@dataclass(frozen=True)
class Missing:
    """An expected configuration with no FINISHED run, and what the store has of it."""

    run_name: str
    config_hash: str
    in_store: str  # "no run", or the latest run's status (and failure reason)


@dataclass
class Completeness:
    """The grid's configurations against the store (see the module docstring)."""

    expected: int
    finished: int
    missing: list[Missing] = field(default_factory=list)
    unhealthy: list[str] = field(default_factory=list)  # run names, expected + FINISHED
    failed: int = 0  # FAILED or KILLED runs of expected configurations (any attempt)
    outside: int = 0  # FINISHED runs whose hash the grid does not expand to

    @property
    def complete(self) -> bool:
        """True when every expected configuration has a FINISHED run."""
        return not self.missing

    @property
    def exit_code(self) -> int:
        """0 when complete, :data:`EXIT_INCOMPLETE` otherwise."""
        return 0 if self.complete else EXIT_INCOMPLETE


def _state(runs: pd.DataFrame) -> str:
    if runs.empty:
        return "no run"
    last = runs.sort_values(["start_time", "run_id"], kind="mergesort").iloc[-1]
    reason = f" ({last['failure_reason']})" if last["failure_reason"] else ""
    more = f", {len(runs)} attempts" if len(runs) > 1 else ""
    return f"{last['status']}{reason}{more}"


def check(expected: Iterable[Expected], runs: pd.DataFrame,
          unhealthy: set[str] | None = None) -> Completeness:
    """Compare ``expected`` with ``runs`` (the run table of :mod:`reports.fetch`, which
    has a ``config_hash`` column); ``unhealthy``: run ids judged unhealthy."""
    expected = list(expected)
    hashes = {e.config_hash for e in expected}
    by_hash = {h: g for h, g in runs.groupby("config_hash", sort=False)} if len(runs) else {}
    empty = runs.iloc[0:0]
    done = runs[runs["status"] == "FINISHED"] if len(runs) else empty
    out = Completeness(expected=len(expected), finished=0)
    bad = unhealthy or set()
    for e in expected:
        mine = by_hash.get(e.config_hash, empty)
        fin = mine[mine["status"] == "FINISHED"]
        out.failed += int(mine["status"].isin(["FAILED", "KILLED"]).sum())
        if fin.empty:
            out.missing.append(Missing(e.run_name, e.config_hash, _state(mine)))
            continue
        out.finished += 1
        out.unhealthy += sorted(fin.loc[fin["run_id"].isin(bad), "run_name"])
    out.outside = int((~done["config_hash"].isin(hashes)).sum()) if len(done) else 0
    return out


def summary(c: Completeness | None) -> list[tuple[str, str]]:
    """The title page's completeness lines, as (key, value) pairs."""
    if c is None:
        return [("completeness", "not checked (no grid given: python -m reports.build "
                 "--grid FILE checks it)")]
    state = "complete" if c.complete else f"INCOMPLETE: {len(c.missing)} missing"
    rows = [("completeness", f"{c.finished} of {c.expected} configurations finished, "
             f"{state}")]
    extra = [f"{len(c.unhealthy)} unhealthy", f"{c.failed} failed/killed attempts"]
    if c.outside:
        extra.append(f"{c.outside} finished runs outside the grid")
    return [*rows, ("", ", ".join(extra))]


def table(c: Completeness | None) -> Table:
    """The missing configurations (run name, config hash, what the store holds); the
    caption carries the counts."""
    cols = ["Run", "Config hash", "In the store"]
    if c is None:
        caption = "Completeness: not checked (no grid given)"
        rows: list[list[str]] = []
    else:
        caption = (f"Completeness: {c.expected} configurations expected, {c.finished} "
                   f"finished, {len(c.missing)} missing")
        rows = [[m.run_name, m.config_hash, m.in_store] for m in c.missing]
    data = pd.DataFrame(rows, columns=["run_name", "config_hash", "in_store"])
    return Table("completeness", caption, data, pd.DataFrame(rows, columns=cols))


def stderr_lines(c: Completeness, limit: int = STDERR_NAMES) -> list[str]:
    """One summary line, then (when incomplete) up to ``limit`` missing run names and a
    last line counting the rest."""
    if c.complete:
        return [f"report: complete: {c.finished} of {c.expected} configurations finished"]
    lines = [f"report: incomplete: {len(c.missing)} of {c.expected} configurations "
             f"missing ({c.finished} finished); exit {EXIT_INCOMPLETE}; missing:"]
    lines += [f"  {m.run_name} ({m.config_hash}): {m.in_store}" for m in c.missing[:limit]]
    if len(c.missing) > limit:
        lines.append(f"  ... and {len(c.missing) - limit} more (completeness.md)")
    return lines
