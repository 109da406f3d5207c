"""Putting a prediction raster onto the truth grid (docs/eogs.md 6.2.2).

EOGS maps the truth's upper-left and lower-right corners through the inverse of the
prediction's transform and reads that pixel window. When the offsets are integers and the
resolutions equal (JAX, and any DSM exported on a grid aligned with the truth) the window is
read directly; otherwise each truth cell takes the prediction pixel containing its centre
(nearest neighbour, what GDAL does for a fractional window) and a warning says so. Truth cells
outside the prediction become NaN (holes) and a warning gives their count.
"""
from __future__ import annotations

import numpy as np
from rasterio.crs import CRS
from rasterio.transform import Affine

from metrics.errors import EvaluationError
from metrics.raster_io import Raster

_OFFSET_TOL = 1e-4  # px
_SCALE_TOL = 1e-9


def _as_crs(crs, what: str):
    try:
        return CRS.from_user_input(crs)
    except Exception as exc:  # rasterio raises CRSError, pyproj other types
        raise EvaluationError(f"{what}: unreadable CRS {crs!r} ({exc})") from None


def _apply(t: Affine, col: float, row: float) -> tuple[float, float]:
    return t.a * col + t.b * row + t.c, t.d * col + t.e * row + t.f


def _compose(outer: Affine, inner: Affine) -> Affine:
    """``outer(inner(.))`` (written out: affine's ``*``/``@`` spelling changed across versions)."""
    return Affine(outer.a * inner.a + outer.b * inner.d, outer.a * inner.b + outer.b * inner.e,
                  outer.a * inner.c + outer.b * inner.f + outer.c,
                  outer.d * inner.a + outer.e * inner.d, outer.d * inner.b + outer.e * inner.e,
                  outer.d * inner.c + outer.e * inner.f + outer.f)


def check_crs(pred_crs, truth_crs, name: str, points=None) -> list[str]:
    """Raise unless the prediction's CRS is the truth's; returns warnings.

    Two CRS definitions that differ in text but map ``points`` (truth-grid coordinates,
    ``(xs, ys)``) onto themselves within 1 mm (e.g. a UTM zone given with ``+ellps=WGS84``
    only, as some writers do) are accepted with a warning.
    """
    if pred_crs is None or (isinstance(pred_crs, str) and not pred_crs.strip()):
        raise EvaluationError(f"{name}: prediction has no CRS (truth is {truth_crs})")
    if truth_crs is None:
        raise EvaluationError(f"{name}: the truth has no CRS")
    p, t = _as_crs(pred_crs, name), _as_crs(truth_crs, "truth")
    if p == t:
        return []
    msg = (f"{name}: prediction CRS {p.to_string()} differs from the truth's {t.to_string()} "
           "(reproject it first)")
    if points is None:
        raise EvaluationError(msg)
    from rasterio.warp import transform as warp

    xs, ys = (np.asarray(c, dtype=np.float64) for c in points)
    try:
        tx, ty = warp(t, p, xs.tolist(), ys.tolist())
    except Exception:  # CRSs with no transformation between them
        raise EvaluationError(msg) from None
    dev = float(np.max(np.hypot(np.asarray(tx) - xs, np.asarray(ty) - ys)))
    if not np.isfinite(dev) or dev > 1e-3:
        raise EvaluationError(msg)
    return [f"{name}: CRS {p.to_string()} is written differently from the truth's "
            f"{t.to_string()} but maps the truth grid onto itself (max {dev:.1e} m)"]


def to_truth_grid(pred: Raster, transform: Affine, shape: tuple[int, int], crs,
                  name: str = "prediction") -> tuple[np.ndarray, list[str]]:
    """``pred`` sampled on the truth grid ``(transform, shape)``: (float64 array, warnings)."""
    h, w = shape
    corners = [_apply(transform, c, r) for c, r in ((0, 0), (w, 0), (0, h), (w, h))]
    warnings = check_crs(pred.crs, crs, name, points=tuple(zip(*corners)))
    data = np.asarray(pred.data)
    if data.ndim != 2:
        raise EvaluationError(f"{name}: expected a 2-D DSM, got shape {data.shape}")
    data = data.astype(np.float64)
    n_inf = int(np.count_nonzero(np.isinf(data)))
    if n_inf:
        warnings.append(f"{name}: {n_inf} infinite cells treated as holes")
        data[np.isinf(data)] = np.nan
    ph, pw = data.shape
    t_pred = pred.transform if isinstance(pred.transform, Affine) else Affine(*pred.transform[:6])
    # truth pixel coordinates -> prediction pixel coordinates
    m = _compose(~t_pred, transform)
    unit = (abs(m.a - 1) < _SCALE_TOL and abs(m.e - 1) < _SCALE_TOL and abs(m.b) < _SCALE_TOL
            and abs(m.d) < _SCALE_TOL)
    integer = (unit and abs(m.c - round(m.c)) < _OFFSET_TOL
               and abs(m.f - round(m.f)) < _OFFSET_TOL)
    if integer:
        col_off, row_off = int(round(m.c)), int(round(m.f))
        rows = np.arange(h) + row_off
        cols = np.arange(w) + col_off
        inside_r = (rows >= 0) & (rows < ph)
        inside_c = (cols >= 0) & (cols < pw)
        out = np.full((h, w), np.nan)
        if inside_r.any() and inside_c.any():
            out[np.ix_(inside_r, inside_c)] = data[np.ix_(rows[inside_r], cols[inside_c])]
        inside = inside_r[:, None] & inside_c[None, :]
    else:
        jj, ii = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
        x = m.a * ii + m.b * jj + m.c
        y = m.d * ii + m.e * jj + m.f
        cols, rows = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        inside = (rows >= 0) & (rows < ph) & (cols >= 0) & (cols < pw)
        out = np.full((h, w), np.nan)
        out[inside] = data[rows[inside], cols[inside]]
        res_p = (abs(t_pred.a), abs(t_pred.e))
        res_t = (abs(transform.a), abs(transform.e))
        if unit:
            why = f"offset by a fraction of a pixel: {m.c:.4f}, {m.f:.4f} px"
        elif res_p != res_t:
            why = (f"resolution {res_p[0]:g} x {res_p[1]:g} differs from the truth's "
                   f"{res_t[0]:g} x {res_t[1]:g}")
        else:
            why = "rotated or sheared"
        warnings.append(f"{name}: grid not aligned with the truth grid ({why}): resampled by "
                        "nearest neighbour")
    n_out = int(inside.size - np.count_nonzero(inside))
    if n_out == inside.size:
        raise EvaluationError(f"{name}: prediction does not overlap the truth grid")
    if n_out:
        warnings.append(f"{name}: {n_out} of {inside.size} truth cells lie outside the "
                        "prediction (counted as holes)")
    return out, warnings


__all__ = ["to_truth_grid", "check_crs"]
