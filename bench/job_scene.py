"""The Scene a job works on, read once per process: the AOI's (pixels and truth), its geometry
alone (a tiled run's, whose tiles read only their windows), or one tile of it
(:mod:`bench.tile_scene`); with ``--views N``, N of its training views
(:mod:`bench.view_subset`)."""
from __future__ import annotations

import functools

from bench.hashing import fingerprint
from bench.jobs import Job


@functools.lru_cache(maxsize=2)
def load_scene(data_root: str, aoi: str, inputs_fingerprint: str, grid_gsd: float | None = None,
               folder: str | None = None, pixels: bool = True):
    """The AOI's Scene, read from ``folder`` (default: the AOI's name) under ``data_root`` and
    cached by input fingerprint (jobs run AOI by AOI, so consecutive jobs on one AOI read it
    once); methods receive ``scene.for_training()`` and must not modify it. ``pixels`` False:
    the geometry and the truth without the images' pixels
    (:func:`bench.dataset.read_aoi`)."""
    from bench.dataset import read_aoi

    return read_aoi(data_root, folder or aoi, grid_gsd=grid_gsd, name=aoi, pixels=pixels)


def aoi_scene(job: Job, pixels: bool = True):
    """The Scene of the job's AOI (cached, :func:`load_scene`), with only ``job.views`` of its
    training views when the job asks for fewer (:func:`bench.view_subset.subset_scene`)."""
    from bench.view_subset import subset_scene

    return subset_scene(load_scene(job.data_root, job.aoi, fingerprint(job.inputs),
                                   job.grid_gsd, job.folder, pixels), job.views)


def job_scene(job: Job):
    """What the job trains on: its tile's Scene for the job of one tile, else the AOI's."""
    if job.tile is None:
        return aoi_scene(job)
    from bench.tile_scene import tile_scene

    return tile_scene(aoi_scene(job, pixels=False), job.tile)
