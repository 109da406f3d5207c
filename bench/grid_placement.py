"""Does a DSM grid lie under the views? The check of a truth grid against the views' common
ground footprint, made through the RPCs alone (before the scene frame and the affine fits, which
a grid in the wrong place would make meaningless).

A sample of grid cell centres at the views' mid altitude is projected into every image through
its RPC; a point is *under* a view when it lands inside the image. The grid's *coverage* is the
share of the samples under every view. A wrong CRS tag (the grid's coordinates read in another
zone or in degrees) puts the grid hundreds of kilometres away: coverage 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rasterio.crs import CRS

from bench import rpc as rpcmod

SAMPLES = 24  # per side of the grid
# Below this the grid is not where the images are. Legitimate data covers far more: the built-in
# tiny AOIs have 84-98 % of their grid under every view (tilted, rotated image footprints).
MIN_COVERAGE = 0.5


@dataclass
class GridPlacement:
    coverage: float  # share of the grid under every view
    offset: tuple[float, float]  # grid centre - the views' common footprint centre, CRS units

    def describe(self, crs: CRS) -> str:
        dx, dy = self.offset
        return (f"{100 * self.coverage:.0f} % of the grid lies under every view; its centre is "
                f"offset ({dx:+.1f}, {dy:+.1f}) {_units(crs)} from the views' footprint centre "
                f"in {crs.to_string()}")


def _units(crs: CRS) -> str:
    return "degrees" if crs.is_geographic else "m"


def grid_placement(cams: list[rpcmod.CameraGeometry], transform, shape: tuple[int, int],
                   crs: CRS) -> GridPlacement:
    """Coverage and offset of the north-up grid ``(transform, shape)`` in ``crs`` (see the
    module docstring); ``transform`` is the 6-tuple ``(a, b, c, d, e, f)``."""
    a, b, c, d, e, f = (float(v) for v in tuple(transform)[:6])
    h, w = shape
    jj, ii = np.meshgrid((np.arange(SAMPLES) + 0.5) * h / SAMPLES,
                         (np.arange(SAMPLES) + 0.5) * w / SAMPLES, indexing="ij")
    xs, ys = (a * ii + b * jj + c).ravel(), (d * ii + e * jj + f).ravel()
    alt = 0.5 * (min(cm.min_alt for cm in cams) + max(cm.max_alt for cm in cams))
    lon, lat = rpcmod.utm_to_lonlat(crs, xs, ys)
    under = np.ones(xs.shape, dtype=bool)
    centres = []
    for cm in cams:
        with np.errstate(all="ignore"):
            px, py = rpcmod.project(cm.rpc, lon, lat, np.full(xs.shape, alt))
            under &= (np.isfinite(px) & np.isfinite(py) & (px >= 0) & (px <= cm.width)
                      & (py >= 0) & (py <= cm.height))
        clon, clat = rpcmod.localize(cm.rpc, cm.width / 2, cm.height / 2, alt)
        centres.append(rpcmod.lonlat_to_utm(crs, clon, clat))
    cx, cy = np.mean(np.asarray(centres, dtype=np.float64).reshape(len(cams), 2), axis=0)
    gx, gy = a * w / 2 + b * h / 2 + c, d * w / 2 + e * h / 2 + f
    return GridPlacement(coverage=float(under.mean()), offset=(float(gx - cx), float(gy - cy)))


def placement_problem(where: str, placement: GridPlacement, crs: CRS) -> str | None:
    """A one-line problem naming ``where`` when the grid is not under the views, else None."""
    if placement.coverage < MIN_COVERAGE:
        return (f"{where}: the DSM grid is not where the images are "
                f"({placement.describe(crs)}); is its CRS tag right?")
    return None
