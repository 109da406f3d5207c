"""Checkpoint reuse, the harness's side of the contract that :class:`methods.base.Method`
declares (``checkpoint_source``, ``checkpoint_ignores``, ``accepts_checkpoint``): a method with
a ``checkpoint_source`` (e.g. the post-hoc ``eogs-replacement`` on ``eogs``) starts from a
finished run of that method on the same inputs and seed whose config it accepts, loads its
checkpoint and skips training.

A checkpoint is loaded only when its sha256 is the one its run record lists under ``outputs``,
and only with ``torch.load(..., weights_only=True)`` (tensors, plain values and numeric numpy
arrays): a replaced or crafted file is refused with one line (:class:`CheckpointError`) before
any of it is unpickled, so it cannot run code.

The same two steps serve any file of a finished run that another job reads: the finished runs
of a method on the job's inputs (:func:`finished_runs`) and a file of one checked against its
record (:func:`verified_file`); the stereo start reads a ``cars`` run's DSM so
(:mod:`bench.stereo_prior`).
"""
from __future__ import annotations

from pathlib import Path

from bench import records
from bench.hashing import fingerprint
from bench.run_record import fingerprint_of
from bench.jobs import TILES_SUFFIX, Job
from methods.names import CHECKPOINT_FILE


class RunFileError(ValueError):
    """A file of a finished run that is not read (replaced since its record); one line
    naming the file."""


class CheckpointError(RunFileError):
    """A checkpoint that is not loaded; one line naming the file."""


def _numpy_globals() -> list:
    """What a numeric numpy array in a state dict unpickles through (hlcgs keeps its pre-HLC
    risk raster as one): the array and dtype types and numpy's array rebuilder, no object
    dtype."""
    import numpy as np

    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct
    return [np.ndarray, np.dtype, _reconstruct] + [type(np.dtype(c)) for c in "?bBhHiIlLqQefd"]


def verified_file(folder, name: str, error: type = RunFileError) -> tuple[Path, str]:
    """The path of file ``name`` of run folder ``folder`` and its sha256, which must be the one
    the folder's record lists under ``outputs``; else ``error`` (one line)."""
    from metrics.truth import file_digest

    path = Path(folder) / name
    rec = records.read_record(folder) or {}
    listed = (rec.get("outputs") or {}).get(name)
    digest = file_digest(path) if path.is_file() else None
    if digest is None or digest != listed:
        what = "is missing" if digest is None else f"has sha256 {digest[:16]}..."
        raise error(f"{path}: {what}, not the {str(listed)[:16]}... its record lists (file "
                    "replaced?); not loaded")
    return path, digest


def load_checkpoint(folder, device: str) -> tuple[dict, str]:
    """The state dict in run folder ``folder``'s checkpoint and its sha256, which must be the
    one the folder's record lists; else :class:`CheckpointError`."""
    import pickle

    import torch

    path, digest = verified_file(folder, CHECKPOINT_FILE, CheckpointError)
    try:
        with torch.serialization.safe_globals(_numpy_globals()):
            state = torch.load(path, map_location=device, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as exc:
        why = str(exc).strip().splitlines()
        why = next((ln for ln in why if "got" in ln or "Unsupported" in ln), why[0] if why
                   else type(exc).__name__)
        raise CheckpointError(f"{path}: refused by torch.load(weights_only=True) "
                              f"({why.strip()[:160]})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a state dict ({type(state).__name__})")
    return state, digest


def finished_runs(out, job: Job, method: str, needed: str, tile=None):
    """``(folder, record)`` of every finished ok run of ``method`` on the job's AOI and inputs
    whose folder holds file ``needed``, in folder order: of the whole AOI when ``tile`` is None,
    else of that tile (the same window on the AOI grid) of a tiled run."""
    base = Path(out) / job.aoi / method
    if not base.is_dir():
        return
    fp = fingerprint(job.inputs)
    candidates = (base.glob(f"*{TILES_SUFFIX}/{tile.name}") if tile is not None
                  else base.iterdir())
    for folder in sorted(candidates):
        if folder.name.startswith(".") or not (folder / needed).is_file():
            continue
        try:
            rec = records.read_record(folder)
        except records.RecordError:
            continue
        if rec is None or rec.get("status") != records.STATUS_OK or fingerprint_of(rec) != fp:
            continue
        window = (rec.get("tile") or {}).get("window")
        if window != (list(tile.window) if tile is not None else None):
            continue
        yield folder, rec


def find_checkpoint(out, job: Job, cls) -> Path | None:
    """The run folder of a finished ``cls.checkpoint_source`` run this job can start from."""
    source = cls.checkpoint_source
    if not source:
        return None
    best, best_time = None, ""
    # the job of a tile reuses the source run's same tile (same window on the AOI grid)
    for folder, rec in finished_runs(out, job, source, CHECKPOINT_FILE, job.tile):
        finished = rec.get("finished", "")
        if rec.get("seed") == job.seed and cls.accepts_checkpoint(rec["config"], job.config) \
                and finished >= best_time:
            best, best_time = folder, finished
    return best
