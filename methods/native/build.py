"""The JIT build of the native extensions: sources, compile flags, the build cache, and the
question "is it available here?". Nothing else of the project compiles or loads native code;
the ops and their autograd functions are :mod:`methods.native.raster_ops` and
:mod:`methods.native.layer_ops`.

* CPU: the rasterizer (csrc/raster_cpu_*.cpp, C++/OpenMP), ops ``torch.ops.hlc_raster.*``, the
  height-layer walk (csrc/layers_cpu.cpp), ops ``torch.ops.hlc_layers.*``, and the surfel
  rasterizer (csrc/surfel_cpu.cpp), ops ``torch.ops.hlc_surfel.*``: one library;
* CUDA: csrc/raster_cuda.cu (torch-free kernels) + csrc/raster_cuda_glue.cpp, ops
  ``torch.ops.hlc_raster_cuda.*``; built only where torch sees a CUDA device.

Both are built on first use with ``torch.utils.cpp_extension.load`` (light ATen headers,
``TORCH_LIBRARY`` ops, no pybind module, ``is_python_module=False``) and cached in
``torch_ext/`` of the project's cache (``$HLCBENCH_CACHE``, else the user cache folder;
:mod:`methods.machine`). The build needs ``ninja`` (a dependency, from PyPI: its executable is
put on PATH here when the environment's ``bin`` is not) and a C++ compiler; without them every
caller falls back to the pure-PyTorch backend, about 20x slower, with one warning
(:func:`fallback_warning`). A rebuild happens when the sources, the flags, torch, Python or the CPU model change.
Sources are found with ``importlib.resources.files("csrc")``.
"""
from __future__ import annotations

import hashlib
import importlib.resources
import os
import shutil
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import torch

from methods.machine import cache_dir, cpu_model


class NativeBuildError(RuntimeError):
    """The native backend could not be built or loaded (no compiler, compile error, ...)."""


@dataclass
class _Extension:
    name: str
    sources: tuple[str, ...]  # compiled ones first; headers only enter the cache key
    compiled: int
    cflags: list[str]
    ldflags: list[str] = field(default_factory=list)
    cuda_cflags: list[str] = field(default_factory=list)
    loaded: bool = False
    error: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


# -fno-trapping-math lets g++ if-convert (vectorise) the per-row loops; no code relies on FP traps.
# -fno-math-errno lets it vectorise sqrt (the lane loops of layers_cpu.cpp); no code reads errno.
_CPU = _Extension("hlc_raster_cpu", ("raster_cpu_ops.cpp", "raster_cpu_binning.cpp",
                                     "raster_cpu_forward.cpp", "raster_cpu_backward.cpp",
                                     "raster_cpu_weights.cpp", "raster_cpu_project.cpp",
                                     "layers_cpu.cpp", "surfel_cpu.cpp", "raster_cpu.h",
                                     "gauss_math.h", "surfel_math.h"), 8,
                  ["-O3", "-march=native", "-fno-trapping-math", "-fno-math-errno", "-fopenmp"],
                  ["-fopenmp"])
_CUDA = _Extension("hlc_raster_cuda", ("raster_cuda_glue.cpp", "raster_cuda.cu", "raster_cuda.h",
                                       "gauss_math.h"), 2, ["-O3"], [], ["-O3"])


def cache_root() -> Path:
    """Folder of JIT builds: ``torch_ext`` in the project's cache (:func:`methods.machine.cache_dir`)."""
    return cache_dir() / "torch_ext"


def _build_tag(ext: _Extension, source_dir: Path) -> str:
    h = hashlib.sha256()
    for part in (torch.__version__, str(torch.version.cuda), sys.version, cpu_model(),
                 " ".join(ext.cflags + ext.ldflags + ext.cuda_cflags)):
        h.update(part.encode())
    for name in ext.sources:
        h.update((source_dir / name).read_bytes())
    return h.hexdigest()[:16]


def _load(ext: _Extension) -> None:
    with ext.lock:
        if ext.loaded:
            return
        if ext.error is not None:
            raise NativeBuildError(ext.error)
        try:
            _build(ext)
        except Exception as exc:  # noqa: BLE001 - any build failure means "no native backend"
            lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
            ext.error = lines[-1] if lines else type(exc).__name__
            if isinstance(exc, NativeBuildError):
                raise
            raise NativeBuildError(ext.error) from exc
        ext.loaded = True


def _build(ext: _Extension) -> None:
    from torch.utils import cpp_extension

    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise NativeBuildError(f"no C++ compiler found (looked for {cxx!r} on PATH)")
    _ninja_on_path()
    if ext.cuda_cflags and not torch.cuda.is_available():
        raise NativeBuildError("torch sees no CUDA device")
    with importlib.resources.as_file(importlib.resources.files("csrc")) as src:
        src = Path(src)
        missing = [n for n in ext.sources if not (src / n).is_file()]
        if missing:
            raise NativeBuildError(f"csrc is missing {', '.join(missing)} (looked in {src})")
        build_dir = cache_root() / f"{ext.name}-{_build_tag(ext, src)}"
        build_dir.mkdir(parents=True, exist_ok=True)
        kw = {"extra_cuda_cflags": ext.cuda_cflags} if ext.cuda_cflags else {}
        cpp_extension.load(
            name=ext.name,
            sources=[str(src / n) for n in ext.sources[:ext.compiled]],
            extra_cflags=ext.cflags,
            extra_ldflags=ext.ldflags,
            extra_include_paths=[str(src)],
            build_directory=str(build_dir),
            is_python_module=False,
            verbose=False,
            **kw,
        )


def _ninja_on_path() -> None:
    """torch runs ``ninja``: put the PyPI package's executable on PATH when the environment's
    ``bin`` folder is not (a venv's python run without activating the venv)."""
    if shutil.which("ninja"):
        return
    try:
        import ninja

        bin_dir = str(ninja.BIN_DIR)
    except (ImportError, AttributeError):
        raise NativeBuildError("ninja not found (neither on PATH nor the ninja package)") \
            from None
    os.environ["PATH"] = bin_dir + os.pathsep + os.environ.get("PATH", "")


def fallback_warning(backend: str, what: str) -> str:
    """The one warning of a caller that falls back to PyTorch because ``backend`` ("cpu" or
    "cuda") did not build: the cause, the cost and the fix."""
    error = build_error(backend) or "not built"
    if "ninja" in error.lower():
        fix = "pip install ninja (a dependency of hlc-bench)"
    elif "compiler" in error:
        fix = "install a C++ compiler (e.g. apt-get install g++) or set CXX"
    elif backend == "cuda":
        fix = "install the CUDA toolkit (nvcc) matching torch's CUDA build"
    else:
        fix = "the build error above (README, Rendering backends)"
    return (f"{what}: native {backend.upper()} backend unavailable ({error}); using the "
            f"pure-PyTorch backend, about 20x slower. Fix: {fix}")


def load_cpu() -> None:
    """Build (first call, ~15-30 s) or load the cached CPU extension; raise NativeBuildError."""
    _load(_CPU)


def load_cuda() -> None:
    """Build or load the CUDA extension (needs a CUDA torch and nvcc); raise NativeBuildError."""
    _load(_CUDA)


def cpu_available() -> bool:
    """True when the CPU extension is (or can be) loaded; builds it on first call."""
    try:
        load_cpu()
    except NativeBuildError:
        return False
    return True


def cuda_available() -> bool:
    """True when the CUDA extension is (or can be) loaded; builds it on first call."""
    try:
        load_cuda()
    except NativeBuildError:
        return False
    return True


def build_error(backend: str = "cpu") -> str | None:
    """The reason of the last failed build of ``backend`` ("cpu" or "cuda"), or None."""
    return (_CPU if backend == "cpu" else _CUDA).error
