"""The stereo start's DSM, the harness's side (docs/stereo.md): a job whose config asks for one
(:meth:`methods.base.Method.prior_source`) gets it on its scene as
:attr:`methods.scene.Scene.prior`, read here, never by the method and never from the truth.

Two sources:

* **a registered method's name** (the stereo variants' ``cars``): a finished ok run of that
  method on the same AOI and input files (:func:`bench.checkpoints.finished_runs`; the whole
  AOI's run, also for the job of a tile), the one of the job's seed first, then of its preset,
  then the newest; its ``dsm.tif`` is read only when its sha256 is the one its record lists
  (:func:`bench.checkpoints.verified_file`), as checkpoints are;
* **a DSM GeoTIFF** (a path; checked and hashed when the jobs were planned,
  :mod:`bench.prior_files`): read again here, refused when its sha256 is no longer the planned
  one.

Either is warped onto the job's grid (the AOI's, or the tile's) with
:func:`methods.grid_warp.warp_to_grid` (bilinear, in any CRS; cells without a height stay NaN,
and a stereo start puts only fog there). The record's ``stereo_start`` says which file, its
sha256 and the share of holes.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from bench.checkpoints import RunFileError, finished_runs, verified_file
from bench.prior_files import is_file_source
from methods.names import DSM_FILE


class PriorError(ValueError):
    """A stereo start whose DSM cannot be had; one line."""


def job_prior_source(job) -> str:
    """The stereo source a job's config names ("" none)."""
    from methods.registry import get

    return get(job.method).prior_source(job.config)


def source_run(out, job, method: str) -> Path | None:
    """The finished run of ``method`` whose DSM the job starts from (module docstring)."""
    best, best_key = None, None
    for folder, rec in finished_runs(out, job, method, DSM_FILE):
        key = (rec.get("seed") == job.seed, rec.get("preset") == job.preset,
               rec.get("finished", ""))
        if best_key is None or key >= best_key:
            best, best_key = folder, key
    return best


def check_sources(jobs, out) -> None:
    """Before any work: each job asking for a stereo start from a method's run has that run
    among the finished ones under ``out`` or a job of that method on the same AOI and inputs
    before it in ``jobs``; the method is registered and not the job's own. Raises
    :class:`PriorError` naming the first job that has none."""
    from bench.hashing import fingerprint
    from methods.registry import available

    planned = set()
    for job in jobs:
        key = fingerprint(job.inputs)
        source = "" if job.is_mosaic else job_prior_source(job)
        if source and not is_file_source(source):
            what = f"{job.method} on AOI {job.aoi}"
            if source not in available():
                raise PriorError(f"{what}: stereo={source!r} is neither a registered method nor "
                                 "a GeoTIFF path (.tif)")
            if source == job.method:
                raise PriorError(f"{what}: stereo={source!r} names the method itself")
            if (job.aoi, source, key) not in planned and \
                    source_run(out, job, source) is None:
                raise PriorError(f"{what}: its stereo start needs a finished {source} run of "
                                 f"the same AOI and input files under {out}, and none is there "
                                 f"or planned; add {source} to --methods (it runs first)")
        if job.tile is None:  # a whole-AOI run, or a tiled run's mosaic
            planned.add((job.aoi, job.method, key))


def job_prior(job, scene, out):
    """``(PriorDSM, record entry)`` of the job's stereo start on ``scene.grid``, or
    ``(None, None)`` when its config asks for none; :class:`PriorError` when the DSM cannot be
    had."""
    from methods.scene import PriorDSM

    source = job_prior_source(job)
    if not source:
        return None, None
    if is_file_source(source):
        path, digest = _planned_file(job)
        entry = {"source": "file", "path": path, "sha256": digest}
    else:
        folder = source_run(out, job, source)
        if folder is None:
            raise PriorError(f"{job.label}: no finished {source} run of AOI {job.aoi} with "
                             f"these input files under {out} (its stereo start needs one)")
        try:
            path, digest = verified_file(folder, DSM_FILE)
        except RunFileError as exc:
            raise PriorError(str(exc)) from None
        path = str(Path(path).resolve())
        entry = {"source": source, "run": str(Path(folder).resolve()), "path": path,
                 "sha256": digest}
    elevation = dsm_on_grid(path, scene.grid)
    if not np.isfinite(elevation).any():
        raise PriorError(f"stereo DSM {path}: no cell of the grid of {scene.name} gets a "
                         "height (another place, or all holes?)")
    entry["hole_share"] = round(float(1.0 - np.isfinite(elevation).mean()), 4)
    return PriorDSM(elevation=elevation, source=path), entry


def _planned_file(job) -> tuple[str, str]:
    """The job's DSM GeoTIFF and its sha256, which must still be the one planned."""
    from metrics.truth import file_digest

    path = Path(job.prior_file)
    digest = file_digest(path) if path.is_file() else None
    if digest is None or digest != job.prior_digest:
        what = "is gone" if digest is None else "changed"
        raise PriorError(f"stereo DSM {path}: {what} since the jobs were planned (sha256 "
                         f"{job.prior_digest[:16]}...); not read")
    return str(path), digest


def dsm_on_grid(path, grid) -> np.ndarray:
    """Band 1 of the DSM GeoTIFF ``path`` (nodata as holes) on ``grid``, float32, NaN holes."""
    from methods.grid_warp import warp_to_grid
    from metrics.raster_io import RasterError, read_raster

    try:
        raster = read_raster(path)
    except RasterError as exc:
        raise PriorError(str(exc)) from None
    if raster.crs is None:
        raise PriorError(f"stereo DSM {path}: has no CRS")
    return warp_to_grid(raster.data.astype(np.float32), tuple(raster.transform)[:6],
                        raster.crs, grid)


def with_prior(scene, prior):
    """``scene`` carrying ``prior`` (a :class:`methods.scene.PriorDSM`)."""
    return dataclasses.replace(scene, prior=prior)
