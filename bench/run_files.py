"""The files of a run folder (:mod:`methods.names`) that the harness writes: the DSM and its
diagnostics as tagged GeoTIFFs, the coverage raster, the error maps of the evaluation, the
checkpoint, and the sha256 of each for the record's ``outputs``."""
from __future__ import annotations

import errno
from pathlib import Path

import numpy as np

from methods.names import (COVERAGE_FILE, DSM_FILE, ERROR_FILE, H_DOM, OPACITY, RECORD_FILE,
                           UNITS, diagnostic_error_file, diagnostic_file)


def raster_tags(job) -> dict:
    """The tags of every GeoTIFF a job writes: which run made it."""
    from bench.version import package_version

    return {"method": job.method, "aoi": job.aoi, "seed": job.seed, "run_hash": job.run_hash,
            "config_hash": job.config_hash, "protocol": job.protocol,
            "software": f"hlc-bench {package_version() or ''}".strip()}


def write_outputs(folder: Path, result, grid, tags: dict) -> list[str]:
    """``dsm.tif``, one ``diag_<name>.tif`` per diagnostic and, for a method that exports
    ``opacity``, ``coverage.tif``; returns the diagnostics' names."""
    from metrics.evaluate import COVERAGE_OPACITY
    from metrics.raster_io import write_raster

    elev = np.asarray(result.elevation, dtype=np.float32)
    if elev.shape != grid.shape:
        raise ValueError(f"export_dsm returned shape {elev.shape}, the grid is {grid.shape}")
    write_raster(folder / DSM_FILE, elev, grid.transform, grid.crs, description="elevation",
                 units="metre", tags=tags)
    names = []
    for name, arr in sorted(result.diagnostics.items()):
        arr = np.asarray(arr, dtype=np.float32)
        if arr.shape != grid.shape:
            raise ValueError(f"diagnostic {name!r} has shape {arr.shape}, the grid is {grid.shape}")
        write_raster(folder / diagnostic_file(name), arr, grid.transform, grid.crs,
                     description=name, units=UNITS.get(name, ""), tags=tags)
        names.append(name)
    if OPACITY in result.diagnostics:
        with np.errstate(invalid="ignore"):
            covered = np.asarray(result.diagnostics[OPACITY]) >= COVERAGE_OPACITY
        write_raster(folder / COVERAGE_FILE, covered.astype(np.uint8), grid.transform, grid.crs,
                     description=f"covered (opacity >= {COVERAGE_OPACITY:g})", tags=tags)
    return names


def coverage_file(folder: Path) -> Path | None:
    """The run folder's coverage raster, None when the method exports no opacity."""
    path = folder / COVERAGE_FILE
    return path if path.is_file() else None


def dominant_file(folder: Path, diagnostics: list[str]) -> Path | None:
    """The dominant height raster (``diag_H_dom.tif``) the evaluation scores too, if any."""
    return folder / diagnostic_file(H_DOM) if H_DOM in diagnostics else None


def write_error_maps(folder: Path, run_eval, tags: dict) -> None:
    """``error.tif`` (registered DSM - truth) and, when the dominant height was scored,
    ``error_H_dom.tif``, on the truth grid."""
    from metrics.raster_io import write_raster

    truth, ev = run_eval.truth, run_eval.masked
    write_raster(folder / ERROR_FILE, ev.error, truth.transform, truth.crs,
                 description="registered DSM - truth", units="metre",
                 tags=dict(tags, protocol_version=ev.protocol["version"]))
    if run_eval.dominant is not None:
        write_raster(folder / diagnostic_error_file(H_DOM), run_eval.dominant.error,
                     truth.transform, truth.crs, description=f"registered {H_DOM} - truth",
                     units="metre")


def evaluate_into(folder: Path, truth, job, diagnostics: list[str]) -> tuple[dict, object]:
    """The run's evaluation (:func:`metrics.run_evaluation.evaluate_run`) of the rasters in
    ``folder``, its error maps written there; returns the record's fields and the
    :class:`~metrics.run_evaluation.RunEvaluation`."""
    from metrics.run_evaluation import evaluate_run

    coverage = coverage_file(folder)
    dominant = dominant_file(folder, diagnostics)
    ev = evaluate_run(folder / DSM_FILE, truth, job.protocol, coverage=coverage,
                      dominant=dominant)
    if coverage is not None:  # the run folder's file, not the staging path it was read from
        ev.masked.masks["coverage"] = COVERAGE_FILE
    write_error_maps(folder, ev, raster_tags(job))
    return ev.record_fields(dominant_scored=dominant is not None), ev


def save_checkpoint(state: dict, path: Path) -> None:
    """``torch.save``, with a full disk or an unwritable folder said in one line (torch's zip
    writer reports them as "unexpected pos")."""
    import torch

    from metrics.raster_io import OutputError, disk_full, output_error

    try:
        torch.save(state, path)
    except OSError as exc:
        raise output_error(exc, path) from None
    except RuntimeError:
        if disk_full(path):
            raise OutputError(errno.ENOSPC, f"cannot write {path}: disk full") from None
        raise


def output_digests(folder: Path) -> dict[str, str]:
    """sha256 of every file of the run folder but the record (the record's ``outputs``)."""
    from metrics.truth import file_digest

    return {p.name: file_digest(p) for p in sorted(folder.iterdir())
            if p.is_file() and p.name != RECORD_FILE}
