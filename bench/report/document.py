"""The report as a document: :data:`SECTIONS`, the one list of its sections, built once from the
records (:func:`build`), and its text renderings (Markdown, LaTeX: :func:`to_text`); the HTML
page is :mod:`bench.report.html`.

A section is one :class:`Section` entry: a key (``bench.results.table(df, key)``), a title and a
builder returning tables, one-line notes and figures (:mod:`bench.report.items`); every
rendering renders every section, so a new section is one entry here.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from bench.report import convergence, hlc_gradients, paired_sections, sections, tiles
from bench.report.items import Figure, FigureGrids, figure_grids
from bench.report.maps import RasterCache
from bench.report.runs import Selection
from bench.report.tables import LATEX_PACKAGES, Table, note, tex_escape


@dataclass(frozen=True)
class Section:
    """``build(*needs)``: ``needs`` names what it takes of :class:`Inputs` (``sel``, ``cache``,
    ``rois``, ``per_scene``)."""

    key: str
    title: str
    build: Callable[..., list]
    needs: tuple[str, ...] = ("sel",)


SECTIONS: list[Section] = [
    Section("main", "Main comparison", sections.main_tables),
    Section("results", "Per-AOI results", sections.results_tables, ("sel", "per_scene")),
    *(Section(*entry) for entry in paired_sections.PAIRED_SECTIONS),
    Section("ablation", "Ablation", sections.ablation_table),
    Section("hlc_gradients", "HLC gradient diagnostics", hlc_gradients.hlc_gradient_table),
    Section("replacement", "Post-hoc replacement", sections.replacement_table, ("sel", "cache")),
    Section("dispersion", "Height-dispersion regularisation", sections.dispersion_table),
    Section("runtime", "Runtime", sections.runtime_table),
    Section("tiling", "Tiled runs", tiles.tiling_section, ("sel", "cache")),
    Section("sensitivity", "Parameter sensitivity", sections.sensitivity_tables),
    Section("confidence", "Dominant-height confidence", sections.confidence_table,
            ("sel", "cache")),
    Section("quartiles", "Error quartiles", sections.quartile_tables,
            ("sel", "cache", "per_scene")),
    Section("risk", "Pre-HLC risk localisation", sections.risk_table,
            ("sel", "cache", "per_scene")),
    Section("roi", "Local ROI", sections.roi_table, ("sel", "cache", "rois")),
    Section("convergence", "Convergence", convergence.convergence_section),
    Section("figures", "Figures", figure_grids, ("sel", "cache", "rois")),
]


@dataclass
class Inputs:
    """What the sections are built from; ``per_scene``: per-AOI tables with a block per scene
    instead of one per style (:mod:`bench.report.scene_groups`)."""

    sel: Selection
    cache: RasterCache = field(default_factory=RasterCache)
    rois: dict = field(default_factory=dict)
    per_scene: bool = False


@dataclass
class Report:
    head: str  # what it was built from
    notes: list[str]  # the selection's notes (records left out...)
    parts: list[tuple[Section, list]]  # each section with its items
    inputs: Inputs


def section(key: str) -> Section:
    for s in SECTIONS:
        if s.key == key:
            return s
    raise KeyError(f"no report section {key!r}; choose one of "
                   f"{', '.join(s.key for s in SECTIONS)}")


def build(sel: Selection, rois: dict | None = None, source: str = "",
          keys: list[str] | None = None, cache: RasterCache | None = None,
          per_scene: bool = False) -> Report:
    """Every section (or those of ``keys``), in the paper's order; ``per_scene``: see
    :class:`Inputs`. The sections run on a thread pool: the raster analyses spend their time
    in numpy sorts, which release the GIL."""
    from concurrent.futures import ThreadPoolExecutor

    inputs = Inputs(sel, cache or RasterCache(), dict(rois or {}), per_scene)
    chosen = SECTIONS if keys is None else [section(k) for k in keys]
    with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        futures = [(s, pool.submit(s.build, *(getattr(inputs, n) for n in s.needs)))
                   for s in chosen]
        parts = [(s, fut.result()) for s, fut in futures]
    head = (f"Built from {len(sel.runs)} run record(s){' under ' + source if source else ''}; "
            f"method preset {sel.preset}.")
    return Report(head, list(sel.notes), parts, inputs)


# ---------------------------------------------------------------------------- text renderings
NOT_WRITTEN = "not written (bench report --figures DIR writes the PNGs, --html DIR the page)"


def _link(path: Path, link_dir: Path | None) -> str:
    return Path(os.path.relpath(path, link_dir or Path.cwd())).as_posix()


def _figure_text(title: str, path: Path, fmt: str, link_dir, details: str = "") -> str:
    """A linked figure: ``title`` as its alt text (Markdown) or caption, ``details`` after."""
    caption = f"{title}. {details}" if details else title
    if fmt == "latex":
        return ("\\begin{figure*}[t]\n\\centering\n"
                f"\\includegraphics[width=\\linewidth]{{{_link(path, link_dir)}}}\n"
                f"\\caption{{{tex_escape(caption)}}}\n\\end{{figure*}}\n")
    text = f"![{title.replace(']', ')')}]({_link(path, link_dir)})\n"
    return text + (f"\n_{details}_\n" if details else "")


def _grids_text(item: FigureGrids, fmt: str, figures_dir, link_dir, written) -> list[str]:
    from bench.report.figures import write_combined
    from bench.report.panels import aoi_panels

    if figures_dir is None:
        return [note(f"Figures: {NOT_WRITTEN}", fmt)]
    out = []
    for aoi in item.aois:
        panels = aoi_panels(item.sel, aoi, item.cache, item.rois)
        out.append(f"% -- {aoi}\n" if fmt == "latex" else f"#### {aoi}\n")
        for row, path in write_combined(panels, figures_dir):
            written.append(path)
            names = "; ".join(p.caption.split(": ", 1)[-1] for p in row.panels)
            out.append(_figure_text(f"{aoi}: {row.title}", path, fmt, link_dir,
                                    f"One colour range, {row.lo:.3g} to {row.hi:.3g} "
                                    f"({row.range_note}). Left to right: {names}."))
        out += [note(n, fmt) for n in panels.notes]
    return out


def to_text(report: Report, fmt: str = "markdown", figures_dir=None,
            link_dir=None) -> tuple[str, list[Path]]:
    """The report as Markdown or LaTeX, and the figure files written: with ``figures_dir``
    every figure is drawn there and linked (relative to ``link_dir``, default the current
    folder), else named in a note."""
    written: list[Path] = []
    parts = []
    if fmt == "latex":
        parts.append(f"% HLC-Bench report (python -m bench report --latex)\n% {report.head}\n"
                     f"% needs \\usepackage{{{LATEX_PACKAGES}}}\n")
    else:
        parts.append(f"# HLC-Bench report\n\n{report.head}\n")
    parts += [note(line, fmt) for line in report.notes]
    for sec, items in report.parts:
        parts.append(f"% ---- {sec.title}\n" if fmt == "latex" else f"## {sec.title}\n")
        for it in items:
            if isinstance(it, Table):
                parts.append(it.to_latex() if fmt == "latex" else it.to_markdown())
            elif isinstance(it, Figure):
                if figures_dir is None:
                    parts.append(note(f"Figure ({it.caption}): {NOT_WRITTEN}", fmt))
                else:
                    path = Path(figures_dir) / f"{it.name}.png"
                    it.draw(path)
                    written.append(path)
                    parts.append(_figure_text(it.caption, path, fmt, link_dir))
            elif isinstance(it, FigureGrids):
                parts += _grids_text(it, fmt, figures_dir, link_dir, written)
            else:
                parts.append(note(str(it), fmt))
    return "\n".join(parts), written
