"""The health figure: per configuration (a row) and health quantity (a column), the
median over each group of seeds (a reading, or a remedies grid's arm) with its min-max
band, each unhealthy seed's first broken rule marked, one y-range per column, and a
legend column with the configuration's full name, its runs and the rules they broke.
A line's colour is fixed by its name (an arm's own, :data:`figure_style.ARM_COLORS`), the
same in every row; lines that coincide take turns along their path."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure, FigureBase
from matplotlib.patches import Patch

from reports import health_legend, metrics
from reports.figure_style import (
    ARM_COLORS,
    MAX_POINTS,
    Rect,
    coincide,
    name_colors,
    padded,
    shared_style,
)

#: the health figure's panels: column → y label (``q_abs`` is |q_policy|)
HEALTH_PANELS = {"return": "episode return", "explore": "α (SAC) / σ (DDPG, TD3)",
                 "saturation": "saturation (share |a| > 0.99)",
                 "q_abs": "|Q| of the policy's action"}
LOG_PANELS = ("explore", "q_abs")
#: the columns whose panels share one y-range across the rows
SHARED = ("return", "saturation", "q_abs")
#: what the lines, bands and marks are (the figure's key)
KEY = ("line: median of the smoothed curves over a reading's seeds; band: their min-max; "
       "dashed: every seed unhealthy\ndotted line: the reading's earliest first broken "
       "rule, \u25b2: each seed's; colours taking turns along one path: lines that "
       "coincide")
KEY_FONT = 8.0  # points: the key, as the figure's other text (rcParams font.size)
KEY_IN = 0.5  # inches from the axes' bottom to the key's top (under the x labels)
ROW_IN = 2.1  # a row's height when alone, inches (a crowded legend's row: more)
#: a column's y-range (None: the panel's own), log or linear
Limits = dict[str, tuple[float, float, bool]]


@dataclass
class SeedSeries:
    """One seed's per-episode health curves (keys of :data:`HEALTH_PANELS`); ``flagged``
    is the first episode of its first broken rule (NaN: none known). ``group`` (e.g. the
    reading ``r_time_far=prose``; empty: from the label) is the line it is drawn in,
    ``rules`` the rules it broke (empty: from the label ``sN[-group] unhealthy: a, b``).
    ``arm``: its remedy arm (:func:`reports.remedies.remedy_of`; empty: none known), the
    line's name and colour when every seed of its group has one."""

    label: str
    episode: np.ndarray
    columns: dict[str, np.ndarray]
    unhealthy: bool = False
    flagged: float = math.nan
    group: str = ""
    rules: tuple[str, ...] = ()
    arm: str = ""


def group_and_rules(s: SeedSeries) -> tuple[str, tuple[str, ...]]:
    """A seed's group and broken rules: its fields, else read from its label (the run
    name less the configuration, ``s0-r_time_far=prose unhealthy: q_above_cap, …``)."""
    name, _, rules = s.label.partition(" unhealthy: ")
    seed, _, rest = name.partition("-")
    group = s.group or (rest if seed[:1] == "s" and seed[1:].isdigit() else name)
    return group, s.rules or tuple(r for r in rules.split(", ") if r)


def nan_smooth(y: np.ndarray, window: int) -> np.ndarray:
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


def _groups(seeds: list[SeedSeries]) -> dict[str, list[SeedSeries]]:
    """The row's lines: name → seeds. A group of seeds (a reading) is named by its arm
    when every seed of it has the same one, and by the group otherwise; known arms come
    first, in :data:`figure_style.ARM_COLORS`' order, the rest as they come."""
    by_group: dict[str, list[SeedSeries]] = {}
    for s in seeds:
        by_group.setdefault(group_and_rules(s)[0], []).append(s)
    named = {}
    for group, members in by_group.items():
        arms = {s.arm for s in members}
        arm = arms.pop() if len(arms) == 1 else ""
        named[arm if arm and arm not in named else group] = members
    order = list(ARM_COLORS)
    return dict(sorted(named.items(), key=lambda kv: order.index(kv[0])
                       if kv[0] in order else len(order)))


def health_colors(configs: list[tuple[str, list[SeedSeries]]]) -> dict[str, str]:
    """Each line name of the figure → its colour (:func:`figure_style.name_colors`):
    pass the whole grid's when drawing it in parts, so a name keeps its colour."""
    return name_colors([n for _, seeds in configs for n in _groups(seeds)])


def _stack(seeds: list[SeedSeries], col: str, window: int | None
           ) -> tuple[np.ndarray, np.ndarray]:
    """The group's episodes (cut to its shortest seed) and smoothed curves ``(seeds, n)``."""
    n = min(s.episode.size for s in seeds)
    w = metrics.default_window(n) if window is None else max(1, int(window))
    ys = [nan_smooth(s.columns.get(col, np.full(s.episode.size, np.nan))[:n], w) for s in seeds]
    return seeds[0].episode[:n], np.stack(ys)


def _range(col: str, values: list[np.ndarray]) -> tuple[float, float, bool] | None:
    """A padded min-max of the finite ``values``, log for :data:`LOG_PANELS` when they
    span more than a decade; None when there is none."""
    v = np.concatenate([x[np.isfinite(x)] for x in values]) if values else np.empty(0)
    if not v.size:
        return None
    pos = v[v > 0]
    if col in LOG_PANELS and pos.size and pos.max() > 10 * pos.min():
        return float(pos.min()) / 1.5, float(pos.max()) * 1.5, True
    return (*padded(float(v.min()), float(v.max())), False)


def health_limits(configs: list[tuple[str, list[SeedSeries]]], window: int | None = None
                  ) -> Limits:
    """One y-range per :data:`SHARED` column over every configuration (so rows
    compare); α (SAC) and σ (DDPG, TD3) are not one quantity: each panel its own."""
    out: Limits = {}
    for col in SHARED:
        lim = _range(col, [_stack(g, col, window)[1].ravel() for _, seeds in configs
                           for g in _groups(seeds).values()])
        if lim is not None:
            out[col] = lim
    return out


def _health_panel(ax: object, col: str, groups: dict[str, list[SeedSeries]],
                  window: int | None, lim: tuple[float, float, bool] | None,
                  colors: dict[str, str]) -> None:
    """One panel: per group its median over seeds (line) and min-max (band), a tick at
    the bottom at each seed's first broken rule; ``n/a`` when no seed recorded it.
    ``lim`` None: the panel's own range. Lines that coincide take turns
    (:func:`figure_style.shared_style`)."""
    lines, own = [], []
    for name, seeds in groups.items():
        x, ys = _stack(seeds, col, window)
        if not np.isfinite(ys).any():
            continue
        step = max(1, math.ceil(x.size / MAX_POINTS))
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN episode
            med, lo, hi = (np.nanmedian(ys, 0), np.nanmin(ys, 0), np.nanmax(ys, 0))
        lines.append((colors.get(name, "tab:gray"), seeds, x[::step], med[::step],
                      lo[::step], hi[::step]))
        own.append(ys.ravel())
    lim = lim if lim is not None else _range(col, own)
    turns = coincide([ln[3] for ln in lines], log=bool(lim and lim[2]))
    for (color, seeds, x, med, lo, hi), turn in zip(lines, turns, strict=True):
        ax.plot(x, med, color=color, lw=1.1,
                ls=shared_style(*turn, "--" if all(s.unhealthy for s in seeds) else "-"))
        ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
        flags = [s.flagged for s in seeds if not math.isnan(s.flagged)]
        if flags:
            ax.axvline(min(flags), color=color, ls=":", lw=0.9)
        ax.plot(flags, [0.0] * len(flags), "^", color=color, ms=4, mec="black", mew=0.4,
                transform=ax.get_xaxis_transform(), clip_on=False)
    if not lines:
        ax.text(0.5, 0.5, "n/a (not recorded)", ha="center", va="center",
                transform=ax.transAxes)
    elif lim is not None:
        if lim[2]:
            ax.set_yscale("log", nonpositive="mask")
        ax.set_ylim(lim[0], lim[1])


def _legend(ax: object, label: str, entries: list[str], under: str, colors: list[str]
            ) -> None:
    """A row's legend in ``ax`` (its column), titled with the configuration, each entry
    in its line's colour (:func:`reports.health_legend.draw_legend`'s layout)."""
    ax.axis("off")
    handles = [Patch(color=c, alpha=0.6, label=e) for c, e in zip(colors, entries,
                                                                  strict=True)]
    leg = ax.legend(handles=handles, loc="upper left", fontsize=health_legend.FONT,
                    frameon=False, title=label, title_fontsize=health_legend.TITLE_FONT,
                    alignment="left", labelspacing=health_legend.SPACING)
    ax.text(0.0, 0.0, under, transform=ax.transAxes, va="bottom",
            fontsize=health_legend.UNDER_FONT)
    ax.add_artist(leg)


def _row_text(groups: dict[str, list[SeedSeries]]) -> tuple[list[str], str]:
    """A row's legend entries and the text under them (:func:`health_legend.legend_text`:
    per group its name, runs and unhealthy runs; the rules broken, with how many runs
    broke each)."""
    counts: dict[str, int] = {}
    for s in (s for seeds in groups.values() for s in seeds):
        for r in group_and_rules(s)[1]:
            counts[r] = counts.get(r, 0) + 1
    return health_legend.legend_text(list(groups), [len(v) for v in groups.values()],
                                     [sum(s.unhealthy for s in v) for v in groups.values()],
                                     counts)


def row_heights(configs: list[tuple[str, list[SeedSeries]]], row_in: float = ROW_IN
                ) -> list[float]:
    """Each row's height in inches: ``row_in``, or more where its legend needs it (a
    row's axes take about 1/1.3 of its height: :func:`reports.health_legend.need_inches`)."""
    return [max(row_in, 1.3 * health_legend.need_inches(*_row_text(_groups(seeds))))
            for _, seeds in configs]


def health_figure(title: str, configs: list[tuple[str, list[SeedSeries]]],
                  window: int | None = None, fig: FigureBase | None = None,
                  rect: Rect | None = None, limits: Limits | None = None,
                  row_in: float = ROW_IN, colors: dict[str, str] | None = None
                  ) -> FigureBase:
    """One row per configuration, one panel per :data:`HEALTH_PANELS` column and a legend
    column: per group of seeds (a reading) the median of the smoothed curves (``window``,
    default :func:`reports.metrics.default_window`) with a min-max band, a triangle at
    each unhealthy seed's first broken rule; α/σ and |Q| on a log axis. Every row of a
    column has one y-range (``limits``, default :func:`health_limits` of ``configs``:
    pass the whole grid's when drawing it in parts); a line's colour is ``colors``'
    (default :func:`health_colors` of ``configs``: the same, when drawing in parts).

    Alone (``fig`` None): a figure 12.5 in wide, ``row_in`` (2.1) in per row, more for a
    row whose legend needs it (:func:`row_heights`), titled ``title``; drawn into
    ``rect`` of ``fig`` (a page of the PDF): untitled, the rows in those shares."""
    rows = max(1, len(configs))
    grouped = [(label, _groups(seeds)) for label, seeds in configs]
    texts = [_row_text(groups) for _, groups in grouped]
    slots = row_heights(configs, row_in) or [row_in]
    ratios = None if all(h == row_in for h in slots) else slots
    height = 1.1 + row_in * rows  # inches, when alone
    if ratios is not None:  # the axes 1/1.3 of each row's height, spaced by hspace 0.3
        cells = [h / 1.3 for h in slots]
        height = 1.65 + sum(cells) + 0.3 * sum(cells) / rows * (rows - 1)
    alone = fig is None
    if fig is None:
        fig = Figure(figsize=(12.5, height))
    limits = health_limits(configs, window) if limits is None else limits
    colors = health_colors(configs) if colors is None else colors
    left, bottom, right, top = rect or (0.05, 0.95 / height, 0.99, 1 - 0.7 / height)
    gs = fig.add_gridspec(rows, len(HEALTH_PANELS) + 1, left=left, bottom=bottom,
                          right=right, top=top, wspace=0.28, hspace=0.3,
                          width_ratios=(1,) * len(HEALTH_PANELS) + (1.3,),
                          height_ratios=ratios)
    fig.text((left + right) / 2, bottom - KEY_IN / fig.get_figheight(), KEY, ha="center",
             va="top", fontsize=KEY_FONT, linespacing=1.3)  # under the x labels
    axes = gs[:, :-1].subgridspec(rows, len(HEALTH_PANELS), wspace=0.28, hspace=0.3,
                                  height_ratios=ratios
                                  ).subplots(sharex=True, squeeze=False)
    for ax, ylabel in zip(axes[0], HEALTH_PANELS.values(), strict=True):
        ax.set_title(ylabel)
    for r, ((label, groups), text) in enumerate(zip(grouped, texts, strict=True)):
        for ax, col in zip(axes[r], HEALTH_PANELS, strict=True):
            _health_panel(ax, col, groups, window, limits.get(col), colors)
        _legend(fig.add_subplot(gs[r, -1]), label, *text,
                [colors.get(n, "tab:gray") for n in groups])
    if not configs:
        axes[0][0].text(0.5, 0.5, "n/a (no finished runs)", ha="center", va="center",
                        transform=axes[0][0].transAxes)
    for ax in axes[-1]:
        ax.set_xlabel("episode")
    if alone:
        fig.suptitle(title, y=1 - 0.12 / height, va="top")
    return fig
