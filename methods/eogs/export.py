"""DSM export geometry (docs/eogs.md section 5): the nadir view over the DSM grid,
back-projection of its pixels to UTM, and EOGS's 3x3-block splat onto the grid.

The nadir camera is north-up (``u`` along easting, ``v`` down the northing) and covers the grid
plus ``margin`` cells on each side at a pixel pitch of the grid's GSD by default, so with the
default pitch each nadir pixel centre is a grid cell centre. Each back-projected point
``(E, N, h)`` adds ``h`` with weight 1 to the ``(2r + 1)^2`` cells around its own cell
(``plyflatten(radius=r, sigma=inf)``, r = 1); a cell is the mean of its contributions and cells
without any stay NaN (no other hole filling).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from methods.scene import AffineCamera, DSMGrid, SceneFrame


def _check_north_up(grid: DSMGrid) -> tuple[float, float, float, float]:
    a, b, c, d, e, f = (float(x) for x in grid.transform[:6])
    if b != 0.0 or d != 0.0 or not a > 0.0 or not e < 0.0:
        raise ValueError(f"DSM grid transform {tuple(grid.transform[:6])} is not north-up "
                         "(need b = d = 0, a > 0, e < 0)")
    if grid.width < 1 or grid.height < 1:
        raise ValueError(f"DSM grid has no cells ({grid.height} x {grid.width})")
    return a, c, e, f


def nadir_camera(frame: SceneFrame, grid: DSMGrid, pitch: float | None = None,
                 margin: int = 1) -> AffineCamera:
    """A vertical affine camera whose image covers ``grid`` plus ``margin`` cells per side."""
    a, c, e, f = _check_north_up(grid)
    p = float(pitch) if pitch is not None else a
    if not p > 0.0:
        raise ValueError(f"nadir pixel pitch must be positive, got {pitch}")
    if margin < 0:
        raise ValueError(f"nadir margin must be >= 0 cells, got {margin}")
    left, top = c - margin * a, f - margin * e
    width = math.ceil(round((grid.width + 2 * margin) * a / p, 9))
    height = math.ceil(round((grid.height + 2 * margin) * -e / p, 9))
    s = float(frame.scale)
    e0, n0, h0 = (float(x) for x in frame.center)
    A = np.diag([2.0 * s / (width * p), -2.0 * s / (height * p), s])
    b = np.array([2.0 * (e0 - left) / (width * p) - 1.0,
                  2.0 * (top - n0) / (height * p) - 1.0, h0])
    return AffineCamera(A=A, b=b, width=width, height=height)


def back_project(camera: AffineCamera, frame: SceneFrame, u: np.ndarray, v: np.ndarray,
                 altitude: np.ndarray) -> np.ndarray:
    """UTM ``(E, N, h)`` [H, W, 3] of pixels ``(u[W], v[H], altitude[H, W])`` (spec 5.4):
    ``A^-1 ((u, v, Alt) - b)`` to the world, then ``x s + c``."""
    alt = np.asarray(altitude, dtype=np.float64)
    uu, vv = np.meshgrid(np.asarray(u, np.float64), np.asarray(v, np.float64))
    uva = np.stack([uu, vv, alt], axis=-1)
    world = np.linalg.solve(np.asarray(camera.A, np.float64),
                            (uva - np.asarray(camera.b, np.float64)).reshape(-1, 3).T).T
    return frame.to_utm(world).reshape(alt.shape + (3,))


def splat_points(easting: np.ndarray, northing: np.ndarray, values: np.ndarray, grid: DSMGrid,
                 radius: int = 1) -> np.ndarray:
    """Mean of ``values`` over each cell's ``(2 radius + 1)^2`` block of point cells, float32
    [grid.height, grid.width]; NaN where nothing landed. Non-finite values are skipped."""
    _check_north_up(grid)
    east = np.asarray(easting, np.float64).ravel()
    north = np.asarray(northing, np.float64).ravel()
    val = np.asarray(values, np.float64).ravel()
    if not east.shape == north.shape == val.shape:
        raise ValueError(f"splat: {east.size} eastings, {north.size} northings, {val.size} values")
    ok = np.isfinite(val) & np.isfinite(east) & np.isfinite(north)
    row, col = grid.cell_index(east[ok], north[ok])
    val = val[ok]
    h, w = grid.height, grid.width
    total = np.zeros(h * w)
    count = np.zeros(h * w)
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            rr, cc = row + dr, col + dc
            inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            idx = rr[inside] * w + cc[inside]
            total += np.bincount(idx, weights=val[inside], minlength=h * w)
            count += np.bincount(idx, minlength=h * w)
    out = np.full(h * w, np.nan)
    hit = count > 0
    out[hit] = total[hit] / count[hit]
    return out.reshape(h, w).astype(np.float32)


@dataclass
class NadirView:
    """The back-projected nadir pixels of one export, and the splat onto the DSM grid.

    ``splat_to_grid`` is the one way to put any per-pixel nadir quantity (elevation, opacity,
    sigma_h, or a subclass's H_dom, C_dom, ...) onto the grid, cell for cell like the elevation.
    """

    camera: AffineCamera
    grid: DSMGrid
    easting: np.ndarray  # [H, W] of the nadir view
    northing: np.ndarray  # [H, W]
    radius: int = 1

    def splat_to_grid(self, values) -> np.ndarray:
        """Per-pixel ``values`` [H, W] of the nadir view (numpy or tensor) -> grid raster."""
        if hasattr(values, "detach"):
            values = values.detach().cpu().numpy()
        values = np.asarray(values)
        if values.shape != self.easting.shape:
            raise ValueError(f"splat_to_grid: values {values.shape} do not match the nadir view "
                             f"{self.easting.shape}")
        return splat_points(self.easting, self.northing, values, self.grid, self.radius)
