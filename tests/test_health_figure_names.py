"""The health figure's row legends name each line in full inside the legend column: a
remedies grid's arms carry seven axis values each, and a name cut at the column's edge
hid the one value that told two arms apart (``…, bc_fade=Fa`` for both)."""

from __future__ import annotations

import numpy as np

from reports.figures import SeedSeries, health_figure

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
