"""Differentiable Gaussian rasterizer for affine satellite cameras (public front-end).

EOGS's renderer is vanilla 3DGS with an affine projection (docs/eogs.md section 3.2):

* ``project_gaussians``: 3-D Gaussians -> 2-D means (pixels), conics, altitude sort key, radii;
* ``rasterize``: front-to-back compositing of C-channel features by decreasing altitude, with
  accumulated opacity and, optionally, each pixel's first K contributors (HLC-GS section 3.2);
* ``render``: both in one call;
* ``contributor_weights``: per-contributor alpha, transmittance, weight and altitude recomputed
  from the contributor ids as a differentiable op (native CPU for float32, else PyTorch), so
  height-layer statistics are plain autograd code.

The compositing rule (power <= 4.5 ellipse test, alpha = min(0.99, o exp(-power)) >= 1/255,
stop before T < 1e-4) is stated once in ``raster_torch``'s docstring and implemented once per
language (raster_torch.py, csrc/gauss_math.h). Backends: ``"torch"`` (pure PyTorch reference,
any device and dtype), ``"cpu"`` (C++/OpenMP, float32), ``"cuda"`` (CUDA kernels, float32),
``"auto"`` (the native backend of the tensors' device when its extension builds, else torch
with one warning; torch for float64).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, NamedTuple

import torch
from torch import Tensor

from methods.native import backends, raster_ops

from .raster_torch import contributor_weights as contributor_weights_torch
from .raster_torch import rasterize_torch

__all__ = ["Projection", "RasterResult", "project_gaussians", "rasterize", "render",
           "contributor_weights", "quat_to_rotmat", "BACKENDS"]

BACKENDS = ("auto", "torch", "cpu", "cuda")
COV2D_DILATION = 0.3  # docs/eogs.md 3.2 item 3 (vanilla 3DGS low-pass); csrc/gauss_math.h's too


@dataclass
class Projection:
    """2-D footprint of N Gaussians in one affine view (all differentiable but ``radii``)."""

    means2d: Tensor  # [N, 2] continuous pixel coords (x, y); pixel k's centre at k + 0.5
    conics: Tensor  # [N, 3] (a, b, c) of the inverse 2-D covariance
    altitude: Tensor  # [N] a = (A mean + b)[2], metres; front to back = decreasing altitude
    radii: Tensor  # [N] int32, ceil(3 sqrt(lambda_max)) px, 0 = culled


TILE = 16  # the native rasterizers' tile side, in pixels


class Contributors(NamedTuple):
    """The one type of a render's listed contributors at the front-end, in the [..., K] form of
    the layer statistics: ``alpha``, ``omega``, ``h`` [..., K] front to back (0 past a pixel's
    count), ``count`` [...] int64 valid entries, pixels in some order over the leading
    dimensions; ``to_image`` puts a per-pixel [...] tensor in image order [H, W]. The pixel
    order is the backend's business: image order [H, W] from :func:`contributor_weights`, tile
    order [tiles, 256] from the native CPU render (which the layer walk reads in place)."""

    alpha: Tensor
    omega: Tensor
    h: Tensor
    count: Tensor
    to_image: Callable[[Tensor], Tensor]


@dataclass
class RasterResult:
    features: Tensor  # [H, W, C] sum_i w_i f_i + T_final background
    opacity: Tensor  # [H, W] sum_i w_i = 1 - T_final
    # [H, W, K] int64 ids in compositing order, -1 padded (None: K = 0, or the native CPU render
    # asked for no ids, see rasterize)
    contributors: Tensor | None = None
    num_contributors: Tensor | None = None  # [H, W] int32 valid entries (<= K)
    pairs: Tensor | None = None  # int64 scalar: contributing (Gaussian, pixel) pairs
    # the listed contributors' alpha, omega and h as composited (native CPU backend only): what
    # contributor_weights computes, omega and h differentiable through the render's own backward
    # (alpha detached), in tile order
    listed: Contributors | None = None


def tiles_to_image(height: int, width: int, x: Tensor) -> Tensor:
    """A per-lane tensor [tiles, 256, ...] (or [tiles * 256, ...]) of the native CPU render in
    image order [H, W, ...]: pixel (x, y) is lane (y % 16) * 16 + x % 16 of tile
    (y // 16) * tiles_x + x // 16, tiles covering the image row-major."""
    th, tw = -(-height // TILE), -(-width // TILE)
    per_tile = x.dim() >= 2 and x.shape[:2] == (th * tw, TILE * TILE)
    rest = x.shape[2:] if per_tile else x.shape[1:]
    x = x.reshape(th, tw, TILE, TILE, *rest).transpose(1, 2)
    return x.reshape(th * TILE, tw * TILE, *rest)[:height, :width]


def _tile_contributors(alpha: Tensor, omega: Tensor, h: Tensor, count: Tensor, height: int,
                       width: int) -> Contributors:
    """The native CPU render's lists ([tiles, K, 256] blocks, [tiles, 256] counts) as
    :class:`Contributors` [tiles, 256, K] views of them."""
    return Contributors(alpha.transpose(1, 2), omega.transpose(1, 2), h.transpose(1, 2), count,
                        functools.partial(tiles_to_image, height, width))


def _check_size(width, height, fn: str) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{fn}: {name} must be a positive int, got {v!r}")
    return int(width), int(height)


def _check_shape(t, name: str, shape: tuple, fn: str) -> None:
    """``shape`` entries: int (exact) or None (any)."""
    if not isinstance(t, Tensor):
        raise TypeError(f"{fn}: {name} must be a torch.Tensor, got {type(t).__name__}")
    ok = t.dim() == len(shape) and all(s is None or t.shape[i] == s for i, s in enumerate(shape))
    if not ok:
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{fn}: {name} must have shape {want}, got {list(t.shape)}")


def _checked_background(background: Tensor | None, channels: int, dtype, device,
                        fn: str) -> Tensor:
    """A render's background [channels] on the features' dtype and device (None: zeros)."""
    if background is None:
        return torch.zeros(channels, dtype=dtype, device=device)
    _check_shape(background, "background", (channels,), fn)
    return background.to(dtype=dtype, device=device)


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices [N, 3, 3] of quaternions (w, x, y, z), normalised here."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).view(-1, 3, 3)


def project_gaussians(means: Tensor, log_scales: Tensor | None, quats: Tensor | None, A: Tensor,
                      b: Tensor, width: int, height: int, covariances: Tensor | None = None,
                      backend: str = "auto") -> Projection:
    """Project 3-D Gaussians through the affine camera (u, v, a) = A x + b (docs/eogs.md 3.2).

    means [N, 3] world; log_scales [N, 3]; quats [N, 4] (w, x, y, z); A [3, 3], b [3]. The
    2-D covariance is the top-left 2 x 2 of J A Sigma A^T J, J = diag(W/2, H/2, 1), plus 0.3 on
    the diagonal, with Sigma = R S S^T R^T or ``covariances`` [N, 3, 3] when given (then
    log_scales and quats are ignored). Pixel coordinates x = (u + 1) W / 2, y = (v + 1) H / 2
    (pixel k's centre at k + 0.5, methods/scene.py). A Gaussian is culled (radius 0, zero conic)
    when its 2-D covariance is not positive definite or its radius square misses the image.
    Everything but the radii is differentiable.

    ``backend``: "auto" runs the native projection of the tensors' device (C++/OpenMP on the
    CPU, the CUDA kernel on a GPU; gauss_math.h's project_one for both) for float32 inputs given
    as log_scales/quats when its extension builds and the camera needs no gradient, else this
    PyTorch code; "torch" forces the PyTorch code, "cpu" / "cuda" insist on the native one.
    """
    fn = "project_gaussians"
    width, height = _check_size(width, height, fn)
    _check_shape(means, "means", (None, 3), fn)
    N = means.shape[0]
    _check_shape(A, "A", (3, 3), fn)
    _check_shape(b, "b", (3,), fn)
    A = A.to(means)
    b = b.to(means)
    if covariances is None:
        if log_scales is None or quats is None:
            raise ValueError(f"{fn}: give log_scales and quats, or covariances")
        _check_shape(log_scales, "log_scales", (N, 3), fn)
        _check_shape(quats, "quats", (N, 4), fn)
    native_ok = (means.dtype == torch.float32 and means.device.type in ("cpu", "cuda")
                 and covariances is None and not (A.requires_grad or b.requires_grad))
    native = "cuda" if means.is_cuda else "cpu"
    if backends.resolve(backend, BACKENDS, native, native_ok, fn,
                        "float32 means with log_scales/quats and a camera without gradient",
                        f"{means.dtype} on {means.device}") != "torch":
        m2, conics, alt, radii = raster_ops.project_native(
            means, log_scales.to(means), quats.to(means), A, b, width, height)
        return Projection(m2, conics, alt, radii)
    uva = means @ A.T + b
    x = (uva[:, 0] + 1.0) * (width / 2.0)
    y = (uva[:, 1] + 1.0) * (height / 2.0)
    M = A[:2] * torch.tensor([width / 2.0, height / 2.0], dtype=means.dtype,
                             device=means.device)[:, None]  # top two rows of J A
    if covariances is None:
        L = (M @ quat_to_rotmat(quats.to(means))) * torch.exp(log_scales.to(means))[:, None, :]
        sxx = (L[:, 0] * L[:, 0]).sum(-1)
        sxy = (L[:, 0] * L[:, 1]).sum(-1)
        syy = (L[:, 1] * L[:, 1]).sum(-1)
    else:
        _check_shape(covariances, "covariances", (N, 3, 3), fn)
        S = M @ covariances.to(means) @ M.T
        sxx, sxy, syy = S[:, 0, 0], 0.5 * (S[:, 0, 1] + S[:, 1, 0]), S[:, 1, 1]
    sxx = sxx + COV2D_DILATION
    syy = syy + COV2D_DILATION
    det = sxx * syy - sxy * sxy
    ok = (det > 0) & (sxx > 0) & torch.isfinite(det)
    det_safe = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([syy, -sxy, sxx], -1) / det_safe[:, None] * ok[:, None]
    with torch.no_grad():
        mid = 0.5 * (sxx + syy)
        lam = mid + torch.sqrt((mid * mid - det).clamp(min=0))
        r = torch.ceil(3.0 * torch.sqrt(lam.clamp(min=0)))
        inside = (x + r > 0) & (x - r < width) & (y + r > 0) & (y - r < height)
        radii = torch.where(ok & inside & torch.isfinite(r), r, torch.zeros_like(r))
        radii = radii.clamp(max=2**30).to(torch.int32)
    return Projection(torch.stack([x, y], -1), conics, uva[:, 2], radii)


def _resolve_backend(backend: str, device: torch.device, dtype: torch.dtype) -> str:
    """:func:`methods.native.backends.resolve` for a render on ``device`` in ``dtype``."""
    native = "cuda" if device.type == "cuda" else "cpu"
    native_ok = device.type in ("cpu", "cuda") and dtype == torch.float32
    return backends.resolve(backend, BACKENDS, native, native_ok, "rasterize",
                            f"float32 {backend.upper()} tensors", f"{dtype} on {device}")


def rasterize(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
              altitude: Tensor, width: int, height: int, background: Tensor | None = None,
              num_contributors: int = 0, backend: str = "auto",
              contributor_ids: bool = True) -> RasterResult:
    """Composite N 2-D Gaussians front to back by decreasing ``altitude`` (docs/eogs.md 3.2, 3.3).

    means2d [N, 2] pixels, conics [N, 3], opacities [N] in (0, 1) (already sigmoid-ed),
    features [N, C] (any C), altitude [N] sort key, background [C] (None: zeros). The rule is
    in raster_torch's docstring. ``num_contributors`` K > 0 also returns each pixel's first K
    contributors. Differentiable w.r.t. means2d, conics, opacities, features and background.
    ``contributor_ids=False`` lets a backend that keeps the listed weights (native CPU) skip the
    [H, W, K] id lists (``contributors`` is then None; :func:`listed_contributors` needs only
    one of the two); the others return the ids regardless.
    """
    fn = "rasterize"
    width, height = _check_size(width, height, fn)
    _check_shape(means2d, "means2d", (None, 2), fn)
    N = means2d.shape[0]
    _check_shape(conics, "conics", (N, 3), fn)
    _check_shape(opacities, "opacities", (N,), fn)
    _check_shape(features, "features", (N, None), fn)
    _check_shape(altitude, "altitude", (N,), fn)
    C = features.shape[1]
    if C < 1:
        raise ValueError(f"{fn}: features needs at least one channel, got shape "
                         f"{list(features.shape)}")
    dtype, device = means2d.dtype, means2d.device
    if not dtype.is_floating_point:
        raise ValueError(f"{fn}: means2d must be floating point, got {dtype}")
    for name, t in (("conics", conics), ("opacities", opacities), ("features", features),
                    ("altitude", altitude)):
        if t.dtype != dtype or t.device != device:
            raise ValueError(f"{fn}: {name} is {t.dtype} on {t.device}, means2d is {dtype} on "
                             f"{device}")
    background = _checked_background(background, C, dtype, device, fn)
    if isinstance(num_contributors, bool) or not isinstance(num_contributors, int) \
            or num_contributors < 0:
        raise ValueError(f"{fn}: num_contributors must be an int >= 0, got {num_contributors!r}")
    if not bool(torch.isfinite(background).all()):
        raise ValueError(f"{fn}: background has non-finite values")
    chosen = _resolve_backend(backend, device, dtype)
    # (the native backends check finiteness while binning, with a ValueError naming the input)
    if chosen == "cpu":
        out = raster_ops.rasterize_cpu(means2d, conics, opacities, features, altitude, width,
                                          height, background, num_contributors, contributor_ids)
    elif chosen == "cuda":
        out = raster_ops.rasterize_cuda(means2d, conics, opacities, features, altitude, width,
                                           height, background, num_contributors)
    else:
        with torch.no_grad():
            for name, t in (("means2d", means2d), ("conics", conics), ("opacities", opacities),
                            ("features", features), ("altitude", altitude)):
                if not bool(torch.isfinite(t).all()):
                    raise ValueError(f"{fn}: {name} has non-finite values")
        out = rasterize_torch(means2d, conics, opacities, features, altitude, width, height,
                              background, num_contributors)
    features, opacity, contrib, ncontrib, pairs, *listed = out
    listed = _tile_contributors(*listed[0], height, width) if listed and listed[0] else None
    return RasterResult(features, opacity, contrib, ncontrib, pairs, listed)


def contributor_weights(contributors: Tensor, means2d: Tensor, conics: Tensor,
                        opacities: Tensor, altitude: Tensor, backend: str = "auto"):
    """Per-contributor alpha_i(u), T_i(u), omega_i(u) = alpha_i T_i and altitude h_i, [H, W, K]
    (HLC-GS section 3.2; the rule and semantics of ``raster_torch.contributor_weights``: ids in
    compositing order, -1 padding gives zeros, gradients to means2d, conics, opacities and
    altitude).

    ``contributors`` [H, W, K] int64 (or int32) as returned by ``rasterize(...,
    num_contributors=K)``. ``backend``: "auto" takes the native CPU op for float32 CPU inputs when
    the extension builds (its outputs are [H, W, K] views of entry-major storage), else the
    PyTorch reference (float64, other devices); "torch" or "cpu" force one. The native CPU
    render's ``RasterResult.listed`` holds the same tensors already (see
    :func:`listed_contributors`).
    """
    fn = "contributor_weights"
    if not isinstance(contributors, Tensor) or contributors.dim() != 3 or \
            contributors.dtype not in (torch.int64, torch.int32):
        raise ValueError(f"{fn}: contributors must be an int64/int32 [H, W, K] tensor, got "
                         f"{getattr(contributors, 'dtype', type(contributors).__name__)} "
                         f"{tuple(getattr(contributors, 'shape', ()))}")
    _check_shape(means2d, "means2d", (None, 2), fn)
    N = means2d.shape[0]
    _check_shape(conics, "conics", (N, 3), fn)
    _check_shape(opacities, "opacities", (N,), fn)
    _check_shape(altitude, "altitude", (N,), fn)
    tensors = (means2d, conics, opacities, altitude)
    native_ok = all(t.dtype == torch.float32 and t.device.type == "cpu" for t in tensors) \
        and contributors.device.type == "cpu"
    if backends.resolve(backend, ("auto", "torch", "cpu"), "cpu", native_ok, fn,
                        "float32 CPU tensors", f"{means2d.dtype} on {means2d.device}") == "cpu":
        return raster_ops.contributor_weights_cpu(contributors, *tensors)
    if contributors.dtype != torch.int64:
        contributors = contributors.long()
    return contributor_weights_torch(contributors, *tensors)


def render(means: Tensor, log_scales: Tensor, quats: Tensor, opacities: Tensor, features: Tensor,
           A: Tensor, b: Tensor, width: int, height: int, background: Tensor | None = None,
           num_contributors: int = 0, backend: str = "auto",
           covariances: Tensor | None = None) -> tuple[RasterResult, Projection]:
    """``project_gaussians`` then ``rasterize`` with the projected altitude as sort key."""
    proj = project_gaussians(means, log_scales, quats, A, b, width, height, covariances,
                             backend)
    res = rasterize(proj.means2d, proj.conics, opacities, features, proj.altitude, width, height,
                    background, num_contributors, backend)
    return res, proj


def listed_contributors(result: RasterResult, means2d: Tensor, conics: Tensor,
                        opacities: Tensor, altitude: Tensor) -> Contributors:
    """The listed contributors of a render made with ``num_contributors > 0`` and the inputs it
    was made from: the render's own ``listed`` tensors where the backend kept them (native CPU,
    tile order; omega and h differentiate through the render's backward, no second pass over the
    lists), else :func:`contributor_weights` of its ids (image order)."""
    if result.listed is not None:
        return result.listed
    if result.contributors is None:
        raise ValueError("listed_contributors: the render has no contributor lists "
                         "(rasterize with num_contributors > 0)")
    alpha, _, omega, h = contributor_weights(result.contributors, means2d, conics, opacities,
                                             altitude)
    return Contributors(alpha, omega, h, result.num_contributors.to(torch.int64), lambda x: x)


def listed_weights(result: RasterResult, means2d: Tensor, conics: Tensor, opacities: Tensor,
                   altitude: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(alpha, omega, h) [H, W, K] in image order: :func:`listed_contributors` as images."""
    c = listed_contributors(result, means2d, conics, opacities, altitude)
    return c.to_image(c.alpha), c.to_image(c.omega), c.to_image(c.h)
