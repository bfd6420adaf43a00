"""A study's runs before they finish: their episode metrics from MLflow, in blocks.

A long population (the paper's schedule whole: 5000 episodes) may not finish inside the
sitting that runs it, and its checkpoint lives in ``runs/``, which a sitting may not
keep. What it has logged so far is still evidence: this writes every run's ``episode/*``
history (any status, read from the metric history, not from the artifacts a run writes
only when it ends) to ``curves.csv``, and block means (return, success, reached, the
blend rate) as the ``blocks`` table (``.csv``, ``.md``, ``.tex``). Nothing is aggregated
over seeds or checked against the paper: that is the report's, on finished runs.

    python -m reports.partial EXPERIMENT --out DIR [--block 500] [--tracking-uri URI]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from harness.contract import EPISODE_METRIC_NAMES
from harness.store.client import client as store_client
from reports.fetch import list_runs
from reports.tables import Table, fmt, write_table

KEYS = ("return", "success", "reached", "rate", "length")


def episodes(experiment: str, tracking_uri: str | None = None) -> pd.DataFrame:
    """One row per logged episode of every tagged run of ``experiment``: run_name,
    status, episode, and the :data:`KEYS` (NaN where a run does not log one)."""
    mlflow = store_client(tracking_uri)
    frames = []
    for run in list_runs(mlflow, experiment).itertuples():
        if run.note == "missing algo/strategy/reward/seed tags":
            continue
        cols = {}
        for key in KEYS:
            hist = mlflow.get_metric_history(run.run_id, EPISODE_METRIC_NAMES[key])
            cols[key] = pd.Series({m.step: m.value for m in hist}, dtype=float)
        frame = pd.DataFrame(cols).rename_axis("episode").reset_index()
        frame.insert(0, "status", run.status)
        frame.insert(0, "run_name", run.run_name)
        frames.append(frame)
    if not frames:
        raise ValueError(f"experiment {experiment!r} has no tagged runs")
    return pd.concat(frames, ignore_index=True)


def blocks(rows: pd.DataFrame, size: int = 500) -> pd.DataFrame:
    """Means of each run's episodes ``[1, size]``, ``[size + 1, 2 size]``, …; success and
    reached in % of the block's episodes; ``episodes`` the block's logged count."""
    first = (rows["episode"] - 1) // size * size + 1
    grouped = rows.assign(first=first).groupby(["run_name", "first"], sort=True)
    out = grouped.agg(episodes=("episode", "size"), last=("episode", "max"),
                      **{k: (k, "mean") for k in ("return", "success", "reached", "rate")})
    out[["success", "reached"]] *= 100.0
    return out.reset_index()


def table(rows: pd.DataFrame, experiment: str, size: int = 500) -> Table:
    """The block means as a report table (``blocks.csv`` / ``.md`` / ``.tex``)."""
    data = blocks(rows, size)
    shown = pd.DataFrame({
        "run": data["run_name"], "episodes": [f"{a}–{b}" for a, b in zip(
            data["first"], data["last"], strict=True)],
        "return": data["return"].map(fmt), "success %": data["success"].map(fmt),
        "reached %": data["reached"].map(fmt), "blend rate": data["rate"].map(
            lambda x: fmt(x, 2))})
    status = rows.groupby("run_name")["status"].first()
    counts = rows.groupby("run_name").size()
    runs = "; ".join(f"{n}: {status[n]}, {counts[n]} episodes" for n in status.index)
    caption = (f"{experiment}: episode means in blocks of {size}, runs of any status "
               f"({runs}); success and reached in % of the block's episodes")
    return Table("blocks", caption, data, shown)


def main(argv: list[str] | None = None) -> int:
    """Write ``curves.csv`` and the ``blocks`` table for an experiment."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--block", type=int, default=500)
    parser.add_argument("--tracking-uri", default=None)
    args = parser.parse_args(argv)
    rows = episodes(args.experiment, args.tracking_uri)
    args.out.mkdir(parents=True, exist_ok=True)
    rows.to_csv(args.out / "curves.csv", index=False, float_format="%.6g",
                lineterminator="\n")
    write_table(table(rows, args.experiment, args.block), args.out)
    print(f"partial: {rows['run_name'].nunique()} runs, {len(rows)} episodes -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
