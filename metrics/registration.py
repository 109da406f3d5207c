"""Rigid DSM registration: multi-scale NCC shift search and vertical offset (docs/eogs.md 6.2.4).

Shift convention (EOGS ``dsmr.apply_shift``): the registered prediction is
``reg(j, i) = pred(j + dy, i + dx) + dz``, NaN where ``(j + dy, i + dx)`` falls outside the array.
``dx`` is along columns (east), ``dy`` along rows (south), both in pixels of the truth grid.

The NCC of ``gt`` against ``pred`` at shift ``(dx, dy)`` (EOGS ``dsmr.ncc``) uses only the cells
finite in both ``gt(j, i)`` and ``pred(j + dy, i + dx)``; means and standard deviations are taken
over that overlap:  ``ncc = mean((u - mu_u)(v - mu_v)) / (sigma_u sigma_v)``.

All the NCCs of one search window are computed at once (:func:`ncc_at`) from six masked moment
sums per shift; each sum is one contiguous dot product of zero-padded flattened arrays, so the
whole window costs a few BLAS calls instead of a per-pixel loop. An NCC is undefined (``-inf``,
never chosen) when the overlap is empty or either side is constant over it (variance below
``1e-9`` of its mean square): EOGS's original code divides by zero there.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from metrics.errors import EvaluationError

_REL_VAR_TOL = 1e-9


def downsample2x(u: np.ndarray, mode: str = "eogs_quirk") -> np.ndarray:
    """2x NaN-aware mean downsampling, output shape ``ceil(H/2) x ceil(W/2)``.

    ``mode="eogs_quirk"`` reproduces EOGS's ``downsample2x_`` (docs/eogs.md 6.2.4, last bullet):
    it visits every fine pixel and overwrites ``out[j//2, i//2]`` with the mean of the block that
    starts at ``(j, i)``, so coarse ``(J, I)`` ends up holding the block starting at fine
    ``(min(2J+1, H-1), min(2I+1, W-1))``; cells outside the array count as NaN.
    ``mode="aligned"`` uses the block starting at ``(2J, 2I)``.
    The four cells are summed in EOGS's order, so the quirk mode is bit-identical to it.
    """
    u = np.asarray(u, dtype=np.float64)
    h, w = u.shape
    pad = np.full((h + 2, w + 2), np.nan)
    pad[:h, :w] = u
    fin = np.isfinite(pad)
    val = np.where(fin, pad, 0.0)
    cnt = fin.astype(np.int64)
    # EOGS order: (j, i), (j+1, i), (j, i+1), (j+1, i+1)
    s = ((val[:-1, :-1] + val[1:, :-1]) + val[:-1, 1:]) + val[1:, 1:]
    c = cnt[:-1, :-1] + cnt[1:, :-1] + cnt[:-1, 1:] + cnt[1:, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        block = np.where(c > 0, s / np.maximum(c, 1), np.nan)  # block[j, i] starts at (j, i)
    hc, wc = (h + 1) // 2, (w + 1) // 2
    if mode == "eogs_quirk":
        rows = np.minimum(2 * np.arange(hc) + 1, h - 1)
        cols = np.minimum(2 * np.arange(wc) + 1, w - 1)
    elif mode == "aligned":
        rows, cols = 2 * np.arange(hc), 2 * np.arange(wc)
    else:
        raise ValueError(f"unknown downsample mode {mode!r} (eogs_quirk or aligned)")
    return block[np.ix_(rows, cols)]


def _moment_sums(u: np.ndarray, v: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """(n, Su, Suu, Sv, Svv, Suv) over the finite overlap of u(j,i), v(j+dy,i+dx), per shift.

    u and v are centred by their own nanmean first (NCC is invariant to it; it keeps the
    one-pass moments accurate).
    """
    h, w = u.shape
    r = int(np.max(np.abs(shifts))) if len(shifts) else 0
    stride = w + 2 * r
    fu, fv = np.isfinite(u), np.isfinite(v)
    cu = u[fu].mean() if fu.any() else 0.0
    cv = v[fv].mean() if fv.any() else 0.0
    U = np.zeros((3, h, stride))
    U[0, :, r:r + w] = fu
    U[1, :, r:r + w] = np.where(fu, u - cu, 0.0)
    U[2] = U[1] * U[1]
    # one spare row above and below keeps every shifted flat slice inside V
    V = np.zeros((3, h + 2 * r + 2, stride))
    V[0, r + 1:r + 1 + h, r:r + w] = fv
    V[1, r + 1:r + 1 + h, r:r + w] = np.where(fv, v - cv, 0.0)
    V[2] = V[1] * V[1]
    Uf, Vf = U.reshape(3, -1), V.reshape(3, -1)
    n_flat = h * stride
    out = np.empty((len(shifts), 6))
    for k, (dx, dy) in enumerate(shifts):
        off = (r + 1 + int(dy)) * stride + int(dx)
        m = Uf @ Vf[:, off:off + n_flat].T  # m[a, b] = sum U[a] * V[b]
        out[k] = (m[0, 0], m[1, 0], m[2, 0], m[0, 1], m[0, 2], m[1, 1])
    return out


def ncc_at(u: np.ndarray, v: np.ndarray, shifts) -> np.ndarray:
    """NCC of ``u`` (reference) against ``v`` shifted by each ``(dx, dy)`` in ``shifts``.

    ``-inf`` where undefined (see the module docstring). ``u`` and ``v`` have the same shape.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if u.shape != v.shape:
        raise ValueError(f"ncc_at: shapes differ {u.shape} vs {v.shape}")
    shifts = np.asarray(shifts, dtype=np.int64).reshape(-1, 2)
    s = _moment_sums(u, v, shifts)
    n = s[:, 0]
    out = np.full(len(shifts), -np.inf)
    ok = n > 0
    nn = np.where(ok, n, 1.0)
    mu, mv = s[:, 1] / nn, s[:, 3] / nn
    msu, msv = s[:, 2] / nn, s[:, 4] / nn
    varu, varv = msu - mu * mu, msv - mv * mv
    cov = s[:, 5] / nn - mu * mv
    ok &= (varu > _REL_VAR_TOL * msu) & (varv > _REL_VAR_TOL * msv)
    out[ok] = cov[ok] / np.sqrt(varu[ok] * varv[ok])
    return out


def ncc_window(u, v, init=(0, 0), radius: int = 5) -> np.ndarray:
    """NCCs over ``(init_dx + [-r, r]) x (init_dy + [-r, r])``: array [dy index, dx index]."""
    dx0, dy0 = int(init[0]), int(init[1])
    offs = np.arange(-radius, radius + 1)
    dys, dxs = np.meshgrid(dy0 + offs, dx0 + offs, indexing="ij")
    shifts = np.stack([dxs.ravel(), dys.ravel()], axis=1)
    return ncc_at(u, v, shifts).reshape(2 * radius + 1, 2 * radius + 1)


def _best(window: np.ndarray, init, radius: int) -> tuple[int, int, float]:
    """First maximum in EOGS's scan order (dy outer, dx inner, strict ``>``); init if none."""
    flat = window.ravel()
    if not np.any(np.isfinite(flat)):
        return int(init[0]), int(init[1]), -np.inf
    k = int(np.argmax(np.where(np.isfinite(flat), flat, -np.inf)))
    iy, ix = divmod(k, window.shape[1])
    return int(init[0]) - radius + ix, int(init[1]) - radius + iy, float(flat[k])


def multiscale_shift(gt, pred, radius: int = 5, min_side: int = 100,
                     downsample: str = "eogs_quirk") -> tuple[int, int, float, np.ndarray]:
    """EOGS ``recursive_ncc``: integer (dx, dy) maximising the NCC, coarse to fine.

    Recurse on 2x downsampled copies while ``min(H, W) > min_side``; at each level search
    ``+-radius`` around twice the coarser level's answer (the coarsest starts at 0).
    Returns ``(dx, dy, ncc, window)`` with the finest level's NCC window.
    """
    u = np.asarray(gt, dtype=np.float64)
    v = np.asarray(pred, dtype=np.float64)
    pyramid = [(u, v)]
    while min(pyramid[-1][0].shape) > min_side:
        cu, cv = pyramid[-1]
        pyramid.append((downsample2x(cu, downsample), downsample2x(cv, downsample)))
    dx = dy = 0
    best = -np.inf
    window = None
    for level, (lu, lv) in enumerate(reversed(pyramid)):
        if level:
            dx, dy = 2 * dx, 2 * dy
        window = ncc_window(lu, lv, (dx, dy), radius)
        dx, dy, best = _best(window, (dx, dy), radius)
    return dx, dy, best, window


def parabolic_offset(c_minus: float, c0: float, c_plus: float) -> float:
    """Vertex of the parabola through (-1, c_minus), (0, c0), (1, c_plus), clamped to +-0.5.

    0 when any value is undefined or the three points are not a strict maximum at 0.
    """
    vals = np.array([c_minus, c0, c_plus])
    if not np.all(np.isfinite(vals)):
        return 0.0
    denom = c_minus - 2.0 * c0 + c_plus
    if denom >= 0.0:
        return 0.0
    return float(np.clip(0.5 * (c_minus - c_plus) / denom, -0.5, 0.5))


def shift_integer(a: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """``out(j, i) = a(j + dy, i + dx)``, NaN outside (EOGS ``valnan``)."""
    a = np.asarray(a, dtype=np.float64)
    h, w = a.shape
    out = np.full((h, w), np.nan)
    j0, j1 = max(0, -dy), min(h, h - dy)
    i0, i1 = max(0, -dx), min(w, w - dx)
    if j0 < j1 and i0 < i1:
        out[j0:j1, i0:i1] = a[j0 + dy:j1 + dy, i0 + dx:i1 + dx]
    return out


def shift_bilinear(a: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``out(j, i) = a(j + dy, i + dx)`` by bilinear interpolation, NaN outside.

    A source cell with zero weight is skipped, so integer shifts are exact copies; a NaN source
    cell with non-zero weight makes the output cell NaN.
    """
    ix, iy = int(np.floor(dx)), int(np.floor(dy))
    fx, fy = float(dx) - ix, float(dy) - iy
    out = None
    for oy, wy in ((0, 1.0 - fy), (1, fy)):
        for ox, wx in ((0, 1.0 - fx), (1, fx)):
            wgt = wy * wx
            if wgt == 0.0:
                continue
            term = wgt * shift_integer(a, ix + ox, iy + oy)
            out = term if out is None else out + term
    return out


def refine_subpixel(gt: np.ndarray, pred: np.ndarray, dx: int, dy: int,
                    xtol: float = 5e-3) -> tuple[float, float]:
    """Sub-pixel shift near the integer NCC peak ``(dx, dy)`` (``subpixel`` protocol).

    Maximises the NCC of ``gt`` against the bilinearly resampled prediction (Powell, bounded to
    ``+-1`` px around the peak), started at a per-axis parabola through the integer NCCs. The
    integer peak is kept when nothing does better.
    """
    from scipy.optimize import minimize

    fin_gt = np.isfinite(gt)
    g0 = np.where(fin_gt, gt - gt[fin_gt].mean(), 0.0).ravel()
    p_mean = pred[np.isfinite(pred)].mean()

    def cost(p) -> float:
        sh = shift_bilinear(pred, p[0], p[1]) - p_mean
        m = (fin_gt & np.isfinite(sh)).ravel()
        n = np.count_nonzero(m)
        if n == 0:
            return 2.0
        a, b = np.where(m, g0, 0.0), np.where(m, sh.ravel(), 0.0)
        ma, mb = a.sum() / n, b.sum() / n
        msa, msb = np.dot(a, a) / n, np.dot(b, b) / n
        va, vb = msa - ma * ma, msb - mb * mb
        if not (va > _REL_VAR_TOL * msa and vb > _REL_VAR_TOL * msb):
            return 2.0
        return -float((np.dot(a, b) / n - ma * mb) / np.sqrt(va * vb))

    c = ncc_at(gt, pred, [(dx - 1, dy), (dx, dy), (dx + 1, dy), (dx, dy - 1), (dx, dy + 1)])
    start = np.array([dx + parabolic_offset(c[0], c[1], c[2]),
                      dy + parabolic_offset(c[3], c[1], c[4])])
    best_p, best_c = np.array([float(dx), float(dy)]), cost((dx, dy))
    res = minimize(cost, start, method="Powell",
                   bounds=[(dx - 1.0, dx + 1.0), (dy - 1.0, dy + 1.0)],
                   options={"xtol": xtol, "ftol": 1e-13})
    if res.fun < best_c:
        best_p = np.asarray(res.x, dtype=np.float64)
    return float(best_p[0]), float(best_p[1])


@dataclass
class Registration:
    """Result of :func:`register`: ``reg(j, i) = pred(j + dy, i + dx) + dz``."""

    dx: float
    dy: float
    dz: float
    ncc: float | None  # NCC at the integer shift; None when undefined everywhere
    warnings: list[str] = field(default_factory=list)

    def apply(self, pred: np.ndarray) -> np.ndarray:
        if float(self.dx).is_integer() and float(self.dy).is_integer():
            shifted = shift_integer(pred, int(self.dx), int(self.dy))
        else:
            shifted = shift_bilinear(pred, self.dx, self.dy)
        return shifted + self.dz


def register(gt: np.ndarray, pred: np.ndarray, *, radius: int = 5, min_side: int = 100,
             downsample: str = "eogs_quirk", subpixel: bool = False,
             vertical: str = "mean") -> Registration:
    """Register ``pred`` onto ``gt`` (same shape; NaN = no data). EOGS ``dsmr.compute_shift``.

    ``vertical="mean"``: ``dz = mean(gt) - mean(pred shifted)`` over the finite overlap (EOGS,
    ``scaling=False``); ``"median"``: ``dz = median(gt - pred shifted)``.
    """
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape:
        raise EvaluationError(f"register: shapes differ, truth {gt.shape} vs prediction "
                              f"{pred.shape}")
    warnings: list[str] = []
    dx, dy, best, _ = multiscale_shift(gt, pred, radius, min_side, downsample)
    if not np.isfinite(best):
        warnings.append("NCC undefined at every searched shift (constant prediction or truth "
                        "over the overlap): no horizontal shift applied")
    fdx, fdy = float(dx), float(dy)
    if subpixel and np.isfinite(best):
        fdx, fdy = refine_subpixel(gt, pred, dx, dy)
    reg = Registration(dx=fdx, dy=fdy, dz=0.0, ncc=float(best) if np.isfinite(best) else None,
                       warnings=warnings)
    shifted = reg.apply(pred)
    both = np.isfinite(gt) & np.isfinite(shifted)
    if not both.any():
        raise EvaluationError("registration: the shifted prediction and the truth share no "
                              "finite cell")
    if vertical == "mean":
        dz = float(gt[both].mean() - shifted[both].mean())
    elif vertical == "median":
        dz = float(np.median(gt[both] - shifted[both]))
    else:
        raise ValueError(f"unknown vertical mode {vertical!r} (mean or median)")
    reg.dz = dz
    return reg


__all__ = ["downsample2x", "ncc_at", "ncc_window", "multiscale_shift", "parabolic_offset",
           "refine_subpixel", "shift_integer", "shift_bilinear", "Registration", "register"]
