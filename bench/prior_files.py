"""A stereo start's DSM source as a job names it (docs/stereo.md): a registered method's name
(a finished run of it on the same AOI) or the path of a DSM GeoTIFF; and, for a file, the check
made when the jobs are planned: it exists, is a georeferenced raster, is not the AOI's truth, and
its sha256 (which enters the job's run hash, so a changed file is another run).

Kept apart from :mod:`bench.stereo_prior` (which reads the DSM when a job runs) so that the job
planning (:mod:`bench.jobs`) uses it without an import cycle.
"""
from __future__ import annotations

from pathlib import Path

from bench.errors import JobError

RASTER_SUFFIXES = (".tif", ".tiff")


def is_file_source(source: str) -> bool:
    """Whether a stereo source names a file (a GeoTIFF path) rather than a method."""
    return Path(source).suffix.lower() in RASTER_SUFFIXES or "/" in source or "\\" in source


def checked_file(source: str, inputs: dict[str, str], what: str) -> tuple[str, str]:
    """The absolute path and sha256 of the DSM GeoTIFF ``source``; a one-line
    :class:`~bench.errors.JobError` naming ``what`` (the job) and the file when it is missing,
    not a raster with a CRS, or the AOI's truth (one of ``inputs``' files under ``truth/``)."""
    import rasterio

    from metrics.layout import TRUTH
    from metrics.raster_io import rasterio_message
    from metrics.truth import file_digest

    path = Path(source).expanduser().resolve()
    if Path(source).suffix.lower() not in RASTER_SUFFIXES:
        raise JobError(f"{what}: stereo={source!r}: a DSM file must be a GeoTIFF "
                       f"({', '.join(RASTER_SUFFIXES)})")
    if not path.is_file():
        raise JobError(f"{what}: stereo DSM {path}: file not found")
    try:
        with rasterio.open(path) as ds:
            crs, count = ds.crs, ds.count
    except rasterio.errors.RasterioError as exc:
        raise JobError(f"{what}: stereo DSM {path}: not a readable raster "
                       f"({rasterio_message(exc)})") from None
    if crs is None:
        raise JobError(f"{what}: stereo DSM {path}: has no CRS (it must be georeferenced to "
                       "be put on the AOI's grid)")
    if count < 1:
        raise JobError(f"{what}: stereo DSM {path}: has no band")
    digest = file_digest(path)
    truth = [k for k, v in inputs.items() if v == digest and Path(k).parts[:1] == (TRUTH,)]
    if truth:
        raise JobError(f"{what}: stereo DSM {path} is the AOI's truth ({truth[0]}); a stereo "
                       "start never takes the truth")
    return str(path), digest
