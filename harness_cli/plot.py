"""``harness plot``: draw one logged metric of a grid's FINISHED runs, grouped by an axis
(the core: :mod:`reports.plot`)."""

from __future__ import annotations

import argparse
import re
import textwrap
from pathlib import Path
from typing import Any

from harness_cli.common import Help, epilog, existing_store, fail

DESCRIPTION = ("Draw a logged per-episode or evaluation metric (episode/return, "
               "eval/return, episode/success, ...) of a grid's FINISHED runs from the "
               "store, one line per value of a grid axis: the interquartile mean (IQM) "
               "over the runs with a 95 % stratified bootstrap band (each configuration's "
               "runs resampled on their own; docs/report.md, harness plot).")
EXAMPLES = """examples:
  harness plot ablations/standard.yaml episode/return --by algo --where strategy=dynamic
  harness plot ablations/standard.yaml eval/reached_rate --by reward --out fig.pdf"""


def default_out(grid_name: str, metric: str, axis: str) -> Path:
    """``reports/<grid>/plot_<metric>_by_<axis>.png`` (``/`` and odd characters → ``_``)."""
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", f"plot_{metric}_by_{axis}")
    return Path("reports") / grid_name / f"{slug}.png"


def cmd_plot(args: argparse.Namespace) -> int:
    """Check the input (a one-line error, exit 2, nothing written), then draw."""
    from harness.grids.grid import GridError, load_grid

    try:  # a bad grid is refused before the report's modules are imported
        grid = load_grid(args.file)
    except GridError as exc:
        return fail(str(exc))
    from reports.plot import PlotError, check_args, plot

    out = Path(args.out) if args.out else default_out(grid.name, args.metric, args.by)
    try:
        check_args(grid, args.metric, args.by, args.where, args.smooth, out)
    except PlotError as exc:
        return fail(str(exc))
    uri = existing_store(f"run the grid first (harness grid {args.file})")
    try:
        data = plot(grid, args.metric, args.by, uri, out, args.where, args.smooth)
    except PlotError as exc:
        return fail(str(exc))
    groups = ", ".join(f"{g.value} ({g.n_runs} runs)" for g in data.groups)
    print(f"plot written: {out} ({args.metric} by {args.by}: {groups})")
    return 0


def register(sub: Any) -> None:
    """Add ``plot`` to the ``harness`` parser's subcommands."""
    p = sub.add_parser("plot", help="draw a logged metric of a grid's runs, by an axis",
                       description=textwrap.fill(DESCRIPTION, 79), formatter_class=Help,
                       epilog=EXAMPLES + "\n\n" + epilog("  0  the figure was written"))
    p.add_argument("file", metavar="GRID", help="grid YAML (its name is the MLflow "
                   "experiment; its FINISHED runs are plotted)")
    p.add_argument("metric", metavar="METRIC", help="an MLflow metric key the runs log: "
                   "episode/*, loss/*, learner/* (per training episode) or eval/* (per "
                   "greedy evaluation), e.g. episode/return (docs/mlflow_schema.md)")
    p.add_argument("--by", required=True, metavar="AXIS",
                   help="grid axis whose values are the lines: algo, strategy, reward, "
                   "seed or an extra axis of the grid (required; no default)")
    p.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                   help="plot only the runs with this value on an axis (repeatable, as "
                   "for harness grid: one axis's values are alternatives, several axes "
                   "must all hold; default: every run of the grid)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="the figure, .png or .pdf (default: "
                   "reports/<grid name>/plot_<metric>_by_<axis>.png, / as _)")
    p.add_argument("--smooth", type=int, default=None, metavar="N",
                   help="moving-average window in episodes, 1 for none (default: "
                   "max(5, episodes // 50) for per-episode metrics, 1 for eval/*)")
    p.set_defaults(func=cmd_plot)
