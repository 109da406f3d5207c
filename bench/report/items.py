"""What a report section holds besides tables (:class:`~bench.report.tables.Table`) and one-line
notes (``str``): figures. Every rendering (Markdown, LaTeX, HTML) renders each kind."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable


@dataclass
class Figure:
    """A figure a section carries (e.g. a convergence plot): ``draw(path)`` writes it as PNG
    when the report writes figures (``--figures`` / ``--html``); ``name`` is its file stem,
    unique in the report."""

    name: str
    caption: str
    draw: Callable[[Path], object]


@dataclass
class FigureGrids:
    """The per-AOI figure grids (:mod:`bench.report.panels`); the rasters are read only when a
    rendering writes figures."""

    sel: object  # bench.report.runs.Selection
    cache: object  # bench.report.maps.RasterCache
    rois: dict
    aois: list[str]


def figure_grids(sel, cache, rois) -> list:
    aois = sel.aois(with_metrics=False)
    if not aois:
        return ["Figures: omitted — no runs"]
    return [FigureGrids(sel, cache, rois, aois)]
