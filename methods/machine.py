"""This machine, as builds, caches and run records need it: the CPU model and the cache folder.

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
