"""Wall-clock per phase and peak memory, for the harness's run records.

torch is optional here: it is only looked at when already imported by the caller (no GPU work
can be pending otherwise), or imported on demand when ``cuda_sync=True`` is asked explicitly.
"""
from __future__ import annotations

import resource
import sys
import time
from contextlib import contextmanager
from pathlib import Path


def _torch(required: bool = False):
    torch = sys.modules.get("torch")
    if torch is None and required:
        import torch  # noqa: F811  (lazy: only when CUDA sync is asked for explicitly)
    return torch


def cuda_active(device=None) -> bool:
    """True when torch is imported and a CUDA device is available."""
    torch = _torch()
    return bool(torch is not None and torch.cuda.is_available())


def cuda_synchronize(device=None) -> bool:
    """Wait for pending CUDA work (when torch is imported and CUDA available); True if synced."""
    if not cuda_active(device):
        return False
    _torch().cuda.synchronize(device)
    return True


class PhaseTimer:
    """Accumulates wall-clock seconds per named phase.

    >>> timer = PhaseTimer()
    >>> with timer("train"):
    ...     pass
    >>> sorted(timer.to_dict())
    ['train']

    ``cuda_sync``: None (auto) synchronises CUDA at each phase boundary when torch is imported
    and CUDA is available, so queued kernels are charged to the phase that launched them;
    True forces it (importing torch), False never does.
    """

    def __init__(self, cuda_sync: bool | None = None, device=None, clock=time.perf_counter):
        self.cuda_sync = cuda_sync
        self.device = device
        self.clock = clock
        self.totals: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def _sync(self) -> None:
        if self.cuda_sync is False:
            return
        if self.cuda_sync is True:
            torch = _torch(required=True)
            if not torch.cuda.is_available():
                raise RuntimeError("PhaseTimer(cuda_sync=True): CUDA is not available")
            torch.cuda.synchronize(self.device)
            return
        cuda_synchronize(self.device)

    @contextmanager
    def __call__(self, name: str):
        self._sync()
        t0 = self.clock()
        try:
            yield self
        finally:
            self._sync()
            self.totals[name] = self.totals.get(name, 0.0) + (self.clock() - t0)
            self.counts[name] = self.counts.get(name, 0) + 1

    phase = __call__

    def total(self) -> float:
        return float(sum(self.totals.values()))

    def to_dict(self) -> dict[str, float]:
        """Seconds per phase, in first-use order."""
        return {k: float(v) for k, v in self.totals.items()}


def _proc_status_kb(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def peak_rss_bytes() -> int:
    """Peak resident set size of this process (since start, or since :func:`reset_peak_rss`)."""
    kb = _proc_status_kb("VmHWM")
    if kb is not None:
        return kb * 1024
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(ru if sys.platform == "darwin" else ru * 1024)  # macOS reports bytes


def current_rss_bytes() -> int | None:
    kb = _proc_status_kb("VmRSS")
    return None if kb is None else kb * 1024


def reset_peak_rss() -> bool:
    """Reset the peak RSS to the current RSS (Linux ``clear_refs``); False if unsupported."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def peak_cuda_bytes(device=None) -> int | None:
    """torch's peak allocated CUDA memory, or None without torch/CUDA."""
    if not cuda_active(device):
        return None
    return int(_torch().cuda.max_memory_allocated(device))


def reset_peak_cuda(device=None) -> bool:
    if not cuda_active(device):
        return False
    _torch().cuda.reset_peak_memory_stats(device)
    return True


def memory_summary(device=None) -> dict:
    """``{"peak_rss_bytes", "peak_cuda_bytes"}`` (the latter None without CUDA)."""
    return {"peak_rss_bytes": peak_rss_bytes(), "peak_cuda_bytes": peak_cuda_bytes(device)}


__all__ = ["PhaseTimer", "cuda_active", "cuda_synchronize", "peak_rss_bytes",
           "current_rss_bytes", "reset_peak_rss", "peak_cuda_bytes", "reset_peak_cuda",
           "memory_summary"]
