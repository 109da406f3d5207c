"""The input images of an import: which files, their RPCs, their RGB bands, and their sun angles
and acquisition dates.

RPCs come only through GDAL (rasterio's ``rpcs``): the TIFF RPC tags, or an ``.RPB`` /
``_RPC.TXT`` sidecar next to the image, or a vendor format GDAL reads (NITF RPC00B, DIMAP), all
as GDAL exposes them. Sun angles and dates come from the metadata GDAL exposes, else from the
user's ``--sun`` CSV, which wins where it names the image:

* TIFF / NITF tags ``NITF_USE00A_SUN_EL``, ``NITF_USE00A_SUN_AZ``, ``NITF_IDATIM`` (NITF files,
  and GeoTIFFs converted from them such as DFC2019's);
* the vendor metadata (``IMD`` domain: Maxar / DigitalGlobe ``.IMD`` ``meanSunEl`` /
  ``meanSunAz``, DIMAP ``SUN_ELEVATION`` / ``SUN_AZIMUTH``) and GDAL's ``IMAGERY`` domain
  (``ACQUISITIONDATETIME``, every vendor reader).
"""
from __future__ import annotations

import csv
import re
import warnings
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import rasterio
from rasterio.enums import ColorInterp
from rasterio.rpc import RPC

IMAGE_SUFFIXES = (".tif", ".tiff", ".ntf", ".nitf", ".jp2")
TAG_SUN_EL, TAG_SUN_AZ, TAG_DATE = "NITF_USE00A_SUN_EL", "NITF_USE00A_SUN_AZ", "NITF_IDATIM"
IMD_SUN_EL = ("meansunel", "sun_elevation", "sunelevation")
IMD_SUN_AZ = ("meansunaz", "sun_azimuth", "sunazimuth")
IMD_DATE = ("firstlinetime", "acquisition_date", "imaging_date")
DATE_FORMATS = ("%Y%m%d%H%M%S", "%Y-%m-%dT%H:%M:%S", "%Y-%m-%d %H:%M:%S", "%Y-%m-%dT%H:%M",
                "%Y-%m-%d", "%Y%m%d")


class SourceError(ValueError):
    """A bad input image or sun file; the message names the file."""


@dataclass(frozen=True)
class SunDate:
    elevation: float | None = None
    azimuth: float | None = None
    date: str | None = None  # YYYYMMDDhhmmss, as NITF's IDATIM and the EOGS JSONs
    source: str = ""


@dataclass(frozen=True)
class SourceImage:
    path: Path
    name: str  # output stem
    width: int
    height: int
    rpc: RPC
    bands: tuple[int, ...]  # 1-based, as GDAL counts them
    dtype: str
    nodata: float | None
    meta: SunDate  # what the image's own metadata says


def find_images(items) -> list[Path]:
    """Image files from folders (their files with an image suffix, not recursing) and files."""
    paths = []
    for item in map(Path, items):
        if item.is_dir():
            found = sorted(p for p in item.iterdir()
                           if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise SourceError(f"{item}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
            paths += found
        elif item.is_file():
            paths.append(item)
        else:
            raise SourceError(f"{item}: no such file or folder")
    stems: dict[str, Path] = {}
    for p in paths:
        if p.stem in stems and stems[p.stem] != p:
            raise SourceError(f"{p}: same name as {stems[p.stem]} (output names are file stems)")
        stems[p.stem] = p
    return list(dict.fromkeys(paths))


def parse_date(text: str) -> str | None:
    """A date / time in any of :data:`DATE_FORMATS` (fractions of a second and a trailing 'Z'
    dropped) -> ``YYYYMMDDhhmmss``; None when it is none of them."""
    t = re.sub(r"(\.\d+)?Z?$", "", str(text).strip().strip('"'))
    for fmt in DATE_FORMATS:
        try:
            return datetime.strptime(t, fmt).strftime("%Y%m%d%H%M%S")
        except ValueError:
            continue
    return None


def _float(text) -> float | None:
    try:
        v = float(str(text).strip().strip('"'))
    except ValueError:
        return None
    return v if v == v else None


def _imd_value(imd: dict, names: tuple[str, ...]):
    """The first IMD entry (in key order) whose last dotted component is one of ``names``."""
    for key in sorted(imd):
        if key.rsplit(".", 1)[-1].lower() in names:
            return imd[key]
    return None


def _first(*candidates):
    return next((c for c in candidates if c is not None), None)


def metadata_sun_date(ds) -> SunDate:
    """Sun elevation / azimuth and date from what GDAL exposes of ``ds`` (module docstring)."""
    tags, imd, imagery = ds.tags(), ds.tags(ns="IMD"), ds.tags(ns="IMAGERY")
    el = _first(_float(tags.get(TAG_SUN_EL, "")), _float(_imd_value(imd, IMD_SUN_EL) or ""))
    az = _first(_float(tags.get(TAG_SUN_AZ, "")), _float(_imd_value(imd, IMD_SUN_AZ) or ""))
    date = _first(parse_date(tags.get(TAG_DATE, "")),
                  parse_date(imagery.get("ACQUISITIONDATETIME", "")),
                  parse_date(_imd_value(imd, IMD_DATE) or ""))
    return SunDate(el, None if az is None else az % 360.0, date, "image metadata")


def _bands(ds, path: Path, requested) -> tuple[int, ...]:
    if requested:
        bad = [b for b in requested if not 1 <= b <= ds.count]
        if bad:
            raise SourceError(f"{path}: --bands {','.join(map(str, requested))}: the image has "
                              f"{ds.count} band(s)")
        return tuple(requested)
    ci = list(ds.colorinterp)
    rgb = [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
    if all(c in ci for c in rgb):
        return tuple(ci.index(c) + 1 for c in rgb)
    if ds.count in (1, 3):
        return tuple(range(1, ds.count + 1))
    raise SourceError(f"{path}: {ds.count} bands and no red / green / blue colour "
                      "interpretation; choose three (or one) with --bands, e.g. --bands 5,3,2")


def open_source(path: Path, bands=None) -> SourceImage:
    """Read one image's header: size, RPC (an image without one is an error), bands, metadata."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                rpc = ds.rpcs
                if rpc is None:
                    raise SourceError(f"{path}: no RPC (no RPC TIFF tags, no .RPB or _RPC.TXT "
                                      "sidecar, nothing GDAL reads as an RPC)")
                chosen = _bands(ds, path, bands)
                dtypes = {ds.dtypes[b - 1] for b in chosen}
                if len(dtypes) > 1:
                    raise SourceError(f"{path}: bands {chosen} have different types {dtypes}")
                return SourceImage(path=path, name=path.stem, width=ds.width, height=ds.height,
                                   rpc=rpc, bands=chosen, dtype=dtypes.pop(), nodata=ds.nodata,
                                   meta=metadata_sun_date(ds))
    except rasterio.errors.RasterioError as exc:
        raise SourceError(f"{path}: not a readable image ({str(exc).splitlines()[0]})") from None


def read_sun_csv(path) -> dict[str, SunDate]:
    """``--sun`` CSV rows ``image, elevation, azimuth[, date]`` (a header row is allowed); image
    is a file name or stem; keyed by stem."""
    path = Path(path)
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SourceError(f"{path}: not a text CSV ({str(exc).splitlines()[0]})") from None
    out = {}
    for k, row in enumerate(rows, start=1):
        row = [c.strip() for c in row]
        if not row or not any(row) or row[0].startswith("#"):
            continue
        if k == 1 and _float(row[1] if len(row) > 1 else "") is None:
            continue  # header
        if len(row) < 3:
            raise SourceError(f"{path}: line {k}: expected image, elevation, azimuth[, date]")
        el, az = _float(row[1]), _float(row[2])
        date = parse_date(row[3]) if len(row) > 3 and row[3] else None
        if el is None or az is None or (len(row) > 3 and row[3] and date is None):
            raise SourceError(f"{path}: line {k}: bad elevation, azimuth or date {row[1:4]}")
        if not (0.0 < el <= 90.0):
            raise SourceError(f"{path}: line {k}: sun elevation {el} not in (0, 90]")
        out[Path(row[0]).stem] = SunDate(el, az % 360.0, date, f"{path.name}")
    return out


def resolve_sun_date(src: SourceImage, table: dict[str, SunDate] | None, sun_path) -> SunDate:
    """The CSV's values where it names the image, the image's metadata for the rest; a value
    found in neither is a one-line error naming the image."""
    row = (table or {}).get(src.name, SunDate())
    vals, used = [], []
    for own, meta in ((row.elevation, src.meta.elevation), (row.azimuth, src.meta.azimuth),
                      (row.date, src.meta.date)):
        vals.append(_first(own, meta))
        if vals[-1] is not None:
            used.append(row.source if own is not None else src.meta.source)
    missing = [n for n, v in zip(("sun elevation", "sun azimuth", "acquisition date"), vals)
               if v is None]
    if missing:
        where = f"not in --sun {sun_path}" if sun_path else "no --sun CSV given"
        raise SourceError(f"{src.path}: no {' / '.join(missing)} in the image's metadata "
                          f"({TAG_SUN_EL}, IMD meanSunEl, ...) and {where}")
    el, az, date = vals
    return SunDate(float(el), float(az), date, " + ".join(dict.fromkeys(used)))
