"""The job that finishes a tiled run (docs/tiles.md, "One mosaic"): it reads the finished
tiles' records and rasters, merges the DSM and every diagnostic layer on the AOI's grid
(:mod:`bench.mosaic`), writes them as a run folder's rasters, evaluates the mosaic once with the
AOI's protocol and returns the record's body: the tiling with each tile's seed, views, times and
Gaussian count, and the seam metric."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from bench import records
from bench.jobs import Job
from bench.job_scene import aoi_scene
from bench.mosaic import Blend, seam_metric
from bench.run_files import evaluate_into, output_digests, raster_tags, write_outputs
from bench.run_record import STATUS_OK
from bench.tiling import Tile, TileLayout, cut
from methods.names import DSM_FILE, diagnostic_file

PHASES = ("load", "setup", "train", "export", "eval")


class MosaicError(RuntimeError):
    """A tile the mosaic needs has no finished record; one line naming it."""


def tile_folder(out, job: Job, tile: Tile) -> Path:
    """The run folder of ``tile`` of the tiled job ``job``."""
    t = dataclasses.replace(job, tile=tile)
    return records.run_dir(out, t.aoi, t.method, t.dirname)


def _tile_record(out, job: Job, tile: Tile) -> tuple[dict, Path]:
    folder = tile_folder(out, job, tile)
    try:
        rec = records.read_record(folder)
    except records.RecordError as exc:
        raise MosaicError(f"tile {tile.name}: {exc}") from None
    if rec is None:
        raise MosaicError(f"tile {tile.name} has no record ({folder}): it did not finish")
    if rec.get("status") != STATUS_OK:
        err = rec.get("error") or {}
        raise MosaicError(f"tile {tile.name} failed ({folder}): {err.get('type')}: "
                          f"{err.get('message')}")
    return rec, folder


def _tile_entry(rec: dict, folder: Path, tile: Tile) -> dict:
    """One tile in the record's ``tiling.tiles``."""
    info = rec.get("method_info") or {}
    t = rec.get("tile") or {}
    return {"name": tile.name, "window": list(tile.window), "seed": t.get("seed"),
            "views": t.get("views"), "steps": rec.get("steps"),
            "gaussians": info.get("gaussians"), "times_s": rec.get("times_s"),
            "memory": rec.get("memory"), "reused_checkpoint": rec.get("reused_checkpoint"),
            "run": f"{folder.parent.name}/{folder.name}"}


def merge_tiles(layout: TileLayout, folders: dict[str, Path], diagnostics: list[str]):
    """The mosaic of the tiles' ``dsm.tif`` and of each diagnostic (``folders``: tile name ->
    its run folder), as a :class:`methods.base.DSMResult` on the AOI's grid; one layer at a
    time, so that only one layer's sums are held in float64."""
    from methods.base import DSMResult
    from metrics.raster_io import read_raster

    def layer(name: str):
        blend = Blend(layout)
        for tile in layout.tiles:
            blend.add(tile, read_raster(folders[tile.name] / name).data)
        return blend.result()

    return DSMResult(elevation=layer(DSM_FILE),
                     diagnostics={n: layer(diagnostic_file(n)) for n in diagnostics})


def _sum_times(entries: list[dict]) -> dict:
    return {k: sum(float((e["times_s"] or {}).get(k) or 0.0) for e in entries)
            for k in PHASES + ("total",)}


def _peak_memory(entries: list[dict], own: dict) -> dict:
    out = {}
    for key in own:
        vals = [v for v in [own[key]] + [(e["memory"] or {}).get(key) for e in entries]
                if isinstance(v, (int, float))]
        out[key] = max(vals) if vals else None
    return out


def execute_mosaic(job: Job, folder: Path, out) -> dict:
    """Merge, write and score the mosaic of the tiled job ``job`` into ``folder``; returns the
    record's body (the harness commits it)."""
    from metrics.timing import PhaseTimer, memory_summary, reset_peak_rss

    reset_peak_rss()
    timer = PhaseTimer(cuda_sync=None)
    with timer("load"):
        scene = aoi_scene(job, pixels=False)
        layout = cut(scene.grid, job.tiling)
        recs = {t.name: _tile_record(out, job, t) for t in layout.tiles}
    entries = [_tile_entry(*recs[t.name], t) for t in layout.tiles]
    names = {tuple(rec.get("diagnostics") or []) for rec, _ in recs.values()}
    if len(names) != 1:
        raise MosaicError(f"the tiles export different diagnostics ({sorted(names)})")
    diagnostics = list(names.pop())
    rec: dict = {}
    g = scene.grid
    rec["dsm_grid"] = {"crs": g.crs, "transform": list(g.transform), "shape": list(g.shape),
                       "gsd": g.gsd, "extent": scene.info.get("grid_extent")}
    with timer("export"):
        result = merge_tiles(layout, {n: f for n, (_, f) in recs.items()}, diagnostics)
        rec["diagnostics"] = write_outputs(folder, result, g, raster_tags(job))
    rec["tiling"] = {**layout.to_dict(), "tiles": entries}
    rec["seam"] = None
    if scene.truth is not None:
        with timer("eval"):
            fields, ev = evaluate_into(folder, scene.truth, job, rec["diagnostics"])
            rec.update(fields)
            rec["seam"] = seam_metric(ev.masked.error, ev.masked.shift, layout.row_spans,
                                      layout.col_spans)
        rec["metrics_note"] = None
    else:
        rec.update(metrics=None, evaluation=None, dominant=None, protocol=None,
                   metrics_note=f"no ground truth for {job.aoi}: DSM exported, no metrics computed")
    gaussians = [e["gaussians"] for e in entries]
    rec["method_info"] = {"tiles": len(entries)}
    if all(isinstance(n, int) for n in gaussians):
        rec["method_info"]["gaussians"] = sum(gaussians)
    rec["steps"] = max(int(e["steps"] or 0) for e in entries)
    rec["loss_history"] = None
    rec["final_losses"] = None
    rec["reused_checkpoint"] = None
    own = timer.to_dict()
    times = _sum_times(entries)
    times["export"] += own.get("export", 0.0)
    times["eval"] += own.get("eval", 0.0)
    times["mosaic"] = timer.total()
    times["total"] += times["mosaic"]
    rec["times_s"] = times
    rec["memory"] = _peak_memory(entries, memory_summary(None))
    rec["outputs"] = output_digests(folder)
    return rec
