"""The report's "Tiled runs" section (docs/tiles.md, "In the report"): per AOI and tiled method
variant, the tiling, the mosaic's MAE, the seam metric (MAE within a few cells of an interior
tile edge against MAE elsewhere) and, where the same method and config ran on the whole AOI,
that run's MAE overall and on the same band; and one figure per tiled run drawing the tile
layout over its DSM and its error map."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from bench.mosaic import SEAM_BAND_CELLS
from bench.report.items import Figure
from bench.report.maps import RasterCache
from bench.report.runs import Run, Selection, method_sort_key, metric_stats
from bench.report.tables import Col, Table


def tiled_runs(sel: Selection) -> dict[tuple[str, str], list[Run]]:
    """(AOI, method variant label) -> the tiled runs (seeds), every variant, not only the
    reference one."""
    from bench.report.sections import variant_label

    out: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in sel.runs:
        if r.rec.get("tiling") and r.metrics is not None:
            out[(r.aoi, variant_label(r))].append(r)
    return {k: sorted(v, key=lambda r: r.seed) for k, v in out.items()}


def whole_counterparts(sel: Selection, tiled: Run) -> list[Run]:
    """The whole-AOI runs of the same method, AOI and config changes as ``tiled``."""
    return [r for r in sel.runs if r.aoi == tiled.aoi and r.method == tiled.method
            and not r.rec.get("tiling") and r.metrics is not None
            and (r.rec.get("config_diff") or {}) == (tiled.rec.get("config_diff") or {})]


def _mean(vals) -> float | None:
    vals = [float(v) for v in vals if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def whole_band_mae(run: Run, tiled: Run, cache: RasterCache) -> float | None:
    """A whole-AOI run's MAE on the seam band of ``tiled``'s layout (its own registration)."""
    from bench.mosaic import seam_metric

    err = cache.error(run)
    t = tiled.rec["tiling"]
    if err is None:
        return None
    shift = (run.rec.get("evaluation") or {}).get("shift") or {}
    return seam_metric(err, shift, t["row_spans"], t["col_spans"])["mae_band"]


def tiling_section(sel: Selection, cache: RasterCache) -> list:
    groups = tiled_runs(sel)
    if not groups:
        return ["Tiled runs: omitted — no tiled run (bench run --tile-size)"]
    cols = [Col("AOI", digits=None), Col("Method", digits=None), Col("Tiles", digits=None),
            Col("MAE", group="mosaic (m)"), Col("seam band", group="mosaic (m)"),
            Col("elsewhere", group="mosaic (m)"), Col("band / elsewhere", digits=3),
            Col("MAE", group="whole AOI (m)"), Col("seam band", group="whole AOI (m)"),
            Col("Train, all tiles (min)"), Col("Gaussians", digits=0), Col("Seeds", digits=None)]
    rows, figures = [], []
    keys = sorted(groups, key=lambda k: (k[0], method_sort_key(groups[k][0].method), k[1]))
    for aoi, label in keys:
        runs = groups[(aoi, label)]
        t = runs[0].rec["tiling"]
        seams = [r.rec.get("seam") or {} for r in runs]
        whole = [w for r in runs for w in whole_counterparts(sel, r) if w.seed == r.seed]
        band = [whole_band_mae(w, runs[0], cache) for w in whole]
        train = _mean((r.rec.get("times_s") or {}).get("train") for r in runs)
        rows.append([aoi, label, f"{t['rows']} x {t['cols']}", metric_stats(runs, "mae")[0],
                     _mean(s.get("mae_band") for s in seams),
                     _mean(s.get("mae_elsewhere") for s in seams),
                     _mean(s.get("ratio") for s in seams),
                     metric_stats(whole, "mae")[0] if whole else None, _mean(band),
                     None if train is None else train / 60.0,
                     _mean((r.rec.get("method_info") or {}).get("gaussians") for r in runs),
                     ",".join(str(r.seed) for r in runs)])
        figures.append(_layout_figure(runs[0], cache, label))
    table = Table.build(f"Tiled runs (preset {sel.preset})", "tiled_runs", cols, rows)
    table.notes.append(
        "Mosaic: the tiles' DSMs blended with weights falling to zero at interior tile edges, "
        f"evaluated once. Seam band: cells within {SEAM_BAND_CELLS} cells of an interior tile "
        "edge; elsewhere: the other evaluated cells. Whole AOI: the same method and config trained on the whole "
        "AOI, scored on the same band. Train: the tiles' training seconds summed (the "
        "compute, not the wall time). Means over seeds.")
    return [table] + figures


def _layout_figure(run: Run, cache: RasterCache, label: str) -> Figure:
    from bench.report.panels import slug

    return Figure(f"tiles_{slug(run.aoi)}_{slug(label)}_{run.seed}",
                  f"{run.aoi}, {label}, seed {run.seed}: tile layout over the mosaic DSM and "
                  "its absolute error (white: tile edges; the error map is in the registered "
                  "frame)", lambda path: draw_layout(run, cache, path))


def draw_layout(run: Run, cache: RasterCache, path: Path) -> Path:
    """The DSM and the |error| map of a tiled run with each tile's outline."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from bench.report.figures import save
    from bench.report.panels import NODATA_COLOUR

    dsm, err = cache.dsm(run), cache.error(run)
    panels = [("DSM (m)", dsm, "terrain")]
    if err is not None:
        panels.append(("|error| (m)", np.abs(err), "magma"))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), 4.0), squeeze=False,
                             constrained_layout=True)
    for ax, (title, arr, cmap) in zip(axes[0], panels):
        finite = arr[np.isfinite(arr)]
        lo, hi = (np.percentile(finite, [1, 99]) if finite.size else (0.0, 1.0))
        if cmap == "magma":
            lo = 0.0
        cm = matplotlib.colormaps[cmap].with_extremes(bad=NODATA_COLOUR)
        im = ax.imshow(np.ma.masked_invalid(arr), cmap=cm, vmin=lo, vmax=hi,
                       interpolation="nearest")
        for e in run.rec["tiling"]["tiles"]:
            r0, c0, nr, nc = e["window"]
            ax.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), nc, nr, fill=False, edgecolor="white",
                                   linewidth=0.8))
            ax.text(c0 + nc / 2 - 0.5, r0 + nr / 2 - 0.5, e["name"], color="white",
                    fontsize=6, ha="center", va="center")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"{run.aoi}: {run.method}, tiles of {run.rec['tiling']['size_m']:g} m, "
                 f"overlap {run.rec['tiling']['overlap_m']:g} m", fontsize=10)
    return save(fig, path)
