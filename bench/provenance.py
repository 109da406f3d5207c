"""Where and with what a run happens, for its record: the device, the code version, the host,
and the record's header (method, AOI, seed, config and hashes, inputs) before the job runs."""
from __future__ import annotations

import functools
import os
import platform
import subprocess
from pathlib import Path

from bench.hashing import fingerprint
from bench.jobs import Job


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


def base_record(job: Job) -> dict:
    return {"method": job.method, "aoi": job.aoi, "seed": job.seed, "preset": job.preset,
            "config": job.config_dict, "config_hash": job.config_hash,
            "run_hash": job.run_hash, "config_diff": job.diff,
            "protocol": None, "protocol_requested": job.protocol,
            "code_version": code_version(), "device": device_info(job.device),
            "host": platform.node(), "pid": os.getpid(),
            "python": platform.python_version(),
            "data": {"root": job.data_root, "synthetic_preset": job.data_preset,
                     "grid_gsd": job.grid_gsd},
            "inputs": {"fingerprint": fingerprint(job.inputs), "files": job.inputs}}
