"""Qualitative figures as PNG (matplotlib, Agg): per AOI, the DSM, absolute-error and risk maps
of each method side by side with one colour range per AOI and kind (paper figures 5-7).

Ranges: DSM 2nd-98th percentile of every shown DSM's finite cells; |error| 0 to the 98th
percentile of every shown |error|; risk 0 to the 99th percentile of every shown risk (at most 1,
the risk's own bound). Cells without a value are pale blue. One run per method: its reference
variant's lowest seed that every shown method ran (else each method's lowest seed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.report.maps import RasterCache
from bench.report.runs import Selection
from methods.names import R_HLC, R_HLC_PRE

RISK_NAMES = (R_HLC_PRE, R_HLC)
NODATA_COLOUR = "#9ecae1"  # cells outside the evaluation (masked, holes): pale blue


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
    fig_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = fig_path.with_name(f".{fig_path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(fig_path)
    return fig_path


def _runs_for(sel: Selection, aoi: str):
    methods = [m for m in sel.methods if aoi in sel.by_aoi(m, with_metrics=False)]
    per = {m: {r.seed: r for r in sel.by_aoi(m, with_metrics=False)[aoi]} for m in methods}
    common = set.intersection(*[set(p) for p in per.values()]) if per else set()
    return {m: per[m][min(common)] if common else per[m][min(per[m])] for m in methods}


def figure_panels(sel: Selection, aoi: str, cache: RasterCache) -> dict:
    """kind -> (panels [(name, array)], vmin, vmax) for ``dsm``, ``abs_error`` and ``risk``
    (kinds without any raster left out), the range shared by the panels of a kind."""
    runs = _runs_for(sel, aoi)
    out = {}
    dsms = [(m, cache.dsm(r)) for m, r in runs.items() if cache.dsm(r) is not None]
    vals = _finite(dsms)
    if vals.size:
        lo, hi = np.percentile(vals, [2, 98])
        out["dsm"] = (dsms, float(lo), float(hi))
    errs = [(m, np.abs(cache.error(r))) for m, r in runs.items() if cache.error(r) is not None]
    vals = _finite(errs)
    if vals.size:
        out["abs_error"] = (errs, 0.0, max(float(np.percentile(vals, 98)), 1e-3))
    risks = [(f"{m} {name}", cache.diagnostic(r, name)) for m, r in runs.items()
             for name in RISK_NAMES if cache.diagnostic(r, name) is not None]
    vals = _finite(risks)
    if vals.size:
        hi = float(np.clip(np.percentile(vals, 99), 1e-6, 1.0))
        out["risk"] = (risks, 0.0, hi)
    return out


def _finite(panels) -> np.ndarray:
    if not panels:
        return np.zeros(0)
    return np.concatenate([a[np.isfinite(a)] for _, a in panels])


TITLES = {"dsm": ("DSM", "terrain", "elevation (m)"),
          "abs_error": ("absolute error (white small, black large)", "gray_r", "|error| (m)"),
          "risk": ("risk maps", "magma", "risk")}


def write_figures(sel: Selection, out_dir, cache: RasterCache | None = None,
                  aois: list[str] | None = None) -> list[Path]:
    """Write ``<AOI>_dsm.png``, ``<AOI>_abs_error.png`` and ``<AOI>_risk.png`` (when some
    method has a risk raster) for every AOI (or those of ``aois``); returns the files written."""
    cache = cache or RasterCache()
    written = []
    for aoi in aois or sel.aois(with_metrics=False):
        for kind, (panels, lo, hi) in figure_panels(sel, aoi, cache).items():
            title, cmap, label = TITLES[kind]
            written.append(_panel(Path(out_dir) / f"{aoi}_{kind}.png", f"{aoi}: {title}",
                                  panels, lo, hi, cmap, label))
    return written
