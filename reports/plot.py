"""``harness plot``: one logged metric of a grid's FINISHED runs, grouped by a grid axis.

:func:`plot_data` reads the runs with :func:`reports.fetch.fetch_grid` (the report's one
reader; the grid is the authority on which runs are its own, by config hash), keeps the
``--where`` selection (:func:`harness.grids.selection.parse_selection`: one axis's values
are alternatives, several axes must all hold), smooths each run's curve (a causal moving
average that skips missing values) and gives, per value of the ``--by`` axis, the IQM
over its runs and a 95 % stratified bootstrap band (:func:`reports.metrics.iqm_band`:
each configuration of the group, i.e. the runs that differ only in their seed, is a
stratum resampled on its own). :func:`draw` makes the figure, :func:`plot` writes it.
Bad input is a :class:`PlotError` (one line) before anything is written.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from reports import metrics
from reports.fetch import EPISODE_METRICS, EVAL_METRICS, GridData, fetch_grid
from reports.figure_style import MAX_POINTS, PDF_METADATA, PNG_METADATA, RC, cycle
from reports.figures import BAND_RESAMPLES, BAND_TEXT, key_legend
from reports.health_figure import nan_smooth

#: the metrics one can plot: MLflow key → (frame, column); ``episode/*``, ``loss/*``
#: and ``learner/*`` are per training episode, ``eval/*`` per greedy evaluation
METRICS: dict[str, tuple[str, str]] = {
    **{k: ("episodes", c) for k, c in EPISODE_METRICS.items()},
    **{k: ("evals", c) for k, c in EVAL_METRICS.items()}}
SUFFIXES = (".png", ".pdf")
NOT_APPLICABLE = "-"  # the group of runs an axis does not apply to (sac_alpha for DDPG)
_CHUNK = 64  # episodes per bootstrap call: bounds memory, same numbers (same resamples)


class PlotError(ValueError):
    """Invalid input to ``harness plot``: an unknown metric, axis or value, or no data."""


@dataclass
class Group:
    """One value of the ``--by`` axis: its runs' IQM curve and 95 % band."""

    value: str
    episode: np.ndarray
    iqm: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n_runs: int
    n_strata: int


@dataclass
class PlotData:
    """What :func:`draw` draws: the grid, the metric, the axis and one :class:`Group`
    per value of it (in the grid's order of values)."""

    grid: str
    metric: str
    axis: str
    where: tuple[str, ...]
    window: int
    groups: list[Group]


def check_metric(metric: str) -> tuple[str, str]:
    """The (frame, column) of ``metric``, or a :class:`PlotError` listing the known ones."""
    if metric not in METRICS:
        known = ", ".join(sorted(METRICS))
        raise PlotError(f"unknown metric {metric[:60]!r}; one of: {known}")
    return METRICS[metric]


def check_axis(grid: Any, axis: str) -> None:
    """A :class:`PlotError` unless ``axis`` is an axis of ``grid``."""
    if axis not in grid.axes.names:
        raise PlotError(f"--by {axis[:60]}: not an axis of grid {grid.name} "
                        f"({', '.join(grid.axes.names)})")


def check_args(grid: Any, metric: str, axis: str, where: Sequence[str] = (),
               smooth: int | None = None, out: Path | None = None) -> Any:
    """Every check that needs no store: the metric, the axis, ``--where`` (the
    :class:`harness.grids.selection.Selection` it makes is returned), ``--smooth`` and
    the figure's suffix; a :class:`PlotError` naming the first bad one."""
    from harness.grids.grid import GridError
    from harness.grids.selection import parse_selection

    check_metric(metric)
    check_axis(grid, axis)
    if smooth is not None and smooth < 1:
        raise PlotError(f"--smooth {smooth}: must be at least 1")
    if out is not None and Path(out).suffix.lower() not in SUFFIXES:
        raise PlotError(f"--out {str(out)[:80]}: the file must end in .png or .pdf")
    try:
        return parse_selection(grid, (), list(where))
    except GridError as exc:
        raise PlotError(str(exc)) from None


def _value(spec: Any, axis: str) -> str:
    cfg = spec.config
    return str(cfg.value(axis)) if cfg.applies(axis) else NOT_APPLICABLE


def _curve(frame: Any, column: str, window: int) -> tuple[np.ndarray, np.ndarray]:
    """A run's episodes and its smoothed metric (NaN where it was not logged)."""
    if frame is None or frame.empty or column not in frame:
        return np.empty(0), np.empty(0)
    x = frame["episode"].to_numpy(dtype=float)
    return x, nan_smooth(frame[column].to_numpy(dtype=float), window)


def group_band(strata: Sequence[list[tuple[np.ndarray, np.ndarray]]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The episodes every run of every stratum logged, and the IQM over the runs with its
    95 % stratified bootstrap band there (``strata``: per configuration, its runs'
    ``(episode, value)`` curves)."""
    common = None
    for runs in strata:
        for x, _ in runs:
            common = x if common is None else np.intersect1d(common, x)
    common = np.empty(0) if common is None else common
    stacks = [np.stack([y[np.searchsorted(x, common)] for x, y in runs]) for runs in strata]
    step = max(1, -(-common.size // MAX_POINTS))
    idx = np.arange(0, common.size, step)
    parts = [metrics.iqm_band([s[:, idx[i:i + _CHUNK]] for s in stacks],
                              n_resamples=BAND_RESAMPLES)
             for i in range(0, idx.size, _CHUNK)]
    est, lo, hi = (np.concatenate([np.atleast_1d(p[k]) for p in parts]) if parts
                   else np.empty(0) for k in range(3))
    return common[idx], est, lo, hi


def plot_data(grid: Any, metric: str, axis: str, tracking_uri: str,
              where: Sequence[str] = (), smooth: int | None = None,
              data: GridData | None = None) -> PlotData:
    """Per value of ``axis``: the IQM curve of ``metric`` over the grid's FINISHED runs
    (of the ``where`` selection) and its band. ``smooth``: the moving-average window
    (None: :func:`reports.metrics.default_window` of the runs' length for per-episode
    metrics, 1 for ``eval/*``); ``data``: runs already fetched. A :class:`PlotError`
    for an unknown metric or axis, a bad ``where``, no FINISHED run or no value logged."""
    from harness.grids.grid import expand
    from reports.completeness import expected_runs

    selection = check_args(grid, metric, axis, where, smooth)
    frame_name, column = METRICS[metric]
    specs = {s.config_hash: s for s in expand(grid) if selection.keeps(s)}
    if data is None:
        try:
            data = fetch_grid(grid.name, tracking_uri, expected=expected_runs(grid))
        except ValueError as exc:  # no such experiment
            raise PlotError(f"{exc} (grid {grid.name} has not run in this store)") from None
    used = data.used[data.used["config_hash"].isin(specs)] if len(data.runs) else data.runs
    if used.empty:
        raise PlotError(f"grid {grid.name} has no FINISHED run"
                        + (" in the selection " + " ".join(f"--where {w}" for w in where)
                           if where else "") + " in the store")
    frames = {rid: getattr(data, frame_name).get(rid) for rid in used["run_id"]}
    n = max((len(f) for f in frames.values() if f is not None), default=1)
    window = smooth or (1 if frame_name == "evals" else metrics.default_window(n))
    order = [str(v) for v in grid.axes.values_of(axis)] + [NOT_APPLICABLE]
    by: dict[str, dict[tuple, list]] = {}
    for run in used.itertuples():
        spec = specs[run.config_hash]
        x, y = _curve(frames[run.run_id], column, window)
        if not np.isfinite(y).any():
            continue
        stratum = tuple(_value(spec, a) for a in grid.axes.names if a not in (axis, "seed"))
        by.setdefault(_value(spec, axis), {}).setdefault(stratum, []).append((x, y))
    if not by:
        raise PlotError(f"metric {metric} was not logged by any FINISHED run of grid "
                        f"{grid.name}" + (" in the selection" if where else ""))
    groups = []
    for value in sorted(by, key=lambda v: order.index(v) if v in order else len(order)):
        strata = list(by[value].values())
        groups.append(Group(value, *group_band(strata), sum(map(len, strata)), len(strata)))
    return PlotData(grid.name, metric, axis, tuple(where), window, groups)


def draw(pd_: PlotData) -> Figure:
    """The figure: one IQM line and band per group, a legend and a key under the data."""
    fig = Figure(figsize=(8, 5.2))
    gs = fig.add_gridspec(2, 1, height_ratios=(5, 1.1), hspace=0.3, left=0.1, right=0.98,
                          top=0.9, bottom=0.03)
    ax = fig.add_subplot(gs[0])
    for color, g in zip(cycle(len(pd_.groups)), pd_.groups, strict=False):
        ax.plot(g.episode, g.iqm, color=color, lw=1.3,
                label=f"{pd_.axis} = {g.value} ({g.n_runs} runs, {g.n_strata} "
                f"configuration{'s' * (g.n_strata != 1)})")
        ax.fill_between(g.episode, g.low, g.high, color=color, alpha=0.25, lw=0)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"{pd_.metric}, IQM over runs"
                  + (f"\n(moving average, {pd_.window} episodes)" if pd_.window > 1 else ""))
    sel = " ".join(f"--where {w}" for w in pd_.where)
    ax.set_title(f"{pd_.grid}: {pd_.metric} by {pd_.axis}" + (f" ({sel})" if sel else ""))
    band = Patch(color="grey", alpha=0.35, label=BAND_TEXT.replace("seeds", "runs")
                 + " (stratified: each configuration's runs resampled on their own)")
    key_legend(fig.add_subplot(gs[1]), [*ax.get_legend_handles_labels()[0], band], ncol=1)
    return fig


def plot(grid: Any, metric: str, axis: str, tracking_uri: str, out: Path,
         where: Sequence[str] = (), smooth: int | None = None) -> PlotData:
    """Compute (:func:`plot_data`) and write the figure to ``out`` (``.png`` or ``.pdf``,
    byte-stable: no dates); its parent folder is created only once there is a figure."""
    import matplotlib

    out = Path(out)
    check_args(grid, metric, axis, where, smooth, out)
    data = plot_data(grid, metric, axis, tracking_uri, where, smooth)
    with matplotlib.rc_context(RC):
        fig = draw(data)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, metadata=PNG_METADATA if out.suffix.lower() == ".png"
                    else PDF_METADATA)
    return data
