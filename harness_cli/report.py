"""``harness report``: rebuild the paper's tables, figures and claims from the store."""

from __future__ import annotations

import argparse
import shlex
import sys
import textwrap
from pathlib import Path
from typing import Any

from harness_cli.common import ENVIRONMENT, add_command, existing_store, fail


def cmd_report(args: argparse.Namespace) -> int:
    """Build the grid's (or the experiment's) report; its exit status (3: written but
    incomplete)."""
    from harness.grids.grid import GridError, load_grid

    if (args.file is None) == (args.experiment is None):
        return fail("give a grid FILE or --experiment NAME, one of the two")
    if args.window is not None and args.window < 1:
        return fail(f"--window: must be at least 1 (got {args.window})")
    grid = None
    if args.file is not None:
        try:  # a bad grid is refused before MLflow and the report's modules are imported
            grid = load_grid(args.file)
        except GridError as exc:
            return fail(str(exc))
    name = grid.name if grid is not None else args.experiment
    out = Path(args.out) if args.out else Path("reports") / name
    uri = existing_store(f"run the grid first (harness grid {args.file})" if grid is not None
                         else "train the experiment's runs first (harness run, harness grid)")
    from harness_cli.lookup import experiment_exists

    if experiment_exists(uri, name) is False:  # make_report's refusal, before it loads
        return fail(f"no MLflow experiment named {name!r}")
    from harness.contract import REPORT_DIR
    from harness.store.commit import git_commit
    from harness.store.grid_run import attach_report
    from reports.build import make_report
    from reports.completeness import stderr_lines
    from reports.expected import expected_runs

    try:
        report = make_report(name, uri, out, commit=git_commit(),
                             profile=grid.profile if grid is not None else None,
                             window=args.window, exclude_unhealthy=args.exclude_unhealthy,
                             expected=expected_runs(grid) if grid is not None else None,
                             command=shlex.join(["harness", *sys.argv[1:]]))
    except ValueError as exc:
        return fail(str(exc))
    if report.completeness is not None:  # None without a grid: nothing to check against
        print("\n".join(stderr_lines(report.completeness)), file=sys.stderr)
    print(f"report written: {report.pdf}")
    try:  # best effort: the report is written whatever MLflow says
        parent = attach_report(name, report.pdf, uri)
    except Exception as exc:  # noqa: BLE001 (any store error: say it, keep the exit code)
        print(f"warning: report not attached to the grid run: {type(exc).__name__}: "
              f"{exc}".splitlines()[0][:300], file=sys.stderr)
    else:
        if parent:
            print(f"report attached to grid run {parent} ({REPORT_DIR}/{report.pdf.name})")
    return report.exit_code  # 3: written but incomplete (docs/report.md)


def register(sub: Any) -> None:
    """Add ``report`` to the ``harness`` parser's subcommands."""
    from reports import EXIT_CODES  # a constant: imports nothing heavy

    report = add_command(sub, "report", "rebuild the paper's tables and figures",
                         "Rebuild the paper's tables, figures, claims and report.pdf from "
                         "the store; name the grid's configurations that have no FINISHED "
                         "run.", textwrap.fill(EXIT_CODES, 79) + "\n\n" + ENVIRONMENT,
                         fill=False)
    report.add_argument("file", nargs="?", help="grid YAML (its name is the MLflow "
                        "experiment; its configurations are checked against the store)")
    report.add_argument("--experiment", metavar="NAME",
                        help="instead of FILE: an MLflow experiment without a grid (e.g. "
                        "`harness run`'s), nothing to check completeness against")
    report.add_argument("--out", help="output folder (default reports/<grid name>)")
    report.add_argument("--window", type=int, metavar="EPISODES",
                        help="moving-average window of the convergence rule (default: "
                        "per run, docs/report.md)")
    report.add_argument("--exclude-unhealthy", action="store_true",
                        help="rebuild tables and claims without the unhealthy runs "
                        "(docs/health.md)")
    report.set_defaults(func=cmd_report)
