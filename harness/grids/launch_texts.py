"""What ``harness grid`` prints and records as text: the plan table (a dry run's, or a
real grid's ``plan.txt``), the estimate of a dry run, the summary table, the one-line
refusals of a store, and how one run of the grid ended (:class:`Outcome`).

Nothing here touches the store or the pool: each function turns what the driver knows
into lines.
"""

from __future__ import annotations

import sys
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path

from harness.contract import harness_home
from harness.durations import duration
from harness.grids.grid import Grid, RunSpec
from harness.grids.planning import Planned, Population, pack

#: Where committed exports live: ``exports/<grid name>/`` of this checkout.
EXPORTS_DIR = Path(__file__).resolve().parents[2] / "exports"
HOURS_WARNING_S = 3600.0  # a dry run warns when the grid's rest takes longer here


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


def plan_text(grid: Grid, planned: list[Planned], orphans: list[str],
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


def summary_text(grid: Grid, outcomes: list[Outcome]) -> str:
    """The summary table (one row a run: status, wall time, reason) and its count line."""
    rows = [[o.spec.run_name, o.spec.config_hash, o.status,
             "-" if o.wall_s is None else f"{o.wall_s:.1f}", _reason_cell(o.reason)]
            for o in outcomes]
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    return (_table(rows, ["run", "config_hash", "status", "wall_s", "reason"])
            + f"\ngrid {grid.name}: {len(outcomes)} runs: "
            + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))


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


def estimate_text(grid: Grid, planned: list[Planned], populations: list[Population],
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
                     f"{steps:,} member-steps to do, ≈ {duration(estimate_s(costs, workers))}"
                     " alone")
    total = estimate_s([p.cost for p in populations], workers)
    lines.append(f"  grid {grid.name}: {member_steps([s.config for s in todo]):,} "
                 f"member-steps to do in {len(populations)} population(s), "
                 f"≈ {duration(total)}")
    if max_s is not None and populations:
        longest = max(populations, key=lambda p: p.cost)
        over = [p for p in populations if p.cost * MACHINE_FACTOR > max_s]
        lines.append(f"  --max-hours {max_s / 3600:g}: the longest population "
                     f"({longest.label}) ≈ {duration(longest.cost * MACHINE_FACTOR)}"
                     + (f"; {len(over)} population(s) cannot fit, even as single runs "
                        "or resumed as checkpointed" if over else
                        ": every population fits"))
    lines.append(_export_line(grid, {s.config_hash for s in every}))
    if total >= HOURS_WARNING_S:
        scale = "days" if total >= 86400 else "hours"
        lines.append(f"warning: the rest of grid {grid.name} is {scale} of work on this "
                     f"machine (≈ {duration(total)} on {workers} worker(s)); see "
                     "docs/profiles.md for a cluster or a smaller profile")
    return "\n".join(lines)


def store_error(uri: str, exc: Exception) -> int:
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


def storage_line(full: str, outcomes: list[Outcome], left: int) -> str:
    """The grid's one line for a store that refused writes: the cause, what it left and
    what to do."""
    undone = sum(o.status != "FINISHED" for o in outcomes)
    stuck = f", {left} left RUNNING (the next start marks them KILLED)" if left else ""
    return (f"{full}; {undone} of {len(outcomes)} run(s) not FINISHED{stuck}; free space "
            "(or make the store writable) and run the grid again")
