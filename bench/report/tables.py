"""The report's table model: a pandas DataFrame of values built once, with its caption and the
metadata the renderings need (column groups, digits, which direction is best, seed spreads,
deltas against a reference row, row blocks), rendered to Markdown (pipe tables), LaTeX (pandas'
Styler, booktabs), HTML (``DataFrame.to_html``) and CSV (``DataFrame.to_csv``) from there. A table
wider than a page is split for Markdown and LaTeX (:meth:`Table.parts`), never for HTML and CSV.

Text in a :class:`Table` is neutral: plain words plus a few symbols (``↓ ↑ ± Δ ✓ × %``) and
metric names such as ``PAG_2.5``; each format maps them (e.g. ``PAG$_{2.5}$``, ``$\\pm$``).
"""
from __future__ import annotations

import html
import math
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

LATEX_PACKAGES = "booktabs, multirow, xcolor, amssymb, graphicx"

# The widest table a page holds (Table.parts), in characters of the neutral cell text: a
# full-width float of a two-column journal page (table*, about 520 pt) at the tables'
# \footnotesize (8 pt type, whose digits, points, spaces and ± average about 3.5 pt a
# character) holds about 150, a column's padding (2 x \tabcolsep = 12 pt) counted as 3.
PAGE_CHARS = 150
COLUMN_PAD_CHARS = 3


@dataclass(frozen=True)
class Col:
    """One column: header ``name`` under the spanning header ``group`` (``""``: none);
    ``digits`` for numbers (``None``: a text column); ``best`` ``"min"`` / ``"max"`` bolds the
    best value of each row block (ties all bold; nothing when all shown values are equal)."""

    name: str
    group: str = ""
    digits: int | None = 2
    best: str | None = None


@dataclass
class Cell:
    """A rendered cell, before a format's markup."""

    text: str
    bold: bool = False
    delta: str | None = None  # e.g. "↑0.28", shown after the value
    delta_bad: bool = False  # a degradation (red in LaTeX and HTML)


@dataclass
class Table:
    """``frame``: one column per :class:`Col` (a (group, name) MultiIndex when any column has a
    group), numbers as floats (NaN = no value) or text. ``std``: the seed spread of the numbers
    (NaN where single-seed), shown as ``mean ± std``. ``blocks``: first rows of the row blocks
    (a rule above each; best values are per block). ``delta_ref``: the row the other rows'
    numbers are compared with (shown as ``↑0.28``; red when worse by the column's ``best``).
    ``text``: words shown instead of a number (e.g. ``no truth``), None elsewhere."""

    title: str
    label: str
    columns: list[Col]
    frame: pd.DataFrame
    std: pd.DataFrame | None = None
    blocks: list[int] = field(default_factory=list)
    delta_ref: int | None = None
    text: pd.DataFrame | None = None
    notes: list[str] = field(default_factory=list)
    wide: bool = False

    @classmethod
    def build(cls, title: str, label: str, columns: list[Col], rows: list[list],
              std: list[list] | None = None, **kw) -> "Table":
        """A table from rows of values (numbers, None or text), one per column."""
        for row in rows:
            if len(row) != len(columns):
                raise ValueError(f"table {label}: row of {len(row)} cells, {len(columns)} "
                                 "columns")
        index = _column_index(columns)
        data, words = {}, {}
        for j, c in enumerate(columns):
            vals = [r[j] for r in rows]
            if c.digits is None:
                data[j] = pd.Series(["" if v is None else str(v) for v in vals], dtype=object)
            else:
                data[j] = pd.Series([math.nan if isinstance(v, str) else _num(v) for v in vals],
                                    dtype="float64")
                words[j] = pd.Series([v if isinstance(v, str) else None for v in vals],
                                     dtype=object)
        frame = pd.DataFrame(data, index=range(len(rows)))
        frame.columns = index
        text = None
        if any(w.notna().any() for w in words.values()):
            text = pd.DataFrame({j: words.get(j, pd.Series([None] * len(rows), dtype=object))
                                 for j in range(len(columns))}, index=range(len(rows)))
            text.columns = index
        kw.setdefault("text", text)
        sd = None
        if std is not None:
            sd = pd.DataFrame([[_num(v) for v in r] for r in std], columns=index, dtype="float64")
        return cls(title, label, list(columns), frame, sd, **kw)

    # ------------------------------------------------------------------ neutral cells
    def headers(self) -> list[str]:
        """Flat header labels: ``group name`` (``name`` when ungrouped)."""
        return [f"{c.group} {c.name}".strip() if c.group else c.name for c in self.columns]

    def cells(self) -> list[list[Cell]]:
        n = len(self.frame)
        out = [[None] * len(self.columns) for _ in range(n)]
        starts = sorted({0, *[b for b in self.blocks if 0 < b < n]})
        for j, c in enumerate(self.columns):
            col = self.frame.iloc[:, j]
            if c.digits is None:
                for i in range(n):
                    out[i][j] = Cell(str(col.iloc[i]))
                continue
            vals = col.to_numpy(dtype=float)
            sds = (self.std.iloc[:, j].to_numpy(dtype=float) if self.std is not None
                   else np.full(n, np.nan))
            words = self.text.iloc[:, j] if self.text is not None else None
            for i in range(n):
                if words is not None and isinstance(words.iloc[i], str):
                    out[i][j] = Cell(words.iloc[i])
                    continue
                out[i][j] = Cell(fmt_ms(vals[i], sds[i], 2 if math.isfinite(sds[i]) else 1,
                                        c.digits))
            if c.best:
                for a, b in zip(starts, starts[1:] + [n]):
                    for i in _best_rows(vals[a:b], c.best == "max", c.digits):
                        out[a + i][j].bold = True
            if self.delta_ref is not None:
                ref = vals[self.delta_ref]
                for i in range(n):
                    if i == self.delta_ref or not (math.isfinite(vals[i]) and math.isfinite(ref)):
                        continue
                    d = vals[i] - ref
                    if abs(d) >= 0.5 * 10 ** -c.digits:
                        out[i][j].delta = f"{'↑' if d > 0 else '↓'}{abs(d):.{c.digits}f}"
                        out[i][j].delta_bad = (d < 0) if c.best == "max" else (d > 0)
        return out

    def values(self) -> pd.DataFrame:
        """The numbers and text with flat headers, each seed spread as a ``<column> std``
        column after its column (the CSV rendering)."""
        out = {}
        for j, h in enumerate(self.headers()):
            out[h] = self.frame.iloc[:, j].to_numpy()
            if self.std is not None and self.std.iloc[:, j].notna().any():
                out[f"{h} std"] = self.std.iloc[:, j].to_numpy()
        return pd.DataFrame(out)

    # ------------------------------------------------------------------ page width
    def column_widths(self) -> list[int]:
        """Per column, the characters of its widest cell (a delta shown as `` (↑0.28)``) or
        of its header name."""
        widths = [len(c.name) for c in self.columns]
        for row in self.cells():
            for j, cell in enumerate(row):
                n = len(cell.text) + (len(cell.delta) + 3 if cell.delta else 0)
                widths[j] = max(widths[j], n)
        return widths

    def parts(self, page_chars: int = PAGE_CHARS) -> list["Table"]:
        """The table as tables no wider than ``page_chars`` (:data:`PAGE_CHARS`): itself when
        it fits, else several, each repeating the leading ungrouped text columns (the row
        labels, e.g. Method) and taking the next column groups whole (a group is never cut;
        an ungrouped column is a group of its own) while they fit; a group wider than a page
        alone is a part alone. Parts are titled ``(part k of n)``, the first keeps the label,
        the others get ``_k``; the notes go with the last. The HTML page and the CSV keep the
        whole table (the page scrolls, and sorts across all columns)."""
        widths = [w + COLUMN_PAD_CHARS for w in self.column_widths()]
        if sum(widths) <= page_chars:
            return [self]
        n_key = 0
        while (n_key < len(self.columns) and self.columns[n_key].digits is None
               and not self.columns[n_key].group):
            n_key += 1
        chunks: list[list[int]] = []
        for j in range(n_key, len(self.columns)):
            group = self.columns[j].group
            if chunks and group and self.columns[chunks[-1][-1]].group == group:
                chunks[-1].append(j)
            else:
                chunks.append([j])

        def chunk_width(idx: list[int]) -> int:
            group = self.columns[idx[0]].group
            return max(sum(widths[j] for j in idx), len(group) + COLUMN_PAD_CHARS)

        key_width = sum(widths[:n_key])
        packed: list[list[int]] = []
        used = page_chars  # forces a new part for the first chunk
        for idx in chunks:
            w = chunk_width(idx)
            if used + w > page_chars:
                packed.append([])
                used = key_width
            packed[-1] += idx
            used += w
        if len(packed) == 1:
            return [self]
        return [self._part(list(range(n_key)) + idx, k + 1, len(packed))
                for k, idx in enumerate(packed)]

    def _part(self, idx: list[int], k: int, n: int) -> "Table":
        columns = [self.columns[j] for j in idx]
        index = _column_index(columns)

        def cut(df):
            if df is None:
                return None
            out = df.iloc[:, idx].copy()
            out.columns = index
            return out

        return Table(f"{self.title} (part {k} of {n})",
                     self.label if k == 1 else f"{self.label}_{k}", columns, cut(self.frame),
                     cut(self.std), list(self.blocks), self.delta_ref, cut(self.text),
                     list(self.notes) if k == n else [], wide=True)

    # ------------------------------------------------------------------ renderings
    def to_markdown(self, level: int = 3, split: bool = True) -> str:
        """Pipe tables under ``###`` titles, one per part (:meth:`parts`; ``split=False``: the
        whole table, for a terminal rather than a page). Cells are not padded to a common width
        (as tabulate would): a row's line changes only when its own cells do."""
        return "\n".join(t._markdown(level) for t in (self.parts() if split else [self]))

    def _markdown(self, level: int) -> str:
        align = [":---" if j == 0 or c.digits is None else "---:"
                 for j, c in enumerate(self.columns)]
        lines = [f"{'#' * level} {self.title}", "",
                 "| " + " | ".join(_md(h) for h in self.headers()) + " |",
                 "|" + "|".join(align) + "|"]
        lines += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in self.cells()]
        for n in self.notes:
            lines += ["", f"_{n}_"]
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        """One booktabs float per part (:meth:`parts`): a tabular no page holds becomes
        several."""
        return "\n".join(t._latex() for t in self.parts())

    def _latex(self) -> str:
        rows = [[_tex_cell(c) for c in r] for r in self.cells()]
        grouped = isinstance(self.frame.columns, pd.MultiIndex)
        cols = (pd.MultiIndex.from_tuples([(tex_escape(c.group), tex_escape(c.name))
                                           for c in self.columns]) if grouped
                else [tex_escape(c.name) for c in self.columns])
        n = len(self.columns)
        styler = pd.DataFrame(rows, columns=cols).style.hide(axis="index")
        styler.set_table_styles([{"selector": "footnotesize", "props": ":;"}], overwrite=True)
        text = styler.to_latex(
            hrules=True, multicol_align="c", position="t", position_float="centering",
            column_format=f"l*{{{n - 1}}}{{c}}" if n > 1 else "l",
            environment="table*" if self.wide else "table",
            caption=tex_escape(self.title), label=f"tab:{self.label}")
        lines = text.splitlines()
        top = lines.index("\\toprule")
        if grouped:  # a rule under each spanning header
            rules, col = [], 1
            for group, span in _spans(self.columns):
                if group and span > 1:
                    rules.append(f"\\cmidrule(lr){{{col}-{col + span - 1}}}")
                col += span
            lines[top + 2:top + 2] = rules
        first = lines.index("\\midrule") + 1
        for b in sorted(self.blocks, reverse=True):
            if 0 < b < len(rows):
                lines.insert(first + b, "\\midrule")
        end = lines.index("\\end{tabular}") + 1
        lines[end:end] = [f"% {tex_escape(note)}" for note in self.notes]
        return "\n".join(lines) + "\n"

    def to_html(self) -> str:
        """The table as an HTML fragment (class ``sortable``; best in ``<strong>``)."""
        rows = [[_html_cell(c) for c in r] for r in self.cells()]
        if isinstance(self.frame.columns, pd.MultiIndex):
            cols = pd.MultiIndex.from_tuples([(html.escape(c.group), html.escape(c.name))
                                              for c in self.columns])
        else:
            cols = [html.escape(c.name) for c in self.columns]
        body = pd.DataFrame(rows, columns=cols)
        table = body.to_html(index=False, escape=False, border=0, classes="sortable",
                             table_id=f"tab-{self.label}")
        notes = "".join(f'<p class="note">{html.escape(n)}</p>' for n in self.notes)
        return f'<h3 id="h-{self.label}">{html.escape(self.title)}</h3>\n{table}\n{notes}\n'

    def to_csv(self) -> str:
        return self.values().to_csv(index=False)

    def _repr_html_(self) -> str:  # notebooks
        return self.to_html()

    def __repr__(self) -> str:
        return f"Table({self.label!r}, {len(self.frame)} rows)\n{self.to_markdown()}"


def _column_index(columns: list[Col]):
    if any(c.group for c in columns):
        return pd.MultiIndex.from_tuples([(c.group, c.name) for c in columns])
    return pd.Index([c.name for c in columns])


def _spans(columns: list[Col]) -> list[tuple[str, int]]:
    out: list[list] = []
    for c in columns:
        if out and out[-1][0] == c.group and c.group:
            out[-1][1] += 1
        else:
            out.append([c.group, 1])
    return [(g, s) for g, s in out]


def _num(v) -> float:
    if v is None:
        return math.nan
    return float(v)


def _best_rows(vals: np.ndarray, higher_better: bool, digits: int) -> list[int]:
    shown = [(i, round(float(v), digits)) for i, v in enumerate(vals) if math.isfinite(v)]
    if len(shown) < 2 or len({v for _, v in shown}) == 1:
        return []
    best = (max if higher_better else min)(v for _, v in shown)
    return [i for i, v in shown if v == best]


def fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def fmt_ms(mean, std=None, n: int = 1, digits: int = 2) -> str:
    """``mean ± std`` when there are several seeds, else ``mean``."""
    if n > 1 and std is not None and math.isfinite(std):
        return f"{fmt(mean, digits)} ± {fmt(std, digits)}"
    return fmt(mean, digits)


# ---------------------------------------------------------------------------- Markdown
def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _md_cell(c: Cell) -> str:
    t = _md(c.text)
    if c.bold and t not in ("", "–"):
        t = f"**{t}**"
    if c.delta:
        t += f" ({_md(c.delta)})"
    return t


# ---------------------------------------------------------------------------- LaTeX
_PAG = re.compile(r"PAG_(\d+(?:\.\d+)?)")
_SYMBOLS = {"↓": r"$\downarrow$", "↑": r"$\uparrow$", "±": r"$\pm$", "Δ": r"$\Delta$",
            "✓": r"$\checkmark$", "×": r"$\times$", "–": "--", "τ": r"$\tau$",
            "η": r"$\eta$",
            "≥": r"$\geq$", "≤": r"$\leq$"}


def tex_escape(text: str) -> str:
    """Neutral table text as LaTeX."""
    out = []
    pieces = _PAG.split(text)
    for k, piece in enumerate(pieces):
        if k % 2 == 1:
            out.append(f"PAG$_{{{piece}}}$")
            continue
        s = piece
        for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("$", r"\$"),
                     ("#", r"\#"), ("_", r"\_"), ("{", r"\{"), ("}", r"\}"), ("~", r"\~{}"),
                     ("^", r"\^{}")):
            s = s.replace(a, b)
        for a, b in _SYMBOLS.items():
            s = s.replace(a, b)
        out.append(s)
    return "".join(out)


def _tex_cell(c: Cell) -> str:
    t = tex_escape(c.text)
    if c.bold and c.text not in ("", "–"):
        t = f"\\textbf{{{t}}}"
    if c.delta:
        d = tex_escape(c.delta)
        t += f"{{\\color{{red}}{d}}}" if c.delta_bad else f"{{\\footnotesize {d}}}"
    return t


# ---------------------------------------------------------------------------- HTML
def _html_cell(c: Cell) -> str:
    t = html.escape(c.text)
    if c.bold and c.text not in ("", "–"):
        t = f"<strong>{t}</strong>"
    if c.delta:
        cls = "delta bad" if c.delta_bad else "delta"
        t += f' <span class="{cls}">({html.escape(c.delta)})</span>'
    return t


# ---------------------------------------------------------------------------- notes
def render(t: Table, fmt_name: str) -> str:
    return t.to_latex() if fmt_name == "latex" else t.to_markdown()


def note(text: str, fmt_name: str) -> str:
    """A one-line note (e.g. an omitted section)."""
    return f"% {tex_escape(text)}\n" if fmt_name == "latex" else f"_{text}_\n"
