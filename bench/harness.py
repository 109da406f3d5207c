"""Runs ONE job: load the AOI, set the method up, train with a progress line, export the DSM and
its diagnostics as GeoTIFFs, evaluate against the truth, and commit the run record.

Data path (docs/design.md, "Data flow of one job"): AOI on disk -> ``Scene`` ->
``Method.setup(scene.for_training())`` -> ``train_step`` x T -> ``export_dsm(grid)`` ->
``metrics.evaluate`` -> one immutable run record (:mod:`bench.records`).

Files of a run folder: ``dsm.tif``; ``diag_<name>.tif`` per diagnostic raster; for a method that
exports ``opacity``, ``coverage.tif`` (1 where it reaches
:data:`metrics.evaluate.COVERAGE_OPACITY`: the cells that the evaluation's completeness counts
as covered); with truth
``error.tif`` (registered - truth on the truth grid, NaN outside the evaluated cells) and, when
the method exports a dominant height ``H_dom``, ``error_H_dom.tif`` (that raster evaluated as a
DSM, for the confidence-bin analysis); ``checkpoint.pt`` (``torch.save`` of ``state_dict()``);
``record.json``.

A failing job (any exception) commits a record with ``status: "failed"`` and its error, so the
other jobs go on and the next run retries it; an interrupt (Ctrl-C, SIGKILL) leaves only a
staging folder, removed by the next attempt.

The job's other parts: its record header (:mod:`bench.provenance`), the progress line
(:mod:`bench.progress`), starting from another run's checkpoint instead of training
(:mod:`bench.checkpoints`) and the dominant-height evaluation of the layer methods
(:mod:`bench.dominant_height`).
"""
from __future__ import annotations

import errno
import functools
import random
import time
import traceback
from pathlib import Path

import numpy as np

from bench import records
from bench.checkpoints import find_checkpoint, load_checkpoint
from bench.dominant_height import evaluate_dominant_height
from bench.hashing import fingerprint, to_plain
from bench.jobs import Job
from bench.progress import Progress
from bench.provenance import base_record
from methods.names import (CHECKPOINT_FILE, COVERAGE_FILE, DSM_FILE, ERROR_FILE, OPACITY,
                           RECORD_FILE, UNITS, diagnostic_file)

HISTORY_POINTS = 50


def seed_everything(seed: int) -> None:
    """Python, numpy and torch global generators (methods also take the seed themselves)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def raster_tags(job: Job) -> dict:
    """The tags of every GeoTIFF a job writes: which run made it."""
    from bench.version import package_version

    return {"method": job.method, "aoi": job.aoi, "seed": job.seed, "run_hash": job.run_hash,
            "config_hash": job.config_hash, "protocol": job.protocol,
            "software": f"hlc-bench {package_version() or ''}".strip()}


def _write_outputs(folder: Path, result, grid, tags: dict) -> list[str]:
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
        from metrics.evaluate import COVERAGE_OPACITY

        with np.errstate(invalid="ignore"):
            covered = np.asarray(result.diagnostics[OPACITY]) >= COVERAGE_OPACITY
        write_raster(folder / COVERAGE_FILE, covered.astype(np.uint8), grid.transform, grid.crs,
                     description=f"covered (opacity >= {COVERAGE_OPACITY:g})", tags=tags)
    return names


def _unmasked(ev, dsm, truth, protocol: str, coverage=None):
    """The evaluation of ``dsm`` without the forest mask: ``ev`` (the masked one) itself when the
    truth has no forest."""
    from metrics import evaluate

    if not truth.forest.any():
        return ev
    return evaluate(dsm, truth, protocol, use_forest_mask=False, coverage=coverage)


def _class_rows(ev_all, truth) -> list[dict]:
    """Per-class cells, bias and MAE over every class, trees included (the record's
    ``class_breakdown``)."""
    from metrics.analyses import class_breakdown

    return class_breakdown(ev_all.error, truth.cls, ev_all.valid).to_dict(orient="records")


def _evaluate(folder: Path, truth, job: Job, diagnostics: list[str]) -> dict:
    from metrics import evaluate
    from metrics.raster_io import write_raster

    coverage = folder / COVERAGE_FILE
    coverage = coverage if coverage.is_file() else None
    ev = evaluate(folder / DSM_FILE, truth, job.protocol, use_forest_mask=True, coverage=coverage)
    if coverage is not None:  # the run folder's file, not the staging path it was read from
        ev.masks["coverage"] = COVERAGE_FILE
    write_raster(folder / ERROR_FILE, ev.error, truth.transform, truth.crs,
                 description="registered DSM - truth", units="metre",
                 tags=dict(raster_tags(job), protocol_version=ev.protocol["version"]))
    out = {"metrics": ev.metrics, "evaluation": ev.to_dict(), "protocol": ev.protocol,
           "dominant": None, "class_breakdown": None}
    if truth.cls is not None:
        out["class_breakdown"] = _class_rows(
            _unmasked(ev, folder / DSM_FILE, truth, job.protocol, coverage), truth)
    out["dominant"] = evaluate_dominant_height(folder, truth, job.protocol, diagnostics)
    return out


def curve_point(method, scene, job: Job, step: int, train_s: float) -> dict:
    """The DSM of ``method`` as it stands after ``step`` steps, exported and scored against the
    truth (reporting only: nothing of it reaches the method). MAE / RMSE / PAG with the forest
    mask (the record's metrics), per-class bias and MAE without it, and the relief slope
    (:func:`metrics.analyses.relief_slope`)."""
    from rasterio.transform import Affine

    from metrics import evaluate
    from metrics.analyses import relief_slope
    from metrics.raster_io import Raster

    grid, truth = scene.grid, scene.truth
    result = method.export_dsm(grid)
    raster = Raster(np.asarray(result.elevation, dtype=np.float32), Affine(*grid.transform),
                    grid.crs, path=f"{job.label} at step {step}")
    ev = evaluate(raster, truth, job.protocol, use_forest_mask=True)
    ev_all = _unmasked(ev, raster, truth, job.protocol)
    point = {"step": int(step), "train_s": round(float(train_s), 3),
             **{k: ev.metrics[k] for k in ("mae", "rmse", "median_ae", "pag_1", "pag_2.5",
                                           "pag_7.5")}}
    if truth.cls is not None:
        rows = _class_rows(ev_all, truth)
        point["class_bias"] = {r["class"]: r["bias"] for r in rows if r["cells"]}
        point["class_mae"] = {r["class"]: r["mae"] for r in rows if r["cells"]}
    point["relief_slope"] = relief_slope(ev_all.registered, truth.dsm, ev_all.valid,
                                         abs(truth.transform.a))["slope"]
    info = method.info() if hasattr(method, "info") else {}
    if "gaussians" in info:
        point["gaussians"] = int(info["gaussians"])
    return point


def _train(method, job: Job, progress: Progress, history: list, curve=None) -> tuple:
    """Run every training step. ``curve``: a callable ``(step, train_s)`` called every
    ``job.curve_every`` steps and after the last one; its time is not training time and is
    returned apart (``losses, curve_s``)."""
    n = int(method.num_steps)
    progress.start(n)
    every = max(1, n // HISTORY_POINTS)
    losses: dict = {}
    curve_s = 0.0
    t_start = time.perf_counter()
    try:
        for step in range(1, n + 1):
            losses = {k: float(v) for k, v in (method.train_step(step) or {}).items()}
            if not all(np.isfinite(list(losses.values()) or [0.0])):
                raise FloatingPointError(f"non-finite loss at step {step}: {losses}")
            if step % every == 0 or step == n:
                history.append([step, losses])
            progress.update(step, losses)
            if curve is not None and (step % job.curve_every == 0 or step == n):
                t0 = time.perf_counter()
                curve(step, t0 - t_start - curve_s)
                curve_s += time.perf_counter() - t0
    finally:
        progress.close()
    return losses, curve_s


def _save_checkpoint(state: dict, path: Path) -> None:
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


def _error_entry(exc: BaseException, tb: str | None = None) -> dict:
    """A record's ``error``: type, one-line message, traceback."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return {"type": type(exc).__name__, "message": msg,
            "traceback": tb if tb is not None else traceback.format_exc(limit=8)}


@functools.lru_cache(maxsize=2)
def load_scene(data_root: str, aoi: str, inputs_fingerprint: str, grid_gsd: float | None = None):
    """The AOI's Scene, cached by input fingerprint (jobs run AOI by AOI, so consecutive jobs on
    one AOI read it once); methods receive ``scene.for_training()`` and must not modify it."""
    from bench.dataset import read_aoi

    return read_aoi(data_root, aoi, grid_gsd=grid_gsd)


def execute(job: Job, folder: Path, out, stream=None) -> dict:
    """Run ``job`` writing its files into ``folder``; returns the record (without status)."""
    from methods.registry import get
    from metrics.timing import PhaseTimer, memory_summary, reset_peak_cuda, reset_peak_rss
    from metrics.truth import file_digest

    progress = Progress(job.label, 0, stream)
    rec: dict = {}
    reset_peak_rss()
    if job.device.startswith("cuda"):
        reset_peak_cuda(job.device)
    timer = PhaseTimer(cuda_sync=None)
    with timer("load"):
        scene = load_scene(job.data_root, job.aoi, fingerprint(job.inputs), job.grid_gsd)
    g = scene.grid
    rec["dsm_grid"] = {"crs": g.crs, "transform": list(g.transform), "shape": list(g.shape),
                       "gsd": g.gsd, "extent": scene.info.get("grid_extent")}
    cls = get(job.method)
    method = cls()
    seed_everything(job.seed)
    history: list = []
    rec["loss_history"] = history
    with timer("setup"):
        method.setup(scene.for_training(), job.config, job.seed)
    source = find_checkpoint(out, job, cls)
    losses: dict = {}
    if source is not None:
        with timer("setup"):
            state, digest = load_checkpoint(source, job.device)
            method.load_state_dict(state)
        rec["reused_checkpoint"] = {"run": str(Path(source).resolve()), "sha256": digest}
        rec["steps"] = 0
        progress.note(f"reusing the checkpoint of {source}")
    else:
        rec["reused_checkpoint"] = None
        curve = None
        if job.curve_every and scene.truth is not None:
            rec["curve"] = []
            rec["curve_every"] = int(job.curve_every)

            def curve(step, train_s):
                rec["curve"].append(curve_point(method, scene, job, step, train_s))
        elif job.curve_every:
            rec["curve"] = None
            progress.note(f"no ground truth for {job.aoi}: no accuracy curve")
        with timer("train"):
            losses, curve_s = _train(method, job, progress, history, curve)
        if curve is not None:  # the curve's exports and scores are not training time
            timer.totals["train"] -= curve_s
            timer.totals["curve"] = curve_s
        rec["steps"] = int(method.num_steps)
    rec["final_losses"] = losses
    with timer("export"):
        result = method.export_dsm(scene.grid)
        rec["diagnostics"] = _write_outputs(folder, result, scene.grid, raster_tags(job))
        _save_checkpoint(method.state_dict(), folder / CHECKPOINT_FILE)
    rec["method_info"] = to_plain(method.info())
    if scene.truth is not None:
        with timer("eval"):
            rec.update(_evaluate(folder, scene.truth, job, rec["diagnostics"]))
        rec["metrics_note"] = None
    else:
        rec.update(metrics=None, evaluation=None, dominant=None, protocol=None,
                   metrics_note=f"no ground truth for {job.aoi}: DSM exported, no metrics computed")
        progress.note(rec["metrics_note"])
    times = timer.to_dict()
    times["total"] = timer.total()
    rec["times_s"] = {k: times.get(k, 0.0) for k in ("load", "setup", "train", "export", "eval",
                                                     "total")}
    if "curve" in times:
        rec["times_s"]["curve"] = times["curve"]
    rec["memory"] = memory_summary(job.device if job.device.startswith("cuda") else None)
    rec["outputs"] = {p.name: file_digest(p) for p in sorted(folder.iterdir())
                      if p.is_file() and p.name != RECORD_FILE}
    return rec




def run_job(job: Job, out, force: bool = False, stream=None) -> dict:
    """Run one job and commit its record under ``out``; returns the record.

    A finished record is returned as it is unless ``force``. Exceptions of the job become a
    failed record; interrupts remove the staging folder and propagate. When not even the failed
    record can be written (the output folder unwritable, the disk full), the staging folder is
    removed and the returned record says ``committed: False``, so the other jobs still go on.
    """
    from metrics.raster_io import output_error

    final = records.run_dir(out, job.aoi, job.method, job.dirname)
    try:
        old = records.read_record(final)
    except records.RecordError as exc:
        old = None
        Progress(job.label, 0, stream).note(f"{exc}: the job runs again and that folder moves "
                                            f"to {records.SUPERSEDED}/")
    if not force and old is not None and old.get("status") == records.STATUS_OK:
        return dict(old, skipped=True)
    if job.threads > 0:
        import torch

        torch.set_num_threads(job.threads)
    rec = base_record(job)
    rec["started"] = _utc()
    try:
        stage = records.Staging(final)
    except records.JobBusy as exc:
        Progress(job.label, 0, stream).note(f"skipped: {exc}")
        return dict(rec, status=records.STATUS_FAILED, committed=False, busy=True,
                    error=_error_entry(exc, tb=""))
    except OSError as exc:
        return _not_committed(job, rec, output_error(exc), stream)
    try:
        rec.update(execute(job, stage.path, out, stream))
        rec["status"] = records.STATUS_OK
    except Exception as exc:  # noqa: BLE001 -- recorded, the other jobs go on
        rec["status"] = records.STATUS_FAILED
        rec["error"] = _error_entry(exc)
        Progress(job.label, 0, stream).note(f"FAILED: {rec['error']['type']}: "
                                            f"{rec['error']['message']}")
    except BaseException:
        stage.abort()
        raise
    rec["finished"] = _utc()
    try:
        stage.commit(rec, force=force)
    except records.RecordExists:
        return dict(records.read_record(final), skipped=True)
    except OSError as exc:
        stage.abort()
        return _not_committed(job, rec, output_error(exc), stream)
    return rec


def _not_committed(job: Job, rec: dict, exc: OSError, stream) -> dict:
    """The record of a job whose run folder could not be written (nothing is left on disk)."""
    rec.update(status=records.STATUS_FAILED, committed=False, finished=_utc(),
               error=_error_entry(exc, tb=""))
    Progress(job.label, 0, stream).note(f"FAILED, no record written: {rec['error']['message']}")
    return rec
