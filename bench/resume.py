"""Resume points of a long job: an interrupted job continues from its last point instead of from
step 1 (docs/data.md, "Run folders").

A job with ``--checkpoint-every N`` (and every job with an accuracy curve, at each curve point)
keeps, beside its run folder, ``<out>/<AOI>/<method>/.<run>.resume/``:

* ``state.pt`` -- the method's whole training state (:meth:`methods.base.Method.state_dict`:
  parameters, optimiser moments, random generators), the step it was taken after, the job's run
  hash, the loss history, the curve so far and the training seconds spent; written to a
  temporary file and renamed, so a job killed while writing keeps the previous point;
* ``curve.jsonl`` -- one accuracy-curve point per line, appended as each is taken (a job that
  dies between two resume points keeps every point it took; ``bench report`` does not read it).

Only a method whose class says ``resumable = True`` gets ``state.pt``: its state dict must hold
everything a step reads, so that a resumed job is bit for bit the uninterrupted one
(tests/test_resume.py). The folder goes when the job's record is committed.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.jobs import Job

FORMAT = "hlc-bench-resume/1"
STATE_FILE = "state.pt"
CURVE_FILE = "curve.jsonl"


def resume_dir(final: Path) -> Path:
    """The hidden resume folder of the run folder ``final``."""
    final = Path(final)
    return final.parent / f".{final.name}.resume"


def is_resumable(method) -> bool:
    return bool(getattr(type(method), "resumable", False))


@dataclass
class ResumePoint:
    """What a job has done up to ``step``."""

    step: int
    method_state: dict
    history: list = field(default_factory=list)
    curve: list | None = None
    losses: dict = field(default_factory=dict)
    train_s: float = 0.0  # training seconds of the steps so far (curve time excluded)
    curve_s: float = 0.0
    attempts: list = field(default_factory=list)  # [{"from_step", "started"}], one per process


def _identity(job: Job) -> dict:
    out = {"run_hash": job.run_hash, "seed": int(job.seed), "method": job.method,
           "aoi": job.aoi}
    if job.tile is not None:  # the tiles of a tiled run share its run hash
        out["tile"] = job.tile.name
    return out


def save(final: Path, job: Job, point: ResumePoint) -> None:
    """Write ``point`` as the job's resume state (atomically)."""
    from bench.records import json_safe
    from bench.run_files import save_checkpoint

    folder = resume_dir(final)
    folder.mkdir(parents=True, exist_ok=True)
    # plain values beside the method's state, so that a weights-only load takes them
    plain = json_safe({"history": point.history, "curve": point.curve, "losses": point.losses,
                       "attempts": point.attempts})
    payload = {"format": FORMAT, "job": _identity(job), "step": int(point.step),
               "method_state": point.method_state, **plain, "train_s": float(point.train_s),
               "curve_s": float(point.curve_s)}
    tmp = folder / f".{STATE_FILE}.tmp-{os.getpid()}"
    try:
        save_checkpoint(payload, tmp)
        os.replace(tmp, folder / STATE_FILE)
    finally:
        tmp.unlink(missing_ok=True)


def load(final: Path, job: Job, device: str) -> tuple[ResumePoint | None, str | None]:
    """The job's resume point, or (None, why it is not used) -- None and None when there is
    none. A state of another job (run hash, seed) or an unreadable file is not used."""
    import pickle

    import torch

    from bench.checkpoints import _numpy_globals

    path = resume_dir(final) / STATE_FILE
    if not path.is_file():
        return None, None
    try:
        with torch.serialization.safe_globals(_numpy_globals()):
            payload = torch.load(path, map_location=device, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as exc:
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return None, f"{path}: unreadable ({why[:120]}); the job starts from step 1"
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        return None, f"{path}: not a resume state ({FORMAT}); the job starts from step 1"
    if payload.get("job") != _identity(job):
        return None, f"{path}: the state of another job; the job starts from step 1"
    point = ResumePoint(step=int(payload["step"]), method_state=payload["method_state"],
                        history=list(payload["history"]), curve=payload["curve"],
                        losses=dict(payload["losses"]), train_s=float(payload["train_s"]),
                        curve_s=float(payload["curve_s"]),
                        attempts=list(payload.get("attempts") or []))
    return point, None


def start_curve_file(final: Path, curve: list) -> None:
    """``curve.jsonl`` holding exactly ``curve`` (the points a resumed job keeps)."""
    from metrics.raster_io import atomic_write_text

    from bench.records import json_safe

    folder = resume_dir(final)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / CURVE_FILE,
                      "".join(json.dumps(json_safe(p)) + "\n" for p in curve))


def append_curve_point(final: Path, point: dict) -> None:
    """Append one curve point to ``curve.jsonl`` and flush it to disk."""
    from bench.records import json_safe

    folder = resume_dir(final)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / CURVE_FILE, "a") as fh:
        fh.write(json.dumps(json_safe(point)) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def read_curve_file(final: Path) -> list[dict]:
    """The points of ``curve.jsonl`` (a torn last line, from a kill mid-write, is dropped)."""
    path = resume_dir(final) / CURVE_FILE
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


def clear(final: Path) -> None:
    """Remove the job's resume folder (after its record is committed)."""
    shutil.rmtree(resume_dir(final), ignore_errors=True)


def attempt(step: int) -> dict:
    """The entry of ``ResumePoint.attempts`` for a process that starts after ``step``."""
    return {"from_step": int(step), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
