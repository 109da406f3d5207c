"""A tiled run as jobs (docs/tiles.md, "Tiles are jobs"): per (method config, AOI, seed), one
job per tile, then the job that merges their mosaic and evaluates it. Each tile's job has its
own run folder and record (``<out>/<AOI>/<method>/<run>.tiles/<tile>/``), is resumable and
skipped once finished like any job, and trains with a seed derived from the job's
(:meth:`bench.tiling.Tile.seed`); the mosaic's job waits for its tiles (the Dask executor
submits it after their tasks).

Everything a tiling can get wrong is found here, before any job runs: an explicit tile size
not smaller than the AOI, a tile that no training view sees.
"""
from __future__ import annotations

import dataclasses

from bench.jobs import Job
from bench.tiling import TileLayout, Tiling, TilingError, cut, fits_one_tile


def aoi_layouts(tiling: Tiling, asked: bool, locations: dict,
                grid_gsd: float | None = None) -> dict[str, TileLayout]:
    """AOI -> its tile layout, for the AOIs of ``locations`` (AOI -> (data root, folder)) that
    are tiled: an AOI that fits in one tile is left out (runs whole) when the tiling is a
    preset's default, refused when the user ``asked`` for it. Every tile must be seen by a
    training view (:func:`bench.tile_scene.check_tile`). Raises :class:`TilingError` or
    :class:`bench.dataset.DatasetError`, one line each."""
    import warnings

    from bench.dataset import read_aoi
    from bench.tile_scene import check_tile, view_crops

    out = {}
    for aoi, (root, folder) in locations.items():
        with warnings.catch_warnings():  # the jobs' own reads warn
            warnings.simplefilter("ignore")
            scene = read_aoi(root, folder, grid_gsd=grid_gsd, name=aoi, pixels=False)
        grid = scene.grid
        if fits_one_tile(grid, tiling):
            if asked:
                raise TilingError(f"--tile-size {tiling.size_m:g}: AOI {aoi} is "
                                  f"{grid.width * grid.gsd:g} x {grid.height * grid.gsd:g} m, "
                                  "not larger than one tile; train it whole (--whole-aoi, or "
                                  "no --tile-size)")
            continue
        layout = cut(grid, tiling)
        for tile in layout.tiles:
            check_tile(scene, tile, view_crops(scene, tile.grid(grid)))
        out[aoi] = layout
    return out


def expand_tiles(jobs: list[Job], layouts: dict[str, TileLayout]) -> list[Job]:
    """``jobs`` with each tiled job (``job.tiling`` set) preceded by the jobs of its tiles, in
    the layout's order (row by row)."""
    out = []
    for job in jobs:
        if job.tiling is not None:
            out += [dataclasses.replace(job, tile=t) for t in layouts[job.aoi].tiles]
        out.append(job)
    return out


def tile_jobs_of(job: Job, jobs: list[Job]) -> list[Job]:
    """The jobs of the tiles of the mosaic job ``job`` among ``jobs``."""
    return [j for j in jobs if j.tile is not None and j.run_hash == job.run_hash
            and j.seed == job.seed and j.method == job.method and j.aoi == job.aoi]
