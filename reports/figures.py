"""Figures 9 and 10 (smoothed return curves, mean over seeds with a bootstrap band) and
the PDF pages that show tables and text. Only ``matplotlib.figure.Figure`` is used (no
pyplot, no global backend): rendering is headless and Agg-based; :data:`RC` pins the
settings that keep the output reproducible."""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from reports import metrics
from reports.tables import LABELS, Table

#: rcParams for every figure (use with ``matplotlib.rc_context(RC)``)
RC = {"svg.hashsalt": "ur5-drl-report", "pdf.fonttype": 3, "font.size": 8,
      "axes.grid": True, "grid.alpha": 0.3, "path.simplify": True}
#: metadata that would otherwise carry the current time or version-dependent strings
PDF_METADATA = {"CreationDate": None, "ModDate": None}
PNG_METADATA = {"Software": None}
A4_LANDSCAPE = (11.69, 8.27)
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


def curves_figure(title: str, panels: dict[str, list[Curve]], window: int | None = None
                  ) -> Figure:
    """One panel per algorithm; each curve with its band and its mean convergence
    episode marked (dashed line and dot, label gives converged seeds / seeds)."""
    fig = Figure(figsize=(12, 3.8))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (algo, curves) in zip(axes, panels.items(), strict=True):
        ax.set_title(LABELS.get(algo, algo))
        ax.set_xlabel("episode")
        drawn = False
        for color, c in zip(COLORS, curves, strict=False):
            if not c.returns:
                continue
            x, m, lo, hi = curve_band(c.returns, window)
            label = f"{c.label} (n={len(c.returns)}"
            label += (f", conv. ~{c.conv_episode:.0f}, {c.n_converged}/{len(c.returns)})"
                      if not math.isnan(c.conv_episode) else ", not converged)")
            ax.plot(x, m, color=color, lw=1.2, label=label)
            ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0)
            if not math.isnan(c.conv_episode):
                ax.axvline(c.conv_episode, color=color, ls="--", lw=0.9)
                ax.plot([c.conv_episode], [np.interp(c.conv_episode, x, m)], "o",
                        color=color, ms=4)
            drawn = True
        if drawn:
            ax.legend(fontsize=6.5, loc="lower right")
        else:
            ax.text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                    transform=ax.transAxes)
    axes[0].set_ylabel("episode return (moving average)")
    fig.suptitle(title)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.13, top=0.86, wspace=0.18)
    return fig


def text_page(title: str, lines: list[str]) -> Figure:
    """A landscape page with a title and lines of text (title page, notes)."""
    fig = Figure(figsize=A4_LANDSCAPE)
    fig.text(0.06, 0.92, title, fontsize=16, weight="bold", va="top")
    y = 0.84
    for line in lines:
        fig.text(0.06, y, line, fontsize=10, va="top", family="monospace")
        y -= 0.035
    return fig


def text_table(table: Table, wrap: int = 40) -> list[str]:
    """The table's display frame as fixed-width text lines (cells wrapped at ``wrap``
    characters; header, a rule, then the rows)."""
    d = table.display
    cols = [str(c) for c in d.columns]
    rows = [[str(v) for v in row] for row in d.itertuples(index=False)]
    widths = [min(wrap, max([9, *map(len, c.split()), *(len(r[i]) for r in rows)]))
              for i, c in enumerate(cols)]

    def block(cells: list[str]) -> list[str]:
        parts = [textwrap.wrap(c, w) or [""] for c, w in zip(cells, widths, strict=True)]
        return ["  ".join((p[k] if k < len(p) else "").ljust(w)
                          for p, w in zip(parts, widths, strict=True)).rstrip()
                for k in range(max(len(p) for p in parts))]

    lines = block(cols) + ["  ".join("-" * w for w in widths)]
    for r in rows:
        lines += block(r)
    return lines


def table_pages(table: Table, wrap: int = 40) -> list[Figure]:
    """The table as one or more landscape pages of fixed-width text (one text object
    per page: fast to draw, and read back by text extraction)."""
    lines = text_table(table, wrap)
    if not table.display.shape[0]:
        lines.append("(none)")
    width = max(len(x) for x in lines)
    size = min(8.0, 0.92 * A4_LANDSCAPE[0] * 72 / (0.63 * width))
    per_page = max(10, int(0.82 * A4_LANDSCAPE[1] * 72 / (1.25 * size)))
    head, body = lines[:2], lines[2:]
    chunks = [body[i:i + per_page - 2] for i in range(0, max(len(body), 1), per_page - 2)]
    figs = []
    for k, chunk in enumerate(chunks, 1):
        fig = Figure(figsize=A4_LANDSCAPE)
        suffix = f" ({k}/{len(chunks)})" if len(chunks) > 1 else ""
        fig.text(0.04, 0.95, table.caption + suffix, fontsize=12, weight="bold", va="top")
        fig.text(0.04, 0.89, "\n".join(head + chunk), fontsize=size, va="top",
                 family="monospace", linespacing=1.25)
        figs.append(fig)
    return figs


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
                  window: int | None = None) -> Figure:
    """One row per configuration, one panel per :data:`HEALTH_PANELS` column: each seed
    smoothed (``window``, default :func:`reports.metrics.default_window`), an unhealthy
    seed dashed with a dotted line at its first broken rule. α/σ and |Q| on a log axis."""
    rows = max(1, len(configs))
    fig = Figure(figsize=(12, 0.9 + 2.1 * rows))  # keep in step with ``height`` below
    axes = fig.subplots(rows, len(HEALTH_PANELS), squeeze=False, sharex=True)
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
    height = 0.9 + 2.1 * rows  # inches
    fig.suptitle(title, y=1 - 0.12 / height, va="top")
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.55 / height, top=1 - 0.7 / height,
                        wspace=0.25, hspace=0.3)
    return fig
