"""Paper-style reports built only from run records (``python -m bench report``).

:data:`bench.report.document.SECTIONS` lists the sections; each is built once as tables
(DataFrames), notes and figures, then rendered as Markdown, LaTeX (booktabs) or a static HTML
page (:mod:`bench.report.html`); a section whose runs are missing becomes a one-line note.
"""
from __future__ import annotations

from pathlib import Path

from bench.report.document import SECTIONS, Report, Section, build, to_text
from bench.report.runs import Selection, load_selection


def build_report(sel: Selection, fmt: str = "markdown", rois: dict | None = None,
                 source: str = "", per_scene: bool = False) -> str:
    """The whole report as text (``fmt`` = ``markdown`` or ``latex``), figures not written;
    ``per_scene``: a block per scene in the per-AOI tables, not per style."""
    return to_text(build(sel, rois, source, per_scene=per_scene), fmt)[0]


def report_from_dir(runs_dir, fmt: str = "markdown", preset: str | None = None,
                    rois: dict | None = None, figures: str | Path | None = None,
                    link_dir: str | Path | None = None, strict: bool = False,
                    per_scene: bool = False) -> tuple[str, list[Path]]:
    """The report of the records under ``runs_dir`` as text, with its figures drawn into
    ``figures`` (and linked relative to ``link_dir``) when given; (text, figure files).
    Unusable records are skipped (``strict``: :class:`bench.records.RecordError`);
    ``per_scene``: as :func:`build_report`."""
    sel = load_selection(runs_dir, preset, strict)
    return to_text(build(sel, rois, str(runs_dir), per_scene=per_scene), fmt, figures, link_dir)


__all__ = ["build_report", "report_from_dir", "build", "to_text", "Report", "Section",
           "SECTIONS", "Selection", "load_selection"]
