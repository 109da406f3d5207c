"""A small table model and its two renderings: Markdown (pipe tables) and LaTeX (booktabs).

Text in a :class:`Table` is neutral: plain words plus a few symbols (``↓ ↑ ± Δ ✓ × %``) and
metric names such as ``PAG_2.5``; each renderer maps them (e.g. ``PAG$_{2.5}$``, ``$\\pm$``).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

LATEX_PACKAGES = "booktabs, multirow, xcolor, amssymb"


@dataclass
class Cell:
    text: str
    bold: bool = False
    delta: str | None = None  # e.g. "↑0.28", shown after the value
    delta_bad: bool = False  # a degradation (red in LaTeX)

    def __str__(self) -> str:
        return self.text


@dataclass
class Table:
    """``groups``: optional spanning header above ``columns`` as (label, span) pairs covering
    every column; ``rules``: row indices that get a rule above them."""

    title: str
    label: str
    columns: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    groups: list[tuple[str, int]] | None = None
    notes: list[str] = field(default_factory=list)
    rules: set[int] = field(default_factory=set)
    wide: bool = False

    def add(self, cells) -> None:
        row = [c if isinstance(c, Cell) else Cell(str(c)) for c in cells]
        if len(row) != len(self.columns):
            raise ValueError(f"table {self.label}: row of {len(row)} cells, "
                             f"{len(self.columns)} columns")
        self.rows.append(row)


def fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def fmt_ms(mean, std=None, n: int = 1, digits: int = 2) -> str:
    """``mean ± std`` when there are several seeds, else ``mean``."""
    if n > 1 and std is not None and math.isfinite(std):
        return f"{fmt(mean, digits)} ± {fmt(std, digits)}"
    return fmt(mean, digits)


def bold_best(cells: list[Cell], values: list[float | None], higher_better: bool,
              digits: int = 2) -> None:
    """Bold every cell whose value, at the shown precision, equals the best finite one (ties
    all bold; nothing when all shown values are equal)."""
    vals = [round(v, digits) for v in values if v is not None and math.isfinite(v)]
    if len(vals) < 2 or len(set(vals)) == 1:
        return
    best = max(vals) if higher_better else min(vals)
    for c, v in zip(cells, values):
        if v is not None and math.isfinite(v) and round(v, digits) == best:
            c.bold = True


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


def to_markdown(t: Table, level: int = 3) -> str:
    cols, i = [], 0
    for label, span in (t.groups or [("", len(t.columns))]):
        for name in t.columns[i:i + span]:
            cols.append((label or name) if span == 1 else f"{label} {name}".strip())
        i += span
    lines = [f"{'#' * level} {t.title}", ""]
    lines.append("| " + " | ".join(_md(c) for c in cols) + " |")
    lines.append("|" + "|".join(":---" if k == 0 else "---:" for k in range(len(cols))) + "|")
    for row in t.rows:
        lines.append("| " + " | ".join(_md_cell(c) for c in row) + " |")
    for n in t.notes:
        lines += ["", f"_{n}_"]
    return "\n".join(lines) + "\n"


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


def to_latex(t: Table) -> str:
    env = "table*" if t.wide else "table"
    n = len(t.columns)
    lines = [f"\\begin{{{env}}}[t]", "\\centering", f"\\caption{{{tex_escape(t.title)}}}",
             f"\\label{{tab:{t.label}}}", "\\footnotesize",
             f"\\begin{{tabular}}{{l*{{{n - 1}}}{{c}}}}" if n > 1 else "\\begin{tabular}{l}",
             "\\toprule"]
    if t.groups:
        heads, rules, col = [], [], 1
        for label, span in t.groups:
            if span == 1:
                heads.append(f"\\multirow{{2}}{{*}}{{{tex_escape(label)}}}" if label else "")
            else:
                heads.append(f"\\multicolumn{{{span}}}{{c}}{{{tex_escape(label)}}}")
                rules.append(f"\\cmidrule(lr){{{col}-{col + span - 1}}}")
            col += span
        lines.append(" & ".join(heads) + " \\\\")
        lines.extend(rules)
        sub, i = [], 0
        for label, span in t.groups:
            for _ in range(span):
                sub.append("" if span == 1 and label else tex_escape(t.columns[i]))
                i += 1
        lines.append(" & ".join(sub) + " \\\\")
    else:
        lines.append(" & ".join(tex_escape(c) for c in t.columns) + " \\\\")
    lines.append("\\midrule")
    for k, row in enumerate(t.rows):
        if k in t.rules and k > 0:
            lines.append("\\midrule")
        lines.append(" & ".join(_tex_cell(c) for c in row) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    lines += [f"% {tex_escape(note)}" for note in t.notes]
    lines.append(f"\\end{{{env}}}")
    return "\n".join(lines) + "\n"


def render(t: Table, fmt_name: str) -> str:
    return to_latex(t) if fmt_name == "latex" else to_markdown(t)


def note(text: str, fmt_name: str) -> str:
    """A one-line note (e.g. an omitted section)."""
    return f"% {tex_escape(text)}\n" if fmt_name == "latex" else f"_{text}_\n"
