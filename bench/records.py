"""Run records: one folder per run, ``<out>/<AOI>/<method>/<seed>-<hash8>/``.

A run folder holds ``record.json`` (the run record, docs/data.md "Run records") next to the DSM
GeoTIFF, the diagnostic GeoTIFFs, the error map and the checkpoint. It is built in a hidden
staging folder beside its final place (``.<seed>-<hash8>.tmp-<host>-<pid>-<random>``) and moved
into place with one ``rename`` once ``record.json`` is written, so a killed run leaves no partial
record, only a staging folder that the next attempt at the same job removes.

Records are never overwritten: committing onto an existing folder fails, except that a *failed*
run, or any run under ``force``, is first moved aside into ``<method>/.superseded/``.
"""
from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from bench.run_record import FORMAT, STATUS_FAILED, STATUS_OK, RunRecord, record_problems, upgrade
from methods.names import RECORD_FILE
from metrics.raster_io import atomic_write_text

SUPERSEDED = ".superseded"
__all__ = ["FORMAT", "STATUS_OK", "STATUS_FAILED", "RunRecord", "read_record", "load_records",
           "Staging", "run_dir", "iter_run_dirs", "is_finished", "json_safe"]


class RecordExists(FileExistsError):
    """Another process committed the same run first."""


class RecordError(ValueError):
    """An unreadable run record; the message names the file."""


def json_safe(obj):
    """A copy of ``obj`` that strict JSON accepts: non-finite floats become None, numpy
    scalars and arrays plain Python, tuples lists, other objects their ``str``."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "tolist"):  # numpy scalar or array
        return json_safe(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def run_dir(out, aoi: str, method: str, dirname: str) -> Path:
    """``<out>/<AOI>/<method>/<dirname>``; a ValueError for a name that is no path part."""
    from methods.names import path_part

    return Path(out) / path_part(aoi, "AOI") / path_part(method, "method") / dirname


def read_record(folder) -> RunRecord | None:
    """The record in a run folder (upgraded to :data:`~bench.run_record.FORMAT` when it is of
    an earlier format), or None when there is none."""
    path = Path(folder) / RECORD_FILE
    try:
        text = path.read_text()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") \
            from None
    try:
        rec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordError(f"{path}: not valid JSON ({exc})") from None
    upgraded = upgrade(rec)
    if upgraded is None:
        raise RecordError(f"{path}: not a run record (format {FORMAT!r} expected)")
    return upgraded


def is_finished(folder) -> bool:
    """True when the folder holds a successful run's record (resume skips it)."""
    try:
        rec = read_record(folder)
    except RecordError:
        return False
    return rec is not None and rec.get("status") == STATUS_OK


def iter_run_dirs(runs_dir):
    """Every committed run folder under ``runs_dir`` (``<AOI>/<method>/<run>/record.json``),
    hidden folders (staging, superseded) excluded."""
    root = Path(runs_dir)
    if not root.is_dir():
        return
    for aoi in sorted(root.iterdir()):
        if not aoi.is_dir() or aoi.name.startswith("."):
            continue
        for method in sorted(aoi.iterdir()):
            if not method.is_dir() or method.name.startswith("."):
                continue
            for run in sorted(method.iterdir()):
                if run.name.startswith(".") or not (run / RECORD_FILE).is_file():
                    continue
                yield run


@dataclass
class LoadedRecord:
    record: RunRecord
    folder: Path


def load_records(runs_dir, status: str | None = None, strict: bool = False,
                 bad: list[str] | None = None) -> list[LoadedRecord]:
    """Every usable record under ``runs_dir`` (optionally only those with ``status``).

    A record that cannot be read or does not have the shape of a run record
    (:func:`bench.run_record.record_problems`) raises :class:`RecordError` with ``strict``;
    otherwise it is left out and its one-line problem appended to ``bad``.
    """
    out = []
    for folder in iter_run_dirs(runs_dir):
        try:
            rec = read_record(folder)
            problems = record_problems(rec) if rec is not None else []
            if problems:
                raise RecordError(f"{Path(folder) / RECORD_FILE}: {'; '.join(problems)}")
        except RecordError as exc:
            if strict:
                raise
            if bad is not None:
                bad.append(str(exc))
            continue
        if rec is not None and (status is None or rec.get("status") == status):
            out.append(LoadedRecord(rec, folder))
    return out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _host() -> str:
    return socket.gethostname().replace("-", "_").replace(".", "_") or "host"


def clean_stale(final: Path) -> list[Path]:
    """Remove this host's staging folders beside ``final`` (of any run of the same method and
    AOI, also of jobs never rerun) whose process is gone; returns them."""
    removed = []
    parent, host = final.parent, _host()
    if not parent.is_dir():
        return removed
    marker = f".tmp-{host}-"
    for p in parent.iterdir():
        if not p.name.startswith(".") or marker not in p.name or not p.is_dir():
            continue
        try:
            pid = int(p.name.rsplit(marker, 1)[1].split("-", 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


class JobBusy(RuntimeError):
    """Another process holds the job's lock (it is running the same job now)."""


class _JobLock:
    """An exclusive ``flock`` on ``.<run>.lock`` beside the run folder, held from before
    training until the commit, so that a second process starting the same job gives up at once
    instead of training in full and losing the commit. The OS releases it when the process
    dies; the empty lock file stays (hidden, like staging folders)."""

    def __init__(self, final: Path):
        import fcntl

        self.path = final.parent / f".{final.name}.lock"
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise JobBusy(f"{final}: another process is running this job (lock {self.path})") \
                from None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None


class Staging:
    """A staging folder for one run; :meth:`commit` moves it into place, :meth:`abort` drops it.
    Raises :class:`JobBusy` when another process is running the same job."""

    def __init__(self, final):
        self.final = Path(final)
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.lock = _JobLock(self.final)
        try:
            clean_stale(self.final)
            name = f".{self.final.name}.tmp-{_host()}-{os.getpid()}-{secrets.token_hex(4)}"
            self.path = self.final.parent / name
            self.path.mkdir()
        except BaseException:
            self.lock.release()
            raise

    def abort(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        self.lock.release()

    def _move_aside(self) -> Path:
        aside = self.final.parent / SUPERSEDED
        aside.mkdir(exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        dst = aside / f"{self.final.name}-{stamp}-{secrets.token_hex(2)}"
        os.rename(self.final, dst)
        return dst

    def commit(self, record: RunRecord, force: bool = False) -> Path:
        """Write ``record.json`` and move the folder into place.

        An existing successful record is only moved aside with ``force``; otherwise
        :class:`RecordExists` is raised and this staging folder is dropped.
        """
        record = dict(record, format=FORMAT)
        if self.final.exists():
            old = None
            try:
                old = read_record(self.final)
            except RecordError:
                pass
            if old is not None and old.get("status") == STATUS_OK and not force:
                self.abort()
                raise RecordExists(f"{self.final}: a finished record exists")
            record["superseded"] = str(self._move_aside())
        text = json.dumps(json_safe(record), indent=1, allow_nan=False)
        atomic_write_text(self.path / RECORD_FILE, text)
        try:
            os.rename(self.path, self.final)
        except OSError as exc:  # someone committed the same run in between
            self.abort()
            raise RecordExists(f"{self.final}: {exc.strerror}") from None
        self.lock.release()
        return self.final
