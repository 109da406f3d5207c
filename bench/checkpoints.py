"""Checkpoint reuse, the harness's side of the contract that :class:`methods.base.Method`
declares (``checkpoint_source``, ``checkpoint_ignores``, ``accepts_checkpoint``): a method with
a ``checkpoint_source`` (e.g. the post-hoc ``eogs-replacement`` on ``eogs``) starts from a
finished run of that method on the same inputs and seed whose config it accepts, loads its
checkpoint and skips training.

A checkpoint is loaded only when its sha256 is the one its run record lists under ``outputs``,
and only with ``torch.load(..., weights_only=True)`` (tensors, plain values and numeric numpy
arrays): a replaced or crafted file is refused with one line (:class:`CheckpointError`) before
any of it is unpickled, so it cannot run code.
"""
from __future__ import annotations

from pathlib import Path

from bench import records
from bench.hashing import fingerprint
from bench.run_record import fingerprint_of
from bench.jobs import TILES_SUFFIX, Job
from methods.names import CHECKPOINT_FILE


class CheckpointError(ValueError):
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


def load_checkpoint(folder, device: str) -> tuple[dict, str]:
    """The state dict in run folder ``folder``'s checkpoint and its sha256, which must be the
    one the folder's record lists; else :class:`CheckpointError`."""
    import pickle

    import torch

    from metrics.truth import file_digest

    path = Path(folder) / CHECKPOINT_FILE
    rec = records.read_record(folder) or {}
    listed = (rec.get("outputs") or {}).get(CHECKPOINT_FILE)
    digest = file_digest(path)
    if digest != listed:
        raise CheckpointError(f"{path}: sha256 {digest[:16]}... is not the {str(listed)[:16]}... "
                              "its record lists (file replaced?); not loaded")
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


def find_checkpoint(out, job: Job, cls) -> Path | None:
    """The run folder of a finished ``cls.checkpoint_source`` run this job can start from."""
    source = cls.checkpoint_source
    if not source:
        return None
    base = Path(out) / job.aoi / source
    if not base.is_dir():
        return None
    fp = fingerprint(job.inputs)
    best, best_time = None, ""
    # the job of a tile reuses the source run's same tile (same window on the AOI grid)
    candidates = (base.glob(f"*{TILES_SUFFIX}/{job.tile.name}") if job.tile is not None
                  else base.iterdir())
    for folder in sorted(candidates):
        if folder.name.startswith(".") or not (folder / CHECKPOINT_FILE).is_file():
            continue
        try:
            rec = records.read_record(folder)
        except records.RecordError:
            continue
        if (rec is None or rec.get("status") != records.STATUS_OK or rec.get("seed") != job.seed
                or fingerprint_of(rec) != fp):
            continue
        window = (rec.get("tile") or {}).get("window")
        if window != (list(job.tile.window) if job.tile is not None else None):
            continue
        finished = rec.get("finished", "")
        if cls.accepts_checkpoint(rec["config"], job.config) and finished >= best_time:
            best, best_time = folder, rec.get("finished", "")
    return best
