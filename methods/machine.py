"""This machine, as builds, caches and run records need it: the CPU model, the cache folder and the
OpenMP wait policy.

A leaf without torch (``bench`` and the native build both use it).

The cache (JIT builds of the native extensions in ``torch_ext/``, the built-in synthetic AOIs in
``synthetic/``) lives in ``$HLCBENCH_CACHE`` when that is set, else in the platform's user cache
folder for ``hlc-bench`` (``platformdirs``: ``$XDG_CACHE_HOME/hlc-bench`` or
``~/.cache/hlc-bench`` on Linux), never next to the installed files.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path

APP = "hlc-bench"
CACHE_ENV = "HLCBENCH_CACHE"
# Spins of an idle OpenMP thread before it sleeps (libgomp's default is 300,000, milliseconds of
# spinning). A thread that spins at a barrier while its sibling is descheduled burns the core the
# sibling needs: beside one busy process a 2-thread step ran 2.7x slower with the default and
# 1.7x with 1,000 (benchmarks/bench_step.py), while alone the step is as fast.
OPENMP_SPINCOUNT = "1000"


def quiet_openmp_waits() -> bool:
    """Set ``GOMP_SPINCOUNT`` to :data:`OPENMP_SPINCOUNT` unless the user set it or
    ``OMP_WAIT_POLICY``. libgomp reads it once, when it loads (with torch), so this runs before
    torch is imported (from ``bench`` and ``methods``' package files); returns whether it set it."""
    import sys

    if "torch" in sys.modules or "GOMP_SPINCOUNT" in os.environ \
            or "OMP_WAIT_POLICY" in os.environ:
        return False
    os.environ["GOMP_SPINCOUNT"] = OPENMP_SPINCOUNT
    return True


def cache_dir() -> Path:
    """The project's cache folder (see the module docstring); not created here."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir(APP, appauthor=False))


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
