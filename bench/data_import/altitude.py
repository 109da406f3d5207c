"""The AOI's altitude range (metres above the WGS84 ellipsoid, as RPC heights): the user's
``--alt-range MIN,MAX``, or a DEM the user gives, sampled over the bounds (grown by a margin on
each side) and widened by a vertical margin. Never from a truth DSM (docs/conventions.md)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.warp import transform_bounds
from rasterio.windows import Window, from_bounds

from bench.data_import.bounds import Bounds
from bench.rpc import WGS84

DEM_HORIZONTAL_MARGIN = 0.1  # fraction of the bounds' width / height added on each side


class AltitudeError(ValueError):
    """Bad --alt-range or DEM; one line."""


@dataclass(frozen=True)
class AltRange:
    min_alt: float
    max_alt: float
    source: str  # "--alt-range" or "DEM <path> [lo, hi] +- margin"


def parse_alt_range(text: str) -> AltRange:
    try:
        lo, hi = (float(p) for p in text.split(","))
    except ValueError:
        raise AltitudeError(f"--alt-range {text!r}: expected MIN,MAX in metres") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise AltitudeError(f"--alt-range {text!r}: need finite MIN < MAX")
    return AltRange(lo, hi, "--alt-range")


def dem_alt_range(path, bounds: Bounds, margin_m: float) -> AltRange:
    """min / max of the DEM's valid cells over the bounds grown by
    :data:`DEM_HORIZONTAL_MARGIN`, widened by ``margin_m`` metres each way (buildings and trees
    a terrain model lacks)."""
    path = Path(path)
    dx = DEM_HORIZONTAL_MARGIN * (bounds.lon_max - bounds.lon_min)
    dy = DEM_HORIZONTAL_MARGIN * (bounds.lat_max - bounds.lat_min)
    box = (bounds.lon_min - dx, bounds.lat_min - dy, bounds.lon_max + dx, bounds.lat_max + dy)
    try:
        with rasterio.open(path) as ds:
            if ds.crs is None:
                raise AltitudeError(f"{path}: DEM has no coordinate reference system")
            left, bottom, right, top = transform_bounds(WGS84, ds.crs, *box, densify_pts=21)
            win = from_bounds(left, bottom, right, top, ds.transform)
            c0, r0 = np.floor(win.col_off), np.floor(win.row_off)
            c1, r1 = np.ceil(win.col_off + win.width), np.ceil(win.row_off + win.height)
            win = Window(int(c0), int(r0), int(c1 - c0), int(r1 - r0))
            full = Window(0, 0, ds.width, ds.height)
            try:
                win = win.intersection(full)
            except rasterio.errors.WindowError:
                raise AltitudeError(f"{path}: the DEM does not cover the bounds "
                                    f"{','.join(f'{v:g}' for v in bounds.as_list())}") from None
            data = ds.read(1, window=win, masked=True).astype(np.float64)
    except rasterio.errors.RasterioError as exc:
        raise AltitudeError(f"{path}: not a readable DEM ({str(exc).splitlines()[0]})") from None
    vals = data.compressed()
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        raise AltitudeError(f"{path}: no valid DEM heights over the bounds")
    lo, hi = float(vals.min()), float(vals.max())
    return AltRange(float(np.floor(lo - margin_m)), float(np.ceil(hi + margin_m)),
                    f"DEM {path.name}: {lo:.1f} to {hi:.1f} m, +- {margin_m:g} m")
