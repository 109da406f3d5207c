"""The whole import of one AOI (docs/data.md, "Your own images"): every input image's footprint
and crop, the crops as GeoTIFFs with their shifted RPCs, the per-image JSONs, the train / test
split and ``aoi.geojson``; written into a hidden staging folder, read back through the
project's reader (which fits the affine cameras) and moved into place whole."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
from rasterio.windows import Window

from bench import rpc as rpcmod
from bench.data_import.altitude import AltRange
from bench.data_import.bounds import BOUNDS_FILE, Bounds, bounds_geojson
from bench.data_import.crop import footprint, off_nadir_deg, shifted_rpc, to_uint8
from bench.data_import.sources import (SourceImage, find_images, open_source, read_sun_csv,
                                       resolve_sun_date)
from methods.names import NAME_CHARS, name_problem
from metrics.layout import IMAGES, RPCS, SPLITS, AOIPaths, split_file
from metrics.raster_io import atomic_write_text, output_error, write_rgb

IMPORTED = (IMAGES, RPCS)  # the folders an import writes (a truth is the user's)

MIN_VIEWS = 2


class ImportFailure(ValueError):
    """An import that cannot be done; one line."""


@dataclass(frozen=True)
class ImportOptions:
    images: list
    aoi: str
    bounds: Bounds
    alt: AltRange
    out: Path
    sun_csv: Path | None = None
    n_test: int = 0
    pad: int = 8  # pixels around the footprint
    min_crop: int = 32  # pixels, the smaller side
    min_coverage: float = 1.0  # share of the footprint that must lie inside the image
    bands: tuple[int, ...] | None = None
    force: bool = False


@dataclass
class ViewRow:
    """One input image in the summary."""

    name: str
    source: str
    kept: bool
    reason: str = ""  # why dropped
    split: str = ""
    window: tuple[int, int, int, int] | None = None  # x0, y0, width, height in the input
    coverage: float = 0.0
    off_nadir_deg: float | None = None
    fit_rms_px: float | None = None
    sun_elevation: float | None = None
    sun_azimuth: float | None = None
    date: str = ""
    sun_source: str = ""


@dataclass
class ImportResult:
    aoi: str
    root: Path
    rows: list[ViewRow]
    alt: AltRange
    grid: object  # methods.scene.DSMGrid the reader puts the DSM on
    notes: list[str] = field(default_factory=list)


def _decide(src: SourceImage, opts: ImportOptions) -> ViewRow:
    fp = footprint(src.rpc, src.width, src.height, opts.bounds, opts.alt.min_alt,
                   opts.alt.max_alt, opts.pad)
    row = ViewRow(src.name, str(src.path), False, coverage=fp.coverage, window=fp.window)
    if fp.window is None:
        row.reason = "AOI outside the image"
    elif fp.coverage < opts.min_coverage:
        row.reason = (f"AOI only {100 * fp.coverage:.0f} % inside the image "
                      f"(--min-coverage {opts.min_coverage:g})")
    elif min(fp.window[2:]) < opts.min_crop:
        row.reason = (f"crop {fp.window[2]}x{fp.window[3]} px smaller than --min-crop "
                      f"{opts.min_crop} px")
    else:
        row.kept = True
    if fp.window is not None:
        row.off_nadir_deg = off_nadir_deg(src.rpc, opts.bounds, opts.alt.min_alt,
                                          opts.alt.max_alt)
    return row


def held_out(rows: list[ViewRow], n_test: int) -> set[str]:
    """``n_test`` views spread evenly over the kept views in date order (then name): the same
    inputs give the same split, and the held-out views span the acquisition period."""
    order = sorted(rows, key=lambda r: (r.date, r.name))
    n = len(order)
    picks = {int(round((k + 0.5) * n / n_test - 0.5)) for k in range(n_test)} if n_test else set()
    return {order[i].name for i in picks}


def _write_view(stage: Path, src: SourceImage, row: ViewRow, opts: ImportOptions) -> None:
    x0, y0, w, h = row.window
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(src.path) as ds:
            data = ds.read(list(src.bands), window=Window(x0, y0, w, h), masked=True)
    valid = ~np.ma.getmaskarray(data)
    raw = np.ma.getdata(data)
    if np.issubdtype(raw.dtype, np.floating):
        valid &= np.isfinite(raw)
    pixels = to_uint8(raw, valid)
    rpc = shifted_rpc(src.rpc, x0, y0)
    write_rgb(AOIPaths(stage, opts.aoi).images / f"{src.name}.tif", np.moveaxis(pixels, 0, -1),
              rpcs=rpc)
    meta = {"img": f"{src.name}.tif", "width": w, "height": h,
            "sun_elevation": repr(row.sun_elevation), "sun_azimuth": repr(row.sun_azimuth),
            "acquisition_date": row.date, "min_alt": opts.alt.min_alt,
            "max_alt": opts.alt.max_alt, "rpc": rpcmod.rpc_to_dict(rpc),
            "import": {"source": str(src.path), "window": [x0, y0, w, h],
                       "bands": list(src.bands), "source_dtype": src.dtype,
                       "stretch": None if src.dtype == "uint8" else "percentiles 0.5-99.5",
                       "off_nadir_deg": row.off_nadir_deg, "sun_source": row.sun_source}}
    atomic_write_text(AOIPaths(stage, opts.aoi).rpcs / f"{src.name}.json", json.dumps(meta, indent=1))


def _check(opts: ImportOptions) -> None:
    if name_problem(opts.aoi) is not None:
        raise ImportFailure(f"--aoi {opts.aoi!r}: {NAME_CHARS}")
    if opts.n_test < 0 or opts.pad < 0 or opts.min_crop < 1 or not 0 < opts.min_coverage <= 1:
        raise ImportFailure("need --test >= 0, --pad >= 0, --min-crop >= 1 and "
                            "0 < --min-coverage <= 1")
    existing = [AOIPaths(opts.out, opts.aoi).folder(k) for k in IMPORTED
                if AOIPaths(opts.out, opts.aoi).folder(k).exists()]
    if existing and not opts.force:
        raise ImportFailure(f"{existing[0]}: AOI {opts.aoi} exists already (--force replaces it)")


def _move_into_place(stage: Path, out: Path, aoi: str) -> None:
    for kind in IMPORTED:
        dst = AOIPaths(out, aoi).folder(kind)
        if dst.exists():
            shutil.rmtree(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(AOIPaths(stage, aoi).folder(kind), dst)


def import_aoi(opts: ImportOptions) -> ImportResult:
    """Import the images of ``opts`` as AOI ``opts.aoi`` under ``opts.out``."""
    from bench.dataset import read_aoi

    _check(opts)
    sources = [open_source(p, opts.bands) for p in find_images(opts.images)]
    table = read_sun_csv(opts.sun_csv) if opts.sun_csv else None
    rows = [_decide(s, opts) for s in sources]
    kept = [(s, r) for s, r in zip(sources, rows) if r.kept]
    bounds_txt = ",".join(f"{v:g}" for v in opts.bounds.as_list())
    if not kept:
        why = "; ".join(f"{r.name}: {r.reason}" for r in rows)
        raise ImportFailure(f"--bounds {bounds_txt}: no image covers the AOI ({why})")
    if len(kept) < MIN_VIEWS:
        raise ImportFailure(f"--bounds {bounds_txt}: only {kept[0][1].name} covers the AOI; "
                            f"at least {MIN_VIEWS} views are needed")
    if opts.n_test >= len(kept):
        raise ImportFailure(f"--test {opts.n_test}: only {len(kept)} views cover the AOI; "
                            "leave at least one for training")
    for src, row in kept:
        sd = resolve_sun_date(src, table, opts.sun_csv)
        row.sun_elevation, row.sun_azimuth, row.date, row.sun_source = \
            sd.elevation, sd.azimuth, sd.date, sd.source
    test = held_out([r for _, r in kept], opts.n_test)
    for _, row in kept:
        row.split = "test" if row.name in test else "train"
    notes = []
    if table:
        unknown = sorted(set(table) - {s.name for s in sources})
        if unknown:
            notes.append(f"--sun {opts.sun_csv}: rows for no input image: {', '.join(unknown)}")

    try:
        opts.out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".import-{opts.aoi}-", dir=opts.out))
    except OSError as exc:
        raise ImportFailure(f"--out {opts.out}: {output_error(exc, opts.out)}") from None
    try:
        for src, row in kept:
            _write_view(stage, src, row, opts)
        rdir = AOIPaths(stage, opts.aoi).rpcs
        for split in SPLITS:
            atomic_write_text(rdir / split_file(split), "".join(
                f"{r.name}.json\n" for _, r in kept if r.split == split))
        props = {"aoi": opts.aoi, "bounds": opts.bounds.as_list(),
                 "alt_range": [opts.alt.min_alt, opts.alt.max_alt], "alt_source": opts.alt.source,
                 "pad_px": opts.pad, "min_crop_px": opts.min_crop,
                 "min_coverage": opts.min_coverage, "test": opts.n_test,
                 "dropped": {r.name: r.reason for r in rows if not r.kept}}
        atomic_write_text(rdir / BOUNDS_FILE, bounds_geojson(opts.bounds, props))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            scene = read_aoi(stage, opts.aoi, with_truth=False)
        notes += [str(w.message).replace(str(stage), str(opts.out)) for w in caught
                  if "fit residual" in str(w.message)]
        fits = {v.name: v.fit_residual_px for v in scene.views}
        for _, row in kept:
            row.fit_rms_px = fits[row.name]
        _move_into_place(stage, opts.out, opts.aoi)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    if AOIPaths(opts.out, opts.aoi).truth.is_dir():
        notes.append(f"{AOIPaths(opts.out, opts.aoi).truth} exists: runs will be scored against it "
                     "and put the DSM on its grid")
    return ImportResult(opts.aoi, opts.out, rows, opts.alt, scene.grid, notes)
