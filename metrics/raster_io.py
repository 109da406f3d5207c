"""GeoTIFF reading and atomic writing (rasterio); the one raster writer of the project."""
from __future__ import annotations

import errno
import os
import secrets
import shutil
from contextlib import contextmanager
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import Affine


class RasterError(ValueError):
    """A raster file that cannot be used; the message names the file and the problem."""


class OutputError(OSError):
    """An output that cannot be written; one line naming the path and the cause."""

    def __str__(self) -> str:
        return self.strerror or super().__str__()


_CAUSES = {errno.ENOSPC: "disk full", errno.EDQUOT: "disk quota exceeded",
           errno.EROFS: "read-only file system", errno.ENOTDIR: "a parent is not a folder",
           errno.EEXIST: "a file is in the way of a folder", errno.EACCES: "permission denied",
           errno.EPERM: "permission denied", errno.EISDIR: "is a folder"}


def output_error(exc: OSError, path=None) -> OutputError:
    """``exc`` (raised writing ``path``) as an :class:`OutputError` with a one-line message."""
    if isinstance(exc, OutputError):
        return exc
    where = exc.filename if path is None and exc.filename else path
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    cause = _CAUSES.get(exc.errno) or exc.strerror or text
    err = OutputError(exc.errno, f"cannot write {where}: {cause}")
    err.filename = str(where) if where is not None else None
    return err


def disk_full(path) -> bool:
    """Whether the file system holding ``path`` (or its nearest existing parent) has (almost)
    no space left: some libraries (GDAL, torch's zip writer) report a full disk in their own
    words."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free < (1 << 20)
    except OSError:
        return False


def rasterio_message(exc: BaseException) -> str:
    """The first line of a rasterio error and of the errors behind it: GDAL's "Read failed.
    See previous exception for details." says what failed only in its cause."""
    parts: list[str] = []
    while exc is not None and len(parts) < 3:
        line = str(exc).splitlines()[0].strip() if str(exc).strip() else ""
        if line and not line.startswith("Read failed. See previous") and \
                not any(line in p for p in parts):
            parts = [p for p in parts if p not in line] + [line]
        exc = exc.__cause__ or exc.__context__
    return ": ".join(parts) or "read failed"


@dataclass
class Raster:
    """Band 1 of a GeoTIFF with its georeference."""

    data: np.ndarray  # (H, W)
    transform: Affine
    crs: object  # rasterio CRS or None
    path: str = ""


def read_raster(path, dtype=np.float32) -> Raster:
    """Read band 1; nodata values become NaN for float output."""
    path = str(path)
    if not os.path.exists(path):
        raise RasterError(f"{path}: file not found")
    try:
        with rasterio.open(path) as ds:
            data = ds.read(1)
            nodata = ds.nodata
            transform, crs = ds.transform, ds.crs
    except rasterio.errors.RasterioError as exc:
        raise RasterError(f"{path}: not a readable raster ({rasterio_message(exc)})") from None
    data = data.astype(dtype, copy=False)
    if nodata is not None and np.issubdtype(data.dtype, np.floating) and not np.isnan(nodata):
        data = np.where(data == nodata, np.nan, data).astype(dtype, copy=False)
    return Raster(data=data, transform=transform, crs=crs, path=path)


def _new_file(path: Path) -> str:
    """Create an empty, uniquely named temporary file beside ``path`` with the mode a plain
    ``open`` gives (0666 less the umask: ``tempfile.mkstemp`` would make it 0600, unreadable for
    other users of a shared file system and for Dask workers running as another user)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return str(tmp)
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))


@contextmanager
def _atomic(path: Path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds,
    delete it when the block fails (nothing half-written stays on disk)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _new_file(path)
    except OSError as exc:
        raise output_error(exc, path) from None
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, (OSError, rasterio.errors.RasterioError)) and disk_full(path):
            raise OutputError(errno.ENOSPC, f"cannot write {path}: disk full") from None
        if isinstance(exc, OSError):
            raise output_error(exc, path) from None
        raise


BLOCK = 256  # tile side of written GeoTIFFs


def _layout(data: np.ndarray) -> dict:
    """Compression and tiling of written GeoTIFFs: DEFLATE with the predictor that suits the
    type (3: floating point, 2: integers), 256 x 256 tiles."""
    predictor = 3 if np.issubdtype(data.dtype, np.floating) else 2
    return dict(compress="deflate", predictor=predictor, tiled=True, blockxsize=BLOCK,
                blockysize=BLOCK)


def _describe(ds, description, units, tags) -> None:
    if description:
        ds.set_band_description(1, description)
    if units:
        ds.set_band_unit(1, units)
    if tags:
        ds.update_tags(**{str(k): str(v) for k, v in tags.items()})


def write_raster(path, data: np.ndarray, transform, crs, nodata=None, description: str = "",
                 units: str = "", tags: dict | None = None) -> Path:
    """Write a single-band GeoTIFF atomically (temp file + rename), compressed and tiled
    (:func:`_layout`), with an optional band description, unit (e.g. ``"metre"``) and dataset
    tags.

    Float data is written as float32 with NaN nodata unless ``nodata`` says otherwise.
    """
    path = Path(path)
    data = np.asarray(data)
    if np.issubdtype(data.dtype, np.floating):
        data = data.astype(np.float32, copy=False)
        nodata = np.nan if nodata is None else nodata
    if not isinstance(transform, Affine):
        transform = Affine(*transform[:6])
    with _atomic(path) as tmp, rasterio.open(
            tmp, "w", driver="GTiff", height=data.shape[0], width=data.shape[1], count=1,
            dtype=data.dtype, crs=crs, transform=transform, nodata=nodata,
            **_layout(data)) as ds:
        ds.write(data, 1)
        _describe(ds, description, units, tags)
    return path


def write_rgb(path, image: np.ndarray, tags: dict | None = None, rpcs=None) -> Path:
    """Write an (H, W, bands) uint8 image as a GeoTIFF, atomically, compressed and tiled; with
    ``rpcs`` (a :class:`rasterio.rpc.RPC`) in the TIFF's RPC tags, so that GDAL tools can
    orthorectify it, else ungeoreferenced."""
    path = Path(path)
    image = np.asarray(image)
    with _atomic(path) as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            ds = rasterio.open(tmp, "w", driver="GTiff", height=image.shape[0],
                               width=image.shape[1], count=image.shape[2], dtype=image.dtype,
                               rpcs=rpcs, photometric="RGB" if image.shape[2] == 3 else None,
                               **_layout(image))
        with ds:
            ds.write(np.moveaxis(image, -1, 0))
            if tags:
                ds.update_tags(**tags)
    return path


def write_png(path, image: np.ndarray, palette: np.ndarray | None = None) -> Path:
    """Write an (H, W, 3) or (H, W, 4) uint8 image as PNG, atomically; or, with ``palette``
    ((N <= 256, 3) uint8), an (H, W) array of palette indices (a third of the bytes)."""
    from PIL import Image

    path = Path(path)
    im = Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8))
    if palette is not None:  # an "L" image becomes "P"
        im.putpalette(np.asarray(palette, dtype=np.uint8).ravel().tolist())
    with _atomic(path) as tmp:
        im.save(tmp, format="PNG", compress_level=1)
    return path


@contextmanager
def atomic_output(path):
    """A temporary path to write ``path`` through (any writer, e.g. ``DataFrame.to_parquet``);
    renamed onto ``path`` when the block succeeds, removed when it fails."""
    with _atomic(Path(path)) as tmp:
        yield tmp


def atomic_write_text(path, text: str) -> Path:
    """Write a text file atomically."""
    path = Path(path)
    with _atomic(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)
    return path
