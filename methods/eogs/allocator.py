"""Keep freed heap memory for reuse instead of handing it back to the system (glibc).

A CPU training step allocates and frees the same large buffers every time (render outputs,
contributor lists and their weights, gradients: up to tens of MB each). glibc serves requests
above its mmap threshold with fresh pages and trims the top of the heap after frees, so every step
page-faults those buffers in again; measured on the 2-core machine, that was about a third of an
EOGS step (0.58 -> 0.39 s on SYN_DOWNTOWN small, from T_start, with this setting). Raising the
mmap threshold to glibc's maximum (32 MiB) and the trim threshold keeps the memory in the heap:
the peak resident memory is unchanged, the resident memory stays near the peak between steps.

Set ``HLCBENCH_MALLOC_TUNING=0`` to leave the allocator alone.
"""
from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD = -1  # <malloc.h>
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_MAX = 32 << 20  # glibc's ceiling on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX)

_state: bool | None = None


def retain_freed_memory(trim_threshold: int = 1 << 30) -> bool:
    """Apply the setting once per process; True when it is in effect (glibc on Linux)."""
    global _state
    if _state is None:
        _state = _apply(trim_threshold)
    return _state


def _apply(trim_threshold: int) -> bool:
    if not sys.platform.startswith("linux") or os.environ.get("HLCBENCH_MALLOC_TUNING") == "0":
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX)) and \
        bool(mallopt(M_TRIM_THRESHOLD, trim_threshold))
