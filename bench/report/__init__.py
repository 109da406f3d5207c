"""Paper-style reports built only from run records (``python -m bench report``).

:func:`build_report` renders every section of :mod:`bench.report.sections` in Markdown or
LaTeX (booktabs); a section whose runs are missing becomes a one-line note.
"""
from __future__ import annotations

import os
from pathlib import Path

from bench.report import sections
from bench.report.maps import RasterCache
from bench.report.runs import Selection, load_selection
from bench.report.tables import LATEX_PACKAGES, Table, note, render


def _sections(sel: Selection, cache: RasterCache, rois: dict):
    """(title, items) of every section, in the paper's order. The sections run on a thread
    pool: the raster analyses spend their time in numpy sorts, which release the GIL."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = (("Per-AOI results", sections.results_tables, (sel,)),
            ("Ablation", sections.ablation_table, (sel,)),
            ("Post-hoc replacement", sections.replacement_table, (sel, cache)),
            ("Height-dispersion regularisation", sections.dispersion_table, (sel,)),
            ("Runtime", sections.runtime_table, (sel,)),
            ("Parameter sensitivity", sections.sensitivity_tables, (sel,)),
            ("Dominant-height confidence", sections.confidence_table, (sel, cache)),
            ("Error quartiles", sections.quartile_tables, (sel, cache)),
            ("Pre-HLC risk localisation", sections.risk_table, (sel, cache)),
            ("Local ROI", sections.roi_table, (sel, cache, rois)))
    with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        futures = [(title, pool.submit(fn, *args)) for title, fn, args in jobs]
        return [(title, fut.result()) for title, fut in futures]


def build_report(sel: Selection, fmt: str = "markdown", rois: dict | None = None,
                 source: str = "") -> str:
    """The whole report as text (``fmt`` = ``markdown`` or ``latex``)."""
    cache = RasterCache()
    parts = []
    n = len(sel.runs)
    head = (f"Built from {n} run record(s){' under ' + source if source else ''}; "
            f"method preset {sel.preset}.")
    if fmt == "latex":
        parts.append(f"% HLC-Bench report (python -m bench report --latex)\n% {head}\n"
                     f"% needs \\usepackage{{{LATEX_PACKAGES}}}\n")
    else:
        parts.append(f"# HLC-Bench report\n\n{head}\n")
    for line in sel.notes:
        parts.append(note(line, fmt))
    for title, items in _sections(sel, cache, rois or {}):
        if fmt == "latex":
            parts.append(f"% ---- {title}\n")
        else:
            parts.append(f"## {title}\n")
        for it in items:
            parts.append(render(it, fmt) if isinstance(it, Table) else note(it, fmt))
    return "\n".join(parts)


def report_from_dir(runs_dir, fmt: str = "markdown", preset: str | None = None,
                    rois: dict | None = None, figures: str | Path | None = None
                    ) -> tuple[str, list[Path]]:
    sel = load_selection(runs_dir, preset)
    text = build_report(sel, fmt, rois, str(runs_dir))
    written = []
    if figures is not None:
        from bench.report.figures import write_figures

        written = write_figures(sel, figures)
    return text, written


__all__ = ["build_report", "report_from_dir", "Selection", "load_selection"]
