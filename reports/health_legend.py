"""The health figure's legend column (:mod:`reports.health_figure`): per row, each line
(a group of seeds: a reading, or a remedies grid's arm) named in full inside the column,
its runs and unhealthy runs, the axis values the lines share and the rules broken; and
the height a row needs to hold it, so that a row of many lines grows instead of
spilling its legend over the next row's."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence

from matplotlib.patches import Patch

from reports.figure_style import cycle

WIDTH = 40  # characters of a line's name that the column holds at FONT
FONT, UNDER_FONT, TITLE_FONT = 7.5, 7.0, 8.0  # points
LINE_IN = FONT * 1.25 / 72  # one text line, inches
SPACING = 0.5  # matplotlib's labelspacing (font sizes between two entries)
CROWDED = 4  # more lines than this in a row: each entry on as few text lines as fit


def wrap(text: str, width: int = 44) -> str:
    """``text`` wrapped at spaces to lines of about ``width`` characters (the column's)."""
    lines, line = [], ""
    for word in text.split(" "):
        if len(line) + len(word) > width:
            lines.append(line)
            line = ""
        line += ("" if not line else " ") + word
    return "\n".join([*lines, line])


def _parts(group: str) -> list[str]:
    """A group's axis values (``a=1-b=x`` → ``a=1``, ``b=x``)."""
    return re.split(r"-(?=[A-Za-z_][\w.]*=)", group) if group else []


def names(groups: Sequence[str]) -> tuple[list[str], list[str], bool]:
    """Each group's legend name, the axis values said once for the row, and whether
    every group holds them. One group: its full name. Several: a name leaves out the
    values every group holds; when a full name would not fit the column (:data:`WIDTH`;
    a remedies grid's arms carry seven values each and differ in one), it also leaves
    out the values most groups hold, so that it keeps what tells it from the others.
    Names are wrapped between values."""
    parts = [_parts(g) for g in groups]
    shared: list[str] = []
    if len(parts) > 1:
        held = Counter(x for p in parts for x in dict.fromkeys(p))
        long = any(len(", ".join(p)) > WIDTH for p in parts)
        need = len(parts) // 2 + 1 if long else len(parts)  # a majority, else all
        shared = [x for x in dict.fromkeys(x for p in parts for x in p) if held[x] >= need]
    out = [wrap(", ".join(x for x in p if x not in shared), WIDTH)
           or ("the common values" if shared else "all runs") for p in parts]
    return out, shared, all(x in p for p in parts for x in shared)


def legend_text(groups: Sequence[str], runs: Sequence[int], bad: Sequence[int],
                counts: dict[str, int]) -> tuple[list[str], str]:
    """The row legend's entries (per group: name, runs and unhealthy runs) and the text
    under them (the values said once, the rules broken with how many runs broke each)."""
    named, shared, everyone = names(groups)
    entries = []
    for name, n, b in zip(named, runs, bad, strict=True):
        tail = f"{n} runs, {b} unhealthy"
        one = f"{name}: {tail}"
        crowded = len(groups) > CROWDED and "\n" not in name and len(one) <= WIDTH + 4
        entries.append(one if crowded else f"{name}\n{tail}")
    under = wrap("rules broken (runs): " + (", ".join(f"{r} {k}" for r, k in counts.items())
                                            if counts else "none"))
    if shared:
        head = "all lines: " if everyone else "common values (a line names its others): "
        under = wrap(head + ", ".join(shared)) + "\n" + under
    return entries, under


def need_inches(entries: list[str], under: str) -> float:
    """The height the legend column's text takes: title, entries and their spacing, the
    text under them and a line's gap between."""
    lines = sum(e.count("\n") + 1 for e in entries)
    return LINE_IN * (TITLE_FONT / FONT + lines + SPACING * len(entries) + 1
                      + (under.count("\n") + 1) * UNDER_FONT / FONT)


def draw_legend(ax: object, label: str, entries: list[str], under: str) -> None:
    """Draw a row's legend into ``ax`` (its column), titled with the configuration."""
    ax.axis("off")
    handles = [Patch(color=color, alpha=0.6, label=e)
               for color, e in zip(cycle(len(entries)), entries, strict=False)]
    leg = ax.legend(handles=handles, loc="upper left", fontsize=FONT, frameon=False,
                    title=label, title_fontsize=TITLE_FONT, alignment="left",
                    labelspacing=SPACING)
    ax.text(0.0, 0.0, under, transform=ax.transAxes, va="bottom", fontsize=UNDER_FONT)
    ax.add_artist(leg)

