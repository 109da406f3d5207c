"""Warping a raster onto a :class:`methods.scene.DSMGrid` (rasterio's ``reproject``), the one
implementation for the DSMs the suite takes from elsewhere: CARS's DSM and filling codes
(:mod:`methods.cars.pipeline`) and the stereo start's DSM, a user's GeoTIFF in any CRS or a
finished run's (bench/stereo_prior.py). Heights are not converted: a DSM in another CRS keeps
its vertical datum (the suite's heights are ellipsoidal, docs/stereo.md).

A top-level module of ``methods`` that imports no package of the project (rasterio, numpy).
"""
from __future__ import annotations

import numpy as np


def warp_to_grid(data: np.ndarray, transform, crs, grid, resampling: str = "bilinear",
                 nodata=np.nan) -> np.ndarray:
    """``data`` (georeferenced by the 6-term affine ``transform`` and ``crs``) on ``grid``:
    ``resampling`` "bilinear" (over valid cells; a float raster, NaN where there is none) or
    "nearest" (classes; ``nodata`` where there is none), in ``data``'s dtype."""
    from affine import Affine
    from rasterio.crs import CRS
    from rasterio.warp import Resampling, reproject

    data = np.asarray(data)
    out = np.full(grid.shape, nodata, dtype=data.dtype)
    reproject(data, out, src_transform=Affine(*tuple(transform)[:6]),
              src_crs=CRS.from_user_input(crs), dst_transform=Affine(*grid.transform),
              dst_crs=grid.crs, src_nodata=nodata, dst_nodata=nodata,
              resampling=getattr(Resampling, resampling))
    return out
