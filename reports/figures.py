"""Figures 9 and 10 (smoothed return curves, mean over seeds with a bootstrap band) and
the health figure, drawn alone (PNG/PDF files) or into an area of a PDF page
(:mod:`reports.pdf`). Only ``matplotlib.figure.Figure`` is used (no
pyplot, no global backend): rendering is headless and Agg-based; :data:`RC` pins the
settings that keep the output reproducible."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure, FigureBase

from reports import metrics
from reports.tables import LABELS

#: rcParams for every figure (use with ``matplotlib.rc_context(RC)``)
RC = {"svg.hashsalt": "ur5-drl-report", "pdf.fonttype": 3, "font.size": 8,
      "axes.grid": True, "grid.alpha": 0.3, "path.simplify": True}
#: metadata that would otherwise carry the current time or version-dependent strings
PDF_METADATA = {"CreationDate": None, "ModDate": None}
PNG_METADATA = {"Software": None}
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
MAX_POINTS = 500
BAND_RESAMPLES = 1000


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


def curve_band(returns: list[np.ndarray], window: int | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed mean curve over seeds and its 95 % bootstrap band.

    Seeds are cut to the shortest run, each is smoothed with
    :func:`reports.metrics.moving_average` (``window`` default:
    :func:`reports.metrics.default_window`), and the smoothed curves are thinned to at
    most :data:`MAX_POINTS` points. Returns ``(episode, mean, low, high)``."""
    n = min(len(r) for r in returns)
    w = metrics.default_window(n) if window is None else min(int(window), n)
    sm = np.stack([metrics.moving_average(np.asarray(r[:n], dtype=float), w)
                   for r in returns])
    step = max(1, math.ceil(sm.shape[1] / MAX_POINTS))
    idx = np.unique(np.r_[np.arange(0, sm.shape[1], step), sm.shape[1] - 1])
    mean, low, high = metrics.bootstrap_ci([sm[:, idx]], n_resamples=BAND_RESAMPLES)
    return idx + w, mean, low, high


#: a figure's area on its figure: (left, bottom, right, top) in figure fractions
Rect = tuple[float, float, float, float]


def _axes(fig: FigureBase, rect: Rect, rows: int, cols: int, *, wspace: float,
          hspace: float = 0.2, sharex: bool = False) -> np.ndarray:
    """A rows × cols grid of axes filling ``rect`` of ``fig``."""
    gs = fig.add_gridspec(rows, cols, left=rect[0], bottom=rect[1], right=rect[2],
                          top=rect[3], wspace=wspace, hspace=hspace)
    return gs.subplots(sharex=sharex, squeeze=False)


def curves_figure(title: str, panels: dict[str, list[Curve]], window: int | None = None,
                  fig: FigureBase | None = None, rect: Rect | None = None) -> FigureBase:
    """One panel per algorithm; each curve with its band, its mean convergence episode
    marked (dashed line and dot) and its mean collapse episode (dotted line and a
    cross); the label gives converged (collapsed) seeds / seeds and the level.

    Alone (``fig`` None): a 12 × 3.8 in figure titled ``title``. Drawn into ``rect`` of
    ``fig`` (a page of the PDF): untitled, the page's caption says it."""
    alone = fig is None
    if fig is None:
        fig = Figure(figsize=(12, 3.8))
    axes = _axes(fig, rect or (0.06, 0.13, 0.99, 0.86), 1, len(panels), wspace=0.18)[0]
    for ax, (algo, curves) in zip(axes, panels.items(), strict=True):
        ax.set_title(LABELS.get(algo, algo))
        ax.set_xlabel("episode")
        drawn = False
        for color, c in zip(COLORS, curves, strict=False):
            if not c.returns:
                continue
            x, m, lo, hi = curve_band(c.returns, window)
            ax.plot(x, m, color=color, lw=1.2, label=_curve_label(c))
            ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0)
            for ep, ls, marker, ms in ((c.conv_episode, "--", "o", 4),
                                       (c.collapse_episode, ":", "X", 7)):
                if not math.isnan(ep):
                    ax.axvline(ep, color=color, ls=ls, lw=0.9)
                    ax.plot([ep], [np.interp(ep, x, m)], marker, color=color, ms=ms,
                            mec="black", mew=0.6)
            drawn = True
        if drawn:
            ax.legend(fontsize=6.5, loc="best")  # not over a collapse marker
        else:
            ax.text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                    transform=ax.transAxes)
    axes[0].set_ylabel("episode return (moving average)")
    if alone:
        fig.suptitle(title)
    return fig


#: the health figure's panels: column → y label (``q_abs`` is |q_policy|)
HEALTH_PANELS = {"return": "episode return", "explore": "α (SAC) / σ (DDPG, TD3)",
                 "saturation": "saturation (share |a| > 0.99)",
                 "q_abs": "|Q| of the policy's action"}
LOG_PANELS = ("explore", "q_abs")


@dataclass
class SeedSeries:
    """One seed's per-episode health curves (keys of :data:`HEALTH_PANELS`); ``flagged``
    is the first episode of its first broken rule (NaN: none known)."""

    label: str
    episode: np.ndarray
    columns: dict[str, np.ndarray]
    unhealthy: bool = False
    flagged: float = math.nan


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Causal moving average that skips NaN (mean of the values present in the window)."""
    v = np.asarray(y, dtype=float)
    ok = ~np.isnan(v)
    c = np.concatenate(([0.0], np.cumsum(np.where(ok, v, 0.0))))
    k = np.concatenate(([0], np.cumsum(ok)))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(idx - window, 0)
    n = k[idx] - k[lo]
    with np.errstate(all="ignore"):
        return np.where(n > 0, (c[idx] - c[lo]) / np.maximum(n, 1), np.nan)


def _health_panel(ax: object, col: str, seeds: list[SeedSeries], window: int | None
                  ) -> None:
    """One panel: each seed's smoothed curve of ``col``; log scale for :data:`LOG_PANELS`
    when the values span more than a decade; ``n/a`` when no seed recorded it."""
    drawn: list[np.ndarray] = []
    for color, s in zip(COLORS * (1 + len(seeds) // len(COLORS)), seeds, strict=False):
        y = s.columns.get(col, np.full(s.episode.size, np.nan))
        n = s.episode.size
        w = metrics.default_window(n) if window is None else max(1, int(window))
        sm = _smooth(y, w)
        step = max(1, math.ceil(n / MAX_POINTS))
        ax.plot(s.episode[::step], sm[::step], color=color, lw=1.0,
                ls="--" if s.unhealthy else "-", label=s.label)
        if not math.isnan(s.flagged):
            ax.axvline(s.flagged, color=color, ls=":", lw=0.9)
        drawn.append(sm[np.isfinite(sm)])
    vals = np.concatenate(drawn) if drawn else np.empty(0)
    if not vals.size:
        ax.text(0.5, 0.5, "n/a (not recorded)", ha="center", va="center",
                transform=ax.transAxes)
        return
    pos = vals[vals > 0]
    if col in LOG_PANELS and pos.size and pos.max() > 10 * pos.min():
        ax.set_yscale("log", nonpositive="mask")


def health_figure(title: str, configs: list[tuple[str, list[SeedSeries]]],
                  window: int | None = None, fig: FigureBase | None = None,
                  rect: Rect | None = None) -> FigureBase:
    """One row per configuration, one panel per :data:`HEALTH_PANELS` column: each seed
    smoothed (``window``, default :func:`reports.metrics.default_window`), an unhealthy
    seed dashed with a dotted line at its first broken rule. α/σ and |Q| on a log axis.

    Alone (``fig`` None): a figure 12 in wide, 2.1 in per row, titled ``title``; drawn
    into ``rect`` of ``fig`` (a page of the PDF): untitled."""
    rows = max(1, len(configs))
    height = 0.9 + 2.1 * rows  # inches, when alone
    alone = fig is None
    if fig is None:
        fig = Figure(figsize=(12, height))
    axes = _axes(fig, rect or (0.08, 0.55 / height, 0.99, 1 - 0.7 / height), rows,
                 len(HEALTH_PANELS), wspace=0.25, hspace=0.3, sharex=True)
    for ax, ylabel in zip(axes[0], HEALTH_PANELS.values(), strict=True):
        ax.set_title(ylabel)
    for r, (label, seeds) in enumerate(configs):
        for ax, col in zip(axes[r], HEALTH_PANELS, strict=True):
            _health_panel(ax, col, seeds, window)
        axes[r][0].set_ylabel(f"{label}\n(moving average)", fontsize=7)
        axes[r][0].legend(fontsize=5.5, loc="best")
    if not configs:
        axes[0][0].text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                        transform=axes[0][0].transAxes)
    for ax in axes[-1]:
        ax.set_xlabel("episode")
    if alone:
        fig.suptitle(title, y=1 - 0.12 / height, va="top")
    return fig
