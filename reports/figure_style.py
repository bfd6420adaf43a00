"""What every figure of the report shares: the rcParams and metadata that keep the
output reproducible, the colours (one per remedy arm, fixed by its name), the thinning of
long curves, a padded range, and the style that keeps coinciding lines visible."""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

#: rcParams for every figure (use with ``matplotlib.rc_context(RC)``)
RC = {"svg.hashsalt": "ur5-drl-report", "pdf.fonttype": 3, "font.size": 8,
      "axes.grid": True, "grid.alpha": 0.3, "path.simplify": True}
#: metadata that would otherwise carry the current time or version-dependent strings
PDF_METADATA = {"CreationDate": None, "ModDate": None}
PNG_METADATA = {"Software": None}
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
MORE_COLORS = ("tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
#: one colour per remedy arm (the labels of :func:`reports.remedies.remedy_of`), the same
#: in every panel and figure: the paper's method black, the headline arm red
ARM_COLORS = {"none": "black", "layernorm": "tab:blue", "bc": "tab:orange",
              "bc_fade": "tab:brown", "target_clip": "tab:purple",
              "bootstrap_guide": "tab:pink", "warmup": "tab:green",
              "noise_after_blend": "tab:olive", "handover": "tab:cyan",
              "layernorm+bc": "tab:red", "redq": "gold", "crossq": "darkcyan"}
#: an arm of no known name: a colour of these chosen by its name (CRC-32), so stable
FALLBACK_COLORS = ("tab:gray", "goldenrod", "navy", "teal", "magenta", "lime", "maroon",
                   "slateblue")
#: a curve is thinned to at most this many points
MAX_POINTS = 500
#: a figure's area on its figure: (left, bottom, right, top) in figure fractions
Rect = tuple[float, float, float, float]
#: lines closer than this share of their panel's range everywhere coincide
COINCIDE = 0.005
DASH = 3.0  # points: one colour's segment where coinciding lines take turns


def padded(lo: float, hi: float, frac: float = 0.05) -> tuple[float, float]:
    """``(lo, hi)`` widened by ``frac`` of the span on each side (a flat span by 1)."""
    pad = frac * (hi - lo) if hi > lo else 1.0
    return lo - pad, hi + pad


def cycle(n: int) -> tuple[str, ...]:
    """At least ``n`` colours: :data:`COLORS`, then (more than five lines) tab10's other
    five, so that up to ten lines differ; then repeated."""
    base = COLORS if n <= len(COLORS) else COLORS + MORE_COLORS
    return base * (1 + n // len(base))


def arm_color(arm: str) -> str:
    """The arm's colour: :data:`ARM_COLORS`, else one of :data:`FALLBACK_COLORS` by name."""
    known = ARM_COLORS.get(arm)
    return known or FALLBACK_COLORS[zlib.crc32(arm.encode()) % len(FALLBACK_COLORS)]


def name_colors(names: Sequence[str]) -> dict[str, str]:
    """A colour per name (a group of seeds: a reading, or an arm): an arm's own colour
    where the name is a known arm, else :func:`cycle` in the order given (pass every name
    of the figure, so that a name has one colour in every row)."""
    rest = [n for n in dict.fromkeys(names) if n not in ARM_COLORS]
    return {**{n: ARM_COLORS[n] for n in names if n in ARM_COLORS},
            **dict(zip(rest, cycle(len(rest)), strict=False))}


def coincide(ys: Sequence[np.ndarray], log: bool = False) -> list[tuple[int, int]]:
    """Per line, ``(its place, how many lines)`` among the lines of the panel that it
    coincides with (the same length, and everywhere within :data:`COINCIDE` of the
    panel's range; NaN where both are NaN): ``(0, 1)`` for a line that coincides with no
    other. ``log``: compared on a log scale (a log axis)."""
    vals = [np.log10(np.where(np.asarray(y, float) > 0, y, np.nan)) if log
            else np.asarray(y, float) for y in ys]
    finite = np.concatenate([v[np.isfinite(v)] for v in vals]) if vals else np.empty(0)
    tol = COINCIDE * float(np.ptp(finite)) if finite.size else 0.0
    groups: list[list[int]] = []
    for i, v in enumerate(vals):
        for g in groups:
            ref = vals[g[0]]
            if ref.shape == v.shape and np.allclose(ref, v, rtol=0, atol=tol, equal_nan=True):
                g.append(i)
                break
        else:
            groups.append([i])
    out = [(0, 1)] * len(vals)
    for g in groups:
        for place, i in enumerate(g):
            out[i] = (place, len(g))
    return out


def shared_style(place: int, count: int, default: object = "-") -> object:
    """The line style of the ``place``-th of ``count`` coinciding lines: each draws one
    segment of :data:`DASH` points in turn and leaves a gap for the others, so that every
    colour shows along the shared path; ``default`` for a line alone."""
    if count <= 1:
        return default
    return (place * DASH, (DASH, (count - 1) * DASH))
