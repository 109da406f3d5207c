"""Reader for AOIs in the EOGS / EO-NeRF on-disk layout (docs/eogs.md section 1), whose folders
and files :mod:`metrics.layout` names; an RPC folder may also hold ``aoi.geojson`` (a bounds box).

Each problem is a one-line message naming the file; :func:`read_aoi` raises the first,
:func:`verify_aoi` returns them all.
"""
from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
from rasterio.crs import CRS

from bench import rpc as rpcmod
from bench.data_import.bounds import BOUNDS_FILE, Bounds, BoundsError, read_bounds
from bench.grid_placement import grid_placement, placement_problem
from methods.scene import DSMGrid, Scene, View
from metrics.layout import RPCS, AOIPaths, split_file
from metrics.raster_io import rasterio_message
from metrics.truth import Truth, TruthError, read_truth

REQUIRED_FIELDS = ("img", "width", "height", "sun_elevation", "sun_azimuth", "acquisition_date",
                   "min_alt", "max_alt", "rpc")
FIT_WARN_PX = 0.5
# The image of a View read without its pixels (read_aoi(pixels=False)): the geometry of a tiled
# run, whose tiles read their windows. Never trained on: a tile replaces it by its window.
NO_PIXELS = np.zeros((0, 0, 3), np.float32)
NO_PIXELS.setflags(write=False)


class DatasetError(ValueError):
    """A dataset problem; the message names the file and what is wrong."""


@dataclass
class Problems:
    items: list[str] = field(default_factory=list)

    def add(self, msg: str) -> None:
        self.items.append(msg)


def list_aois(data_root) -> list[str]:
    """AOIs with at least one RPC JSON under ``<root>/rpcs/``."""
    rdir = Path(data_root) / RPCS
    if not rdir.is_dir():
        return []
    return sorted(p.name for p in rdir.iterdir() if p.is_dir() and any(p.glob("*.json")))


def _read_split(path: Path, problems: Problems) -> list[str] | None:
    """The image names of a split file; one that breaks the name rule is a problem."""
    from methods.names import name_problem  # not at import: `bench --help` loads no methods.*

    if not path.exists():
        problems.add(f"{path}: split file not found")
        return None
    try:
        names = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        problems.add(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})")
        return None
    names = [n[:-5] if n.endswith(".json") else n for n in names]
    for n in names:
        if name_problem(n) is not None:
            problems.add(f"{path}: image {name_problem(n)}")
    return [n for n in names if name_problem(n) is None]


def _read_json(path: Path, problems: Problems) -> dict | None:
    """The RPC JSON at ``path``, or None with every problem it has added to ``problems``."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problems.add(f"{path}: not valid JSON ({exc})")
        return None
    if not isinstance(meta, dict):
        problems.add(f"{path}: top level is not an object")
        return None
    found = _json_problems(meta)
    for msg in found:
        problems.add(f"{path}: {msg}")
    return None if found else meta


def _json_problems(meta: dict) -> list[str]:
    """Every problem of an RPC JSON's fields (``meta`` gets its numbers converted and its RPC
    as ``_rpc``); the checks that need a field run when that field is usable."""
    out = []
    missing = [k for k in REQUIRED_FIELDS if k not in meta]
    if missing:
        out.append(f"missing field(s) {', '.join(missing)}")
    bad = []
    for k, kind in (("width", int), ("height", int), ("sun_elevation", float),
                    ("sun_azimuth", float), ("min_alt", float), ("max_alt", float)):
        if k in meta:
            try:
                meta[k] = kind(meta[k])
            except (TypeError, ValueError, OverflowError) as exc:
                bad.append(f"{k} ({exc})")
    if bad:
        out.append(f"non-numeric width/height/sun/altitude field ({'; '.join(bad)})")
    num = {k: meta[k] for k in ("width", "height", "sun_elevation", "sun_azimuth", "min_alt",
                                "max_alt") if isinstance(meta.get(k), (int, float))}
    nonfinite = [k for k in ("sun_elevation", "sun_azimuth", "min_alt", "max_alt")
                 if k in num and not np.isfinite(num[k])]
    if nonfinite:
        out.append(f"non-finite {', '.join(nonfinite)}")
    ok = {k: v for k, v in num.items() if k not in nonfinite}
    if "sun_elevation" in ok and not 0.0 < ok["sun_elevation"] <= 90.0:
        out.append(f"sun_elevation {ok['sun_elevation']} is not in (0, 90] degrees")
    if "width" in ok and "height" in ok and (ok["width"] < 1 or ok["height"] < 1):
        out.append(f"width x height {ok['width']}x{ok['height']} is empty")
    if "min_alt" in ok and "max_alt" in ok and ok["max_alt"] <= ok["min_alt"]:
        out.append(f"max_alt {ok['max_alt']} <= min_alt {ok['min_alt']}")
    if "rpc" in meta:
        try:
            meta["_rpc"] = rpcmod.rpc_from_dict(meta["rpc"])
            if not out:  # evaluating it needs the size and the altitude range
                rpcmod.check_evaluable(meta["_rpc"], meta["width"], meta["height"],
                                       (meta["min_alt"] + meta["max_alt"]) / 2)
        except rpcmod.RPCError as exc:
            out.append(str(exc))
    return out


# Bytes of one image as the float32 (H, W, 3) array that reading it makes, beyond which it is
# not read whole (a user's uncropped full-scene GeoTIFF, a header claiming 200,000 x 200,000
# px): a tiled run reads only the windows its tiles need (docs/tiles.md, "Large images").
IMAGE_READ_LIMIT_ENV = "HLCBENCH_MAX_IMAGE_GIB"
DEFAULT_IMAGE_READ_LIMIT_GIB = 4.0


def image_read_limit() -> int:
    """The read limit in bytes: ``$HLCBENCH_MAX_IMAGE_GIB`` GiB when set, else 4 GiB."""
    import os

    text = os.environ.get(IMAGE_READ_LIMIT_ENV, "").strip()
    if not text:
        return int(DEFAULT_IMAGE_READ_LIMIT_GIB * 2**30)
    try:
        gib = float(text)
    except ValueError:
        gib = float("nan")
    if not gib > 0 or not np.isfinite(gib):
        raise DatasetError(f"{IMAGE_READ_LIMIT_ENV}={text!r}: expected a number of GiB > 0")
    return int(gib * 2**30)


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says, read without its pixels."""

    width: int
    height: int
    bands: int


def image_header(path: Path) -> ImageHeader:
    """The size and band count of an image GeoTIFF, from its header only."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                return ImageHeader(int(ds.width), int(ds.height), int(ds.count))
    except rasterio.errors.RasterioError as exc:
        raise DatasetError(f"{path}: not a readable image ({rasterio_message(exc)})") from None


def read_bytes(width: int, height: int) -> int:
    """Bytes of a ``width x height`` image read as float32 RGB."""
    return int(width) * int(height) * 3 * 4


def read_image(path: Path, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """An image GeoTIFF (or its ``window`` ``(x0, y0, width, height)`` in pixels) as float32
    (H, W, 3) in [0, 1] (uint8 / 255 as EOGS; uint16 / 65535). Its size is read from the header
    first: a read over :func:`image_read_limit` is refused with one line before any pixel is
    read."""
    from rasterio.windows import Window

    head = image_header(path)
    if head.bands == 2 or head.bands < 1:
        raise DatasetError(f"{path}: {head.bands} bands, expected 1 or 3")
    w, h = (head.width, head.height) if window is None else window[2:]
    limit = image_read_limit()
    if read_bytes(w, h) > limit:
        what = f"{w}x{h} px" + ("" if window is None else f" (a window of {head.width}x"
                                                           f"{head.height})")
        raise DatasetError(f"{path}: {what} would take {read_bytes(w, h) / 2**30:.1f} GiB as "
                           f"float32, over the read limit of {limit / 2**30:g} GiB "
                           f"({IMAGE_READ_LIMIT_ENV}); a tiled run (bench run --tile-size) "
                           "reads only the windows its tiles need")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                arr = ds.read(window=None if window is None else Window(*window))
    except rasterio.errors.RasterioError as exc:
        raise DatasetError(f"{path}: not a readable image ({rasterio_message(exc)})") from None
    if arr.shape[0] == 1:
        arr = np.repeat(arr, 3, axis=0)
    elif arr.shape[0] > 3:
        warnings.warn(f"{path}: {arr.shape[0]} bands; the first 3 are used as RGB",
                      stacklevel=2)
    arr = np.moveaxis(arr[:3], 0, -1)
    if arr.dtype == np.uint8:
        img = arr.astype(np.float32) / 255.0
    elif arr.dtype == np.uint16:
        img = arr.astype(np.float32) / 65535.0
    else:
        img = np.clip(arr.astype(np.float32), 0.0, 1.0)
    if not np.all(np.isfinite(img)):
        raise DatasetError(f"{path}: image has non-finite values")
    return img


def _grid_from_truth(truth: Truth) -> DSMGrid:
    xoff, yoff, size, res = truth.grid4
    h, w = truth.dsm.shape
    return DSMGrid(crs=truth.crs.to_wkt(), transform=(res, 0.0, xoff, 0.0, -res, yoff + h * res),
                   height=h, width=w)


def _grid_from_views(views: list[View], frame, crs: CRS, gsd: float | None = None,
                     bounds: Bounds | None = None) -> tuple[DSMGrid, str]:
    """Without truth: the AOI's bounds box (``aoi.geojson``) or else the bounding box of the
    images' ground footprints, at ``gsd`` or else the median image GSD; and which extent."""
    corners, gsds = [], []
    for v in views:
        cam = v.camera
        # ground (h = 0) footprint of the image: its 4 corners localised at altitude 0
        xy = np.array([[0, 0], [cam.width, 0], [0, cam.height], [cam.width, cam.height]],
                      dtype=np.float64)
        corners.append(rpcmod.affine_localize(cam, frame, xy, 0.0)[:, :2])
        px = np.linalg.inv(cam.A[:2, :2]) @ np.array([2.0 / cam.width, 0.0])
        gsds.append(np.linalg.norm(px) * frame.scale)
    if bounds is not None:
        pts = np.stack(rpcmod.lonlat_to_utm(crs, *bounds.edge_points()), axis=1)
        extent = BOUNDS_FILE
    else:
        pts, extent = np.concatenate(corners), "image footprints"
    res = float(gsd) if gsd else float(np.round(np.median(gsds), 2))
    left, bottom = np.floor(pts.min(axis=0) / res) * res
    right, top = np.ceil(pts.max(axis=0) / res) * res
    w, h = int(round((right - left) / res)), int(round((top - bottom) / res))
    return DSMGrid(crs=crs.to_wkt(), transform=(res, 0.0, left, 0.0, -res, top), height=h,
                   width=w), extent


def _truth_grid_usable(truth: Truth, crs: CRS, cams, lon0: float, lat0: float,
                       problems: Problems) -> bool:
    """The truth grid defines the scene frame: its CRS must be metric and the grid must lie
    under the views (:mod:`bench.grid_placement`), else the run would reconstruct nothing there."""
    where = truth.files.get("dsm", f"truth of {truth.aoi}")
    if not crs.is_projected:
        problems.add(f"{where}: CRS {crs.to_string()} is not a projected metric CRS (the "
                     f"images' UTM zone is {rpcmod.utm_crs_for(lon0, lat0).to_string()})")
        return False
    placement = grid_placement(cams, tuple(truth.transform)[:6], truth.dsm.shape, crs)
    msg = placement_problem(where, placement, crs)
    if msg is not None:
        problems.add(msg)
        return False
    return True


def _load(data_root, aoi: str, masks_dir, with_truth: bool, problems: Problems,
          grid_gsd: float | None = None, pixels: bool = True,
          notes: list[str] | None = None) -> Scene | None:
    """The AOI's Scene, its problems added to ``problems``. Without ``pixels`` the views carry
    :data:`NO_PIXELS` (the images' sizes are checked from their headers; a tile reads its
    windows, :mod:`bench.tile_scene`); with ``notes``, an image over the read limit is checked
    from its header only and named there instead of being a problem."""
    paths = AOIPaths(data_root, aoi)
    rdir, idir, tdir = paths.rpcs, paths.images, paths.truth
    if not rdir.is_dir():
        problems.add(f"{rdir}: AOI {aoi!r} not found (no RPC folder)")
        return None
    jsons = sorted(rdir.glob("*.json"))
    if not jsons:
        problems.add(f"{rdir}: no RPC JSON files")
        return None
    train = _read_split(rdir / split_file("train"), problems)
    test = _read_split(rdir / split_file("test"), problems)
    metas = {}
    for p in jsons:
        meta = _read_json(p, problems)
        if meta is not None:
            metas[p.stem] = (p, meta)
    for split_name, names in ((split_file("train"), train), (split_file("test"), test)):
        for n in names or []:
            if n not in metas and not (rdir / f"{n}.json").exists():
                problems.add(f"{rdir / split_name}: names {n}.json, which does not exist")
    if train is not None and not train:
        problems.add(f"{rdir / split_file('train')}: no training images")
    for n in sorted(set(train or []) & set(test or [])):
        problems.add(f"{rdir}: image {n} is in both train.txt and test.txt (each image is in "
                     "one list)")
    bounds = None
    if (rdir / BOUNDS_FILE).exists():
        try:
            bounds = read_bounds(rdir / BOUNDS_FILE)
        except BoundsError as exc:
            problems.add(str(exc))

    truth = None
    if with_truth and paths.has_truth():
        if masks_dir is None and paths.masks.is_dir():
            masks_dir = paths.masks
        try:
            truth = read_truth(tdir, aoi, masks_dir)
        except TruthError as exc:
            problems.add(str(exc))

    cams, images, image_files = [], [], {}
    for stem, (p, meta) in metas.items():
        img_path = idir / meta["img"]
        if Path(meta["img"]).stem != stem:
            problems.add(f"{p}: field img {meta['img']!r} does not match the JSON's name")
        if not img_path.exists():
            problems.add(f"{img_path}: image named by {p.name} not found")
            continue
        try:  # the header first: a size that disagrees or is too large reads no pixel
            head = image_header(img_path)
            if (head.height, head.width) != (meta["height"], meta["width"]):
                problems.add(f"{img_path}: size {head.width}x{head.height} differs from "
                             f"{p.name}'s width x height {meta['width']}x{meta['height']}")
                continue
            img = NO_PIXELS
            if pixels and notes is not None and \
                    read_bytes(head.width, head.height) > image_read_limit():
                notes.append(f"{img_path}: checked from its header only ({head.width}x"
                             f"{head.height} px, over the read limit of a whole image, "
                             f"{IMAGE_READ_LIMIT_ENV}); a tiled run reads windows of it")
            elif pixels:
                img = read_image(img_path)
        except DatasetError as exc:
            problems.add(str(exc))
            continue
        image_files[stem] = str(img_path)
        split = "train" if train and stem in train else "test" if test and stem in test else None
        if split is None and train is not None and test is not None:
            problems.add(f"{p}: image {stem} is in neither train.txt nor test.txt")
            continue
        cams.append(rpcmod.CameraGeometry(meta["_rpc"], meta["width"], meta["height"],
                                          meta["min_alt"], meta["max_alt"]))
        images.append((stem, img, meta, split))
    if problems.items or not cams:
        if not cams and not problems.items:
            problems.add(f"{rdir}: no usable views")
        return None

    min_alt = min(c.min_alt for c in cams)
    max_alt = max(c.max_alt for c in cams)
    crs = None
    try:
        lon0, lat0 = rpcmod.localize(cams[0].rpc, cams[0].width / 2, cams[0].height / 2, 0.0)
        if truth is not None:
            crs = CRS.from_user_input(truth.crs)
            if not _truth_grid_usable(truth, crs, cams, float(lon0), float(lat0), problems):
                return None
        else:
            crs = rpcmod.utm_crs_for(float(lon0), float(lat0))
        frame = rpcmod.scene_frame(cams, crs)
        fits = [rpcmod.fit_affine(cam, crs, frame) for cam in cams]
    except (ValueError, np.linalg.LinAlgError) + rpcmod.GDAL_ERRORS as exc:
        where = f" in {crs.to_string()}" if crs is not None else ""
        problems.add(f"{rdir}: the RPCs give no usable camera geometry{where} "
                     f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})")
        return None
    views = []
    for fit, (stem, img, meta, split) in zip(fits, images):
        if fit.max_px > FIT_WARN_PX:
            warnings.warn(f"{rdir / (stem + '.json')}: RPC-to-affine fit residual {fit.max_px:.3f} px "
                          f"(RMS {fit.rms_px:.3f}) exceeds {FIT_WARN_PX} px", stacklevel=3)
        views.append(View(name=stem, image=img, camera=fit.camera,
                          sun_elevation=meta["sun_elevation"], sun_azimuth=meta["sun_azimuth"],
                          sun_dir=rpcmod.sun_direction(meta["sun_elevation"], meta["sun_azimuth"]),
                          acquisition_date=str(meta["acquisition_date"]), split=split,
                          fit_residual_px=fit.rms_px, rpc=rpcmod.rpc_to_dict(meta["_rpc"])))
    if truth is not None:
        grid, extent = _grid_from_truth(truth), "truth"
    else:
        grid, extent = _grid_from_views(views, frame, crs, grid_gsd, bounds)
    return Scene(name=aoi, views=tuple(views), frame=frame, min_alt=min_alt, max_alt=max_alt,
                 grid=grid, truth=truth, source=str(paths.root),
                 info={"crs": crs.to_string(), "fit_max_px": max(v.fit_residual_px for v in views),
                       "grid_extent": extent, "image_files": image_files})


def read_aoi(data_root, aoi: str, masks_dir=None, with_truth: bool = True,
             grid_gsd: float | None = None, name: str | None = None,
             pixels: bool = True) -> Scene:
    """Read the AOI in folder ``aoi`` as a :class:`Scene`; raises :class:`DatasetError` on the
    first problem. ``grid_gsd`` (metres) sets the DSM grid's cell size of an AOI without truth
    (an AOI with truth is always on the truth grid). ``name``: the Scene's name when it is not
    the folder's (a synthetic scene ``STYLE@N`` lives in folder ``STYLE``, :mod:`bench.scenes`).
    ``pixels`` False: the geometry only, every image checked from its header, the views'
    ``image`` :data:`NO_PIXELS` and the files in ``scene.info["image_files"]`` (what a tiled
    run cuts its tiles from)."""
    problems = Problems()
    scene = _load(data_root, aoi, masks_dir, with_truth, problems, grid_gsd, pixels)
    if problems.items:
        more = f" (+{len(problems.items) - 1} more problems; run 'bench data verify')" \
            if len(problems.items) > 1 else ""
        raise DatasetError(problems.items[0] + more)
    if name is not None and name != scene.name:
        scene = dataclasses.replace(scene, name=name)
    return scene


@dataclass
class Verification:
    aoi: str
    problems: list[str]
    residuals_px: dict[str, float]
    reference_share: float | None = None  # share of the truth grid with a height; None: no truth
    notes: list[str] = field(default_factory=list)  # e.g. images checked from the header only
    few_views: str | None = None  # the few-view guard's line (bench/few_views.py), None: enough


def verify_aoi(data_root, aoi: str, masks_dir=None) -> Verification:
    """Every problem of one AOI, and each view's RPC-to-affine fit residual (RMS, pixels)."""
    problems, notes = Problems(), []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = _load(data_root, aoi, masks_dir, True, problems, notes=notes)
    for w in caught:
        problems.add(str(w.message))
    residuals = {v.name: v.fit_residual_px for v in scene.views} if scene else {}
    share = scene.truth.reference_share if scene and scene.truth is not None else None
    few = None
    if scene is not None:
        from bench.few_views import few_view_line

        few = few_view_line(aoi, scene.train_views)
    return Verification(aoi=aoi, problems=problems.items, residuals_px=residuals,
                        reference_share=share, notes=notes, few_views=few)
