"""The health figure's row legends name each line in full inside the legend column: a
remedies grid's arms carry seven axis values each, and a name cut at the column's edge
hid the one value that told two arms apart (``…, bc_fade=Fa`` for both); a row of eight
arms spilled its legend over the next row's, and its lines repeated five colours."""

from __future__ import annotations

import numpy as np

from reports.figures import SeedSeries, health_figure
from reports.health_figure import ROW_IN, row_heights
from reports.pdf_report import HEALTH_ROW_HEIGHT, health_pages

ARM = ("critic_norm=none-bc_alpha=None-bc_fade=False-target_clip=False-"
       "bootstrap_guide=False-warmup_steps={w}-noise_after_blend=False")


def seed(label: str) -> SeedSeries:
    n = 30
    cols = {"return": np.linspace(-10, 10, n), "explore": np.linspace(1, 0.1, n),
            "saturation": np.full(n, 0.2), "q_abs": np.linspace(1, 50, n)}
    return SeedSeries(label, np.arange(1.0, n + 1), cols)


def legend_texts(fig: object) -> list[tuple[list[str], str]]:
    """Per row legend: its entries and the text under it."""
    return [([t.get_text() for t in ax.get_legend().get_texts()],
             " ".join(t.get_text() for t in ax.texts))
            for ax in fig.axes if ax.get_legend() is not None]


def test_two_arms_are_named_by_the_value_that_tells_them_apart() -> None:
    rows = [("SAC dynamic R_all", [seed(f"s{k}-" + ARM.format(w=w))
                                   for w in (0, 10000) for k in range(3)])]
    (entries, under), = legend_texts(health_figure("t", rows))
    assert entries == ["warmup_steps=0\n3 runs, 0 unhealthy",
                       "warmup_steps=10000\n3 runs, 0 unhealthy"]
    flat = " ".join(under.split())
    assert flat.startswith("all lines: critic_norm=none, bc_alpha=None, bc_fade=False,")
    assert "noise_after_blend=False" in flat and "warmup_steps" not in flat


def test_a_long_name_is_wrapped_between_values_not_cut() -> None:
    rows = [("DDPG dynamic R_all", [seed(f"s{k}-" + ARM.format(w=0)) for k in range(3)])]
    (entries, under), = legend_texts(health_figure("t", rows))
    name = entries[0].rsplit("\n", 1)[0]
    lines = name.split("\n")
    assert len(lines) > 1 and all(len(ln) <= 40 for ln in lines)
    assert " ".join(lines).split(", ") == ARM.format(w=0).split("-")  # every value whole
    assert "all lines" not in under  # one line: nothing to say once


def eight_arms() -> list[tuple[str, list[SeedSeries]]]:
    """A remedies grid's dynamic row: the no-remedy arm and seven arms of one remedy."""
    base = ARM.format(w=0).split("-")
    arms = [base] + [[*base[:i], alt, *base[i + 1:]] for i, alt in enumerate(
        ["critic_norm=layernorm", "bc_alpha=2.5", "bc_fade=True", "target_clip=True",
         "bootstrap_guide=True", "warmup_steps=10000", "noise_after_blend=True"])]
    return [("DDPG dynamic R_all", [seed(f"s{k}-" + "-".join(a)) for a in arms
                                    for k in range(3)])]


def test_a_row_of_eight_arms_grows_to_hold_its_legend_above_its_text() -> None:
    rows = eight_arms()
    assert row_heights(rows)[0] > ROW_IN  # taller than a row of two readings
    assert row_heights([("x", [seed("s0-r_time_far=prose")])]) == [ROW_IN]
    fig = health_figure("t", rows)
    fig.canvas.draw()
    ax = next(a for a in fig.axes if a.get_legend() is not None)
    legend = ax.get_legend().get_window_extent()
    under = ax.texts[0].get_window_extent()
    assert legend.y0 >= under.y1  # the entries end above the text under them
    entries = [t.get_text() for t in ax.get_legend().get_texts()]
    assert entries[0] == "the common values: 3 runs, 0 unhealthy"
    assert "warmup_steps=10000: 3 runs, 0 unhealthy" in entries
    colours = {h.get_facecolor() for h in ax.get_legend().legend_handles}
    assert len(colours) == 8  # eight arms, eight colours


def test_the_pdf_gives_a_tall_row_more_of_a_page() -> None:
    assert health_pages([HEALTH_ROW_HEIGHT] * 7) == [
        (0, [HEALTH_ROW_HEIGHT] * 3), (3, [HEALTH_ROW_HEIGHT] * 3), (6, [HEALTH_ROW_HEIGHT])]
    tall = row_heights(eight_arms(), HEALTH_ROW_HEIGHT)[0]
    assert tall > 1.5 * HEALTH_ROW_HEIGHT
    pages = health_pages([tall, HEALTH_ROW_HEIGHT, tall, tall, HEALTH_ROW_HEIGHT])
    assert [start for start, _ in pages] == [0, 2, 3]  # two tall rows do not share a page
    assert all(sum(hs) <= 3 * HEALTH_ROW_HEIGHT for _, hs in pages)
