"""Runs ONE job, orchestrating the parts that do the work: load the AOI, set the method up,
train with a progress line, export the DSM, evaluate it, commit the run record.

Data path (docs/design.md, "Data flow of one job"): AOI on disk -> ``Scene`` ->
``Method.setup(scene.for_training())`` -> ``train_step`` x T -> ``export_dsm(grid)`` ->
:func:`metrics.run_evaluation.evaluate_run` -> one immutable run record
(:class:`bench.run_record.RunRecord`, committed by :mod:`bench.records`).

A failing job (any exception) commits a record with ``status: "failed"`` and its error, so the
other jobs go on and the next run retries it; an interrupt (Ctrl-C, SIGKILL) leaves only a
staging folder, removed by the next attempt.

The job of one tile of a tiled run trains on that tile's Scene (:mod:`bench.job_scene`,
:mod:`bench.tile_scene`) with the tile's seed and is not scored; the job that merges the
tiles (``job.is_mosaic``) trains nothing: :func:`bench.mosaic_run.execute_mosaic` writes and
scores the mosaic, and its record is committed here like any other.

The parts: the record header (:mod:`bench.provenance`), the progress line
(:mod:`bench.progress`), starting from another run's checkpoint instead of training
(:mod:`bench.checkpoints`), the DSM of a stereo start (:mod:`bench.stereo_prior`), the run folder's files (:mod:`bench.run_files`: rasters, error
maps, checkpoint, digests) and the evaluation (:mod:`metrics.run_evaluation`).
"""
from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np

from bench import records, resume
from bench.checkpoints import find_checkpoint, load_checkpoint
from bench.hashing import to_plain
from bench.jobs import Job
from bench.progress import Progress
from bench.provenance import record_header
from bench.run_record import STATUS_FAILED, STATUS_OK, RunRecord, new_record
from bench.job_scene import job_scene
from bench.stereo_prior import job_prior, with_prior
from bench.run_files import (evaluate_into, output_digests, raster_tags, save_checkpoint,
                             write_outputs)
from methods.names import CHECKPOINT_FILE, OPACITY

HISTORY_POINTS = 50


def seed_everything(seed: int) -> None:
    """Python, numpy and torch global generators (methods also take the seed themselves)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def curve_point(method, scene, job: Job, step: int, train_s: float) -> dict:
    """The DSM of ``method`` as it stands after ``step`` steps, exported and scored against the
    truth (reporting only: nothing of it reaches the method): the scores of
    :meth:`metrics.run_evaluation.RunEvaluation.curve_scores`, the mean accumulated opacity of
    the nadir view over the grid (``nadir_opacity``, for a method exporting ``opacity``) and the
    Gaussian count."""
    from rasterio.transform import Affine

    from metrics.raster_io import Raster
    from metrics.run_evaluation import evaluate_run

    grid = scene.grid
    result = method.export_dsm(grid)
    raster = Raster(np.asarray(result.elevation, dtype=np.float32), Affine(*grid.transform),
                    grid.crs, path=f"{job.label} at step {step}")
    scores = evaluate_run(raster, scene.truth, job.protocol).curve_scores()
    point = {"step": int(step), "train_s": round(float(train_s), 3), **scores}
    opacity = result.diagnostics.get(OPACITY)
    if opacity is not None and np.isfinite(opacity).any():
        point["nadir_opacity"] = round(float(np.nanmean(opacity)), 4)
    info = method.info() if hasattr(method, "info") else {}
    if "gaussians" in info:
        point["gaussians"] = int(info["gaussians"])
    return point


def _train(method, job: Job, progress: Progress, history: list, curve=None, start: int = 0,
           keep=None) -> tuple:
    """Run training steps ``start + 1`` .. the last. ``curve``: a callable ``(step, train_s)``
    called every ``job.curve_every`` steps and after the last one; ``keep``: a callable
    ``(step, train_s, aside_s, losses)`` that writes a resume point (:mod:`bench.resume`),
    called after each curve point and every ``job.checkpoint_every`` steps (never after the last
    step). ``train_s`` counts this process's training seconds, ``aside_s`` its seconds of curve
    points and resume points so far, which are not training time. Returns ``(losses, train_s,
    aside_s)``."""
    n = int(method.num_steps)
    progress.start(n, done=start)
    every = max(1, n // HISTORY_POINTS)
    losses: dict = {}
    aside_s = 0.0
    t_start = time.perf_counter()
    try:
        for step in range(start + 1, n + 1):
            losses = {k: float(v) for k, v in (method.train_step(step) or {}).items()}
            if not all(np.isfinite(list(losses.values()) or [0.0])):
                raise FloatingPointError(f"non-finite loss at step {step}: {losses}")
            if step % every == 0 or step == n:
                history.append([step, losses])
            progress.update(step, losses)
            pointed = curve is not None and (step % job.curve_every == 0 or step == n)
            due = pointed or (job.checkpoint_every > 0 and step % job.checkpoint_every == 0)
            if pointed or (due and keep is not None):
                t0 = time.perf_counter()
                train_s = t0 - t_start - aside_s
                if pointed:
                    curve(step, train_s)
                if keep is not None and due and step < n:
                    keep(step, train_s, aside_s + time.perf_counter() - t0, losses)
                aside_s += time.perf_counter() - t0
    finally:
        progress.close()
    return losses, time.perf_counter() - t_start - aside_s, aside_s


def _train_resumable(method, job: Job, scene, progress: Progress, history: list, rec: dict,
                     final: Path) -> tuple[dict, dict]:
    """Train ``method``, from the job's resume point when there is one (:mod:`bench.resume`),
    writing the curve into ``rec`` and resume points beside ``final`` as it goes. Returns the
    last losses and the seconds ``{"train": of the steps, "aside": of curve and resume points}``,
    both over every process the job ran in."""
    resumable = resume.is_resumable(method)
    point, why = resume.load(final, job, job.device) if resumable else (None, None)
    if why:
        progress.note(why)
    start, before_s, curve_before_s = 0, 0.0, 0.0
    attempts = [resume.attempt(0)]
    if point is not None:
        method.load_state_dict(point.method_state)
        start, before_s, curve_before_s = point.step, point.train_s, point.curve_s
        history[:] = point.history
        attempts = point.attempts + [resume.attempt(point.step)]
        progress.note(f"resuming after step {point.step} of {int(method.num_steps)} "
                      f"({resume.resume_dir(final)})")
        rec["resumed"] = attempts
    curve = None
    if job.curve_every and scene.truth is not None:
        rec["curve"] = list(point.curve or []) if point is not None else []
        rec["curve_every"] = int(job.curve_every)
        resume.start_curve_file(final, rec["curve"])

        def curve(step, train_s):
            p = curve_point(method, scene, job, step, before_s + train_s)
            rec["curve"].append(p)
            resume.append_curve_point(final, p)
    elif job.curve_every:
        rec["curve"] = None
        progress.note(f"no ground truth for {job.aoi}: no accuracy curve")
    keep = None
    if resumable:
        def keep(step, train_s, aside_s, losses):
            resume.save(final, job, resume.ResumePoint(
                step=step, method_state=method.state_dict(), history=list(history),
                curve=rec.get("curve"), losses=losses, train_s=before_s + train_s,
                curve_s=curve_before_s + aside_s, attempts=attempts))

    losses, train_s, aside_s = _train(method, job, progress, history, curve, start, keep)
    return losses, {"train": before_s + train_s, "aside": curve_before_s + aside_s}


def execute(job: Job, folder: Path, out, stream=None) -> dict:
    """Run ``job`` writing its files into ``folder``; returns the record (without status)."""
    from methods.registry import get
    from metrics.timing import PhaseTimer, memory_summary, reset_peak_cuda, reset_peak_rss

    progress = Progress(job.label, 0, stream)
    rec: dict = {}
    reset_peak_rss()
    if job.device.startswith("cuda"):
        reset_peak_cuda(job.device)
    timer = PhaseTimer(cuda_sync=None)
    with timer("load"):
        scene = job_scene(job)
        prior, start = job_prior(job, scene, out)  # a stereo start's DSM (docs/stereo.md)
    if prior is not None:
        scene = with_prior(scene, prior)
        rec["stereo_start"] = start
    g = scene.grid
    rec["dsm_grid"] = {"crs": g.crs, "transform": list(g.transform), "shape": list(g.shape),
                       "gsd": g.gsd, "extent": scene.info.get("grid_extent")}
    if job.views:
        rec["train_views"] = [v.name for v in scene.train_views]
    if job.tile is not None:
        from bench.tile_scene import tile_summary

        rec["tile"] = tile_summary(scene, job.tile, job.seed)
    cls = get(job.method)
    method = cls()
    seed_everything(job.training_seed)
    history: list = []
    rec["loss_history"] = history
    with timer("setup"):
        method.setup(scene.for_training(), job.config, job.training_seed)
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
        final = records.run_dir(out, job.aoi, job.method, job.dirname)
        with timer("train"):
            losses, secs = _train_resumable(method, job, scene, progress, history, rec, final)
        # the steps' seconds over every process the job ran in, without curve and resume points
        timer.totals["train"] = secs["train"]
        if secs["aside"] > 0:
            timer.totals["curve"] = secs["aside"]
        rec["steps"] = int(method.num_steps)
    rec["final_losses"] = losses
    with timer("export"):
        result = method.export_dsm(scene.grid)
        rec["diagnostics"] = write_outputs(folder, result, scene.grid, raster_tags(job))
        save_checkpoint(method.state_dict(), folder / CHECKPOINT_FILE)
    rec["method_info"] = to_plain(method.info())
    if scene.truth is not None:
        with timer("eval"):
            rec.update(evaluate_into(folder, scene.truth, job, rec["diagnostics"])[0])
        rec["metrics_note"] = None
    elif job.tile is not None:
        rec.update(metrics=None, evaluation=None, dominant=None, protocol=None,
                   metrics_note=f"tile {job.tile.name} of a tiled run: scored on the mosaic")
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
    rec["outputs"] = output_digests(folder)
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
    if not force and old is not None and old.get("status") == STATUS_OK:
        return RunRecord(old, skipped=True)
    if force:
        resume.clear(final)
    if job.threads > 0:
        import torch

        torch.set_num_threads(job.threads)
    header = record_header(job)
    header["started"] = _utc()
    try:
        stage = records.Staging(final)
    except records.JobBusy as exc:
        Progress(job.label, 0, stream).note(f"skipped: {exc}")
        return new_record(header, STATUS_FAILED, error=exc, traceback="", committed=False,
                          busy=True)
    except OSError as exc:
        return _not_committed(job, header, output_error(exc), stream)
    try:
        if job.is_mosaic:
            from bench.mosaic_run import execute_mosaic

            body = execute_mosaic(job, stage.path, out)
        else:
            body = execute(job, stage.path, out, stream)
        rec = new_record(header, STATUS_OK, body)
    except Exception as exc:  # noqa: BLE001 -- recorded, the other jobs go on
        rec = new_record(header, STATUS_FAILED, error=exc)
        Progress(job.label, 0, stream).note(f"FAILED: {rec['error']['type']}: "
                                            f"{rec['error']['message']}")
    except BaseException:
        stage.abort()
        raise
    rec["finished"] = _utc()
    try:
        stage.commit(rec, force=force)
    except records.RecordExists:
        return RunRecord(records.read_record(final), skipped=True)
    except OSError as exc:
        stage.abort()
        return _not_committed(job, rec, output_error(exc), stream)
    if rec["status"] == STATUS_OK:
        resume.clear(final)
    return rec


def _not_committed(job: Job, rec: dict, exc: OSError, stream) -> RunRecord:
    """The record of a job whose run folder could not be written (nothing is left on disk)."""
    rec = new_record({k: v for k, v in rec.items() if k != "error"}, STATUS_FAILED, error=exc,
                     traceback="", committed=False, finished=_utc())
    Progress(job.label, 0, stream).note(f"FAILED, no record written: {rec['error']['message']}")
    return rec
