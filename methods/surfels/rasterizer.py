"""Differentiable surfel (2-D Gaussian) rasterizer for affine satellite cameras (front-end).

* :func:`project_surfels` -- surfels to their per-view affine ray-splat maps (PyTorch, autograd;
  the rule is :mod:`methods.surfels.raster_torch`'s docstring and docs/surfels.md);
* :func:`rasterize_surfels` -- front-to-back compositing of colour, opacity, altitude, normal and
  the depth distortion, on a backend: ``"torch"`` (the reference, any dtype and device), ``"cpu"``
  (C++/OpenMP, float32, csrc/surfel_cpu.cpp), ``"auto"`` (the CPU one for float32 CPU tensors
  when the extension builds, else torch with one warning; torch for float64). The CUDA kernels
  (csrc/surfel_cuda.cu) are compiled by the nvcc test only: there is no CUDA op yet, so CUDA
  tensors run the torch reference;
* :func:`render_surfels` -- both in one call.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from methods.eogs.rasterizer import _check_shape, _check_size, _checked_background
from methods.native import backends

from .raster_torch import SurfelProjection, project_surfels as _project_torch
from .raster_torch import rasterize_surfels_torch

__all__ = ["SurfelRaster", "SurfelProjection", "project_surfels", "rasterize_surfels",
           "render_surfels", "BACKENDS"]

BACKENDS = ("auto", "torch", "cpu")


@dataclass
class SurfelRaster:
    features: Tensor  # [H, W, C] sum_i w_i f_i + T_final background
    opacity: Tensor  # [H, W] sum_i w_i
    altitude: Tensor  # [H, W] sum_i w_i a_i (metres, unnormalised)
    normal: Tensor  # [H, W, 3] sum_i w_i n_i (world, facing the viewer, unnormalised)
    distortion: Tensor  # [H, W] sum_i w_i sum_{j<i} w_j (m_i - m_j)^2
    pairs: Tensor | None = None  # int64 scalar: contributing (surfel, pixel) pairs

    def expected_altitude(self, background: float, eps: float = 1e-6) -> Tensor:
        """2DGS's expected depth as an altitude, ``sum w a / sum w`` (its ``render_depth_expected``),
        with ``background`` as an ``eps``-weight prior so that empty pixels read it."""
        return (self.altitude + eps * background) / (self.opacity + eps)


def project_surfels(means: Tensor, log_scales: Tensor, quats: Tensor, A: Tensor, b: Tensor,
                    width: int, height: int) -> SurfelProjection:
    """Checked :func:`methods.surfels.raster_torch.project_surfels`: means [N, 3], log_scales
    [N, 2] (the two tangent scales), quats [N, 4] (w, x, y, z), camera A [3, 3], b [3]."""
    fn = "project_surfels"
    width, height = _check_size(width, height, fn)
    _check_shape(means, "means", (None, 3), fn)
    N = means.shape[0]
    _check_shape(log_scales, "log_scales", (N, 2), fn)
    _check_shape(quats, "quats", (N, 4), fn)
    _check_shape(A, "A", (3, 3), fn)
    _check_shape(b, "b", (3,), fn)
    if not means.dtype.is_floating_point:
        raise ValueError(f"{fn}: means must be floating point, got {means.dtype}")
    return _project_torch(means, log_scales.to(means), quats.to(means), A, b, width, height)


def rasterize_surfels(proj: SurfelProjection, opacities: Tensor, features: Tensor, width: int,
                      height: int, background: Tensor | None = None, depth_offset: float = 0.0,
                      depth_scale: float = 1.0, backend: str = "auto") -> SurfelRaster:
    """Composite the projected surfels front to back (rule: raster_torch's docstring).

    opacities [N] in (0, 1), features [N, C], background [C] (None: zeros); the distortion's
    normalised depth is ``m = (a - depth_offset) depth_scale``. Differentiable w.r.t. every
    tensor of ``proj``, opacities, features and background."""
    fn = "rasterize_surfels"
    width, height = _check_size(width, height, fn)
    if not isinstance(proj, SurfelProjection):
        raise TypeError(f"{fn}: proj must be a SurfelProjection, got {type(proj).__name__}")
    _check_shape(proj.center, "center", (None, 2), fn)
    N = proj.center.shape[0]
    _check_shape(proj.binv, "binv", (N, 4), fn)
    _check_shape(proj.plane, "plane", (N, 3), fn)
    _check_shape(proj.normals, "normals", (N, 3), fn)
    _check_shape(opacities, "opacities", (N,), fn)
    _check_shape(features, "features", (N, None), fn)
    C = features.shape[1]
    if C < 1:
        raise ValueError(f"{fn}: features needs at least one channel, got shape "
                         f"{list(features.shape)}")
    dtype, device = proj.center.dtype, proj.center.device
    tensors = (("binv", proj.binv), ("plane", proj.plane), ("normals", proj.normals),
               ("opacities", opacities), ("features", features))
    for name, t in tensors:
        if t.dtype != dtype or t.device != device:
            raise ValueError(f"{fn}: {name} is {t.dtype} on {t.device}, center is {dtype} on "
                             f"{device}")
    background = _checked_background(background, C, dtype, device, fn)
    for name, v in (("depth_offset", depth_offset), ("depth_scale", depth_scale)):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not abs(v) < float("inf"):
            raise ValueError(f"{fn}: {name} must be a finite number, got {v!r}")
    with torch.no_grad():
        for name, t in (("center", proj.center),) + tensors + (("background", background),):
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{fn}: {name} has non-finite values")
    native_ok = device.type == "cpu" and dtype == torch.float32
    chosen = backends.resolve(backend, BACKENDS, "cpu", native_ok, fn, "float32 CPU tensors",
                              f"{dtype} on {device}")
    args = (proj.center, proj.binv, proj.plane, proj.normals, opacities, features)
    if chosen == "cpu":
        from methods.native.surfel_ops import rasterize_surfels_cpu

        out = rasterize_surfels_cpu(*args, width, height, background, float(depth_offset),
                                    float(depth_scale))
    else:
        out = rasterize_surfels_torch(*args, width, height, background, float(depth_offset),
                                      float(depth_scale))
    return SurfelRaster(*out)


def render_surfels(means: Tensor, log_scales: Tensor, quats: Tensor, opacities: Tensor,
                   features: Tensor, A: Tensor, b: Tensor, width: int, height: int,
                   background: Tensor | None = None, depth_offset: float = 0.0,
                   depth_scale: float = 1.0,
                   backend: str = "auto") -> tuple[SurfelRaster, SurfelProjection]:
    """:func:`project_surfels` then :func:`rasterize_surfels`."""
    proj = project_surfels(means, log_scales, quats, A, b, width, height)
    return (rasterize_surfels(proj, opacities, features, width, height, background,
                              depth_offset, depth_scale, backend), proj)
