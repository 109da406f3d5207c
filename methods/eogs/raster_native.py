"""JIT build of the C++/OpenMP rasterizer (csrc/raster_cpu.cpp) and its autograd glue.

The extension is built on first use with ``torch.utils.cpp_extension.load`` (light ATen headers,
``TORCH_LIBRARY`` ops, no pybind module) and cached in ``<repo>/.cache/torch_ext`` (git-ignored),
or in ``$HLCBENCH_CACHE/torch_ext`` when that variable is set. A rebuild happens when the
sources, the flags, torch, Python or the CPU model change. Sources are found with
``importlib.resources.files("csrc")``.
"""
from __future__ import annotations

import hashlib
import importlib.resources
import os
import platform
import shutil
import sys
import threading
from pathlib import Path

import torch
from torch import Tensor

_NAME = "hlc_raster_cpu"
_SOURCES = ("raster_cpu.cpp", "gauss_math.h")
# -fno-trapping-math lets g++ if-convert (vectorise) the per-row loops; no code relies on FP traps.
_CFLAGS = ["-O3", "-march=native", "-fno-trapping-math", "-fopenmp"]
_LDFLAGS = ["-fopenmp"]

_lock = threading.Lock()
_state: dict = {"loaded": False, "error": None}


class NativeBuildError(RuntimeError):
    """The native backend could not be built or loaded (no compiler, compile error, ...)."""


def cache_root() -> Path:
    """Folder of JIT builds: ``$HLCBENCH_CACHE/torch_ext`` or ``<repo>/.cache/torch_ext``."""
    env = os.environ.get("HLCBENCH_CACHE")
    base = Path(env) if env else Path(__file__).resolve().parents[2] / ".cache"
    return base / "torch_ext"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _build_tag(source_dir: Path) -> str:
    h = hashlib.sha256()
    for part in (torch.__version__, sys.version, _cpu_model(), " ".join(_CFLAGS + _LDFLAGS)):
        h.update(part.encode())
    for name in _SOURCES:
        h.update((source_dir / name).read_bytes())
    return h.hexdigest()[:16]


def load_cpu() -> None:
    """Build (first call, ~15 s) or load the cached CPU extension; raise NativeBuildError."""
    with _lock:
        if _state["loaded"]:
            return
        if _state["error"] is not None:
            raise NativeBuildError(_state["error"])
        try:
            _build()
        except Exception as exc:  # noqa: BLE001 - any build failure means "no native backend"
            msg = str(exc).strip().splitlines()
            _state["error"] = msg[-1] if msg else type(exc).__name__
            if isinstance(exc, NativeBuildError):
                raise
            raise NativeBuildError(_state["error"]) from exc
        _state["loaded"] = True


def _build() -> None:
    from torch.utils import cpp_extension

    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise NativeBuildError(f"no C++ compiler found (looked for {cxx!r} on PATH)")
    with importlib.resources.as_file(importlib.resources.files("csrc")) as src:
        src = Path(src)
        missing = [n for n in _SOURCES if not (src / n).is_file()]
        if missing:
            raise NativeBuildError(f"csrc is missing {', '.join(missing)} (looked in {src})")
        build_dir = cache_root() / f"{_NAME}-{_build_tag(src)}"
        build_dir.mkdir(parents=True, exist_ok=True)
        cpp_extension.load(
            name=_NAME,
            sources=[str(src / "raster_cpu.cpp")],
            extra_cflags=_CFLAGS,
            extra_ldflags=_LDFLAGS,
            extra_include_paths=[str(src)],
            build_directory=str(build_dir),
            is_python_module=False,
            verbose=False,
        )


def cpu_available() -> bool:
    """True when the CPU extension is (or can be) loaded; builds it on first call."""
    try:
        load_cpu()
    except NativeBuildError:
        return False
    return True


def build_error() -> str | None:
    """The reason of the last failed build, or None."""
    return _state["error"]


class _RasterizeCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, background, altitude, width, height,
                num_contributors):
        (out, opacity, T_final, last, contrib, ncontrib, stats, recs, order, feats_sorted,
         offsets, ids) = torch.ops.hlc_raster.forward(means2d, conics, opacities, features,
                                                      altitude, background, width, height,
                                                      num_contributors)
        ctx.save_for_backward(recs, order, feats_sorted, offsets, ids, T_final, last, background)
        ctx.num_gaussians = means2d.shape[0]
        ctx.mark_non_differentiable(contrib, ncontrib, stats)
        return out, opacity, contrib, ncontrib, stats

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out, g_opacity, *_):
        recs, order, feats_sorted, offsets, ids, T_final, last, background = ctx.saved_tensors
        g_out = g_out.to(torch.float32).contiguous()
        g_opacity = g_opacity.to(torch.float32).contiguous()
        grads = [None] * 4
        if any(ctx.needs_input_grad[:4]):
            grads = list(torch.ops.hlc_raster.backward(
                recs, order, feats_sorted, offsets, ids, T_final, last, g_out, g_opacity,
                background, ctx.num_gaussians))
            grads = [g if need else None for g, need in zip(grads, ctx.needs_input_grad[:4])]
        g_bg = None
        if ctx.needs_input_grad[4]:  # d/d background of T_final * background
            g_bg = (T_final.unsqueeze(-1) * g_out).sum((0, 1))
        return (*grads, g_bg, None, None, None, None)


def rasterize_cpu(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                  altitude: Tensor, width: int, height: int, background: Tensor,
                  num_contributors: int = 0):
    """Native CPU rasterisation; same returns as ``raster_torch.rasterize_torch``.

    Inputs must be float32 CPU tensors (the front-end in rasterizer.py checks and converts).
    """
    load_cpu()
    try:
        out, opacity, contrib, ncontrib, stats = _RasterizeCPU.apply(
            means2d.contiguous(), conics.contiguous(), opacities.contiguous(),
            features.contiguous(), background.contiguous(), altitude.contiguous(), int(width),
            int(height), int(num_contributors))
    except RuntimeError as exc:  # the kernel's input checks: one clean line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        if first.startswith("rasterize: "):
            raise ValueError(first) from None
        raise
    if num_contributors <= 0:
        contrib = ncontrib = None
    return out, opacity, contrib, ncontrib, stats[0]
