"""The typeset PDF (``reports/pdf.py``): layout rules, read back with pypdf, and bytes
that do not change from one build to the next."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import pandas as pd
import pytest
from pypdf import PdfReader

from reports.figures import PDF_METADATA, RC
from reports.pdf import (
    MARGIN,
    PORTRAIT,
    TEXT,
    Document,
    caption_lines,
    layout,
    line_height,
    text_width,
)
from reports.pdf_report import verdicts
from reports.tables import Table, write_table


def table(name: str, caption: str, rows: list[dict]) -> Table:
    frame = pd.DataFrame(rows)
    return Table(name, caption, frame, frame.astype(str))


CLAIMS = table("claims", "Headline claims: the paper beside our measurements", [
    {"Claim": "success rate up", "Scope": "DDPG", "Verdict": "holds",
     "Note": "inside the paper's range; interval clears its low end " * 3},
    {"Claim": "", "Scope": "overall", "Verdict": "holds", "Note": ""},
    {"Claim": "std down", "Scope": "SAC", "Verdict": "does not hold", "Note": "below"},
    {"Claim": "", "Scope": "overall", "Verdict": "not measurable", "Note": ""}])
NARROW = table("small", "Table 1: a narrow table", [{"a": "1", "b": "x y"}] * 3)
WIDE = table("wide", "Table 2: a wide table",
             [{f"Column {i}": f"{i}.0 [{i - 1}.5, {i}.5]" for i in range(14)}] * 2)
LONG = table("long", "Table 3: a long table", [{"Run": f"run-{i:03d}", "Value": str(i)}
                                               for i in range(150)])


def build(path: Path) -> Path:
    with matplotlib.rc_context(RC):
        doc = Document("test report")
        doc.title_block("Title", "sub")
        doc.fields([("commit", "c0ffee"), ("", "continued")])
        doc.fields(verdicts(CLAIMS))
        for t in (NARROW, WIDE, CLAIMS, LONG):
            doc.table(t)
        doc.figure(lambda fig, rect: fig.add_axes(
            (rect[0], rect[1], rect[2] - rect[0], rect[3] - rect[1])).plot([0, 1]),
            2.0, "Figure 1: a line")
        doc.save(path, PDF_METADATA)
    return path


@pytest.mark.slow  # builds a report from trained runs
def test_pdf_reads_back_with_captions_verdicts_and_orientation(tmp_path: Path) -> None:
    reader = PdfReader(build(tmp_path / "a.pdf"))
    text = [p.extract_text() for p in reader.pages]
    wide = [p.mediabox.width > p.mediabox.height for p in reader.pages]
    # title + narrow table (portrait); wide table, claims and the long table's start
    # (landscape); its continuations on new pages (portrait: it fits); the figure
    # (landscape)
    assert wide == [False, True, False, False, True]
    assert "Table 1: a narrow table" in text[0] and "c0ffee" in text[0]
    assert "holds" in text[0] and "success rate up" in text[0]
    assert "not measurable" in text[0] and "std down" in text[0]
    assert "Table 2: a wide table" in text[1] and "Headline claims:" in text[1]
    assert "does not hold" in text[1] and "not measurable" in text[1]
    assert "Table 3: a long table" in text[1]
    assert all("Table 3: a long table (continued)" in text[i] for i in (2, 3))
    assert all("Run" in text[i] and "Value" in text[i] for i in (1, 2, 3))  # header again
    seen = [f"run-{i:03d}" for i in range(150) if any(f"run-{i:03d}" in t for t in text)]
    assert len(seen) == 150  # no row lost at a page break
    assert "Figure 1: a line" in text[4]
    assert all(t.startswith(f"test report {i + 1}") for i, t in enumerate(text[:4]))


@pytest.mark.slow  # builds a report from trained runs
def test_pdf_is_byte_identical_when_built_twice(tmp_path: Path) -> None:
    a = build(tmp_path / "a.pdf").read_bytes()
    assert a == build(tmp_path / "b.pdf").read_bytes()
    assert b"CreationDate" not in a and b"ModDate" not in a


def test_layout_fits_the_page_and_wraps_only_long_cells() -> None:
    land, size, ws, head, body = layout(NARROW)
    assert land is False and size == 7.0 and body[0] == [["1"], ["x y"]]
    land, size, ws, head, body = layout(WIDE)
    assert land is True  # too wide for portrait unwrapped
    assert not any(len(c) > 1 for r in body for c in r)  # short cells never wrap
    land, size, ws, head, body = layout(CLAIMS, landscape=False)
    avail = PORTRAIT[0] * 72 - 2 * MARGIN
    assert sum(ws) + 1.2 * size * (len(ws) - 1) <= avail + 1e-6
    note = body[0][3]
    assert len(note) > 1  # the long note wraps ...
    assert all(text_width(line, size) <= ws[3] for line in note)  # ... inside its column


def test_an_empty_table_reads_none_in_markdown_and_latex_and_stays_empty_in_csv(
        tmp_path: Path) -> None:
    cols = ["Run", "Run id", "Why left out"]
    empty = Table("excluded_runs", "Runs left out", pd.DataFrame(columns=["run_name"]),
                  pd.DataFrame(columns=cols))
    md, tex, csv = (p.read_text() for p in write_table(empty, tmp_path))
    assert md.splitlines()[-1] == "| (none) |  |  |"
    assert r"(none) &  &  \\" in tex
    assert csv.strip() == "run_name"
    one = Table("excluded_runs", "Runs left out", pd.DataFrame({"run_name": ["a"]}),
                pd.DataFrame([["a", "1", "failed"]], columns=cols))
    md = write_table(one, tmp_path)[0].read_text()
    assert "(none)" not in md and md.splitlines()[-1] == "| a | 1 | failed |"


def test_a_long_caption_wraps_inside_the_text_width(tmp_path: Path) -> None:
    """A caption longer than the page (the remedies page's two rules) wraps: every line
    fits the text width, the first beside the bold label, and no word is lost."""
    rule = "yes when the greedy policy reaches the target in at least half of the episodes"
    caption = f"Remedies: the verdicts ({rule}; {rule}; {rule})"
    width = PORTRAIT[0] * 72 - 2 * MARGIN
    label, lines = caption_lines(caption, width)
    assert label == "Remedies:" and len(lines) >= 2
    assert text_width(f"{label} {lines[0]}", TEXT) <= width + text_width(" ", TEXT, True)
    assert all(text_width(line, TEXT) <= width for line in lines[1:])
    assert " ".join(lines) == caption.partition(": ")[2]
    assert caption_lines("Short", width) == ("Short", [])
    # drawn: the table's rows start below the caption's last line
    with matplotlib.rc_context(RC):
        doc = Document("t")
        doc.new_page(False)
        before = doc.y
        doc.table(table("t", caption, [{"a": "1"}]))
        one_line = Document("t")
        one_line.new_page(False)
        one_line.table(table("t", "Table: short", [{"a": "1"}]))
    assert doc.y - before == one_line.y - before + (len(lines) - 1) * line_height(TEXT)
    doc.save(tmp_path / "c.pdf", PDF_METADATA)
    text = PdfReader(tmp_path / "c.pdf").pages[0].extract_text()
    assert rule.split()[-1] in text and "Remedies:" in text


def drawn_boxes(page) -> list[tuple[str, object]]:
    """Every non-empty text of a PDF page (a matplotlib figure) with its box in pixels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(page)
    canvas.draw()
    renderer = canvas.get_renderer()
    return [(t.get_text(), t.get_window_extent(renderer)) for t in page.texts
            if t.get_text().strip()]


def test_a_landscape_document_keeps_one_orientation_whole_tables_and_no_widows() -> None:
    rows = lambda n: [{"Run": f"run-{i:03d}", "Value": str(i)} for i in range(n)]  # noqa: E731
    with matplotlib.rc_context(RC):
        doc = Document("t", landscape=True)
        doc.title_block("Title", "sub")
        doc.fields([("key", "a long value " * 40)] * 8, gap=4.0)  # more than half a page
        doc.table(table("short", "Table 1: short", rows(20)))  # fits a page: not split
        assert len(doc.pages) == 2 and doc.fill()[0] > 0.5
        doc.table(table("long", "Table 2: long", rows(200)))
        # a figure that may shrink fills the room left instead of starting a page
        pages, room = len(doc.pages), doc.room
        doc.figure(lambda fig, rect: None, 6.0, "Figure 1: shrinks", least=1.0)
        assert len(doc.pages) == pages and doc.room < room
    assert all(p.get_figwidth() > p.get_figheight() for p in doc.pages)  # landscape only
    text = [" ".join(t.get_text() for t in p.texts) for p in doc.pages]
    assert sum("Table 1: short" in t for t in text) == 1  # on one page, whole
    continued = [t for t in text if "Table 2: long" in t]
    counts = [sum(f"run-{i:03d}" in t for i in range(200)) for t in continued]
    assert sum(counts) == 200 and min(counts) >= 3  # no page holds fewer than 3 rows


def test_no_text_of_a_page_overlaps_another() -> None:
    """The title page's fields and verdicts, tables (a column a text) and captions: the
    drawn boxes of the texts of every page are apart (matplotlib's own extents)."""
    with matplotlib.rc_context(RC):
        doc = Document("test report", landscape=True)
        doc.title_block("Title", "sub")
        doc.heading("What the runs say", 12)
        doc.fields([("budget", "Each run trained 200 episodes × 30 steps. " * 6),
                    ("claims", "None of the paper's 4 headline claims hold."),
                    ("", "Success rate: " + "DDPG +5.2 points, " * 12)], gap=4.0)
        doc.fields(verdicts(CLAIMS))
        for t in (NARROW, WIDE, CLAIMS, LONG):
            doc.table(t)
    for k, page in enumerate(doc.pages):
        found = drawn_boxes(page)
        for i, (a, box_a) in enumerate(found):
            for b, box_b in found[i + 1:]:
                assert not box_a.padded(-0.5).overlaps(box_b.padded(-0.5)), (
                    f"page {k + 1}: {a[:40]!r} overlaps {b[:40]!r}")
