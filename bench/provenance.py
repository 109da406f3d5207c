"""Where and with what a run happens, for its record: the device, the code version, the host,
the environment (library versions, threads, CPU and GPU models) and the record's header (method,
AOI, seed, config and hashes, inputs) before the job runs."""
from __future__ import annotations

import functools
import os
import platform
import re
import subprocess
from pathlib import Path

from bench.hashing import fingerprint
from bench.jobs import Job
from bench.run_record import RunRecord
from bench.version import package_version
from methods.machine import cpu_model


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` or ``cuda:N`` without
    that GPU is an error."""
    m = re.fullmatch(r"(auto|cpu|cuda)(?::(\d+))?", device or "")
    if m is None or (m.group(2) is not None and m.group(1) != "cuda"):
        raise ValueError(f"--device {device!r}: choose auto, cpu or cuda (cuda:N for GPU N)")
    if device == "cpu":
        return "cpu"
    import torch

    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if m.group(2) is not None and int(m.group(2)) >= n:
        raise ValueError(f"--device {device}: torch sees {n} CUDA device(s) (torch "
                         f"{torch.__version__}, CUDA build {torch.version.cuda})")
    if n:
        return "cuda" if device == "auto" else device
    if device.startswith("cuda"):
        raise ValueError(f"--device {device}: torch sees no CUDA device (torch "
                         f"{torch.__version__}, CUDA build {torch.version.cuda})")
    return "cpu"


def _own_checkout(repo: Path) -> bool:
    """Whether ``repo`` (the folder above the ``bench`` package) is this project's own git
    checkout: its top level, holding this project's pyproject.toml. A wheel installed into
    another repository's tree (e.g. a virtualenv inside it) is not."""
    try:
        if 'name = "hlc-bench"' not in (repo / "pyproject.toml").read_text():
            return False
        res = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=repo,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0 and Path(res.stdout.strip()).resolve() == repo.resolve()


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """The package version (installed metadata) and ``git describe --always --dirty --tags`` of
    the source tree when that is this project's own checkout (else None)."""
    repo = Path(__file__).resolve().parents[1]
    git = None
    if _own_checkout(repo):
        try:
            res = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"],
                                 cwd=repo, capture_output=True, text=True, timeout=10)
            if res.returncode == 0:
                git = res.stdout.strip() or None
        except (OSError, subprocess.TimeoutExpired):
            pass
    return {"git": git, "package": package_version()}


def device_info(device: str) -> dict:
    """Kind and model of the device a job runs on (the CPU model, or the GPU's name)."""
    info = {"kind": device, "name": cpu_model()}
    if device.startswith("cuda"):
        import torch

        index = torch.device(device).index
        index = torch.cuda.current_device() if index is None else index
        info.update(name=torch.cuda.get_device_name(index), index=index)
    return info


def environment() -> dict:
    """What a run's numbers depend on beyond the code and the data: library versions, the
    thread counts (CPU runs are bit-reproducible only for a given count), the CPU and GPUs."""
    import numpy
    import rasterio
    import torch

    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    gpus = ([torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
            if torch.cuda.is_available() else [])
    return {"python": platform.python_version(), "platform": platform.platform(),
            "torch": torch.__version__, "torch_cuda": torch.version.cuda,
            "numpy": numpy.__version__, "rasterio": rasterio.__version__,
            "gdal": rasterio.__gdal_version__, "scipy": package_version("scipy"),
            "torch_threads": torch.get_num_threads(),
            "torch_interop_threads": torch.get_num_interop_threads(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            # the OpenMP wait policy the job ran under (methods/machine.py sets the spin count)
            "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
            "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "cpu_affinity": affinity,
            "gpus": gpus}


def record_header(job: Job) -> RunRecord:
    """The fields of ``job``'s record known before it runs (:class:`bench.run_record.RunRecord`'s
    header)."""
    return {"method": job.method, "aoi": job.aoi, "seed": job.seed, "preset": job.preset,
            "config": job.config_dict, "config_hash": job.config_hash,
            "run_hash": job.run_hash, "config_diff": job.diff,
            "protocol": None, "protocol_requested": job.protocol,
            "code_version": code_version(), "device": device_info(job.device),
            "host": platform.node(), "pid": os.getpid(),
            "python": platform.python_version(), "environment": environment(),
            "data": {"root": job.data_root, "synthetic_preset": job.data_preset,
                     "grid_gsd": job.grid_gsd},
            **({"views": job.views} if job.views else {}),
            "inputs": {"fingerprint": fingerprint(job.inputs), "files": job.inputs}}
