"""Checkpoint reuse: a method class with ``checkpoint_source = "<method>"`` (e.g. the post-hoc
``eogs-replacement`` on ``eogs``) starts from a finished run of that method on the same inputs
and seed whose config agrees on every shared field, loads its checkpoint and skips training.
``checkpoint_ignores`` (dotted config paths) names fields that may differ because they act only
after training (e.g. the export readout of ``eogs-eq1``). The class may define
``accepts_checkpoint(source_config: dict, config) -> bool`` to decide instead.

A checkpoint is loaded only when its sha256 is the one its run record lists under ``outputs``,
and only with ``torch.load(..., weights_only=True)`` (tensors, plain values and numeric numpy
arrays): a replaced or crafted file is refused with one line (:class:`CheckpointError`) before
any of it is unpickled, so it cannot run code.
"""
from __future__ import annotations

from pathlib import Path

from bench import records
from bench.config_paths import leaf_paths
from bench.hashing import HASH_EXCLUDED, fingerprint, to_plain
from bench.jobs import Job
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


def configs_agree(source_cfg: dict, config, ignore=()) -> bool:
    """Every field of the source config that ``config`` also has (by full dotted path, or as
    the unique tail of one of its paths), except the dotted paths in ``ignore``, holds the same
    value; at least one field is shared."""
    mine = {p: to_plain(v) for p, v in leaf_paths(config).items()}
    theirs = {}

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                theirs[f"{prefix}{k}"] = v
    walk(source_cfg)
    shared = 0
    for p, v in theirs.items():
        if p in HASH_EXCLUDED:
            continue
        match = p if p in mine else None
        if match is None:
            tails = [q for q in mine if q.endswith("." + p)]
            match = tails[0] if len(tails) == 1 else None
        if match is None or match in ignore:
            continue
        shared += 1
        if mine[match] != v:
            return False
    return shared > 0


def can_reuse(cls, source_config: dict, config) -> bool:
    """Whether a run of ``cls`` with ``config`` may start from a source run with
    ``source_config`` (the class's ``accepts_checkpoint`` if it has one, else
    :func:`configs_agree`, less the class's ``checkpoint_ignores``)."""
    accepts = getattr(cls, "accepts_checkpoint", None)
    if accepts is not None:
        return bool(accepts(source_config, config))
    return configs_agree(source_config, config, tuple(getattr(cls, "checkpoint_ignores", ())))


def find_checkpoint(out, job: Job, cls) -> Path | None:
    """The run folder of a finished ``cls.checkpoint_source`` run this job can start from."""
    source = getattr(cls, "checkpoint_source", None)
    if not source:
        return None
    base = Path(out) / job.aoi / source
    if not base.is_dir():
        return None
    fp = fingerprint(job.inputs)
    best, best_time = None, ""
    for folder in sorted(base.iterdir()):
        if folder.name.startswith(".") or not (folder / CHECKPOINT_FILE).is_file():
            continue
        try:
            rec = records.read_record(folder)
        except records.RecordError:
            continue
        if (rec is None or rec.get("status") != records.STATUS_OK or rec.get("seed") != job.seed
                or rec.get("inputs", {}).get("fingerprint") != fp):
            continue
        finished = rec.get("finished", "")
        if can_reuse(cls, rec["config"], job.config) and finished >= best_time:
            best, best_time = folder, rec.get("finished", "")
    return best
