"""Where jobs run: one after another in this process, or as tasks on a Dask cluster.

Both executors call the same :func:`bench.harness.run_job` and yield ``(job, record)`` as each
job ends, so they write the same records; a tiled run's tiles are jobs of their own (one Dask
task each), its mosaic job comes after them. With Dask, every worker must import this source tree
and see the data root and the output folder at the same paths (a shared file system); a job on
CUDA asks for the worker resource ``{"GPU": 1}``, so start GPU workers with
``dask worker ADDRESS --resources GPU=1``.
"""
from __future__ import annotations

import sys
import traceback
from collections.abc import Iterator

from bench.harness import run_job
from bench.jobs import Job
from bench.run_record import RunRecord


def _run_after(job: Job, out, force: bool, _after: list) -> dict:
    """:func:`run_job` as a task that Dask starts once the ``_after`` tasks are done (their
    results, the source runs' or the tiles' records, are not needed: what it reads is on
    disk). A job on ``cuda`` (no index) runs on its worker's own GPU (:func:`worker_gpu`)."""
    if job.device == "cuda":
        index = worker_gpu()
        if index is not None:
            import torch

            torch.cuda.set_device(index)
    return run_job(job, out, force=force)


def worker_gpu() -> int | None:
    """The GPU of this Dask worker: none to choose under dask-cuda (each worker sees exactly
    one, ``CUDA_VISIBLE_DEVICES``) or outside a worker; else the worker's number (the local
    cluster names its workers 0, 1, ...) modulo the visible GPUs."""
    import torch

    try:
        from dask.distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):
        return None
    n = torch.cuda.device_count()
    if n <= 1:
        return None
    try:
        return int(str(name).rsplit("-", 1)[-1]) % n
    except ValueError:
        return None


def same_imports_plugin(paths: list[str], modules: list[str]):
    """A Dask worker plugin for local workers: this process's ``sys.path`` and the modules of
    methods registered at run time (:func:`methods.registry.register`), imported on each
    worker so that such methods run there too (built-ins and entry points load by name)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class SameImports(WorkerPlugin):
        name = "hlc-bench-same-imports"

        def __init__(self):
            self.paths, self.modules = list(paths), list(modules)

        def setup(self, worker) -> None:
            import importlib
            import sys

            sys.path.extend(p for p in self.paths if p not in sys.path)
            for m in self.modules:
                importlib.import_module(m)

    return SameImports()


def reuse_dependencies(jobs: list[Job]) -> dict[int, list[Job]]:
    """id(job) -> the jobs of this batch whose checkpoint it can reuse (same AOI, seed and
    inputs, and the same tile of the same tiling; method = its class's
    ``checkpoint_source``; agreeing configs). A tiled run's mosaic job reuses nothing."""
    from methods.registry import get

    out: dict[int, list[Job]] = {}
    for job in jobs:
        cls = get(job.method)
        source = cls.checkpoint_source
        if not source or job.is_mosaic:
            continue
        out[id(job)] = [j for j in jobs if j.method == source and j.aoi == job.aoi
                        and j.seed == job.seed and j.inputs == job.inputs
                        and j.tiling == job.tiling and j.tile == job.tile
                        and cls.accepts_checkpoint(j.config_dict, job.config)]
    return out


def stereo_dependencies(jobs: list[Job]) -> dict[int, list[Job]]:
    """id(job) -> the jobs of this batch whose DSM its stereo start may read (docs/stereo.md):
    the whole-AOI runs (or tiled runs' mosaics) of the method its config names, on the same
    AOI and inputs."""
    from bench.prior_files import is_file_source
    from bench.stereo_prior import job_prior_source

    out: dict[int, list[Job]] = {}
    for job in jobs:
        source = "" if job.is_mosaic else job_prior_source(job)
        if source and not is_file_source(source):
            out[id(job)] = [j for j in jobs if j.method == source and j.aoi == job.aoi
                            and j.inputs == job.inputs and j.tile is None]
    return out


def dependencies(jobs: list[Job]) -> dict[int, list[Job]]:
    """id(job) -> the jobs of this batch that must finish before it starts: the runs whose
    checkpoint it reuses (:func:`reuse_dependencies`) or whose DSM its stereo start reads
    (:func:`stereo_dependencies`) and, for a tiled run's mosaic job, its tiles' jobs."""
    from bench.tile_jobs import tile_jobs_of

    out = reuse_dependencies(jobs)
    for key, deps in stereo_dependencies(jobs).items():
        out[key] = out.get(key, []) + deps
    for job in jobs:
        if job.is_mosaic:
            out[id(job)] = out.get(id(job), []) + tile_jobs_of(job, jobs)
    return out


def _lost(job: Job, exc: BaseException) -> RunRecord:
    """The record of a job whose task died outside the harness (nothing committed)."""
    from bench.run_record import STATUS_FAILED, new_record

    return new_record({"method": job.method, "aoi": job.aoi, "seed": job.seed,
                       "run_hash": job.run_hash}, STATUS_FAILED, error=exc,
                      traceback="".join(traceback.format_exception(exc, limit=6)),
                      committed=False)


class LocalExecutor:
    """Jobs one after another in this process."""

    name = "local"

    def run(self, jobs: list[Job], out, force: bool = False, stream=None
            ) -> Iterator[tuple[Job, dict]]:
        for job in jobs:
            yield job, run_job(job, out, force=force, stream=stream)

    def close(self) -> None:
        pass


class DaskExecutor:
    """Jobs as tasks on a ``dask.distributed`` cluster, one job at a time per worker.

    ``scheduler`` is a scheduler address; without one a local cluster is started and closed
    with the executor: worker *processes* (``processes=True``) of one thread each, so jobs never
    share a process (their timings and peak-memory counters stay their own). With GPUs, one
    worker per GPU with the resource ``GPU=1`` (dask-cuda's ``LocalCUDACluster`` where it is
    installed, which gives each worker its own ``CUDA_VISIBLE_DEVICES``; else each worker takes
    GPU number = worker number); without, ``workers`` workers (default 1).
    """

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("--executor dask needs Dask: pip install 'hlc-bench[dask]' (or "
                             "pip install -e '.[dask]' in a checkout)") from None

        self.cluster = None
        if scheduler:
            _reachable(scheduler)
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"--scheduler {scheduler}: cannot connect "
                                      f"({str(exc).splitlines()[0]})") from None
            return
        n_gpu = _gpu_count()
        kw = dict(processes=True, threads_per_worker=1, dashboard_address=None,
                  memory_limit=0)  # no worker restarts for memory: a job takes what it needs
        cluster_cls = LocalCluster
        if n_gpu:
            kw.update(n_workers=workers or n_gpu, resources={"GPU": 1})
            try:
                from dask_cuda import LocalCUDACluster

                cluster_cls = LocalCUDACluster
            except ImportError:
                pass
        else:
            kw.update(n_workers=workers or 1)
        self.cluster = cluster_cls(**kw)
        self.client = Client(self.cluster)
        from methods.registry import runtime_modules

        self.client.register_plugin(same_imports_plugin(sys.path, runtime_modules()))

    def run(self, jobs: list[Job], out, force: bool = False, stream=None
            ) -> Iterator[tuple[Job, dict]]:
        from dask.distributed import as_completed

        # progress lines go to each worker's stderr (a stream does not travel to a worker)
        futures, by_job = {}, {}
        deps = dependencies(jobs)
        # sources come before the jobs that reuse them, tiles before their mosaic (the order
        # of expand_jobs and expand_tiles)
        for job in jobs:
            resources = {"GPU": 1} if job.device.startswith("cuda") else None
            after = [by_job[id(d)] for d in deps.get(id(job), []) if id(d) in by_job]
            fut = self.client.submit(_run_after, job, str(out), force, after, pure=False,
                                     key=f"bench-{job.method}-{job.aoi}-{job.dirname}",
                                     resources=resources)
            futures[fut] = job
            by_job[id(job)] = fut
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                yield job, fut.result()
            except Exception as exc:  # noqa: BLE001 -- a lost worker; the other jobs go on
                yield job, _lost(job, exc)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast (one line) when a ``tcp://host:port`` scheduler does not accept connections."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or not parts.port:
        return  # other transports: left to dask
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=timeout).close()
    except OSError as exc:
        raise ConnectionError(f"--scheduler {address}: cannot connect "
                              f"({exc.strerror or exc})") from None


def _gpu_count() -> int:
    import sys

    torch = sys.modules.get("torch")
    if torch is None:
        try:
            import torch
        except ImportError:
            return 0
    return int(torch.cuda.device_count()) if torch.cuda.is_available() else 0


def make_executor(kind: str, scheduler: str | None = None, workers: int | None = None):
    if kind == "local":
        if scheduler:
            raise ValueError("--scheduler needs --executor dask")
        return LocalExecutor()
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise ValueError(f"--executor {kind!r}: choose local or dask")
