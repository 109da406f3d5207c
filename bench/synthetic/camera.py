"""Synthetic satellite views: an exact affine camera in UTM and the RPC that represents it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rasterio.crs import CRS

from bench import rpc as rpcmod


@dataclass(frozen=True)
class SynthCamera:
    """Parallel projection along the line of sight, ``(x0, y0) = P (E, N, h) + t``, optionally
    followed by a mild non-linear bend of the image columns, ``x = x0 + bend * H * ((y0 - H/2) / H)^2``
    (exactly invertible, so rendering stays exact while no affine camera fits it exactly)."""

    P: np.ndarray  # (2, 3)
    t: np.ndarray  # (2,)
    width: int
    height: int
    bend: float = 0.0  # pixels of column shift at the top / bottom edge = bend * H / 4

    def _bend(self, y):
        return self.bend * self.height * ((y - self.height / 2.0) / self.height) ** 2

    def project(self, E, N, h):
        pts = np.stack(np.broadcast_arrays(E, N, h), axis=-1).astype(np.float64)
        xy = pts @ self.P.T + self.t
        return xy[..., 0] + self._bend(xy[..., 1]), xy[..., 1]

    def ray(self, x, y):
        """Ground point (E, N) at h = 0 and its change per metre of altitude, for pixel (x, y)."""
        M = self.P[:, :2]
        Minv = np.linalg.inv(M)
        y = np.asarray(y, np.float64)
        xy = np.stack([np.asarray(x, np.float64) - self._bend(y), y], axis=-1)
        base = (xy - self.t) @ Minv.T
        slope = -(Minv @ self.P[:, 2])
        return base, slope


def make_camera(center_en, h_mid, off_nadir_deg, view_azimuth_deg, rotation_deg, gsd,
                width, height, anisotropy=0.0, bend=0.0) -> SynthCamera:
    """A view whose line of sight points to a satellite at ``view_azimuth`` (clockwise from north)
    and ``off_nadir`` degrees from the vertical; points at ``h_mid`` over ``center_en`` land at the
    image centre. Image axes are east / south rotated by ``rotation``."""
    th, ph, ps = np.radians([off_nadir_deg, view_azimuth_deg, rotation_deg])
    lean = np.tan(th) * np.array([np.sin(ph), np.cos(ph)])  # ground shift per metre of altitude
    D = np.array([[np.cos(ps), np.sin(ps)], [np.sin(ps), -np.cos(ps)]]) / gsd
    D[1] *= 1.0 / (1.0 + anisotropy)
    c = np.asarray(center_en, np.float64) - h_mid * lean
    P = np.concatenate([D, (-D @ lean)[:, None]], axis=1)
    t = np.array([width / 2.0, height / 2.0]) - D @ c
    return SynthCamera(P=P, t=t, width=width, height=height, bend=bend)


# RPC00B term order: 1 L P H LP LH PH L2 P2 H2 PLH L3 LP2 LH2 L2P P3 PH2 L2H P2H H3
_TERMS_FITTED = tuple(range(10))  # constant, linear and quadratic terms


def _rpc00b_terms(L, P, H) -> np.ndarray:
    return np.stack([np.ones_like(L), L, P, H, L * P, L * H, P * H, L * L, P * P, H * H,
                     P * L * H, L ** 3, L * P * P, L * H * H, L * L * P, P ** 3, P * H * H,
                     L * L * H, P * P * H, H ** 3], axis=-1)


def camera_to_rpc(cam: SynthCamera, crs: CRS, h_range: tuple[float, float], n: int = 15):
    """Fit an RPC (denominators 1, terms up to the quadratics) to the camera over its footprint;
    the quadratic terms absorb the UTM-to-geographic curvature and the optional bend, so the RPC is
    exact to far below 1e-3 px. Returns (rpc dict, max fit error in px)."""
    xs = np.linspace(0, cam.width, n)
    ys = np.linspace(0, cam.height, n)
    hs = np.linspace(*h_range, 7)
    X, Y, Hh = [a.ravel() for a in np.meshgrid(xs, ys, hs, indexing="ij")]
    base, slope = cam.ray(X, Y)
    E, N = base[:, 0] + slope[0] * Hh, base[:, 1] + slope[1] * Hh
    lon, lat = rpcmod.utm_to_lonlat(crs, E, N)
    off = dict(lon=float(lon.mean()), lat=float(lat.mean()), alt=float(np.mean(h_range)))
    scale = dict(lon=float(np.ptp(lon) / 2 + 1e-9), lat=float(np.ptp(lat) / 2 + 1e-9),
                 alt=float(np.ptp(h_range) / 2 + 1e-9))
    L = (lon - off["lon"]) / scale["lon"]
    P = (lat - off["lat"]) / scale["lat"]
    H = (Hh - off["alt"]) / scale["alt"]
    terms = _rpc00b_terms(L, P, H)[:, _TERMS_FITTED]
    col, row = X - 0.5, Y - 0.5  # RPC integers are pixel centres
    col_off, row_off = cam.width / 2.0, cam.height / 2.0
    col_scale, row_scale = cam.width / 2.0, cam.height / 2.0
    coefs = {}
    max_err = 0.0
    for key, target, o, s in (("col", col, col_off, col_scale), ("row", row, row_off, row_scale)):
        sol, *_ = np.linalg.lstsq(terms, (target - o) / s, rcond=None)
        full = np.zeros(20)
        full[list(_TERMS_FITTED)] = sol
        coefs[key] = full
        max_err = max(max_err, float(np.max(np.abs(terms @ sol * s + o - target))))
    den = [1.0] + [0.0] * 19
    rpc = {"row_offset": row_off, "col_offset": col_off, "lat_offset": off["lat"],
           "lon_offset": off["lon"], "alt_offset": off["alt"], "row_scale": row_scale,
           "col_scale": col_scale, "lat_scale": scale["lat"], "lon_scale": scale["lon"],
           "alt_scale": scale["alt"], "row_num": coefs["row"].tolist(), "row_den": den,
           "col_num": coefs["col"].tolist(), "col_den": list(den)}
    return rpc, max_err
