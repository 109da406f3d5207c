"""What the figures of one AOI show: rows of panels sharing one colour range per row (paper
figures 5-7), each panel naming what it is and which run it comes from.

Rows: the input view (RGB); the DSMs (truth first, then each method); absolute errors; the risk
maps (``R_HLC_pre``, ``R_HLC``); ``C_dom``; and per ROI the DSM and error crops. Ranges: DSM
2nd-98th percentile of every shown DSM's finite cells (truth included); |error| 0 to the 98th
percentile of every shown |error|; risk 0 to the 99th percentile of every shown risk (at most 1,
the risk's own bound); C_dom 0-1. Cells without a value are pale blue. One run per method: its
reference variant's lowest seed that every shown method ran (else each method's lowest seed).

:func:`write_panel_pngs` writes one PNG per panel (numpy colour tables, fast: the HTML page);
:mod:`bench.report.figures` draws a row as one matplotlib figure with a colour bar.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.report.inputs import aoi_inputs
from bench.report.maps import RasterCache
from bench.report.method_names import display_name
from bench.report.runs import Run, Selection
from methods.names import C_DOM, DSM_FILE, ERROR_FILE, R_HLC, R_HLC_PRE

RISK_NAMES = (R_HLC_PRE, R_HLC)
NODATA_COLOUR = "#9ecae1"  # cells outside the evaluation (masked, holes): pale blue
# kind -> (row title, colour map, colour-bar label)
KINDS = {"view": ("input view", None, ""),
         "dsm": ("DSM", "terrain", "elevation (m)"),
         "abs_error": ("absolute error (white small, black large)", "gray_r", "|error| (m)"),
         "risk": ("risk maps", "magma", "risk"),
         "c_dom": ("dominant-layer confidence C_dom", "viridis", "C_dom"),
         "roi_dsm": ("DSM", "terrain", "elevation (m)"),
         "roi_abs_error": ("absolute error", "gray_r", "|error| (m)")}


@dataclass
class Panel:
    name: str  # short label: a method's display name, "truth", "HLC-GS R_HLC_pre"
    array: np.ndarray  # (H, W) values, or (H, W, 3) uint8 for the view
    caption: str  # what it shows and which run
    key: str = ""  # the PNG's name part when not ``name``: registry names, e.g. "hlcgs R_HLC_pre"


@dataclass
class PanelRow:
    kind: str
    title: str
    panels: list[Panel]
    lo: float | None = None
    hi: float | None = None
    range_note: str = ""

    @property
    def cmap(self):
        return KINDS[self.kind][1]

    @property
    def label(self):
        return KINDS[self.kind][2]


@dataclass
class AOIPanels:
    aoi: str
    rows: list[PanelRow] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def row(self, kind: str) -> PanelRow | None:
        return next((r for r in self.rows if r.kind == kind), None)


def runs_for(sel: Selection, aoi: str) -> dict[str, Run]:
    methods = [m for m in sel.methods if aoi in sel.by_aoi(m, with_metrics=False)]
    per = {m: {r.seed: r for r in sel.by_aoi(m, with_metrics=False)[aoi]} for m in methods}
    common = set.intersection(*[set(p) for p in per.values()]) if per else set()
    return {m: per[m][min(common)] if common else per[m][min(per[m])] for m in methods}


def run_name(run: Run) -> str:
    """``Method, seed N (run AOI/method/folder)``: which run a panel comes from (the display
    name, then the run folder under the registry name)."""
    return (f"{display_name(run.method)}, seed {run.seed} "
            f"(run {run.aoi}/{run.method}/{run.folder.name})")


def _finite(panels) -> np.ndarray:
    if not panels:
        return np.zeros(0)
    return np.concatenate([p.array[np.isfinite(p.array)] for p in panels])


def _dsm_row(panels, kind, what) -> PanelRow | None:
    vals = _finite(panels)
    if not vals.size:
        return None
    lo, hi = np.percentile(vals, [2, 98])
    return PanelRow(kind, KINDS[kind][0], panels, float(lo), float(hi),
                    f"2nd-98th percentile of every {what} shown")


def _error_row(panels, kind) -> PanelRow | None:
    vals = _finite(panels)
    if not vals.size:
        return None
    return PanelRow(kind, KINDS[kind][0], panels, 0.0, max(float(np.percentile(vals, 98)), 1e-3),
                    "0 to the 98th percentile of every |error| shown")


def aoi_panels(sel: Selection, aoi: str, cache: RasterCache, rois: dict | None = None,
               inputs: bool = True) -> AOIPanels:
    """The panel rows of ``aoi`` (rows without any raster left out). ``inputs``: also read the
    truth DSM and an input view from the records' data root."""
    runs = runs_for(sel, aoi)
    out = AOIPanels(aoi)
    ins = cache.memo(("inputs", aoi), lambda: aoi_inputs(aoi, list(runs.values()))) \
        if inputs and runs else None
    if ins is not None:
        out.notes += ins.notes
        if ins.view is not None:
            out.rows.append(PanelRow("view", KINDS["view"][0], [Panel(
                "view", ins.view, f"{aoi}: input view {Path(ins.view_file).name} (RGB)")]))
    dsms = []
    if ins is not None and ins.truth is not None:
        dsms.append(Panel("truth", ins.truth.data.astype(np.float64),
                          f"{aoi}: ground-truth DSM ({ins.truth_file})"))
    dsms += [Panel(display_name(m), cache.dsm(r), f"{aoi}: DSM of {run_name(r)}", m)
             for m, r in runs.items() if cache.dsm(r) is not None]
    errs = [Panel(display_name(m), np.abs(cache.error(r)),
                  f"{aoi}: |error| of {run_name(r)}, registered, on the truth grid", m)
            for m, r in runs.items() if cache.error(r) is not None]
    risks = [Panel(f"{display_name(m)} {name}", cache.diagnostic(r, name),
                   f"{aoi}: {name} of {run_name(r)}", f"{m} {name}")
             for m, r in runs.items() for name in RISK_NAMES
             if cache.diagnostic(r, name) is not None]
    cdoms = [Panel(display_name(m), cache.diagnostic(r, C_DOM), f"{aoi}: {C_DOM} of {run_name(r)}",
                   m)
             for m, r in runs.items() if cache.diagnostic(r, C_DOM) is not None]
    for row in (_dsm_row(dsms, "dsm", "DSM"), _error_row(errs, "abs_error")):
        if row is not None:
            out.rows.append(row)
    vals = _finite(risks)
    if vals.size:
        out.rows.append(PanelRow("risk", KINDS["risk"][0], risks, 0.0,
                                 float(np.clip(np.percentile(vals, 99), 1e-6, 1.0)),
                                 "0 to the 99th percentile of every risk shown (at most 1)"))
    if cdoms:
        out.rows.append(PanelRow("c_dom", KINDS["c_dom"][0], cdoms, 0.0, 1.0, "0-1"))
    if rois and aoi in rois:
        out.rows += _roi_rows(aoi, rois[aoi], runs, cache, ins)
    return out


def _crop(arr, window):
    c, r, w, h = window
    return arr[r:r + h, c:c + w]


def _roi_rows(aoi, window, runs, cache, ins) -> list[PanelRow]:
    """DSM and |error| crops of the ROI ``window`` (col, row, width, height on the truth grid);
    each DSM's window is the truth window mapped through the rasters' geotransforms."""
    from rasterio.transform import rowcol, xy

    c, r, w, h = window
    where = f"ROI ({c}, {r}, {w}, {h})"
    dsms, errs = [], []
    if ins is not None and ins.truth is not None:
        dsms.append(Panel("truth", _crop(ins.truth.data.astype(np.float64), window),
                          f"{aoi} {where}: ground-truth DSM"))
    for m, run in runs.items():
        err = cache.error(run)
        if err is None:
            continue
        errs.append(Panel(display_name(m), np.abs(_crop(err, window)),
                          f"{aoi} {where}: |error| of {run_name(run)}", m))
        dsm = cache.dsm(run)
        t_err, t_dsm = cache.transform(run, ERROR_FILE), cache.transform(run, DSM_FILE)
        if dsm is None or t_err is None or t_dsm is None:
            continue
        x0, y0 = xy(t_err, r, c, offset="ul")
        r0, c0 = rowcol(t_dsm, x0 + 0.5 * t_dsm.a, y0 + 0.5 * t_dsm.e)
        scale = abs(t_err.a / t_dsm.a)
        win = (int(c0), int(r0), max(1, round(w * scale)), max(1, round(h * scale)))
        crop = _crop(dsm, win)
        if crop.size and min(win[:2]) >= 0:
            dsms.append(Panel(display_name(m), crop, f"{aoi} {where}: DSM of {run_name(run)}",
                              m))
    rows = [_dsm_row(dsms, "roi_dsm", "DSM crop"), _error_row(errs, "roi_abs_error")]
    for row in rows:
        if row is not None:
            row.title = f"{where}: {row.title}"
    return [row for row in rows if row is not None]


# ---------------------------------------------------------------------------- PNG per panel
NODATA_INDEX = 255  # palette entry of cells without a value; 0..254 span [lo, hi]


def palette(cmap: str) -> np.ndarray:
    """(256, 3) uint8: ``cmap`` in 255 steps, then the no-data colour."""
    import matplotlib

    lut = (matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, NODATA_INDEX))[:, :3] * 255.0)
    nodata = [int(NODATA_COLOUR[k:k + 2], 16) for k in (1, 3, 5)]
    return np.vstack([np.round(lut), nodata]).astype(np.uint8)


def colour_index(arr: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) values -> palette indices over [lo, hi] (clipped), NaN -> :data:`NODATA_INDEX`."""
    arr = np.asarray(arr, dtype=np.float64)
    t = (arr - lo) * ((NODATA_INDEX - 1) / max(hi - lo, 1e-12))
    idx = np.clip(np.round(np.nan_to_num(t, nan=0.0)), 0, NODATA_INDEX - 1).astype(np.uint8)
    idx[~np.isfinite(arr)] = NODATA_INDEX
    return idx


def colour_bar(width: int = 256, height: int = 12) -> np.ndarray:
    """Palette indices of a horizontal colour bar, low to high."""
    row = np.linspace(0, NODATA_INDEX - 1, width).round().astype(np.uint8)
    return np.repeat(row[None], height, axis=0)


def _display(arr: np.ndarray, max_side: int) -> np.ndarray:
    step = int(np.ceil(max(arr.shape[:2]) / max_side))
    return arr[::step, ::step] if step > 1 else arr


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


@dataclass
class PanelFile:
    panel: Panel
    path: Path
    size: tuple[int, int]  # (width, height) in pixels


def write_panel_pngs(panels: AOIPanels, out_dir, max_side: int = 512
                     ) -> list[tuple[PanelRow, list[PanelFile], Path | None]]:
    """One PNG per panel under ``out_dir/<AOI>/`` (and a colour bar per row): per row, (row,
    its files, its colour-bar file or None)."""
    from methods.names import path_part
    from metrics.raster_io import write_png

    base = Path(out_dir) / slug(path_part(panels.aoi, "AOI"))
    out = []
    for k, row in enumerate(panels.rows):
        files = []
        pal = palette(row.cmap) if row.cmap else None
        for panel in row.panels:
            img = _display(panel.array, max_side)
            if pal is not None:
                img = colour_index(img, row.lo, row.hi)
            path = write_png(base / f"{k:02d}-{row.kind}-{slug(panel.key or panel.name)}.png",
                             img, pal)
            files.append(PanelFile(panel, path, (img.shape[1], img.shape[0])))
        bar = (write_png(base / f"{k:02d}-{row.kind}-colourbar.png", colour_bar(), pal)
               if pal is not None else None)
        out.append((row, files, bar))
    return out
