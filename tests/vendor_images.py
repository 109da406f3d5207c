"""Test scenes for `bench data import`: the built-in synthetic views (exact cameras, written as
RPCs) re-written as a vendor would deliver them -- whole images larger than the AOI, with the RPC
in the TIFF tags or in hand-written `.RPB` / `_RPC.TXT` sidecars (GDAL's formats), and the sun
and date in NITF tags, in an `.IMD` sidecar, or nowhere."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import rasterio
from rasterio.crs import CRS

from bench import rpc as rpcmod

AOI = "SYN_SUBURB"
UTM = CRS.from_epsg(32617)
RPB_KEYS = (("lineOffset", "row_offset"), ("sampOffset", "col_offset"),
            ("latOffset", "lat_offset"), ("longOffset", "lon_offset"),
            ("heightOffset", "alt_offset"), ("lineScale", "row_scale"),
            ("sampScale", "col_scale"), ("latScale", "lat_scale"), ("longScale", "lon_scale"),
            ("heightScale", "alt_scale"))
RPB_POLYS = (("lineNumCoef", "row_num"), ("lineDenCoef", "row_den"),
             ("sampNumCoef", "col_num"), ("sampDenCoef", "col_den"))
TXT_KEYS = ("LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF", "LINE_SCALE",
            "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE")
TXT_POLYS = ("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF")


def rpb_text(d: dict) -> str:
    """An RPC00B `.RPB` file as Maxar / DigitalGlobe deliver it (and GDAL reads)."""
    lines = ['satId = "SYN1";', 'bandId = "RGB";', 'SpecId = "RPC00B";', "BEGIN_GROUP = IMAGE",
             "\terrBias = -1.0;", "\terrRand = -1.0;"]
    lines += [f"\t{k} = {d[f]!r};" for k, f in RPB_KEYS]
    for k, f in RPB_POLYS:
        lines.append(f"\t{k} = (")
        lines += [f"\t\t\t{c!r}{',' if i < 19 else ');'}" for i, c in enumerate(d[f])]
    return "\n".join(lines + ["END_GROUP = IMAGE", "END;", ""])


def rpc_txt_text(d: dict) -> str:
    """An `_RPC.TXT` file (the `KEY: value` form GDAL reads)."""
    keys = [f for _, f in RPB_KEYS]
    lines = [f"{k}: {d[f]!r}" for k, f in zip(TXT_KEYS, keys)]
    for k, (_, f) in zip(TXT_POLYS, RPB_POLYS):
        lines += [f"{k}_{i + 1}: {c!r}" for i, c in enumerate(d[f])]
    return "\n".join(lines) + "\n"


def imd_text(meta: dict) -> str:
    d = meta["acquisition_date"]
    when = f"{d[:4]}-{d[4:6]}-{d[6:8]}T{d[8:10]}:{d[10:12]}:{d[12:14]}.000000Z"
    return (f'version = "28.3";\nBEGIN_GROUP = IMAGE_1\n\tsatId = "WV03";\n'
            f"\tfirstLineTime = {when};\n\tmeanSunAz = {float(meta['sun_azimuth'])!r};\n"
            f"\tmeanSunEl = {float(meta['sun_elevation'])!r};\nEND_GROUP = IMAGE_1\nEND;\n")


def source_views(root, aoi: str = AOI) -> list[dict]:
    """The synthetic AOI's per-view JSONs (with the image pixels under ``pixels``)."""
    out = []
    for j in sorted((Path(root) / "rpcs" / aoi).glob("*.json")):
        meta = json.loads(j.read_text())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(Path(root) / "images" / aoi / meta["img"]) as ds:
                meta["pixels"] = ds.read()
        out.append(meta)
    return out


def write_vendor(views: list[dict], dst, rpc: str = "tags", sun: str = "nitf",
                 dtype=np.uint8, rpc_edit=None, panchromatic: bool = False) -> dict[str, Path]:
    """Write each view as ``dst/<stem>.tif``. ``rpc``: "tags", "rpb", "txt" or "none"; ``sun``:
    "nitf" (TIFF tags), "imd" (sidecar) or "none"; ``rpc_edit(name, dict) -> dict`` alters a
    view's RPC; ``dtype`` uint16 scales the pixels by 100; ``panchromatic`` writes one band, the
    mean of the three (as a Pleiades or WorldView panchromatic image)."""
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    paths = {}
    for meta in views:
        stem = Path(meta["img"]).stem
        d = dict(meta["rpc"])
        if rpc_edit is not None:
            d = rpc_edit(stem, d)
        pixels = meta["pixels"]
        if panchromatic:
            pixels = np.round(pixels.astype(np.float64).mean(axis=0, keepdims=True))
        pixels = pixels.astype(dtype) * (100 if dtype == np.uint16 else 1)
        path = dst / f"{stem}.tif"
        kw = {"rpcs": rpcmod.rpc_from_dict(d)} if rpc == "tags" else {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path, "w", driver="GTiff", width=meta["width"],
                               height=meta["height"], count=len(pixels), dtype=pixels.dtype,
                               **kw) as ds:
                ds.write(pixels)
                if sun == "nitf":
                    ds.update_tags(NITF_USE00A_SUN_EL=meta["sun_elevation"],
                                   NITF_USE00A_SUN_AZ=meta["sun_azimuth"],
                                   NITF_IDATIM=meta["acquisition_date"])
        if rpc == "rpb":
            (dst / f"{stem}.RPB").write_text(rpb_text(d))
        elif rpc == "txt":
            (dst / f"{stem}_RPC.TXT").write_text(rpc_txt_text(d))
        if sun == "imd":
            (dst / f"{stem}.IMD").write_text(imd_text(meta))
        paths[stem] = path
    return paths


def centre_bounds(root, aoi: str = AOI, side: float = 16.0) -> tuple[list[float], np.ndarray]:
    """A lon / lat box around a ``side`` m square at the centre of the AOI's truth tile, and the
    UTM corners of that square."""
    xoff, yoff, size, res = map(float, (Path(root) / "truth" / aoi / f"{aoi}_DSM.txt")
                                .read_text().split())
    cx, cy = xoff + size * res / 2, yoff + size * res / 2
    e = np.array([cx - side / 2, cx + side / 2, cx + side / 2, cx - side / 2])
    n = np.array([cy - side / 2, cy - side / 2, cy + side / 2, cy + side / 2])
    lon, lat = rpcmod.utm_to_lonlat(UTM, e, n)
    return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())], \
        np.stack([e, n], axis=1)
