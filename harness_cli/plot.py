"""``harness plot``: draw one logged metric of a grid's FINISHED runs, grouped by an axis
(the core: :mod:`reports.plot`)."""

from __future__ import annotations

import argparse
import re
import textwrap
from pathlib import Path
from typing import Any

from harness.contract import short
from harness_cli.common import Help, Refused, epilog, existing_store, fail

DESCRIPTION = ("Draw a logged per-episode or evaluation metric (episode/return, "
               "eval/return, episode/success, ...) of a grid's FINISHED runs from the "
               "store, one line per value of a grid axis: the interquartile mean (IQM) "
               "over the runs with a 95 % stratified bootstrap band (each configuration's "
               "runs resampled on their own; docs/report.md, harness plot).")
EXAMPLES = """examples:
  harness plot ablations/standard.yaml episode/return --by algo --where strategy=dynamic
  harness plot ablations/standard.yaml eval/reached_rate --by reward --out fig.pdf
  harness plot ablations/standard.yaml eval/return --by seed --where run=3ebb203d"""


def default_out(grid_name: str, metric: str, axis: str) -> Path:
    """``reports/<grid>/plot_<metric>_by_<axis>.png`` (``/`` and odd characters → ``_``)."""
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", f"plot_{metric}_by_{axis}")
    return Path("reports") / grid_name / f"{slug}.png"


#: the per-episode columns the report does not read (``reports.fetch.EPISODE_COLUMNS``
#: leaves them out), so not metrics one can plot
_NOT_READ = frozenset({"length"})
RUN_AXIS = "run"  # --where run=ID: not an axis, one run (by any id form harness prints)


def known_metrics() -> list[str]:
    """The metrics one can plot (``reports.plot.METRICS``, sorted), from
    :mod:`harness.contract` alone: ``reports.plot`` imports pandas, MLflow and matplotlib
    (seconds) and a mistyped metric is refused without them (tests/test_cli_output.py
    checks the two lists are the same)."""
    from harness.contract import EPISODE_METRIC_NAMES, EVAL_COLUMNS, EVAL_PREFIX

    return sorted([name for c, name in EPISODE_METRIC_NAMES.items() if c not in _NOT_READ]
                  + [f"{EVAL_PREFIX}{c}" for c in EVAL_COLUMNS[1:]])


def split_where(where: list[str]) -> tuple[list[str], list[str]]:
    """``--where`` as its ``run=ID`` values and the axis selections (the rest)."""
    runs, axes = [], []
    for text in where:
        key, sep, value = text.partition("=")
        if sep and key.strip() == RUN_AXIS:
            runs.append(value.strip())
        else:
            axes.append(text)
    return runs, axes


def precheck(grid: Any, metric: str, axis: str, where: list[str], smooth: int | None,
             out: Path) -> str | None:
    """The refusal ``reports.plot.check_args`` would give, word for word, in the same
    order, without importing it; None where it gives none (it is asked after, still)."""
    from harness.grids.grid import GridError
    from harness.grids.selection import parse_selection

    known = known_metrics()
    if metric not in known:
        return f"unknown metric {metric[:60]!r}; one of: {', '.join(known)}"
    if axis not in grid.axes.names:
        return (f"--by {axis[:60]}: not an axis of grid {grid.name} "
                f"({', '.join(grid.axes.names)})")
    if smooth is not None and smooth < 1:
        return f"--smooth {smooth}: must be at least 1"
    if out.suffix.lower() not in (".png", ".pdf"):
        return f"--out {str(out)[:80]}: the file must end in .png or .pdf"
    try:
        parse_selection(grid, (), where)
    except GridError as exc:
        return str(exc)
    return None


def _store_refusal(grid: Any, uri: str, where: list[str]) -> str | None:
    """The refusal ``reports.plot.plot_data`` would give for a grid that never ran in the
    store or has no FINISHED run there, read from a local sqlite store without MLflow;
    None where there is none (or the store is not such a file: MLflow is asked)."""
    from harness_cli.lookup import experiment_exists, finished_runs

    if experiment_exists(uri, grid.name) is False:
        return (f"no MLflow experiment named {grid.name!r} (grid {grid.name} has not run "
                "in this store)")
    if finished_runs(uri, grid.name) == 0:
        return (f"grid {grid.name} has no FINISHED run"
                + (" in the selection " + " ".join(f"--where {w}" for w in where)
                   if where else "") + " in the store")
    return None


def _run_ids(uri: str, experiment: str, refs: list[str]) -> list[str]:
    """The full id of each ``--where run=`` reference, in the grid's experiment (any form
    ``harness replay`` takes); :class:`harness_cli.common.Refused` for a reference of no
    run or of several."""
    from harness_cli.lookup import resolve_run

    ids = [resolve_run(uri, ref, experiment) for ref in refs]
    if None in ids:  # not a local sqlite store: MLflow answers (torch comes with it)
        from harness.store.tracking import client
        from harness.training.policy_io import PolicyError
        from harness.training.policy_replay import find_run

        try:
            ids = [find_run(client(uri), ref, experiment).info.run_id for ref in refs]
        except PolicyError as exc:
            raise Refused(str(exc)) from None
    return [i for i in ids if i is not None]


def _only(data: Any, refs: list[str], ids: list[str]) -> Any:
    """``data`` with every run but ``ids`` left out (a note in ``runs``); a
    :class:`harness_cli.common.Refused` for a run the grid's figures leave out (not
    FINISHED, a later run of its configuration, not one of the grid's)."""
    import dataclasses

    runs = data.runs.set_index("run_id", drop=False)
    for ref, run_id in zip(refs, ids, strict=True):
        note = runs.at[run_id, "note"] if run_id in runs.index else "not a run of the grid"
        if note:
            name = runs.at[run_id, "run_name"] if run_id in runs.index else "?"
            raise Refused(f"--where {RUN_AXIS}={short(ref)}: run {run_id[:8]} ({name}) "
                          f"is left out of the grid's tables and plots: {note}")
    kept = data.runs.copy()
    kept.loc[~kept["run_id"].isin(ids) & (kept["note"] == ""), "note"] = (
        f"not selected by --where {RUN_AXIS}=")
    return dataclasses.replace(data, runs=kept)


def cmd_plot(args: argparse.Namespace) -> int:
    """Check the input (a one-line error, exit 2, nothing written), then draw."""
    from harness.grids.grid import GridError, load_grid

    try:  # a bad grid is refused before the report's modules are imported
        grid = load_grid(args.file)
    except GridError as exc:
        return fail(str(exc))
    refs, where = split_where(args.where)
    out = Path(args.out) if args.out else default_out(grid.name, args.metric, args.by)
    # Every check that can be made without MLflow and matplotlib comes first (< 1 s).
    refused = precheck(grid, args.metric, args.by, where, args.smooth, out)
    if refused is not None:
        return fail(refused, whole=True)  # the whole list of metrics, axes or values
    uri = existing_store(f"run the grid first (harness grid {args.file})")
    refused = _store_refusal(grid, uri, where)
    if refused is not None:
        return fail(refused)
    ids = _run_ids(uri, grid.name, refs)
    import matplotlib

    from reports.completeness import expected_runs
    from reports.fetch import fetch_grid
    from reports.figure_style import PDF_METADATA, PNG_METADATA, RC
    from reports.plot import PlotError, check_args, draw, plot_data

    try:
        check_args(grid, args.metric, args.by, where, args.smooth, out)
    except PlotError as exc:
        return fail(str(exc), whole=True)
    try:  # reports.plot.plot, with the runs of --where run= alone where it is given
        data = None
        if refs:
            try:
                data = fetch_grid(grid.name, uri, expected=expected_runs(grid))
            except ValueError as exc:  # no such experiment
                raise PlotError(f"{exc} (grid {grid.name} has not run in this store)"
                                ) from None
            data = _only(data, refs, ids)
        drawn = plot_data(grid, args.metric, args.by, uri, where, args.smooth, data=data)
    except PlotError as exc:
        return fail(str(exc))
    drawn.where = tuple(args.where)  # the title names the whole selection
    with matplotlib.rc_context(RC):
        fig = draw(drawn)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, metadata=PNG_METADATA if out.suffix.lower() == ".png"
                    else PDF_METADATA)
    groups = ", ".join(f"{g.value} ({g.n_runs} runs)" for g in drawn.groups)
    chosen = ""
    if refs:
        names = data.runs.set_index("run_id")["run_name"]
        chosen = "; runs " + ", ".join(f"{i[:8]} ({names.get(i, '?')})" for i in ids)
    print(f"plot written: {out} ({args.metric} by {args.by}: {groups}{chosen})")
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
                   "must all hold; default: every run of the grid); run=ID: only this "
                   "run (by any id harness replay takes: its run id or a prefix of it "
                   "of 8 characters or more, its name, a config-hash prefix)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="the figure, .png or .pdf (default: "
                   "reports/<grid name>/plot_<metric>_by_<axis>.png, / as _)")
    p.add_argument("--smooth", type=int, default=None, metavar="N",
                   help="moving-average window in episodes, 1 for none (default: "
                   "max(5, episodes // 50) for per-episode metrics, 1 for eval/*)")
    p.set_defaults(func=cmd_plot)
