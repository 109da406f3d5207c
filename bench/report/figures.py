"""Qualitative figures as PNG (matplotlib, Agg): per AOI, the truth and each method's DSM, the
absolute-error maps and the risk maps side by side, one colour range per AOI and row (paper
figures 5-7). What the rows hold and how their ranges are chosen: :mod:`bench.report.panels`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.report.maps import RasterCache
from bench.report.panels import NODATA_COLOUR, AOIPanels, PanelRow, aoi_panels
from bench.report.runs import Selection

COMBINED_KINDS = ("dsm", "abs_error", "risk")  # one figure each: <AOI>_<kind>.png


def _panel(fig_path: Path, title: str, panels: list[tuple[str, np.ndarray]], vmin, vmax,
           cmap: str, label: str) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    cm = matplotlib.colormaps[cmap].with_extremes(bad=NODATA_COLOUR)
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n + 0.8, 3.4), squeeze=False,
                             constrained_layout=True)
    im = None
    for ax, (name, arr) in zip(axes[0], panels):
        im = ax.imshow(np.ma.masked_invalid(arr), cmap=cm, vmin=vmin, vmax=vmax,
                       interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, label=label)
    fig.suptitle(title, fontsize=10)
    return save(fig, fig_path)


def save(fig, path) -> Path:
    """Write a matplotlib figure as PNG atomically and close it (what a section's
    :class:`~bench.report.items.Figure` ``draw`` calls)."""
    import matplotlib.pyplot as plt

    from metrics.raster_io import atomic_output

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


def figure_panels(sel: Selection, aoi: str, cache: RasterCache) -> dict:
    """kind -> (panels [(name, array)], vmin, vmax) for ``dsm`` (the truth first when its file
    is found), ``abs_error`` and ``risk`` (kinds without any raster left out)."""
    rows = aoi_panels(sel, aoi, cache).rows
    return {r.kind: ([(p.name, p.array) for p in r.panels], r.lo, r.hi)
            for r in rows if r.kind in COMBINED_KINDS}


def combined_path(out_dir, aoi: str, kind: str) -> Path:
    """``<out_dir>/<AOI>_<kind>.png``; a ValueError for an AOI name that is no path part."""
    from methods.names import path_part

    return Path(out_dir) / f"{path_part(aoi, 'AOI')}_{kind}.png"


def write_combined(panels: AOIPanels, out_dir) -> list[tuple[PanelRow, Path]]:
    """One figure per row of :data:`COMBINED_KINDS` present; (row, file) each."""
    out = []
    for row in panels.rows:
        if row.kind not in COMBINED_KINDS:
            continue
        path = _panel(combined_path(out_dir, panels.aoi, row.kind), f"{panels.aoi}: {row.title}",
                      [(p.name, p.array) for p in row.panels], row.lo, row.hi, row.cmap,
                      row.label)
        out.append((row, path))
    return out


def write_figures(sel: Selection, out_dir, cache: RasterCache | None = None,
                  aois: list[str] | None = None) -> list[Path]:
    """Write ``<AOI>_dsm.png``, ``<AOI>_abs_error.png`` and ``<AOI>_risk.png`` (when some
    method has a risk raster) for every AOI (or those of ``aois``); returns the files written."""
    cache = cache or RasterCache()
    written = []
    for aoi in aois or sel.aois(with_metrics=False):
        written += [p for _, p in write_combined(aoi_panels(sel, aoi, cache), out_dir)]
    return written
