"""RPC cameras (rpcm dict form, as in EOGS / EO-NeRF JSONs) through GDAL's RPC transformer, and the
RPC-to-affine fit of docs/eogs.md section 2.

Pixel convention, in this one place: an RPC's (col, row) is a pixel *centre* at integers (rpcm,
EOGS). GDAL answers in its own pixel coordinates, whose origin is the first pixel's corner, so
GDAL's (col, row) = RPC's + 0.5. That is exactly this project's continuous pixel coordinate
``x = col + 0.5`` (see methods/scene.py), so :func:`localize` and :func:`project` take and return
continuous pixel coordinates and pass them to GDAL unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rasterio
import rasterio.errors
from rasterio.crs import CRS
from rasterio.rpc import RPC
from rasterio.transform import RPCTransformer
from rasterio.warp import transform as warp_transform

from methods.scene import AffineCamera, SceneFrame

RPC_SCALAR_FIELDS = ("row_offset", "col_offset", "lat_offset", "lon_offset", "alt_offset",
                     "row_scale", "col_scale", "lat_scale", "lon_scale", "alt_scale")
RPC_POLY_FIELDS = ("row_num", "row_den", "col_num", "col_den")
WGS84 = CRS.from_epsg(4326)
# GDAL's iterative RPC inverse stops at 0.1 px by default, too coarse for a 0.05 px round trip.
LOCALIZE_OPTIONS = {"RPC_PIXEL_ERROR_THRESHOLD": 1e-6, "RPC_MAX_ITERATIONS": 50}


try:  # GDAL's own errors (CPLE_*), raised by the RPC transformer; not in rasterio.errors
    from rasterio._err import CPLE_BaseError
except ImportError:  # pragma: no cover -- a rasterio that moved it
    CPLE_BaseError = RuntimeError
# what evaluating an RPC can raise besides a wrong argument
GDAL_ERRORS = (CPLE_BaseError, rasterio.errors.RasterioError)


class RPCError(ValueError):
    """An RPC dict that cannot be used."""


def check_evaluable(rpc: RPC, width: int, height: int, alt: float) -> None:
    """:class:`RPCError` when GDAL cannot localize the image centre at ``alt`` through ``rpc``
    (e.g. a 1e300 coefficient: "Cannot invert geotransform") or lands it nowhere."""
    try:
        with rasterio.Env():  # GDAL's complaint goes to this exception, not to stderr
            lon, lat = localize(rpc, width / 2, height / 2, alt)
    except GDAL_ERRORS as exc:
        raise RPCError(f"GDAL cannot evaluate the rpc ({str(exc).strip().splitlines()[0]})") \
            from None
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))):
        raise RPCError("the rpc puts the image centre at a non-finite longitude / latitude")


def rpc_from_dict(d: dict) -> RPC:
    """rpcm-style dict -> rasterio RPC (RPC00B term order, as both rpcm and GDAL use)."""
    if not isinstance(d, dict):
        raise RPCError("'rpc' is not an object")
    missing = [k for k in RPC_SCALAR_FIELDS + RPC_POLY_FIELDS if k not in d]
    if missing:
        raise RPCError(f"rpc misses field(s) {', '.join(missing)}")
    try:
        scal = {k: float(d[k]) for k in RPC_SCALAR_FIELDS}
        poly = {k: [float(x) for x in d[k]] for k in RPC_POLY_FIELDS}
    except (TypeError, ValueError) as exc:
        raise RPCError(f"rpc has a non-numeric value ({exc})") from None
    bad = [k for k, v in poly.items() if len(v) != 20]
    if bad:
        raise RPCError(f"rpc polynomial(s) {', '.join(bad)} do not have 20 terms")
    if not all(np.isfinite(list(scal.values()))) or any(scal[k] == 0 for k in RPC_SCALAR_FIELDS[5:]):
        raise RPCError("rpc has a non-finite offset or a zero / non-finite scale")
    bad = [f"{k}[{i}]" for k, v in poly.items() for i, x in enumerate(v) if not np.isfinite(x)]
    if bad:
        raise RPCError(f"rpc has non-finite coefficient(s) {', '.join(bad[:4])}"
                       + (f" (+{len(bad) - 4} more)" if len(bad) > 4 else ""))
    if not any(poly["row_den"]) or not any(poly["col_den"]):
        raise RPCError("rpc has an all-zero denominator polynomial")
    return RPC(height_off=scal["alt_offset"], height_scale=scal["alt_scale"],
               lat_off=scal["lat_offset"], lat_scale=scal["lat_scale"],
               long_off=scal["lon_offset"], long_scale=scal["lon_scale"],
               line_off=scal["row_offset"], line_scale=scal["row_scale"],
               samp_off=scal["col_offset"], samp_scale=scal["col_scale"],
               line_num_coeff=poly["row_num"], line_den_coeff=poly["row_den"],
               samp_num_coeff=poly["col_num"], samp_den_coeff=poly["col_den"])


def rpc_to_dict(rpc: RPC) -> dict:
    """rasterio RPC -> rpcm-style dict (inverse of :func:`rpc_from_dict`)."""
    return {"row_offset": rpc.line_off, "col_offset": rpc.samp_off, "lat_offset": rpc.lat_off,
            "lon_offset": rpc.long_off, "alt_offset": rpc.height_off,
            "row_scale": rpc.line_scale, "col_scale": rpc.samp_scale, "lat_scale": rpc.lat_scale,
            "lon_scale": rpc.long_scale, "alt_scale": rpc.height_scale,
            "row_num": list(rpc.line_num_coeff), "row_den": list(rpc.line_den_coeff),
            "col_num": list(rpc.samp_num_coeff), "col_den": list(rpc.samp_den_coeff)}


def localize(rpc: RPC, x, y, h) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y) at altitude h (metres) -> (lon, lat) degrees."""
    x, y, h = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, h)))
    with RPCTransformer(rpc, **LOCALIZE_OPTIONS) as tr:
        lon, lat = tr.xy(y.ravel(), x.ravel(), h.ravel(), offset="ul")
    return np.asarray(lon).reshape(x.shape), np.asarray(lat).reshape(x.shape)


def project(rpc: RPC, lon, lat, h) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat, h) -> continuous pixel coordinates (x, y)."""
    lon, lat, h = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (lon, lat, h)))
    with RPCTransformer(rpc) as tr:
        row, col = tr.rowcol(lon.ravel(), lat.ravel(), h.ravel(), op=lambda v: v)
    return np.asarray(col).reshape(lon.shape), np.asarray(row).reshape(lon.shape)


def utm_crs_for(lon: float, lat: float) -> CRS:
    """The WGS84 / UTM zone CRS containing (lon, lat)."""
    zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def lonlat_to_utm(crs: CRS, lon, lat) -> tuple[np.ndarray, np.ndarray]:
    lon = np.asarray(lon, dtype=np.float64)
    e, n = warp_transform(WGS84, crs, lon.ravel(), np.asarray(lat, dtype=np.float64).ravel())
    return np.asarray(e).reshape(lon.shape), np.asarray(n).reshape(lon.shape)


def utm_to_lonlat(crs: CRS, e, n) -> tuple[np.ndarray, np.ndarray]:
    e = np.asarray(e, dtype=np.float64)
    lon, lat = warp_transform(crs, WGS84, e.ravel(), np.asarray(n, dtype=np.float64).ravel())
    return np.asarray(lon).reshape(e.shape), np.asarray(lat).reshape(e.shape)


@dataclass
class CameraGeometry:
    """What the frame and the fit need of one image."""

    rpc: RPC
    width: int
    height: int
    min_alt: float
    max_alt: float


def corner_vertices(cam: CameraGeometry, crs: CRS, altitudes) -> np.ndarray:
    """UTM (E, N, h) of the 4 image corners at each altitude (docs/eogs.md 2.1), shape
    (4*len, 3)."""
    xs = np.array([0.0, cam.width - 1.0]) + 0.5
    ys = np.array([0.0, cam.height - 1.0]) + 0.5
    X, Y, Hh = np.meshgrid(xs, ys, np.asarray(altitudes, dtype=np.float64), indexing="ij")
    lon, lat = localize(cam.rpc, X, Y, Hh)
    e, n = lonlat_to_utm(crs, lon, lat)
    return np.stack([e.ravel(), n.ravel(), Hh.ravel()], axis=1)


def scene_frame(cams: list[CameraGeometry], crs: CRS) -> SceneFrame:
    """EOGS normalisation (docs/eogs.md 2.1) of images with RPCs: :func:`frame_enclosing` of
    their corner vertices localised through the RPCs."""
    ground = np.concatenate([corner_vertices(c, crs, [0.0]) for c in cams])
    verts = np.concatenate([corner_vertices(c, crs, [c.min_alt, c.max_alt]) for c in cams])
    return frame_enclosing(ground, verts)


def frame_enclosing(ground: np.ndarray, vertices: np.ndarray) -> SceneFrame:
    """The EOGS normalisation rule (docs/eogs.md 2.1): c = mean of the ground (h = 0) corner
    vertices ``ground`` (N, 3) with z = 0; s = max distance of any min/max-altitude corner vertex
    of ``vertices`` (M, 3) from c."""
    center = np.asarray(ground, dtype=np.float64).mean(axis=0)
    center[2] = 0.0
    scale = float(np.max(np.linalg.norm(np.asarray(vertices, dtype=np.float64) - center, axis=1)))
    return SceneFrame(center=center, scale=scale)


def affine_localize(camera: AffineCamera, frame: SceneFrame, xy, h) -> np.ndarray:
    """UTM (E, N, h) of continuous pixel coordinates ``xy`` (..., 2) at altitude(s) ``h``: the
    inverse of ``camera.project`` (view coordinates (u, v, a = h) back to the world)."""
    uv = camera.from_pixels(xy)
    a = np.broadcast_to(np.asarray(h, dtype=np.float64), uv.shape[:-1])
    uva = np.concatenate([uv, a[..., None]], axis=-1)
    xw = np.linalg.solve(camera.A, (uva - camera.b).reshape(-1, 3).T).T.reshape(uva.shape)
    return frame.to_utm(xw)


@dataclass
class AffineFit:
    camera: AffineCamera
    rms_px: float
    max_px: float


def fit_affine(cam: CameraGeometry, crs: CRS, frame: SceneFrame,
               samples: tuple[int, int, int] = (31, 37, 29)) -> AffineFit:
    """Least-squares affine camera ``(u, v, a) = A x_w + b`` from a (col, row, h) grid localised
    through the RPC (docs/eogs.md 2.2); the residual is measured in pixels on the same grid."""
    nc, nr, nh = samples
    cols = np.linspace(0, cam.width - 1, nc)
    rows = np.linspace(0, cam.height - 1, nr)
    hs = np.linspace(cam.min_alt, cam.max_alt, nh)
    C, R, Hh = np.meshgrid(cols, rows, hs, indexing="ij")
    x, y = C.ravel() + 0.5, R.ravel() + 0.5
    lon, lat = localize(cam.rpc, x, y, Hh.ravel())
    e, n = lonlat_to_utm(crs, lon, lat)
    xw = frame.to_world(np.stack([e, n, Hh.ravel()], axis=1))
    target = np.stack([2.0 * x / cam.width - 1.0, 2.0 * y / cam.height - 1.0, Hh.ravel()], axis=1)
    design = np.concatenate([xw, np.ones((xw.shape[0], 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    A, b = coef[:3].T.copy(), coef[3].copy()
    camera = AffineCamera(A=A, b=b, width=cam.width, height=cam.height)
    pix = camera.to_pixels(camera.project(xw))
    err = np.hypot(pix[:, 0] - x, pix[:, 1] - y)
    return AffineFit(camera=camera, rms_px=float(np.sqrt(np.mean(err ** 2))), max_px=float(err.max()))


def sun_direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector toward the sun in (E, N, Up) (docs/eogs.md 2.3): azimuth clockwise from north."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
