"""The typeset ``report.pdf``, laid out with matplotlib alone (no new dependency).

:class:`Document` flows blocks down A4 pages: headings, key/value fields, tables
(booktabs rules: a heavy rule above and below, a light one under the header; caption
above; long tables continue on the next page with their header repeated) and figures
(drawn into their area of the page, caption below). A page is portrait unless a block
is too wide for it: a table that does not fit a portrait page unwrapped goes on a
landscape page, wrapping its long text cells and, if it must, a smaller font; a document
made ``landscape=True`` has every page landscape (one orientation). A table that fits
one page is kept whole on the next page rather than split when the current page is
already half full, a split leaves no fewer than :data:`MIN_ROWS` rows on either side,
and a figure with a ``least`` height shrinks to fill the room left on a page. Each
column of a table is one multi-line text object (rows padded to a common height), so a
page of several hundred cells draws in milliseconds and its text reads back in column
order. Byte-stable: no date in the metadata (``figures.PDF_METADATA``), fixed fonts.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from pathlib import Path

from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties, findfont, get_font
from matplotlib.lines import Line2D

from reports.tables import Table

PORTRAIT, LANDSCAPE = (8.27, 11.69), (11.69, 8.27)  # A4, inches
MARGIN = 0.7 * 72  # points, every side
LINESPACING = 1.2
BODY, MIN_BODY, TEXT = 7.0, 4.5, 9.0  # table font, its floor, running text (pt)
SLACK = 1.05
WRAP_CHARS = 24  # a cell longer than this may wrap at spaces; shorter ones never do
MIN_ROWS = 3  # a table split across pages keeps at least this many rows on each page
#: a figure's drawing: (page, rect in figure fractions) → None
Draw = Callable[[Figure, tuple[float, float, float, float]], None]


@cache
def _font(bold: bool):
    return get_font(findfont(FontProperties(weight="bold" if bold else "normal")))


@cache
def _width100(text: str, bold: bool) -> float:
    font = _font(bold)
    font.set_size(100, 72)
    font.set_text(text, 0.0)
    return font.get_width_height()[0] / 64.0


def text_width(text: str, size: float, bold: bool = False) -> float:
    """Width in points of ``text`` at ``size`` pt, as matplotlib lays it out, plus
    :data:`SLACK` (hinting at small sizes widens it a little)."""
    return _width100(text, bold) * size / 100.0 * SLACK


@cache
def line_height(size: float) -> float:
    """Height in points of one line of a multi-line text at :data:`LINESPACING`
    (matplotlib's rule: the font's OS/2 ascent + descent, times the spacing)."""
    font = _font(False)
    os2, em = font.get_sfnt_table("OS/2"), font.get_sfnt_table("head")["unitsPerEm"]
    return LINESPACING * (os2["sTypoAscender"] - os2["sTypoDescender"]) / em * size


def _safe(text: str) -> str:
    return str(text).replace("$", r"\$")  # never mathtext


def wrap(text: str, width: float, size: float, bold: bool = False) -> list[str]:
    """Greedy word wrap to ``width`` points (a word wider than that keeps its line)."""
    lines: list[str] = []
    for word in str(text).split(" "):
        if lines and text_width(f"{lines[-1]} {word}", size, bold) <= width:
            lines[-1] += f" {word}"
        else:
            lines.append(word)
    return lines or [""]


def caption_lines(caption: str, width: float, size: float = TEXT) -> tuple[str, list[str]]:
    """A caption set in ``width`` points: its bold label (up to the first ``": "``) and
    the lines of the rest, the first of them beside the label."""
    label, sep, rest = caption.partition(": ")
    if not sep:
        return caption, []
    lines = wrap(_safe(rest), width - text_width(label + sep, size, True), size)
    if len(lines) > 1:  # the lines after the first take the whole width
        lines = [lines[0], *wrap(" ".join(lines[1:]), width, size)]
    return label + sep.rstrip(), lines


def caption_height(caption: str, width: float, size: float = TEXT) -> float:
    """Points a caption takes (:func:`caption_lines`), with its gap below."""
    return max(len(caption_lines(caption, width, size)[1]), 1) * line_height(size) + 0.3 * size


def _fill(natural: list[float], least: list[float], avail: float) -> list[float]:
    """Column widths: each its natural width capped at a common c, never below its
    least width; c is the largest that fits ``avail``."""
    lo, hi = 0.0, max(natural)
    for _ in range(40):
        c = (lo + hi) / 2
        fits = sum(max(m, min(n, c)) for n, m in zip(natural, least, strict=True)) <= avail
        lo, hi = (c, hi) if fits else (lo, c)
    return [max(m, min(n, lo)) for n, m in zip(natural, least, strict=True)]


def layout(table: Table, landscape: bool | None = None
           ) -> tuple[bool, float, list[float], list[list[str]], list[list[list[str]]]]:
    """How ``table`` is set: ``(landscape, size, column widths, header lines per column,
    lines per row and column)``; ``landscape`` None: portrait when it fits unwrapped."""
    cols = [_safe(c) for c in table.display.columns]
    rows = [[_safe(v) for v in r] for r in table.display.itertuples(index=False)]

    def widths(size: float) -> tuple[list[float], list[float], list[float]]:
        """Per column: header and cells unwrapped; cells unwrapped; nothing wider than
        its longest unbreakable piece (a word of the header, a short cell)."""
        full, natural, least = [], [], []
        for i, c in enumerate(cols):
            head = max(text_width(w, size, True) for w in c.split(" "))
            cells = [r[i] for r in rows]
            natural.append(max([head, *(text_width(v, size) for v in cells)]))
            full.append(max(natural[-1], text_width(c, size, True)))
            least.append(max([head, *(text_width(v, size) if len(v) <= WRAP_CHARS else
                                      max(text_width(w, size) for w in v.split(" "))
                                      for v in cells)]))
        return full, natural, least

    for land in ((False, True) if landscape is None else (landscape,)):
        avail = (LANDSCAPE if land else PORTRAIT)[0] * 72 - 2 * MARGIN
        size = BODY
        full, natural, least = widths(size)
        gaps = 1.2 * size * (len(cols) - 1)
        if sum(natural) + gaps <= avail or land:
            break
    if sum(least) + gaps > avail:  # even wrapped it is too wide: a smaller font
        size = max(MIN_BODY, size * avail / (sum(least) + gaps))
        full, natural, least = widths(size)
        gaps = 1.2 * size * (len(cols) - 1)
    ws = (full if sum(full) + gaps <= avail else
          natural if sum(natural) + gaps <= avail else _fill(natural, least, avail - gaps))
    head = [wrap(c, w, size, True) for c, w in zip(cols, ws, strict=True)]
    body = [[wrap(v, w, size) if text_width(v, size) > w else [v]
             for v, w in zip(r, ws, strict=True)] for r in rows]
    return land, size, ws, head, body


def _column(cells: list[list[str]], heights: list[int]) -> str:
    return "\n".join("\n".join(c + [""] * (h - len(c))) for c, h in zip(cells, heights,
                                                                       strict=True))


class Document:
    """Pages of blocks flowed top to bottom; :meth:`save` writes them as one PDF."""

    def __init__(self, running_title: str, landscape: bool = False) -> None:
        self.title = running_title
        self.pages: list[Figure] = []
        self.all_landscape = landscape  # every page landscape, whatever its blocks
        self.used: list[float] = []  # per page: the points its blocks take (below the top)
        self.landscape = False
        self.y = 0.0  # points below the top margin
        self._pending: tuple[str, float] | None = None  # a heading kept with what follows

    # -- pages and coordinates ------------------------------------------------------
    @property
    def _size(self) -> tuple[float, float]:
        w, h = LANDSCAPE if self.landscape else PORTRAIT
        return w * 72, h * 72

    @property
    def room(self) -> float:
        """Points left on the current page."""
        return self._size[1] - 2 * MARGIN - self.y if self.pages else -1.0

    @property
    def page_room(self) -> float:
        """Points a fresh page holds (of the current orientation)."""
        return self._size[1] - 2 * MARGIN

    def fill(self) -> list[float]:
        """Per page, the share of its text height its blocks take (0 to 1)."""
        heights = [(LANDSCAPE if p.get_figwidth() > p.get_figheight() else PORTRAIT)[1] * 72
                   - 2 * MARGIN for p in self.pages]
        return [min(1.0, u / h) for u, h in zip([*self.used, self.y], heights,
                                               strict=True)]

    def new_page(self, landscape: bool = False) -> None:
        """Start a page (with the running title and the page number)."""
        if self.pages:
            self.used.append(self.y)
        landscape = landscape or self.all_landscape
        self.landscape = landscape
        fig = Figure(figsize=LANDSCAPE if landscape else PORTRAIT)
        self.pages.append(fig)
        self.y = 0.0
        w, h = self._size
        fig.text(MARGIN / w, 1 - (MARGIN - 18) / h, self.title, fontsize=7, color="0.35")
        fig.text(1 - MARGIN / w, 1 - (MARGIN - 18) / h, str(len(self.pages)), fontsize=7,
                 color="0.35", ha="right")
        self._rule(-12, 0.4, color="0.6")

    def _at(self, x: float, y: float) -> tuple[float, float]:
        """Figure fractions of a point ``x`` right of the left margin, ``y`` below the
        top margin."""
        w, h = self._size
        return (MARGIN + x) / w, 1 - (MARGIN + y) / h

    def _rule(self, y: float, lw: float, width: float | None = None,
              color: str = "black") -> None:
        x0, y0 = self._at(0, y)
        x1, _ = self._at(width if width is not None else self._size[0] - 2 * MARGIN, y)
        self.pages[-1].add_artist(Line2D([x0, x1], [y0, y0], lw=lw, color=color))

    def _text(self, x: float, text: str, size: float, **kw) -> None:
        self.pages[-1].text(*self._at(x, self.y), text, fontsize=size, va="top",
                            linespacing=LINESPACING, **kw)

    def _room_for(self, height: float, wide: bool) -> None:
        """Make sure ``height`` points (plus a pending heading) fit: a new page when
        they do not, or when the block is ``wide`` (needs landscape) and the page is not
        (a narrow block also goes on a landscape page)."""
        extra = 3 * self._pending[1] if self._pending else 0.0
        if not self.pages or (wide and not self.landscape) or height + extra > self.room:
            self.new_page(wide)
        if self._pending:
            text, size = self._pending
            self._pending = None
            self.y += 0.6 * size
            self._text(0, text, size, weight="bold")
            self.y += 1.8 * size

    # -- blocks ---------------------------------------------------------------------
    def heading(self, text: str, size: float = 13.0) -> None:
        """A section heading, set with the block that follows it."""
        self._pending = (text, size)

    def title_block(self, title: str, subtitle: str) -> None:
        """The title page's title and subtitle (starts a page)."""
        self.new_page(self.all_landscape)
        self.y += 30
        self._text(0, title, 20, weight="bold")
        self.y += 30
        self._text(0, subtitle, 12)
        self.y += 24

    def fields(self, pairs: list[tuple[str, str]], size: float = TEXT,
               gap: float = 0.0) -> None:
        """Key/value lines (an empty key continues the previous value on a new line);
        values wrap; ``gap`` points between one key's lines and the next key's."""
        lh = line_height(size)
        key_w = max((text_width(k, size, True) for k, _ in pairs), default=0) + size
        width = self._size[0] - 2 * MARGIN - key_w
        lines = [(k if i == 0 else "", line, bool(k) and i == 0 and j > 0)
                 for j, (k, v) in enumerate(pairs)
                 for i, line in enumerate(wrap(_safe(v), width, size))]
        self._room_for(lh * len(lines) + gap * sum(g for *_, g in lines), False)
        for key, value, spaced in lines:  # one text per line: bold and regular differ
            self.y += gap if spaced else 0.0
            if key:
                self._text(0, key, size, weight="bold")
            self._text(key_w, value, size)
            self.y += lh
        self.y += size

    def _caption(self, caption: str, size: float = TEXT) -> None:
        """The caption, wrapped to the text width (:func:`caption_lines`)."""
        width = self._size[0] - 2 * MARGIN
        label, lines = caption_lines(caption, width, size)
        self._text(0, label, size, weight="bold")
        if lines:
            self._text(text_width(label + " ", size, True), lines[0], size)
        for line in lines[1:]:
            self.y += line_height(size)
            self._text(0, line, size)
        self.y += line_height(size) + 0.3 * size

    def table(self, table: Table, caption: str | None = None) -> None:
        """``table`` with its caption above and booktabs rules; split across pages
        (header repeated, caption marked continued) when long: kept whole on a new page
        when it fits one and the current page is half full, and never leaving fewer than
        :data:`MIN_ROWS` rows on a page."""
        land, size, ws, head, body = layout(table, True if self.all_landscape else None)
        lh, gap = line_height(size), 1.2 * size
        nh = max(len(h) for h in head)
        heights = [max(len(c) for c in r) for r in body] or [1]
        body = body or [[["(none)"]] + [[""] for _ in ws[1:]]]
        text_w = (LANDSCAPE if land else PORTRAIT)[0] * 72 - 2 * MARGIN
        cap_h = caption_height((caption or table.caption) + " (continued)", text_w)
        fixed = cap_h + nh * lh + 3 + 2 * size
        whole = fixed + sum(heights) * lh
        full = (LANDSCAPE if land else PORTRAIT)[1] * 72 - 2 * MARGIN
        start, part = 0, 0
        while start < len(body):
            first = min(MIN_ROWS, len(body) - start)
            need = fixed + sum(heights[start:start + first]) * lh
            if part == 0 and whole <= full - 3 * 13.0 and self.pages and \
                    self.room < 0.5 * self.page_room:
                need = whole  # fits a page: not split over this half-full one
            self._room_for(need, land)
            n, used = 0, fixed
            while start + n < len(body) and used + heights[start + n] * lh <= self.room:
                used += heights[start + n] * lh
                n += 1
            left = len(body) - start - n
            if 0 < left < MIN_ROWS and n - (MIN_ROWS - left) >= MIN_ROWS:
                n -= MIN_ROWS - left  # no widow: the next page gets MIN_ROWS rows
            n = max(n, 1)
            cap = caption or table.caption
            self._caption(cap + (" (continued)" if part else ""))
            width = sum(ws) + gap * (len(ws) - 1)
            self._rule(0 + self.y - 2, 0.9, width)
            self.y += 2
            x = 0.0
            for w, h in zip(ws, head, strict=True):
                self._text(x, "\n".join(h), size, weight="bold")
                x += w + gap
            self.y += nh * lh + 2
            self._rule(self.y - 1, 0.5, width)
            self.y += 2
            x = 0.0
            for i, w in enumerate(ws):
                self._text(x, _column([r[i] for r in body[start:start + n]],
                                      heights[start:start + n]), size)
                x += w + gap
            self.y += sum(heights[start:start + n]) * lh + 2
            self._rule(self.y, 0.9, width)
            self.y += 2 * size
            start += n
            part += 1

    def figure(self, draw: Draw, height_in: float, caption: str,
               landscape: bool = True, pad: tuple[float, float, float, float] = (
                   0.6, 0.45, 0.1, 0.3), least: float | None = None) -> None:
        """A figure ``height_in`` inches tall across the text width, drawn by ``draw``
        into its area less ``pad`` (left, bottom, right, top inches: room for labels);
        caption below. ``least`` (inches): where the page has room for that but not for
        ``height_in``, the figure takes the room left instead of a new page."""
        h = height_in * 72
        text_w = (LANDSCAPE if landscape else PORTRAIT)[0] * 72 - 2 * MARGIN
        below = caption_height(caption, text_w) + TEXT
        extra = 3 * self._pending[1] if self._pending else 0.0
        if least is not None and self.pages and (landscape <= self.landscape) and \
                least * 72 + below + extra <= self.room < h + below + extra:
            h = self.room - below - extra - 1.0
        self._room_for(h + below, landscape)
        w_pt, h_pt = self._size
        x0, y1 = self._at(pad[0] * 72, self.y + pad[3] * 72)
        x1, y0 = self._at(w_pt - 2 * MARGIN - pad[2] * 72, self.y + h - pad[1] * 72)
        draw(self.pages[-1], (x0, y0, x1, y1))
        self.y += h + 0.3 * TEXT
        self._caption(caption)
        self.y += TEXT

    def rows_fit(self, fixed_in: float, row_in: float, caption: str,
                 heading: bool = True) -> int:
        """How many rows of ``row_in`` inches a figure of ``fixed_in`` inches plus its
        rows and ``caption`` fits in the room left on this page (0: none)."""
        if not self.pages:
            return 0
        text_w = self._size[0] - 2 * MARGIN
        extra = 3 * self._pending[1] if self._pending and heading else 0.0
        left = (self.room - extra - caption_height(caption, text_w) - TEXT) / 72 - fixed_in
        return max(0, int(left // row_in))

    def save(self, path: Path, metadata: dict) -> None:
        """Write every page into ``path``."""
        with PdfPages(path, metadata=metadata) as pdf:
            for page in self.pages:
                pdf.savefig(page)
