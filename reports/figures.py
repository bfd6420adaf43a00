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
    coincide,
    cycle,
    padded,
    shared_style,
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
#: a paper level's legend entry: its mean over the whole of its 5000-episode schedule
PAPER_MEAN = "paper {level:.0f} (mean over 5000 ep.)"
#: ... and where it lies off the axis, marked at the panel's edge
PAPER_OFF = "paper {level:.0f} (mean over 5000 ep.), {where} the axis"
#: a paper level is drawn on the axis when it lies within this share of our data's span
#: beyond the data; farther out it is marked at the edge (the axis is scaled to our data)
REACH = 1 / 3
EDGE_MARKERS = {"top": "^", "bottom": "v"}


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


def y_range(data_lo: float, data_hi: float, levels: list[float]) -> tuple[float, float]:
    """The panels' y-range: our data's, widened to take in a paper level that lies
    within :data:`REACH` of the data's span beyond it (a level farther out would squash
    our curves into a band: it is marked at the edge instead, :func:`_paper`)."""
    span = max(data_hi - data_lo, 1e-9)
    lo, hi = data_lo, data_hi
    for v in levels:
        if data_lo - REACH * span <= v <= data_hi + REACH * span:
            lo, hi = min(lo, v), max(hi, v)
    return padded(lo, hi)


def _paper(ax: object, color: str, level: float, conv: float, x_max: float,
           ylim: tuple[float, float] | None = None, slot: int = 0) -> list[Line2D]:
    """The paper's mean return (a dash-dot line) and convergence episode (a diamond at
    the top, when within our episodes), and their legend entries: the texts stay off the
    data, in the panel's legend row. The mean return is the paper's over its 5000
    episodes, said so in its entry (:data:`PAPER_MEAN`), not a level at any one of ours.
    A level outside ``ylim`` (the axis is scaled to our data, :func:`y_range`) is a
    triangle at the top or bottom edge in the curve's colour, the ``slot``-th from the
    right, its value in its entry (:data:`PAPER_OFF`)."""
    out = []
    if not math.isnan(level) and ylim is not None and not ylim[0] <= level <= ylim[1]:
        edge = "top" if level > ylim[1] else "bottom"
        marker = EDGE_MARKERS[edge]
        ax.plot([0.97 - 0.045 * slot], [1.0 if edge == "top" else 0.0], marker,
                color=color, ms=7, mec="black", mew=0.6, transform=ax.transAxes,
                clip_on=False, label="_paper_edge")
        out.append(Line2D([], [], color=color, ls="", marker=marker, ms=6, mec="black",
                          mew=0.6, label=PAPER_OFF.format(
                              level=level, where="above" if edge == "top" else "below")))
    elif not math.isnan(level):
        ax.axhline(level, color=color, ls=PAPER_DASH, lw=0.9, label="_paper")
        out.append(Line2D([], [], color=color, ls=PAPER_DASH, lw=0.9,
                          label=PAPER_MEAN.format(level=level)))
    if not math.isnan(conv):
        if conv <= x_max:
            ax.plot([conv], [1.0], "D", color=color, ms=5, mec="black", mew=0.6,
                    transform=ax.get_xaxis_transform(), clip_on=False, label="_paper")
            out.append(Line2D([], [], color=color, ls="", marker="D", ms=5, mec="black",
                              mew=0.6, label=f"paper: converged at ~{conv:.0f}"))
        else:
            out.append(Line2D([], [], color=color, ls="", marker=r"$\rightarrow$", ms=7,
                              label=f"paper: converged at ~{conv:.0f}, beyond our "
                              f"{x_max:.0f} episodes"))
    return out


#: a curves figure's rows in inches, alone and on a page: the panels, the x labels, one
#: legend entry (the legend row holds the most entries of a panel), the key
ALONE_IN, PAGE_IN = (3.0, 0.45, 0.13, 0.25), (1.35, 0.4, 0.11, 0.18)
LEGEND_PAD = 0.06  # inches: the legend's border above and below its entries
ALONE_PAD = (0.75, 0.1)  # inches above (the title, two lines) and below the rows, alone


def _entries(algo: str, curves: list[Curve]) -> int:
    """A panel's legend entries: its curves and their paper marks (:func:`_paper`)."""
    marks = [paper_marks(algo, c.label) for c in curves if c.returns]
    return len(marks) + sum(not math.isnan(v) for m in marks for v in m)


def _rows_in(panels: dict[str, list[Curve]], alone: bool) -> tuple[float, ...]:
    panel, xlab, entry, key = ALONE_IN if alone else PAGE_IN
    most = max((_entries(a, c) for a, c in panels.items()), default=1)
    return panel, xlab, entry * max(1, most) + LEGEND_PAD, key


def curves_height(panels: dict[str, list[Curve]], alone: bool = False) -> float:
    """The height (inches) of :func:`curves_figure`'s rows for ``panels`` (on a page:
    the area the PDF gives it, less its pads; alone: the figure's, with the title)."""
    return sum(_rows_in(panels, alone)) + (sum(ALONE_PAD) if alone else 0.0)


def curves_figure(title: str, panels: dict[str, list[Curve]], window: int | None = None,
                  fig: FigureBase | None = None, rect: Rect | None = None) -> FigureBase:
    """One panel per algorithm, all on one y-range; each curve with its band, its mean
    convergence episode marked (dashed line and dot) and its mean collapse episode
    (dotted line and a cross); the paper's mean return (dash-dot) and convergence
    episode (a diamond) of the curves that are the paper's (:func:`paper_marks`). Each
    panel's legend (converged, collapsed seeds / seeds and the level; the paper's values,
    named there, not written on the data) sits under it, a key of the marks under all.
    Curves that coincide (:func:`reports.figure_style.coincide`) take turns along their
    path, so none hides another.

    Alone (``fig`` None): a figure 12 in wide, :func:`curves_height` tall, titled
    ``title``. Drawn into ``rect`` of ``fig`` (a page of the PDF): untitled, the page's
    caption says it; an area taller than :func:`curves_height` goes to the panels."""
    alone = fig is None
    rows = _rows_in(panels, alone)
    if rect is not None:  # a page's area taller than the rows need: taller panels
        rows = (max(rows[0], (rect[3] - rect[1]) * fig.get_figheight() - sum(rows[1:])),
                *rows[1:])
    if fig is None:
        height = curves_height(panels, alone=True)
        fig = Figure(figsize=(12, height))
        rect = (0.065, ALONE_PAD[1] / height, 0.99, 1 - ALONE_PAD[0] / height)
    left, bottom, right, top = rect or (0.065, 0.02, 0.99, 0.9)
    # rows: the panels, their x labels, their legends, the key (no space between)
    gs = fig.add_gridspec(4, max(1, len(panels)), left=left, bottom=bottom, right=right,
                          top=top, wspace=0.18, hspace=0.0, height_ratios=rows)
    bands = {algo: [(c, *curve_band(c.returns, window)) for c in curves if c.returns]
             for algo, curves in panels.items()}
    lows = [float(np.nanmin(b[3])) for bs in bands.values() for b in bs]
    highs = [float(np.nanmax(b[4])) for bs in bands.values() for b in bs]
    levels = [paper_marks(a, b[0].label)[0] for a, bs in bands.items() for b in bs]
    ylim = y_range(min(lows), max(highs), [v for v in levels if not math.isnan(v)]) \
        if lows else None
    data_axes = []
    for col, (algo, drawn) in enumerate(bands.items()):
        ax, leg = fig.add_subplot(gs[0, col]), fig.add_subplot(gs[2, col])
        data_axes.append(ax)
        ax.set_title(LABELS.get(algo, algo))
        ax.set_xlabel("episode")
        marks: list[Line2D] = []
        shared = coincide([m for _, _, m, _, _ in drawn])
        off = 0  # paper levels marked at an edge so far in this panel
        for color, (c, x, m, lo, hi), turn in zip(cycle(len(drawn)), drawn, shared,
                                                  strict=False):
            ax.plot(x, m, color=color, lw=1.2, ls=shared_style(*turn),
                    label=_curve_label(c))
            ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0)
            _marks(ax, color, x, m, c)
            level, conv = paper_marks(algo, c.label)
            marks += _paper(ax, color, level, conv, float(x[-1]), ylim, off)
            off += ylim is not None and not math.isnan(level) and not (
                ylim[0] <= level <= ylim[1])
        leg.axis("off")
        if drawn:
            handles, labels = ax.get_legend_handles_labels()
            leg.legend([*handles, *marks], [*labels, *(h.get_label() for h in marks)],
                       loc="upper center", fontsize=6.5 if alone else 5.5, frameon=False,
                       labelspacing=0.25, borderaxespad=0.0)
        else:
            ax.text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                    transform=ax.transAxes)
        if col == 0:
            ax.set_ylabel("return, IQM over seeds\n(moving average)")
    for ax in data_axes if ylim is not None else ():
        ax.set_ylim(*ylim)
    key = [Patch(color="grey", alpha=0.35, label=BAND_TEXT),
           Line2D([], [], color="black", ls="--", marker="o", ms=4, lw=0.9,
                  label="convergence episode (mean of converged seeds)"),
           Line2D([], [], color="black", ls=":", marker="X", ms=6, lw=0.9,
                  label="collapse episode (mean of collapsed seeds)")]
    key_legend(fig.add_subplot(gs[3, :]), key, ncol=3, size=6.5 if alone else 5.5)
    if alone:
        fig.suptitle(title, y=1 - 0.12 / fig.get_figheight(), va="top")
    return fig
