"""What every figure of the report shares: the rcParams and metadata that keep the
output reproducible, the colours, the thinning of long curves, a padded range."""

from __future__ import annotations

#: rcParams for every figure (use with ``matplotlib.rc_context(RC)``)
RC = {"svg.hashsalt": "ur5-drl-report", "pdf.fonttype": 3, "font.size": 8,
      "axes.grid": True, "grid.alpha": 0.3, "path.simplify": True}
#: metadata that would otherwise carry the current time or version-dependent strings
PDF_METADATA = {"CreationDate": None, "ModDate": None}
PNG_METADATA = {"Software": None}
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")
MORE_COLORS = ("tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
#: a curve is thinned to at most this many points
MAX_POINTS = 500
#: a figure's area on its figure: (left, bottom, right, top) in figure fractions
Rect = tuple[float, float, float, float]


def padded(lo: float, hi: float, frac: float = 0.05) -> tuple[float, float]:
    """``(lo, hi)`` widened by ``frac`` of the span on each side (a flat span by 1)."""
    pad = frac * (hi - lo) if hi > lo else 1.0
    return lo - pad, hi + pad


def cycle(n: int) -> tuple[str, ...]:
    """At least ``n`` colours: :data:`COLORS`, then (more than five lines: a remedies
    grid's arms) tab10's other five, so that up to ten lines differ; then repeated."""
    base = COLORS if n <= len(COLORS) else COLORS + MORE_COLORS
    return base * (1 + n // len(base))
