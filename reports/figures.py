"""Figures 9 and 10 (smoothed return curves, IQM over seeds with a bootstrap band, the
paper's levels and convergence episodes marked) and the health figure, drawn alone
(PNG/PDF files) or into an area of a PDF page (:mod:`reports.pdf`). Only
``matplotlib.figure.Figure`` is used (no pyplot, no global backend): rendering is
headless and Agg-based; :data:`RC` pins the settings that keep the output reproducible.
Legends sit outside the data (a row under the panels), and panels of one quantity share
one y-range. The health figure is :mod:`reports.health_figure` (re-exported here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure, FigureBase
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from reports import metrics
from reports.figure_style import (  # noqa: F401 (re-exported: the report's figure API)
    COLORS,
    MAX_POINTS,
    PDF_METADATA,
    PNG_METADATA,
    RC,
    Rect,
    padded,
)
from reports.health_figure import (  # noqa: F401 (re-exported)
    HEALTH_PANELS,
    SeedSeries,
    health_figure,
    health_limits,
)
from reports.tables import LABELS, REWARDS, STRATEGIES, load_paper

BAND_RESAMPLES = 1000
BAND_TEXT = "band: 95 % bootstrap interval of the IQM over seeds"
PAPER_DASH = (0, (7, 2, 1.5, 2))  # dash-dot: the paper's level


@dataclass
class Curve:
    """One line of a panel: a configuration's per-seed return curves."""

    label: str
    returns: list[np.ndarray]
    conv_episode: float = math.nan
    n_converged: int = 0
    #: mean collapse episode and level of the seeds that collapsed (docs/report.md)
    collapse_episode: float = math.nan
    collapse_level: float = math.nan
    n_collapsed: int = 0


def _curve_label(c: Curve) -> str:
    """A curve's legend entry: seeds, then convergence and collapse (or neither)."""
    n = len(c.returns)
    parts = [f"n={n}"]
    if not math.isnan(c.conv_episode):
        parts.append(f"conv. ~{c.conv_episode:.0f}, {c.n_converged}/{n}")
    if not math.isnan(c.collapse_episode):
        parts.append(f"collapsed at ~{c.collapse_episode:.0f} to "
                     f"{c.collapse_level:.0f}, {c.n_collapsed}/{n}")
    if len(parts) == 1:
        parts.append("not converged")
    return f"{c.label} ({'; '.join(parts)})"


def paper_marks(algo: str, label: str) -> tuple[float, float]:
    """The paper's ``(mean return, convergence episode)`` for a curve of Figure 9 (label
    a strategy: Table 4) or Figure 10 (label a reward subset's name: Table 5); NaN where
    the paper gives none (the random strategy "does not converge well") or the curve is
    not one of the paper's (e.g. the validation page's)."""
    paper, nan = load_paper(), math.nan
    rewards = {LABELS[r]: r for r in REWARDS}
    if label in STRATEGIES:
        ref, reward, strategy = paper["table4"].get(algo, {}).get(label), "all", label
    elif label in rewards:
        reward, strategy = rewards[label], "dynamic"
        ref = paper["table5"].get(algo, {}).get(reward)
    else:
        return nan, nan
    if ref is None:
        return nan, nan
    conv = paper["convergence_dynamic"].get(algo) if (strategy, reward) == (
        "dynamic", "all") else None
    return float(ref["average_reward"]), nan if conv is None else float(conv)


def curve_band(returns: list[np.ndarray], window: int | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed IQM curve over seeds and its 95 % bootstrap band.

    Seeds are cut to the shortest run, each is smoothed with
    :func:`reports.metrics.moving_average` (``window`` default:
    :func:`reports.metrics.default_window`), the smoothed curves are thinned to at most
    :data:`MAX_POINTS` points, and :func:`reports.metrics.iqm_band` gives the IQM over
    seeds per point with its percentile bootstrap interval (seeds resampled).
    Returns ``(episode, iqm, low, high)``."""
    n = min(len(r) for r in returns)
    w = metrics.default_window(n) if window is None else min(int(window), n)
    sm = np.stack([metrics.moving_average(np.asarray(r[:n], dtype=float), w)
                   for r in returns])
    step = max(1, math.ceil(sm.shape[1] / MAX_POINTS))
    idx = np.unique(np.r_[np.arange(0, sm.shape[1], step), sm.shape[1] - 1])
    est, low, high = metrics.iqm_band([sm[:, idx]], n_resamples=BAND_RESAMPLES)
    return idx + w, est, low, high


def key_legend(ax: object, handles: list, ncol: int, size: float = 6.5) -> None:
    """The marks' key in ``ax`` (an axes turned off): one legend, centred."""
    ax.axis("off")
    ax.legend(handles=handles, loc="center", ncol=ncol, fontsize=size, frameon=False)


def _marks(ax: object, color: str, x: np.ndarray, m: np.ndarray, c: Curve) -> None:
    """Our mean convergence (dashed, dot) and collapse (dotted, cross) episodes."""
    for ep, ls, marker, ms in ((c.conv_episode, "--", "o", 4),
                               (c.collapse_episode, ":", "X", 7)):
        if not math.isnan(ep):
            ax.axvline(ep, color=color, ls=ls, lw=0.9)
            ax.plot([ep], [np.interp(ep, x, m)], marker, color=color, ms=ms,
                    mec="black", mew=0.6)


def _paper(ax: object, color: str, level: float, conv: float, x_max: float, slot: int
           ) -> bool:
    """The paper's mean return (dash-dot line, its value near the right edge: the
    ``slot``-th curve's left of the one before, so close levels stay legible) and its
    convergence episode (a diamond at the top, or an arrow at the right edge with the
    episode when it lies beyond the curve); whether anything was drawn."""
    if not math.isnan(level):
        ax.axhline(level, color=color, ls=PAPER_DASH, lw=0.9, label="_paper")
        ax.annotate(f"paper {level:.0f}", (0.995 - 0.16 * slot, level), xycoords=(
                    "axes fraction", "data"), xytext=(0, 1), textcoords="offset points",
                    ha="right", va="bottom", fontsize=6, color=color)  # side by side
    if not math.isnan(conv):
        if conv <= x_max:
            ax.plot([conv], [1.0], "D", color=color, ms=5, mec="black", mew=0.6,
                    transform=ax.get_xaxis_transform(), clip_on=False, label="_paper")
        else:
            ax.annotate(f"paper conv. ~{conv:.0f} \u2192", (0.99, 0.985),
                        xycoords="axes fraction", ha="right", va="top", fontsize=6.5,
                        color=color, bbox={"fc": "white", "ec": color, "lw": 0.6,
                                           "boxstyle": "round,pad=0.2"})
    return not (math.isnan(level) and math.isnan(conv))


def curves_figure(title: str, panels: dict[str, list[Curve]], window: int | None = None,
                  fig: FigureBase | None = None, rect: Rect | None = None) -> FigureBase:
    """One panel per algorithm, all on one y-range; each curve with its band, its mean
    convergence episode marked (dashed line and dot) and its mean collapse episode
    (dotted line and a cross); the paper's mean return (dash-dot) and convergence
    episode (a diamond, or an arrow with the episode when beyond our curves) of the
    curves that are the paper's (:func:`paper_marks`). Each panel's legend (converged,
    collapsed seeds / seeds and the level) sits under it, a key of the marks under all.

    Alone (``fig`` None): a 12 × 4.7 in figure titled ``title``. Drawn into ``rect`` of
    ``fig`` (a page of the PDF): untitled, the page's caption says it."""
    alone = fig is None
    if fig is None:
        fig = Figure(figsize=(12, 4.7))
    left, bottom, right, top = rect or (0.065, 0.02, 0.99, 0.9)
    # rows: the panels, their legends, the key (on a page: smaller)
    gs = fig.add_gridspec(3, max(1, len(panels)), left=left, bottom=bottom, right=right,
                          top=top, wspace=0.18, hspace=0.32 if alone else 0.6,
                          height_ratios=(5, 0.85, 0.5) if alone else (5, 1.2, 0.55))
    bands = {algo: [(c, *curve_band(c.returns, window)) for c in curves if c.returns]
             for algo, curves in panels.items()}
    lows = [b[3].min() for bs in bands.values() for b in bs]
    highs = [b[4].max() for bs in bands.values() for b in bs]
    paper_any, data_axes = False, []
    for col, (algo, drawn) in enumerate(bands.items()):
        ax, leg = fig.add_subplot(gs[0, col]), fig.add_subplot(gs[1, col])
        data_axes.append(ax)
        ax.set_title(LABELS.get(algo, algo))
        ax.set_xlabel("episode")
        for slot, (color, (c, x, m, lo, hi)) in enumerate(zip(COLORS, drawn, strict=False)):
            ax.plot(x, m, color=color, lw=1.2, label=_curve_label(c))
            ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0)
            _marks(ax, color, x, m, c)
            level, conv = paper_marks(algo, c.label)
            paper_any |= _paper(ax, color, level, conv, float(x[-1]), slot)
            lows += [level] if not math.isnan(level) else []
            highs += [level] if not math.isnan(level) else []
        leg.axis("off")
        if drawn:
            leg.legend(*ax.get_legend_handles_labels(), loc="upper center", fontsize=6.5,
                       frameon=False)
        else:
            ax.text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                    transform=ax.transAxes)
        if col == 0:
            ax.set_ylabel("return, IQM over seeds\n(moving average)")
    for ax in data_axes if lows else ():
        ax.set_ylim(*padded(float(np.nanmin(lows)), float(np.nanmax(highs))))
    key = [Patch(color="grey", alpha=0.35, label=BAND_TEXT),
           Line2D([], [], color="black", ls="--", marker="o", ms=4, lw=0.9,
                  label="convergence episode (mean of converged seeds)"),
           Line2D([], [], color="black", ls=":", marker="X", ms=6, lw=0.9,
                  label="collapse episode (mean of collapsed seeds)")]
    if paper_any:
        key += [Line2D([], [], color="black", ls=PAPER_DASH, lw=0.9,
                       label="paper: mean return over its 5000 episodes (Tables 4, 5)"),
                Line2D([], [], color="black", ls="", marker="D", ms=5,
                       label="paper: convergence episode, \u00a75.2.1 (a box with \u2192: "
                       "beyond our episodes)")]
    key_legend(fig.add_subplot(gs[2, :]), key, ncol=3, size=6.5 if alone else 5.5)
    if alone:
        fig.suptitle(title)
    return fig

