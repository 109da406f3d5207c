"""Where the AOI lies in one image, the crop window around it, and the crop's RPC.

The footprint is the AOI's outline projected through the RPC at the lowest and the highest
altitude: for an affine camera the image of the box over the altitude range is exactly the hull
of those two outlines, and an RPC departs from affine by far less than the few pixels of padding
that grow the footprint's pixel bounding box into the crop. Cropping at integer offsets ``(x0, y0)`` changes only the RPC's ``col_offset`` /
``row_offset`` (``col' = col - x0``), so the crop's RPC is exact, not refitted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rasterio.rpc import RPC

from bench import rpc as rpcmod
from bench.data_import.bounds import Bounds

RPC_DOMAIN_SLACK = 1.5  # normalised lon / lat beyond which an RPC is not evaluated


@dataclass(frozen=True)
class Footprint:
    """The AOI in one image: continuous pixel box, the share of it inside the image and the
    integer crop window ``(x0, y0, width, height)`` clipped to the image (None when the AOI
    misses the image)."""

    box: tuple[float, float, float, float] | None  # xmin, ymin, xmax, ymax
    coverage: float
    window: tuple[int, int, int, int] | None


def footprint(rpc: RPC, width: int, height: int, bounds: Bounds, min_alt: float,
              max_alt: float, pad: int) -> Footprint:
    lon, lat = bounds.edge_points()
    L = (lon - rpc.long_off) / rpc.long_scale
    P = (lat - rpc.lat_off) / rpc.lat_scale
    # the AOI box and the RPC's domain (normalised [-1, 1], with slack) do not meet: do not
    # extrapolate the polynomials far outside the image they were fitted to
    if L.max() < -RPC_DOMAIN_SLACK or L.min() > RPC_DOMAIN_SLACK or \
            P.max() < -RPC_DOMAIN_SLACK or P.min() > RPC_DOMAIN_SLACK:
        return Footprint(None, 0.0, None)
    xs, ys = [], []
    for h in (min_alt, max_alt):
        x, y = rpcmod.project(rpc, lon, lat, np.full_like(lon, h))
        xs.append(x)
        ys.append(y)
    return pixel_window(np.concatenate(xs), np.concatenate(ys), width, height, pad)


def pixel_window(x: np.ndarray, y: np.ndarray, width: int, height: int, pad: int) -> Footprint:
    """The footprint of points projected to continuous pixel coordinates ``(x, y)`` in an
    image of ``width x height``: their bounding box, the share of the box inside the image and
    the box's pixels grown by ``pad`` and clipped to the image (None when the box misses it)."""
    box = (float(np.min(x)), float(np.min(y)), float(np.max(x)), float(np.max(y)))
    ix = max(0.0, min(box[2], width) - max(box[0], 0.0))
    iy = max(0.0, min(box[3], height) - max(box[1], 0.0))
    area = (box[2] - box[0]) * (box[3] - box[1])
    coverage = float(ix * iy / area) if area > 0 else 0.0
    if coverage <= 0.0:
        return Footprint(box, 0.0, None)
    x0 = max(0, int(np.floor(box[0])) - pad)
    y0 = max(0, int(np.floor(box[1])) - pad)
    x1 = min(width, int(np.ceil(box[2])) + pad)
    y1 = min(height, int(np.ceil(box[3])) + pad)
    return Footprint(box, coverage, (x0, y0, x1 - x0, y1 - y0))


def shifted_rpc(rpc: RPC, x0: int, y0: int) -> RPC:
    """The RPC of the crop whose first pixel is the image's ``(x0, y0)``."""
    return rpcmod.rpc_from_dict(shifted_rpc_dict(rpcmod.rpc_to_dict(rpc), x0, y0))


def shifted_rpc_dict(rpc: dict, x0: int, y0: int) -> dict:
    """:func:`shifted_rpc` in the rpcm dict form (``View.rpc``): ``col_offset - x0``,
    ``row_offset - y0``, every other field as it is."""
    return dict(rpc, col_offset=float(rpc["col_offset"]) - x0,
                row_offset=float(rpc["row_offset"]) - y0)


def off_nadir_deg(rpc: RPC, bounds: Bounds, min_alt: float, max_alt: float) -> float:
    """Angle of the line of sight from the vertical at the AOI's centre (degrees): the pixel
    that sees the centre at mid altitude, localised at both altitudes, moves horizontally by
    ``tan(angle)`` metres per metre of altitude."""
    lon0, lat0 = bounds.centre
    mid = 0.5 * (min_alt + max_alt)
    x, y = rpcmod.project(rpc, lon0, lat0, mid)
    lon, lat = rpcmod.localize(rpc, np.full(2, x), np.full(2, y), np.array([min_alt, max_alt]))
    crs = rpcmod.utm_crs_for(lon0, lat0)
    e, n = rpcmod.lonlat_to_utm(crs, lon, lat)
    return float(np.degrees(np.arctan2(np.hypot(e[1] - e[0], n[1] - n[0]), max_alt - min_alt)))


def to_uint8(data: np.ndarray, valid: np.ndarray, percentiles=(0.5, 99.5)) -> np.ndarray:
    """(bands, H, W) -> uint8: uint8 data unchanged; any other type stretched linearly between
    the given percentiles of its valid values over all bands together (one stretch per image
    keeps the band ratios; the methods fit each image's colour anyway). Invalid pixels -> 0."""
    if data.dtype == np.uint8:
        return np.where(valid, data, 0).astype(np.uint8)
    vals = data[valid].astype(np.float64) if valid.any() else np.zeros(1)
    lo, hi = np.percentile(vals, percentiles)
    scaled = (data.astype(np.float64) - lo) / max(hi - lo, 1e-12) * 255.0
    return np.where(valid, np.clip(np.round(scaled), 0, 255), 0).astype(np.uint8)
