"""The AOI's bounds box (lon / lat degrees, WGS84) and the file that carries it in the layout.

``<root>/rpcs/<AOI>/aoi.geojson`` is a GeoJSON Feature whose Polygon is the bounds box (the form
rpcm and EO-NeRF's tools use for an AOI); its ``properties`` record how the AOI was imported.
Without truth, the reader puts the DSM grid over this box (:mod:`bench.dataset`); it is not a
view's JSON (the reader takes ``*.json`` only).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BOUNDS_FILE = "aoi.geojson"


class BoundsError(ValueError):
    """Bad bounds text or file; the message says which and why."""


@dataclass(frozen=True)
class Bounds:
    lon_min: float
    lat_min: float
    lon_max: float
    lat_max: float

    def edge_points(self, per_edge: int = 9) -> tuple[np.ndarray, np.ndarray]:
        """(lon, lat) of points along the box's outline, corners included (a box's image under a
        mildly non-linear map is not spanned by its corners alone)."""
        t = np.linspace(0.0, 1.0, per_edge)
        lo_x, hi_x = np.full_like(t, self.lon_min), np.full_like(t, self.lon_max)
        lo_y, hi_y = np.full_like(t, self.lat_min), np.full_like(t, self.lat_max)
        xs = self.lon_min + t * (self.lon_max - self.lon_min)
        ys = self.lat_min + t * (self.lat_max - self.lat_min)
        return (np.concatenate([xs, hi_x, xs, lo_x]), np.concatenate([lo_y, ys, hi_y, ys]))

    def corners(self) -> list[tuple[float, float]]:
        return [(self.lon_min, self.lat_min), (self.lon_max, self.lat_min),
                (self.lon_max, self.lat_max), (self.lon_min, self.lat_max)]

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.lon_min + self.lon_max), 0.5 * (self.lat_min + self.lat_max))

    def as_list(self) -> list[float]:
        return [self.lon_min, self.lat_min, self.lon_max, self.lat_max]


def _checked(vals, what: str) -> Bounds:
    lon_min, lat_min, lon_max, lat_max = vals
    if not all(np.isfinite(vals)):
        raise BoundsError(f"{what}: non-finite value")
    if not (-180.0 <= lon_min < lon_max <= 180.0):
        raise BoundsError(f"{what}: need -180 <= LON_MIN < LON_MAX <= 180")
    if not (-90.0 <= lat_min < lat_max <= 90.0):
        raise BoundsError(f"{what}: need -90 <= LAT_MIN < LAT_MAX <= 90")
    return Bounds(*map(float, vals))


def parse_bounds(text: str) -> Bounds:
    """``LON_MIN,LAT_MIN,LON_MAX,LAT_MAX`` (degrees)."""
    what = f"--bounds {text!r}"
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise BoundsError(f"{what}: expected LON_MIN,LAT_MIN,LON_MAX,LAT_MAX")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise BoundsError(f"{what}: not four numbers") from None
    return _checked(vals, what)


def bounds_geojson(bounds: Bounds, properties: dict) -> str:
    ring = [list(c) for c in bounds.corners()]
    feature = {"type": "Feature", "bbox": bounds.as_list(), "properties": properties,
               "geometry": {"type": "Polygon", "coordinates": [ring + [ring[0]]]}}
    return json.dumps(feature, indent=1)


def read_bounds(path) -> Bounds:
    """The bounding box of the Polygon in a GeoJSON Feature (or bare geometry) file."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
        geom = obj.get("geometry", obj)
        ring = np.asarray(geom["coordinates"][0], dtype=np.float64)
        if geom.get("type") != "Polygon" or ring.ndim != 2 or ring.shape[1] < 2:
            raise ValueError("not a Polygon")
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
        raise BoundsError(f"{path}: not a GeoJSON Polygon ({exc})") from None
    return _checked([ring[:, 0].min(), ring[:, 1].min(), ring[:, 0].max(), ring[:, 1].max()],
                    str(path))
