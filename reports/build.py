"""Entry point: MLflow experiment → tables, figures, claims, ``report.md`` and
``report.pdf`` (``python -m reports.build --experiment NAME``; ``harness report``)."""

from __future__ import annotations

import argparse
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

import matplotlib
import pandas as pd
import yaml
from matplotlib.backends.backend_pdf import PdfPages

from reports import aggregates, metrics, validation
from reports.claims import claims_table
from reports.fetch import GridData, fetch_grid
from reports.figures import (
    PDF_METADATA,
    PNG_METADATA,
    RC,
    Curve,
    curves_figure,
    health_figure,
    table_pages,
    text_page,
)
from reports.health import (
    RunHealth,
    add_run_counts,
    grid_health,
    health_series,
    health_table,
    leave_out_unhealthy,
    unhealthy_ids,
)
from reports.tables import (
    ALGOS,
    LABELS,
    REWARDS,
    STRATEGIES,
    Table,
    aggregate,
    eval_table,
    excluded_table,
    run_metrics,
    runs_table,
    table4,
    table5,
    to_markdown,
    write_table,
)


def default_tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI``, else ``sqlite:///$HARNESS_HOME/mlflow.db`` (HARNESS_HOME
    defaults to ``./runs``), as in ``docs/mlflow_schema.md``."""
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    home = Path(os.environ.get("HARNESS_HOME", "runs")).resolve()
    return f"sqlite:///{home / 'mlflow.db'}"


def _curve(data: GridData, per_run: pd.DataFrame, agg: pd.DataFrame, key: tuple[str, ...],
           label: str) -> Curve:
    sel = per_run[(per_run["algo"] == key[0]) & (per_run["strategy"] == key[1])
                  & (per_run["reward"] == key[2])].sort_values("seed")
    rets = [data.episodes[r]["return"].to_numpy(dtype=float) for r in sel["run_id"]]
    if key not in agg.index:
        return Curve(label, rets)
    row = agg.loc[key]
    return Curve(label, rets, float(row["conv_episode"]), int(row["n_converged"]))


def _figures(data: GridData, per_run: pd.DataFrame, agg: pd.DataFrame,
             window: int | None, health: dict[str, RunHealth]) -> dict[str, object]:
    fig9 = {a: [_curve(data, per_run, agg, (a, s, "all"), s) for s in STRATEGIES]
            for a in ALGOS}
    fig10 = {a: [_curve(data, per_run, agg, (a, "dynamic", r), LABELS[r]) for r in REWARDS]
             for a in ALGOS}
    return {
        "fig9": curves_figure("Figure 9: random vs dynamic action selection (reward all)",
                              fig9, window),
        "fig10": curves_figure("Figure 10: reward subsets (strategy dynamic)", fig10,
                               window),
        "health": health_figure("Learner health per configuration (every run judged; "
                                "dashed: unhealthy, dotted line: first broken rule)",
                                health_series(data, health), window),
    }


def _health_line(health: dict[str, RunHealth], excluded: int | None) -> list[str]:
    """The title page's health lines; ``excluded``: runs left out, None: not excluding."""
    bad = len(unhealthy_ids(health))
    tagged = sum(h.source == "tag" for h in health.values())
    how = (f"{excluded} left out of tables and claims (--exclude-unhealthy)"
           if excluded is not None else "included in tables and claims")
    return [f"health:            {bad} of {len(health)} runs unhealthy, {how}",
            f"                   verdicts: {tagged} from run tags, {len(health) - tagged} "
            "recomputed (docs/health.md)"]


def _summary(data: GridData, grid_name: str, commit: str | None, profile: str | None,
             window: int | None, health: list[str]) -> list[str]:
    runs = data.runs
    status = runs["status"].value_counts()
    profiles = profile or ", ".join(sorted(set(runs["profile"]) - {""})) or "unknown"
    commits = ", ".join(sorted(set(data.used["git_commit"]) - {""})) or "unknown"
    last = int(data.used["end_time"].max())
    date = datetime.fromtimestamp(last / 1000, tz=UTC).strftime("%Y-%m-%d %H:%M UTC")
    n = lambda s: int(status.get(s, 0))  # noqa: E731
    return [
        f"grid (experiment): {grid_name}", f"profile:           {profiles}",
        f"report commit:     {commit or 'not given'}",
        f"runs' code commit: {commits}", f"data as of:        {date} (latest run end)",
        f"runs:              {len(runs)} in MLflow, {len(data.used)} aggregated",
        f"                   {n('FINISHED')} finished, {n('FAILED')} failed, "
        f"{n('RUNNING') + n('SCHEDULED')} unfinished, {n('KILLED')} killed",
        f"left out:          {len(data.excluded)} (listed at the end)", *health,
        "success:           share of training episodes with return > 0 (paper)",
        "reached:           share of training episodes in which the end-effector came",
        "                   within the target radius (4 cm) at some step",
        f"smoothing window:  {window or 'max(5, episodes // 50)'} episodes (moving average)",
        f"intervals:         95 % percentile bootstrap over seeds, "
        f"{metrics.N_RESAMPLES} resamples, seed {metrics.BOOTSTRAP_SEED}",
    ]


def _markdown(grid_name: str, summary: list[str], tables: list[Table]) -> str:
    parts = [f"# Report: {grid_name}", "", "```", *summary, "```", ""]
    for t in tables[:2]:
        parts += [to_markdown(t)]
    parts += ["![Figure 9](fig9.png)", "", "![Figure 10](fig10.png)", ""]
    parts += [to_markdown(t) for t in tables[2:]]
    parts += ["![Learner health](health.png)", ""]
    return "\n".join(parts)


def build_report(grid_name: str, tracking_uri: str, out_dir: Path, *,
                 cache_dir: Path | None = None, commit: str | None = None,
                 profile: str | None = None, window: int | None = None,
                 exclude_unhealthy: bool = False) -> Path:
    """Build the report of experiment ``grid_name`` into ``out_dir`` and return the path
    of ``report.pdf``.

    Writes Table 4, Table 5, the claims, the greedy evaluation and the run lists as
    ``.md``/``.tex``/``.csv``; Figures 9 and 10 as PNG and PDF; ``report.md`` and
    ``report.pdf``. ``cache_dir`` (default ``out_dir/.cache``) caches the curves of
    FINISHED runs; ``window`` overrides the smoothing window. The health page (table and
    ``health.{png,pdf}``) judges every FINISHED run; ``exclude_unhealthy`` leaves
    the unhealthy ones out of the tables, claims and Figures 9-10. Raises ``ValueError``
    when the experiment is missing or has no FINISHED run with episodes (with
    ``exclude_unhealthy``: no healthy one)."""
    out_dir = Path(out_dir)
    data = fetch_grid(grid_name, tracking_uri, Path(cache_dir or out_dir / ".cache"))
    if data.used.empty:
        listed = ", ".join(f"{r.run_name} ({r.status})" for r in data.runs.itertuples())
        raise ValueError(f"experiment {grid_name!r} has no FINISHED run to report"
                         + (f"; runs: {listed}" if listed else ""))
    health = grid_health(data)
    htable = health_table(data, health)
    excluded = leave_out_unhealthy(data, health) if exclude_unhealthy else None
    if data.used.empty:
        raise ValueError(f"every FINISHED run of {grid_name!r} is unhealthy: nothing to "
                         "aggregate with --exclude-unhealthy")
    out_dir.mkdir(parents=True, exist_ok=True)
    per_run = run_metrics(data, window)
    agg = aggregate(per_run)
    claims = claims_table(per_run)
    add_run_counts(claims, per_run, data, health, exclude_unhealthy)
    tables = [table4(agg), table5(agg), claims, eval_table(agg),
              runs_table(data, per_run), excluded_table(data), htable]
    for t in tables:
        write_table(t, out_dir)
    extra = aggregates.report_tables(data, per_run)  # few-seeds aggregates, axis tables
    for t in extra:
        write_table(t, out_dir)
    summary = _summary(data, grid_name, commit, profile, window,
                       _health_line(health, excluded))
    with matplotlib.rc_context(RC):  # ours vs SB3, only where the grid has sb3-* runs
        val_md, val_pages = validation.page(data, out_dir, window)
    (out_dir / "report.md").write_text(_markdown(grid_name, summary, tables)
                                       + "".join("\n" + to_markdown(t) for t in extra)
                                       + val_md)
    pdf_path = out_dir / "report.pdf"
    with matplotlib.rc_context(RC):
        figs = _figures(data, per_run, agg, window, health)
        for name, fig in figs.items():
            fig.savefig(out_dir / f"{name}.png", dpi=110, metadata=PNG_METADATA)
            fig.savefig(out_dir / f"{name}.pdf", metadata=PDF_METADATA)
        with PdfPages(pdf_path, metadata=PDF_METADATA) as pdf:
            pdf.savefig(text_page(f"UR5 DRL ablation report: {grid_name}", summary))
            for page in [*table_pages(tables[0]), *table_pages(tables[1]), figs["fig9"],
                         figs["fig10"], *table_pages(tables[2]),
                         *table_pages(tables[3]), *table_pages(tables[4]),
                         *table_pages(tables[5]), *table_pages(tables[6]),
                         figs["health"]]:
                pdf.savefig(page)
            for page in [*aggregates.pdf_pages(extra), *val_pages]:
                pdf.savefig(page)
    return pdf_path


def main(argv: list[str] | None = None) -> int:
    """CLI: ``python -m reports.build --experiment NAME [--tracking-uri URI] [--out DIR]
    [--exclude-unhealthy]`` (or ``--grid FILE`` to take the name from a grid YAML).
    Exit 2 on a missing experiment or one with no finished run."""
    ap = argparse.ArgumentParser(prog="python -m reports.build", description=__doc__)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--experiment", help="MLflow experiment (the grid's name)")
    src.add_argument("--grid", type=Path, help="grid YAML whose `name:` is the experiment")
    ap.add_argument("--tracking-uri", default=None, help="default: as in mlflow_schema.md")
    ap.add_argument("--out", type=Path, default=None, help="default: reports/<name>")
    ap.add_argument("--cache-dir", type=Path, default=None, help="default: OUT/.cache")
    ap.add_argument("--commit", default=None, help="commit shown on the title page")
    ap.add_argument("--profile", default=None, help="profile shown on the title page")
    ap.add_argument("--window", type=int, default=None, help="moving-average window")
    ap.add_argument("--exclude-unhealthy", action="store_true",
                    help="leave unhealthy runs out of tables and claims (docs/health.md)")
    args = ap.parse_args(argv)
    name = args.experiment or str(yaml.safe_load(args.grid.read_text())["name"])
    try:
        pdf = build_report(name, args.tracking_uri or default_tracking_uri(),
                           args.out or Path("reports") / name, cache_dir=args.cache_dir,
                           commit=args.commit, profile=args.profile, window=args.window,
                           exclude_unhealthy=args.exclude_unhealthy)
    except ValueError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 2
    print(pdf)
    return 0


if __name__ == "__main__":
    sys.exit(main())
