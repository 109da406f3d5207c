"""An AOI's ground-truth DSM and one input view for the figures, read from the data root its
records name (``data.root``) and shown only when the file's sha256 is the one the records list
among their inputs (``inputs.files``), so a figure never pairs a run with other data."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.report.runs import Run
from metrics.raster_io import Raster


@dataclass
class AOIInputs:
    truth: Raster | None = None  # the truth DSM (band 1)
    truth_file: str = ""  # its path relative to the data root
    view: np.ndarray | None = None  # (H, W, 3) uint8
    view_file: str = ""
    notes: list[str] = field(default_factory=list)  # why a panel is missing


def _verified(runs: list[Run], rel: str) -> tuple[Path | None, str | None]:
    """The file ``rel`` under a data root of ``runs`` whose digest matches the records'."""
    from metrics.truth import file_digest

    why = None
    for r in runs:
        root = (r.rec.get("data") or {}).get("root")
        digest = ((r.rec.get("inputs") or {}).get("files") or {}).get(rel)
        if not root or not digest:
            why = why or f"the records list no {rel} among their inputs"
            continue
        path = Path(root) / rel
        if not path.is_file():
            why = f"{path}: not found"
            continue
        if file_digest(path) != digest:
            why = f"{path}: differs from the runs' input (sha256)"
            continue
        return path, None
    return None, why


def _folder(aoi: str, runs: list[Run]) -> str:
    """The AOI folder of ``aoi``'s input files (:func:`bench.run_record.aoi_folder`)."""
    from bench.run_record import aoi_folder

    return aoi_folder(runs[0].rec) if runs else aoi


def _read_view(path: Path, max_side: int) -> np.ndarray:
    import warnings

    import rasterio
    from rasterio.enums import Resampling

    with warnings.catch_warnings():  # input views carry RPCs or nothing, no geotransform
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        ds = rasterio.open(path)
    with ds:
        scale = max(1.0, max(ds.height, ds.width) / max_side)
        shape = (min(ds.count, 3), int(round(ds.height / scale)), int(round(ds.width / scale)))
        data = ds.read(list(range(1, shape[0] + 1)), out_shape=shape,
                       resampling=Resampling.average)
    img = np.moveaxis(data, 0, -1)
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)
    if img.dtype != np.uint8:  # e.g. 16-bit imagery: stretch the 1st-99th percentile
        lo, hi = np.percentile(img, [1, 99])
        img = np.clip((img - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255)
    return img.astype(np.uint8)


def verified_truth(aoi: str, runs: list[Run]) -> tuple[Raster | None, str]:
    """(the truth DSM of ``aoi`` the runs were scored against, its path relative to the data
    root), or (None, why not)."""
    from metrics.raster_io import RasterError, read_raster
    from metrics.layout import AOIPaths

    rel = AOIPaths("", _folder(aoi, runs)).truth_dsm.as_posix()
    path, why = _verified(runs, rel)
    if path is not None:
        try:
            return read_raster(path), rel
        except RasterError as exc:
            why = str(exc)
    return None, why or f"no run of {aoi}"


def aoi_inputs(aoi: str, runs: list[Run], max_side: int = 512) -> AOIInputs:
    """Truth DSM and the first input view (by file name) of ``aoi`` for the runs shown."""
    import rasterio

    from metrics.layout import AOIPaths

    out = AOIInputs()
    truth, text = verified_truth(aoi, runs)
    if truth is not None:
        out.truth, out.truth_file = truth, text
    else:
        out.notes.append(f"no truth panel: {text}")
    images = AOIPaths("", _folder(aoi, runs)).images.as_posix()
    files = sorted({f for r in runs for f in ((r.rec.get("inputs") or {}).get("files") or {})
                    if f.startswith(f"{images}/") and f.lower().endswith((".tif", ".tiff"))})
    why = f"the records list no image of {aoi} among their inputs"
    for rel in files[:1]:
        path, why = _verified(runs, rel)
        if path is not None:
            try:
                out.view, out.view_file = _read_view(path, max_side), rel
            except rasterio.errors.RasterioError as exc:
                why = f"{path}: not a readable image ({str(exc).splitlines()[0]})"
    if out.view is None:
        out.notes.append(f"no input view: {why}")
    return out
