"""Stratified analyses of signed error maps on the truth grid (paper section 5).

Inputs are ``Evaluation.error``-style float arrays (registered - truth, NaN outside the
evaluated cells) and rasters on the same grid; ``valid`` selects the cells (use the strict
common mask of :func:`metrics.evaluate.evaluate_common` to compare methods). Cells where any
input is non-finite are left out. Each function returns a pandas DataFrame shaped like the
paper's table (column names in snake_case). Rankings use a stable sort, so ties keep raster
(row-major) order.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from rasterio.transform import Affine
from scipy import ndimage

from metrics.errors import EvaluationError
from metrics.scores import DEFAULT_PAG, error_metrics


def _cells(valid, *arrays, names) -> tuple[np.ndarray, ...]:
    """1-D values of ``arrays`` over ``valid`` and finite in all; checks shapes."""
    valid = np.asarray(valid)
    if valid.dtype != bool:
        raise EvaluationError(f"valid must be a boolean array, got {valid.dtype}")
    arrs = [np.asarray(a, dtype=np.float64) for a in arrays]
    for a, n in zip(arrs, names):
        if a.shape != valid.shape:
            raise EvaluationError(f"{n} shape {a.shape} differs from valid's {valid.shape}")
    sel = valid.copy()
    for a in arrs:
        sel &= np.isfinite(a)
    if not sel.any():
        raise EvaluationError(f"no valid cell where {', '.join(names)} are all finite")
    return tuple(a[sel] for a in arrs)


def _mae(e: np.ndarray) -> float:
    return float(np.mean(np.abs(e))) if e.size else float("nan")


def _pag(e: np.ndarray, tau: float) -> float:
    return float(100.0 * np.count_nonzero(np.abs(e) <= tau) / e.size) if e.size else float("nan")


def confidence_bins(c_dom, method_error, dominant_error, valid,
                    edges=(0.0, 0.2, 0.4, 0.6, 0.8, 1.0)) -> pd.DataFrame:
    """Paper table ``tab:confidence_accuracy``: cells binned by ``C_dom``.

    Bins are ``[e_k, e_{k+1})``, the last one closed ``[e_{K-1}, e_K]``. Coverage is the bin's
    share (percent) of the cells considered; a finite ``C_dom`` outside ``[e_0, e_K]`` is an
    error. An empty bin has ``n = 0`` and NaN MAEs. Columns: ``confidence`` (label), ``lo``,
    ``hi``, ``n``, ``coverage_pct``, ``method_mae``, ``dominant_mae``.
    """
    edges = np.asarray(edges, dtype=np.float64)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise EvaluationError(f"edges must be increasing, got {edges.tolist()}")
    c, em, ed = _cells(valid, c_dom, method_error, dominant_error,
                       names=("c_dom", "method_error", "dominant_error"))
    out_of_range = int(np.count_nonzero((c < edges[0]) | (c > edges[-1])))
    if out_of_range:
        raise EvaluationError(f"c_dom: {out_of_range} cells outside [{edges[0]:g}, "
                              f"{edges[-1]:g}]")
    k = np.searchsorted(edges, c, side="right") - 1
    k = np.minimum(k, edges.size - 2)  # c == last edge joins the last bin
    tenths = np.allclose(edges * 10, np.round(edges * 10), rtol=0, atol=1e-9)
    fmt = "{:.1f}" if tenths else "{:g}"
    rows = []
    for b in range(edges.size - 1):
        sel = k == b
        n = int(sel.sum())
        label = f"{fmt.format(edges[b])}-{fmt.format(edges[b + 1])}"
        rows.append({"confidence": label, "lo": edges[b],
                     "hi": edges[b + 1], "n": n, "coverage_pct": 100.0 * n / c.size,
                     "method_mae": _mae(em[sel]), "dominant_mae": _mae(ed[sel])})
    return pd.DataFrame(rows)


def error_quartiles(baseline_error, candidate_error, valid) -> pd.DataFrame:
    """Paper table ``tab:error_quartile``: cells ranked by the baseline's ``|error|``, Q1-Q4.

    The ranked cells are split into four groups of equal size (sizes differ by at most one
    when the count is not a multiple of 4; the first groups get the extra cells). Columns:
    ``quartile``, ``n``, ``abs_error_lo`` / ``abs_error_hi`` (baseline ``|e|`` range),
    ``baseline_mae``, ``candidate_mae``, ``delta_mae`` (= baseline - candidate; positive is an
    improvement).
    """
    eb, ec = _cells(valid, baseline_error, candidate_error,
                    names=("baseline_error", "candidate_error"))
    if eb.size < 4:
        raise EvaluationError(f"error_quartiles: {eb.size} cells, need at least 4")
    order = np.argsort(np.abs(eb), kind="stable")
    rows = []
    for q, idx in enumerate(np.array_split(order, 4), start=1):
        ab = np.abs(eb[idx])
        rows.append({"quartile": f"Q{q}", "n": int(idx.size), "abs_error_lo": float(ab.min()),
                     "abs_error_hi": float(ab.max()), "baseline_mae": _mae(eb[idx]),
                     "candidate_mae": _mae(ec[idx]),
                     "delta_mae": _mae(eb[idx]) - _mae(ec[idx])})
    return pd.DataFrame(rows)


def risk_localisation(risk, baseline_error, candidate_error, valid, fractions=(0.1, 0.2),
                      pag_tau: float = 2.5) -> pd.DataFrame:
    """Paper section "Pre-HLC Risk Localization": cells ranked by ``risk`` (highest first).

    For each fraction ``f`` the top ``round(f * n)`` cells (at least 1, at most ``n - 1``) and
    their complement. Columns: ``region`` ("top 10%" / "rest 90%"), ``fraction``, ``n``,
    ``baseline_mae``, ``candidate_mae``, ``mae_reduction`` (baseline - candidate),
    ``baseline_pag``, ``candidate_pag``, ``pag_gain`` (candidate - baseline, points, at
    ``pag_tau``) and ``reduction_ratio`` = top's ``mae_reduction`` / complement's (on the top
    row; NaN on the complement row; +-inf when the complement's reduction is 0).
    """
    rk, eb, ec = _cells(valid, risk, baseline_error, candidate_error,
                        names=("risk", "baseline_error", "candidate_error"))
    n = rk.size
    if n < 2:
        raise EvaluationError(f"risk_localisation: {n} cell, need at least 2")
    order = np.argsort(-rk, kind="stable")
    rows = []
    for f in fractions:
        if not 0.0 < f < 1.0:
            raise EvaluationError(f"risk_localisation: fraction {f} not in (0, 1)")
        k = int(min(max(round(f * n), 1), n - 1))
        parts = []
        for region, idx in ((f"top {100 * f:g}%", order[:k]),
                            (f"rest {100 * (1 - f):g}%", order[k:])):
            mb, mc = _mae(eb[idx]), _mae(ec[idx])
            pb, pc = _pag(eb[idx], pag_tau), _pag(ec[idx], pag_tau)
            parts.append({"region": region, "fraction": float(f), "n": int(idx.size),
                          "baseline_mae": mb, "candidate_mae": mc, "mae_reduction": mb - mc,
                          "baseline_pag": pb, "candidate_pag": pc, "pag_gain": pc - pb})
        top, rest = parts
        with np.errstate(divide="ignore", invalid="ignore"):
            top["reduction_ratio"] = float(np.float64(top["mae_reduction"])
                                           / np.float64(rest["mae_reduction"]))
        rest["reduction_ratio"] = float("nan")
        rows += parts
    df = pd.DataFrame(rows)
    df.attrs["pag_tau"] = float(pag_tau)
    return df


def roi_metrics(error, valid, window=None, utm_box=None, transform=None,
                pag_thresholds=DEFAULT_PAG) -> dict:
    """Metrics (see :func:`metrics.scores.error_metrics`) inside a region of interest.

    Give exactly one of ``window`` -- ``(col_off, row_off, width, height)`` in pixels, or a
    ``rasterio.windows.Window`` -- and ``utm_box`` -- ``(xmin, ymin, xmax, ymax)`` in the grid's
    CRS with ``transform`` (cells whose centre lies inside the box, edges included). The result
    also holds ``roi`` = ``(row0, row1, col0, col1)`` (slices) or the box, and ``n_roi``.
    """
    error = np.asarray(error, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if error.shape != valid.shape or error.ndim != 2:
        raise EvaluationError(f"error {error.shape} and valid {valid.shape} must be the same "
                              "2-D shape")
    h, w = error.shape
    if (window is None) == (utm_box is None):
        raise EvaluationError("roi_metrics: give exactly one of window and utm_box")
    inside = np.zeros((h, w), dtype=bool)
    if window is not None:
        if hasattr(window, "col_off"):
            window = (window.col_off, window.row_off, window.width, window.height)
        c0, r0, ww, wh = (int(round(float(x))) for x in window)
        if ww <= 0 or wh <= 0 or c0 < 0 or r0 < 0 or c0 + ww > w or r0 + wh > h:
            raise EvaluationError(f"roi_metrics: window (col_off, row_off, width, height) = "
                                  f"{(c0, r0, ww, wh)} not inside the {h}x{w} grid")
        inside[r0:r0 + wh, c0:c0 + ww] = True
        roi = [r0, r0 + wh, c0, c0 + ww]
    else:
        if transform is None:
            raise EvaluationError("roi_metrics: utm_box needs the grid's transform")
        t = transform if isinstance(transform, Affine) else Affine(*transform[:6])
        xmin, ymin, xmax, ymax = (float(x) for x in utm_box)
        if not (xmin < xmax and ymin < ymax):
            raise EvaluationError(f"roi_metrics: utm_box {utm_box} is not (xmin, ymin, xmax, "
                                  "ymax) with min < max")
        jj, ii = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
        x = t.a * ii + t.b * jj + t.c
        y = t.d * ii + t.e * jj + t.f
        inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        if not inside.any():
            raise EvaluationError(f"roi_metrics: utm_box {utm_box} contains no cell centre")
        roi = [xmin, ymin, xmax, ymax]
    sel = inside & valid & np.isfinite(error)
    if not sel.any():
        raise EvaluationError(f"roi_metrics: no valid cell in the ROI {roi}")
    out = error_metrics(error[sel], pag_thresholds, what="ROI")
    out["roi"] = roi
    out["n_roi"] = int(inside.sum())
    return out


def height_edges(truth_dsm, step_m: float) -> np.ndarray:
    """Cells on either side of a height discontinuity: the height differs from one of the 4
    neighbours by more than ``step_m`` metres (non-finite neighbours never make an edge)."""
    h = np.asarray(truth_dsm, dtype=np.float64)
    if h.ndim != 2:
        raise EvaluationError(f"truth DSM must be 2-D, got shape {h.shape}")
    if not (np.isfinite(step_m) and step_m > 0):
        raise EvaluationError(f"step_m must be a positive number of metres, got {step_m}")
    edges = np.zeros(h.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        dv = np.abs(np.diff(h, axis=0)) > step_m  # between rows r and r + 1
        dh = np.abs(np.diff(h, axis=1)) > step_m
    edges[:-1] |= dv
    edges[1:] |= dv
    edges[:, :-1] |= dh
    edges[:, 1:] |= dh
    return edges


def edge_error_share(error, truth_dsm, valid, k: int = 2, step_m: float = 2.0) -> dict:
    """How much of the absolute error lies within ``k`` cells of a truth height discontinuity
    (:func:`height_edges` with ``step_m``; "within k cells" = Chebyshev distance <= k, so
    ``k = 0`` is the edge cells themselves).

    Over the ``valid`` cells where the error is finite: ``error_share`` = sum |e| near edges /
    sum |e| (NaN when the error is 0 everywhere), ``cell_share`` = the near cells' share of the
    cells (the error share a method whose error ignored the edges would have), ``mae_near``,
    ``mae_far`` (NaN for an empty side), ``n_near`` and ``n``.
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise EvaluationError(f"edge_error_share: k must be a whole number of cells >= 0, got {k!r}")
    error = np.asarray(error, dtype=np.float64)
    valid = np.asarray(valid)
    if valid.dtype != bool:
        raise EvaluationError(f"valid must be a boolean array, got {valid.dtype}")
    if error.shape != valid.shape or np.shape(truth_dsm) != valid.shape:
        raise EvaluationError(f"edge_error_share: error {error.shape}, truth "
                              f"{np.shape(truth_dsm)} and valid {valid.shape} must be one shape")
    near = height_edges(truth_dsm, step_m)
    if k > 0 and near.any():
        near = ndimage.binary_dilation(near, structure=np.ones((3, 3), bool), iterations=int(k))
    return _near_and_far(error, near, valid, "edge_error_share")


def _near_and_far(error: np.ndarray, near: np.ndarray, valid: np.ndarray, what: str) -> dict:
    """The error near (``near`` True) and far from something, over the ``valid`` cells with a
    finite error (the fields of :func:`edge_error_share`)."""
    sel = valid & np.isfinite(error)
    if not sel.any():
        raise EvaluationError(f"{what}: no valid cell with a finite error")
    a = np.abs(error[sel])
    nr = near[sel]
    total = float(a.sum())
    return {"error_share": float(a[nr].sum()) / total if total > 0 else float("nan"),
            "cell_share": float(nr.mean()), "mae_near": _mae(a[nr]), "mae_far": _mae(a[~nr]),
            "n_near": int(nr.sum()), "n": int(a.size)}


def seam_scores(error, band) -> dict:
    """The seam metric of a tiled run's mosaic: MAE over the cells of ``band`` (those near an
    interior tile edge) against MAE elsewhere, over the cells where the error map is finite.
    ``mae_band``, ``mae_elsewhere``, their ``ratio`` (NaN when a side is empty or the
    elsewhere MAE is 0), ``n_band`` and ``n``."""
    error = np.asarray(error, dtype=np.float64)
    band = np.asarray(band)
    if band.dtype != bool or band.shape != error.shape:
        raise EvaluationError(f"seam_scores: band must be a boolean array of the error's shape "
                              f"{error.shape}, got {band.dtype} {band.shape}")
    got = _near_and_far(error, band, np.ones(error.shape, bool), "seam_scores")
    near, far = got["mae_near"], got["mae_far"]
    ratio = near / far if np.isfinite(near) and np.isfinite(far) and far > 0 else float("nan")
    return {"mae_band": near, "mae_elsewhere": far, "ratio": ratio, "n_band": got["n_near"],
            "n": got["n"]}


__all__ = ["confidence_bins", "error_quartiles", "risk_localisation", "roi_metrics",
           "edge_error_share", "height_edges", "seam_scores"]


CLASS_NAMES = {2: "ground", 6: "building", 5: "tree", 9: "water"}


def class_breakdown(error, cls, valid, classes: dict[int, str] = CLASS_NAMES) -> pd.DataFrame:
    """Signed bias, MAE and cell count of the error per class raster code (docs/design.md: the overall
    MAE hides a flattened relief, roofs and crowns too low and ground too high). Classes with no
    valid cell get a count of 0 and NaN statistics."""
    valid = np.asarray(valid)
    cls = np.asarray(cls)
    error = np.asarray(error, dtype=np.float64)
    if cls.shape != valid.shape or error.shape != valid.shape:
        raise EvaluationError(f"class raster {cls.shape} / error {error.shape} differ from "
                              f"valid's {valid.shape}")
    rows = []
    for code, name in classes.items():
        e = error[valid & (cls == code) & np.isfinite(error)]
        rows.append({"class": name, "code": code, "cells": int(e.size),
                     "bias": float(e.mean()) if e.size else float("nan"), "mae": _mae(e)})
    return pd.DataFrame(rows)


def relief_slope(registered, truth_dsm, valid, cell_m: float, ground_window_m: float = 30.0,
                 flat_window: int = 5, flat_tol_m: float = 0.05) -> dict:
    """How much of the true relief a DSM reproduces: the least-squares slope of predicted against
    true height above ground over flat interior cells (1 = full relief, 0 = flat).

    Ground is the truth's minimum over a ``ground_window_m`` square around each cell (both
    heights are measured from it, so the terrain itself does not count as relief); a cell is
    flat interior when the truth varies by less than ``flat_tol_m`` over its
    ``flat_window`` x ``flat_window`` block (roof and ground interiors, no facades or edges).
    A cheap probe of relief compression, logged with accuracy curves. Returns ``slope``,
    ``intercept`` (m) and ``cells``; NaN statistics when fewer than 10 cells qualify or the
    true heights above ground do not vary.
    """
    gt = np.asarray(truth_dsm, dtype=np.float64)
    pred = np.asarray(registered, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if gt.shape != pred.shape or valid.shape != gt.shape:
        raise EvaluationError(f"relief_slope: prediction {pred.shape}, truth {gt.shape} and "
                              f"valid {valid.shape} differ")
    size = max(3, int(round(ground_window_m / cell_m)) | 1)
    ground = ndimage.minimum_filter(gt, size=size, mode="nearest")
    spread = (ndimage.maximum_filter(gt, size=flat_window, mode="nearest")
              - ndimage.minimum_filter(gt, size=flat_window, mode="nearest"))
    with np.errstate(invalid="ignore"):  # NaN truth cells (reference holes) never qualify
        cells = valid & (spread < flat_tol_m) & np.isfinite(pred) & np.isfinite(ground)
    x, y = (gt - ground)[cells], (pred - ground)[cells]
    if x.size < 10 or np.ptp(x) <= 0:
        return {"slope": float("nan"), "intercept": float("nan"), "cells": int(x.size)}
    slope, intercept = np.polyfit(x, y, 1)
    return {"slope": float(slope), "intercept": float(intercept), "cells": int(x.size)}
