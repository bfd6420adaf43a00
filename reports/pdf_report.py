"""What goes where in ``report.pdf`` (the layout engine is :mod:`reports.pdf`).

Every page landscape. The first page tells the story (:mod:`reports.story`: the budget
beside the paper's, which claims hold, why not, what the policy does alone, health,
completeness), then the completeness of the grid (the missing configurations named),
the claims' overall verdicts, provenance and definitions. Then Tables 4 and 5, Figures 9 and 10
(where the grid has their comparisons; else a line each saying why not), the claims
with their verdicts, the mechanism (onsets; greedy policy vs guide alone vs rest), the
greedy evaluation, the aggregates for few seeds and the extra axes, the remedies page
and figure (where the grid has remedies), the health figure; the appendices list the
runs aggregated, the runs left out (when some are) and the health of every run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from reports.figures import (
    PDF_METADATA,
    Curve,
    SeedSeries,
    curves_figure,
    curves_height,
    health_figure,
    health_limits,
)
from reports.health_figure import health_colors, row_heights
from reports.pdf import Document
from reports.readings import TABLE_NAME as BY_READING
from reports.remedies_figure import ArmPanels, remedies_figure, remedies_height
from reports.tables import Table, split_groups
from reports.validation import CAPTION as VALIDATION_CAPTION

HEALTH_ROWS = 3  # configurations per page of the health figure
HEALTH_ROW_HEIGHT = 1.75  # inches
HEALTH_PAD = (0.45, 0.9, 0.1, 0.3)  # inches: the key (two lines) under the x labels
HEALTH_FIXED = 1.05  # inches of a health figure beside its rows (pads, labels, key)
CURVES_PAD = (0.6, 0.05, 0.1, 0.25)  # the legends under the panels are inside the area
#: inches: Figures 9 and 10 share a page when together at most this tall (with their
#: pads; the page's heading and captions beside), else each gets a page, this tall
CURVES_PAIR, CURVES_ALONE = 5.77, 4.6
CURVES_CAPTION = ": smoothed return, IQM over seeds with its 95 % bootstrap band (marks: the key)"
ARMS_CAPTION = ("Figure R: {title}. Return: smoothed as Figures 9-10, the IQM over seeds "
                "(their mean for fewer than 4); reach: the periodic greedy evaluations' "
                "reached %, the mean over seeds; each with its 95 % bootstrap band. A "
                "star at the last episode: the final evaluation's reached % (mean over "
                "seeds), where the runs have one. A random-strategy arm is dashed; arms "
                "that coincide take turns along their path.")


@dataclass
class Contents:
    """Everything the PDF shows, already computed by :func:`reports.build.make_report`.

    ``tables``: Table 4, Table 5, claims, greedy evaluation, runs, runs left out,
    health (that order); ``extra``: the few-seeds and axis tables; ``panels``: figure
    caption → the panels of :func:`reports.figures.curves_figure`."""

    grid_name: str
    summary: list[tuple[str, str]]
    tables: list[Table]
    completeness: Table
    extra: list[Table]
    panels: dict[str, dict[str, list[Curve]]]
    health: list[tuple[str, list[SeedSeries]]]
    health_title: str
    window: int | None = None
    #: ours vs SB3 (:func:`reports.validation.page`), only for a grid with peer runs
    validation: tuple[Table, dict[str, list[Curve]]] | None = None
    #: the onsets and greedy vs guide vs rest (:func:`reports.mechanism.report_tables`)
    mechanism: list[Table] = field(default_factory=list)
    #: verdicts, outcomes, onsets per remedy (:func:`reports.remedies.report_tables`)
    remedies: list[Table] = field(default_factory=list)
    #: one line per figure not drawn (:mod:`reports.report_figures`)
    figure_notes: list[str] = field(default_factory=list)
    #: the remedies figure's title and panels (:mod:`reports.remedies_figure`), or None
    arms: tuple[str, ArmPanels] | None = None
    #: the first page's paragraphs (:func:`reports.story.story`): (key, text)
    story: list[tuple[str, str]] = field(default_factory=list)
    #: what Figures 9-10 and the health figure rest on (:meth:`reports.horizon.Horizon.caption`)
    curves_horizon: str = ""
    health_horizon: str = ""


def verdicts(claims: Table) -> list[tuple[str, str]]:
    """Each claim's text and its overall verdict (the claims table's ``overall`` rows)."""
    out, text = [], ""
    for row in claims.display.itertuples(index=False):
        text = row.Claim or text
        if row.Scope == "overall":
            out.append((text, row.Verdict))
    return out


def remedy_verdicts(table: Table) -> list[tuple[str, str]]:
    """Each remedy and its verdict line (the ``remedies_verdicts`` table's rows)."""
    d = table.display
    return [(row["Remedy"], "the policy learns to reach the target alone: "
             + row["The policy learns to reach the target alone"]
             + "; it succeeds alone: " + row["The policy succeeds alone"])
            for _, row in d.iterrows()]


def appendices(runs: Table, left_out: Table, health: Table) -> list[tuple[str, Table]]:
    """The appendices, titled, in order; an empty one (no run left out) is left out, so
    the letters run on (A, B, not A, C)."""
    return [(title, t) for title, t in (("Runs aggregated", runs), ("Runs left out", left_out),
                                        ("Learner health per run", health))
            if len(t.display)]


def health_pages(heights: list[float], first: int | None = None
                 ) -> list[tuple[int, list[float]]]:
    """The health figure's rows in pages: (first row, the rows' heights), at most
    :data:`HEALTH_ROWS` rows and their height a page (a row whose legend needs more than
    :data:`HEALTH_ROW_HEIGHT`, :func:`reports.health_figure.row_heights`, takes more).
    ``first``: the rows of :data:`HEALTH_ROW_HEIGHT` the room left on the current page
    holds; when at least one, the first part fills that room instead of a new page."""
    pages: list[tuple[int, list[float]]] = []
    cap = [min(first, HEALTH_ROWS)] if first else []
    for i, h in enumerate(heights):
        most = cap[0] if cap and len(pages) == 1 else HEALTH_ROWS
        if (not pages or len(pages[-1][1]) >= most
                or sum(pages[-1][1]) + h > most * HEALTH_ROW_HEIGHT + 1e-9):
            pages.append((i, []))
        pages[-1][1].append(h)
    return pages


def _title_page(doc: Document, c: Contents) -> None:
    """The story first (what the runs say, from the numbers), then the completeness (what
    is missing, named), the verdicts, and the provenance and definitions (flowing on as
    they need)."""
    doc.title_block("UR5 DRL ablation report", f"grid {c.grid_name}")
    if c.story:
        doc.heading("What the runs say", 12)
        doc.fields(c.story, gap=4.0)
    if len(c.completeness.display):  # what is missing, named on the first page
        doc.heading("Completeness", 12)
        doc.table(c.completeness)
    elif not c.story:  # else the story's completeness line says it
        doc.heading("Completeness", 12)
        doc.fields([("", c.completeness.caption)])
    doc.heading("Claims: overall verdicts (details: the claims table)", 12)
    doc.fields([(v, t) for t, v in verdicts(c.tables[2])])
    if c.remedies:
        doc.heading("Remedies: verdicts (details: the remedies page)", 12)
        doc.fields(remedy_verdicts(c.remedies[0]))
    doc.heading("Provenance and definitions", 12)
    doc.fields(c.summary)


def _caption(head: str, horizon: str) -> str:
    return f"{head}; {horizon}" if horizon else head


def write(path: Path, c: Contents) -> None:
    """Lay the report out and write it to ``path`` (byte-stable: no dates)."""
    doc = Document(f"UR5 DRL ablation report: {c.grid_name}", landscape=True)
    _title_page(doc, c)
    t4, t5, claims, greedy, runs, left_out, health = c.tables
    doc.heading("Results: the paper's tables")
    doc.table(t4)
    doc.table(t5)
    doc.heading("Results: the paper's figures")
    least = [curves_height(p) + sum(CURVES_PAD[1::2]) for p in c.panels.values()]
    heights = least
    if sum(heights) > CURVES_PAIR:  # one a page: taller panels
        heights = [max(h, CURVES_ALONE) for h in heights]
    for (caption, panels), height, low in zip(c.panels.items(), heights, least,
                                              strict=True):
        doc.figure(lambda fig, rect, p=panels: curves_figure("", p, c.window, fig, rect),
                   height, _caption(caption + CURVES_CAPTION, c.curves_horizon),
                   pad=CURVES_PAD, least=low)
    if c.figure_notes:
        doc.fields([("", note) for note in c.figure_notes])
    doc.heading("Claims and their verdicts")
    by_reading = [t for t in c.extra if t.name == BY_READING]  # beside the claims
    for t in (claims, *(part for b in by_reading for part in split_groups(b))):
        doc.table(t)  # the readings table: one per reading, named in its caption
    if c.mechanism:  # why the claims fail, and what the policy does alone: next
        doc.heading("Mechanism: onsets, and who reaches the target")
        for t in c.mechanism:
            doc.table(t)
    doc.heading("Greedy evaluation and aggregates")
    for t in (greedy, *(t for t in c.extra if t.name != BY_READING)):
        doc.table(t)
    if c.remedies:
        doc.heading("Remedies: does the policy learn to reach the target alone?")
        doc.fields(remedy_verdicts(c.remedies[0]))
        for t in c.remedies:
            doc.table(t)
    if c.arms is not None:
        title, arms = c.arms
        doc.figure(lambda fig, rect: remedies_figure("", arms, c.window, fig, rect),
                   remedies_height(arms, alone=False) + sum(CURVES_PAD[1::2]),
                   ARMS_CAPTION.format(title=title), pad=CURVES_PAD)
    if c.validation is not None:
        table, panels = c.validation
        doc.heading("Validation: ours against stable-baselines3")
        doc.table(table)
        if panels:
            doc.figure(lambda fig, rect: curves_figure("", panels, c.window, fig, rect),
                       curves_height(panels) + sum(CURVES_PAD[1::2]), VALIDATION_CAPTION,
                       pad=CURVES_PAD)
    title = _caption(f"Figure H (1/2): {c.health_title}", c.health_horizon)
    doc.heading("Learner health")
    first = doc.rows_fit(HEALTH_FIXED, HEALTH_ROW_HEIGHT, title)
    chunks = health_pages(row_heights(c.health, HEALTH_ROW_HEIGHT), first)
    limits = health_limits(c.health, c.window)  # one y-range per column on every page
    colors = health_colors(c.health)  # and one colour per line name
    for k, (start, hs) in enumerate(chunks or [(0, [])], 1):
        part = f" ({k}/{len(chunks)})" if len(chunks) > 1 else ""
        chunk = c.health[start:start + len(hs)]
        doc.figure(lambda fig, rect, ch=chunk: health_figure("", ch, c.window, fig, rect,
                                                             limits, HEALTH_ROW_HEIGHT,
                                                             colors),
                   HEALTH_FIXED + (sum(hs) if any(h != HEALTH_ROW_HEIGHT for h in hs) else
                                   HEALTH_ROW_HEIGHT * max(1, len(chunk))),
                   _caption(f"Figure H{part}: {c.health_title}", c.health_horizon),
                   pad=HEALTH_PAD)
    for letter, (title, t) in zip("ABC", appendices(runs, left_out, health), strict=False):
        doc.heading(f"Appendix {letter}: {title}")
        doc.table(t)
    doc.save(path, PDF_METADATA)
