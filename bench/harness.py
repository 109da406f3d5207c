"""Runs ONE job: load the AOI, set the method up, train with a progress line, export the DSM and
its diagnostics as GeoTIFFs, evaluate against the truth, and commit the run record.

Data path (docs/design.md, "Data flow of one job"): AOI on disk -> ``Scene`` ->
``Method.setup(scene.for_training())`` -> ``train_step`` x T -> ``export_dsm(grid)`` ->
``metrics.evaluate`` -> one immutable run record (:mod:`bench.records`).

Files of a run folder: ``dsm.tif``; ``diag_<name>.tif`` per diagnostic raster; with truth
``error.tif`` (registered - truth on the truth grid, NaN outside the evaluated cells) and, when
the method exports a dominant height ``H_dom``, ``error_H_dom.tif`` (that raster evaluated as a
DSM, for the confidence-bin analysis); ``checkpoint.pt`` (``torch.save`` of ``state_dict()``);
``record.json``.

A failing job (any exception) commits a record with ``status: "failed"`` and its error, so the
other jobs go on and the next run retries it; an interrupt (Ctrl-C, SIGKILL) leaves only a
staging folder, removed by the next attempt.

Checkpoint reuse: a method class with ``checkpoint_source = "<method>"`` (e.g. the post-hoc
``eogs-replacement`` on ``eogs``) starts from a finished run of that method on the same inputs
and seed whose config agrees on every shared field, loads its checkpoint and skips training
(``num_steps`` steps otherwise). The class may define
``accepts_checkpoint(source_config: dict, config) -> bool`` to decide instead.
"""
from __future__ import annotations

import functools
import os
import platform
import random
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from bench import records
from bench.jobs import HASH_EXCLUDED, Job, fingerprint, leaf_paths, to_plain
from methods.names import (CHECKPOINT_FILE, DSM_FILE, ERROR_FILE, H_DOM, RECORD_FILE,
                           diagnostic_error_file, diagnostic_file)

HISTORY_POINTS = 50


# ---------------------------------------------------------------------------- environment
def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` without one is an
    error."""
    if device not in ("auto", "cpu", "cuda"):
        raise ValueError(f"--device {device!r}: choose auto, cpu or cuda")
    if device == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if device == "cuda":
        raise ValueError("--device cuda: torch sees no CUDA device (torch "
                         f"{torch.__version__}, CUDA build {torch.version.cuda})")
    return "cpu"


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """``git describe --always --dirty`` of the source tree (None outside git) and the package
    version."""
    from importlib import metadata

    repo = Path(__file__).resolve().parents[1]
    git = None
    try:
        res = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=repo,
                             capture_output=True, text=True, timeout=10)
        if res.returncode == 0:
            git = res.stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        pass
    try:
        package = metadata.version("hlc-bench")
    except metadata.PackageNotFoundError:
        package = None
    return {"git": git, "package": package}


def device_info(device: str) -> dict:
    info = {"kind": device, "name": platform.processor() or platform.machine()}
    if device == "cuda":
        import torch

        info["name"] = torch.cuda.get_device_name()
    return info


def seed_everything(seed: int) -> None:
    """Python, numpy and torch global generators (methods also take the seed themselves)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# ---------------------------------------------------------------------------- progress
def _fmt_secs(s: float) -> str:
    s = max(0, int(round(s)))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """One progress line per job on ``stream``: iteration, losses, rate and ETA.

    On a terminal the line is redrawn in place (at most ``interval`` s apart); elsewhere (logs,
    Dask workers) a line is written every ~10 % of the steps.
    """

    def __init__(self, label: str, total: int, stream=None, interval: float = 0.5):
        self.label, self.total = label, max(int(total), 0)
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval
        self.t0 = time.perf_counter()
        self.last = -1.0
        self.every = max(1, self.total // 10)

    def line(self, step: int, losses: dict) -> str:
        el = time.perf_counter() - self.t0
        rate = step / el if el > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else 0.0
        keys = sorted(losses, key=lambda k: (k not in ("total", "loss"), k))[:4]
        ls = " ".join(f"{k} {losses[k]:.4g}" for k in keys
                      if isinstance(losses[k], (int, float)))
        return (f"{self.label}: it {step}/{self.total} {ls} | {rate:.2f} it/s "
                f"ETA {_fmt_secs(eta)}")

    def update(self, step: int, losses: dict) -> None:
        now = time.perf_counter()
        done = step >= self.total
        if self.tty:
            if done or now - self.last >= self.interval:
                # carriage return + erase to the end of the line: redraw in place
                self.stream.write("\r" + self.line(step, losses) + "\x1b[K" + ("\n" if done else ""))
                self.stream.flush()
                self.last = now
        elif done or step % self.every == 0:
            self.stream.write(self.line(step, losses) + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()


# ---------------------------------------------------------------------------- checkpoint reuse
def configs_agree(source_cfg: dict, config) -> bool:
    """Every field of the source config that ``config`` also has (by full dotted path, or as
    the unique tail of one of its paths) holds the same value; at least one field is shared."""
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
        if match is None:
            continue
        shared += 1
        if mine[match] != v:
            return False
    return shared > 0


def can_reuse(cls, source_config: dict, config) -> bool:
    """Whether a run of ``cls`` with ``config`` may start from a source run with
    ``source_config`` (the class's ``accepts_checkpoint`` if it has one, else
    :func:`configs_agree`)."""
    accepts = getattr(cls, "accepts_checkpoint", None)
    if accepts is not None:
        return bool(accepts(source_config, config))
    return configs_agree(source_config, config)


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


# ---------------------------------------------------------------------------- the job
def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _write_outputs(folder: Path, result, grid) -> list[str]:
    from metrics.raster_io import write_raster

    elev = np.asarray(result.elevation, dtype=np.float32)
    if elev.shape != grid.shape:
        raise ValueError(f"export_dsm returned shape {elev.shape}, the grid is {grid.shape}")
    write_raster(folder / DSM_FILE, elev, grid.transform, grid.crs)
    names = []
    for name, arr in sorted(result.diagnostics.items()):
        arr = np.asarray(arr, dtype=np.float32)
        if arr.shape != grid.shape:
            raise ValueError(f"diagnostic {name!r} has shape {arr.shape}, the grid is {grid.shape}")
        write_raster(folder / diagnostic_file(name), arr, grid.transform, grid.crs)
        names.append(name)
    return names


def _evaluate(folder: Path, truth, job: Job, diagnostics: list[str]) -> dict:
    from metrics import evaluate
    from metrics.raster_io import write_raster

    ev = evaluate(folder / DSM_FILE, truth, job.protocol, use_forest_mask=True)
    write_raster(folder / ERROR_FILE, ev.error, truth.transform, truth.crs)
    out = {"metrics": ev.metrics, "evaluation": ev.to_dict(), "protocol": ev.protocol,
           "dominant": None, "class_breakdown": None}
    if truth.cls is not None:  # per-class bias over every class, trees included
        from metrics.analyses import class_breakdown

        ev_all = ev if not truth.forest.any() else evaluate(
            folder / DSM_FILE, truth, job.protocol, use_forest_mask=False)
        out["class_breakdown"] = class_breakdown(ev_all.error, truth.cls,
                                                 ev_all.valid).to_dict(orient="records")
    if H_DOM in diagnostics:
        try:
            evd = evaluate(folder / diagnostic_file(H_DOM), truth, job.protocol,
                           use_forest_mask=True)
        except ValueError as exc:  # e.g. an all-NaN dominant height: the DSM's metrics stand
            out["dominant"] = {"error": str(exc)}
        else:
            write_raster(folder / diagnostic_error_file(H_DOM), evd.error, truth.transform,
                         truth.crs)
            out["dominant"] = {"metrics": evd.metrics, "shift": evd.to_dict()["shift"]}
    return out


def _train(method, job: Job, progress: Progress, history: list) -> dict:
    n = int(method.num_steps)
    progress.total, progress.every = n, max(1, n // 10)
    progress.t0 = time.perf_counter()
    every = max(1, n // HISTORY_POINTS)
    losses: dict = {}
    for step in range(1, n + 1):
        losses = {k: float(v) for k, v in (method.train_step(step) or {}).items()}
        if not all(np.isfinite(list(losses.values()) or [0.0])):
            raise FloatingPointError(f"non-finite loss at step {step}: {losses}")
        if step % every == 0 or step == n:
            history.append([step, losses])
        progress.update(step, losses)
    return losses


@functools.lru_cache(maxsize=2)
def load_scene(data_root: str, aoi: str, inputs_fingerprint: str):
    """The AOI's Scene, cached by input fingerprint (jobs run AOI by AOI, so consecutive jobs on
    one AOI read it once); methods receive ``scene.for_training()`` and must not modify it."""
    from bench.dataset import read_aoi

    return read_aoi(data_root, aoi)


def execute(job: Job, folder: Path, out, stream=None) -> dict:
    """Run ``job`` writing its files into ``folder``; returns the record (without status)."""
    import torch

    from methods.registry import get
    from metrics.timing import PhaseTimer, memory_summary, reset_peak_cuda, reset_peak_rss
    from metrics.truth import file_digest

    progress = Progress(job.label, 0, stream)
    rec: dict = {}
    reset_peak_rss()
    if job.device == "cuda":
        reset_peak_cuda()
    timer = PhaseTimer(cuda_sync=None)
    with timer("load"):
        scene = load_scene(job.data_root, job.aoi, fingerprint(job.inputs))
    cls = get(job.method)
    method = cls()
    seed_everything(job.seed)
    history: list = []
    rec["loss_history"] = history
    with timer("setup"):
        method.setup(scene.for_training(), job.config, job.seed)
    source = find_checkpoint(out, job, cls)
    losses: dict = {}
    if source is not None:
        with timer("setup"):
            ckpt = source / CHECKPOINT_FILE
            # our own run output (not third-party data); state dicts may hold numpy arrays
            method.load_state_dict(torch.load(ckpt, map_location=job.device, weights_only=False))
        rec["reused_checkpoint"] = {"run": str(Path(source).resolve()),
                                    "sha256": file_digest(ckpt)}
        rec["steps"] = 0
        progress.note(f"reusing the checkpoint of {source}")
    else:
        rec["reused_checkpoint"] = None
        with timer("train"):
            losses = _train(method, job, progress, history)
        rec["steps"] = int(method.num_steps)
    rec["final_losses"] = losses
    with timer("export"):
        result = method.export_dsm(scene.grid)
        rec["diagnostics"] = _write_outputs(folder, result, scene.grid)
        torch.save(method.state_dict(), folder / CHECKPOINT_FILE)
    rec["method_info"] = to_plain(method.info())
    if scene.truth is not None:
        with timer("eval"):
            rec.update(_evaluate(folder, scene.truth, job, rec["diagnostics"]))
        rec["metrics_note"] = None
    else:
        rec.update(metrics=None, evaluation=None, dominant=None, protocol=None,
                   metrics_note=f"no ground truth for {job.aoi}: DSM exported, no metrics computed")
        progress.note(rec["metrics_note"])
    times = timer.to_dict()
    times["total"] = timer.total()
    rec["times_s"] = {k: times.get(k, 0.0) for k in ("load", "setup", "train", "export", "eval",
                                                     "total")}
    rec["memory"] = memory_summary()
    rec["outputs"] = {p.name: file_digest(p) for p in sorted(folder.iterdir())
                      if p.is_file() and p.name != RECORD_FILE}
    return rec


def base_record(job: Job) -> dict:
    return {"method": job.method, "aoi": job.aoi, "seed": job.seed, "preset": job.preset,
            "config": job.config_dict, "config_hash": job.config_hash,
            "run_hash": job.run_hash, "config_diff": job.diff,
            "protocol": None, "protocol_requested": job.protocol,
            "code_version": code_version(), "device": device_info(job.device),
            "host": platform.node(), "pid": os.getpid(),
            "python": platform.python_version(),
            "data": {"root": job.data_root, "synthetic_preset": job.data_preset},
            "inputs": {"fingerprint": fingerprint(job.inputs), "files": job.inputs}}


def run_job(job: Job, out, force: bool = False, stream=None) -> dict:
    """Run one job and commit its record under ``out``; returns the record.

    A finished record is returned as it is unless ``force``. Exceptions of the job become a
    failed record; interrupts remove the staging folder and propagate.
    """
    final = records.run_dir(out, job.aoi, job.method, job.dirname)
    if not force and records.is_finished(final):
        return dict(records.read_record(final), skipped=True)
    stage = records.Staging(final)
    rec = base_record(job)
    rec["started"] = _utc()
    try:
        rec.update(execute(job, stage.path, out, stream))
        rec["status"] = records.STATUS_OK
    except Exception as exc:  # noqa: BLE001 -- recorded, the other jobs go on
        rec["status"] = records.STATUS_FAILED
        rec["error"] = {"type": type(exc).__name__, "message": str(exc).splitlines()[0]
                        if str(exc) else type(exc).__name__,
                        "traceback": traceback.format_exc(limit=8)}
        Progress(job.label, 0, stream).note(f"FAILED: {rec['error']['type']}: "
                                            f"{rec['error']['message']}")
    except BaseException:
        stage.abort()
        raise
    rec["finished"] = _utc()
    try:
        stage.commit(rec, force=force)
    except records.RecordExists:
        return dict(records.read_record(final), skipped=True)
    return rec

