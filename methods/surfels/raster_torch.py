"""Pure-PyTorch surfel (2-D Gaussian) rasterizer for the affine camera: the specification and
test oracle of the native backends (csrc/surfel_math.h), and their fallback.

The rule (docs/surfels.md; every backend implements exactly this):

* A surfel (2DGS paper eq. 4) is a disk ``P(s, t) = p + s s_u t_u + t s_v t_v`` with centre
  ``p``, tangent axes ``t_u, t_v`` (the first two columns of its rotation), scales ``s_u, s_v``
  and normal ``t_w = t_u x t_v``; its Gaussian is ``G(s, t) = exp(-(s^2 + t^2) / 2)`` (eq. 6).
* Through the affine camera in pixel units, ``(x, y, a) = J (A x_w + b) + (W/2, H/2, 0)``, the
  surfel maps to ``q + s e_u + t e_v`` with ``q`` the projected centre and ``e_u = s_u J A t_u``,
  ``e_v = s_v J A t_v``. The view ray of pixel centre ``(x, y)`` is the line of constant
  ``(x, y)`` along the altitude axis, so its intersection with the surfel's plane (2DGS's
  ray-splat intersection, eqs. 8-10, whose homogeneous division is trivial for an affine camera)
  is the solution of the 2 x 2 system ``[e_u e_v]_xy (s, t) = (x, y) - q_xy``:
  ``(s, t) = B^-1 d``, an affine function of the pixel. ``B^-1`` (``binv``, row-major) is what
  :func:`project_surfels` hands the rasterizer. The intersection's altitude is
  ``a = q_a + s e_u,a + t e_v,a`` (``plane = (q_a, e_u,a, e_v,a)``).
* Low-pass filter (eq. 11, 2DGS's FilterInvSquare = 2): ``rho = min(s^2 + t^2, 2 |d|^2)`` with
  ``d`` the pixel offset from the projected centre, i.e. the larger of the surfel's Gaussian and a
  screen Gaussian of standard deviation sqrt(2)/2 px. Where the filter wins (the surfel is thinner
  than a pixel there: a view near edge-on) the pair's altitude is the centre's ``q_a`` -- 2DGS's
  own commented alternative (forward.cu: "if a point is too small, its depth is not reliable"),
  taken here because the plane's extrapolation outside the disk is unbounded (docs/surfels.md).
* Cut-offs as the 3-D rasterizer (methods/eogs/raster_torch.py): alpha = min(0.99, o exp(-rho /
  2)); a pair contributes iff rho / 2 <= 4.5 and alpha >= 1/255; front to back by decreasing
  centre altitude ``q_a`` (ties: lower index first); a pixel stops before the pair that would
  bring its transmittance below 1e-4. A surfel whose ``B`` is singular (edge-on) is culled.
* Outputs per pixel, with w_i = alpha_i T_i: ``features`` sum w_i f_i + T_N bg;
  ``opacity`` sum w_i; ``altitude`` sum w_i a_i (unnormalised: divide by opacity for 2DGS's
  expected depth); ``normal`` sum w_i n_i with n_i the world unit normal facing the viewer
  (2DGS's rendered normal, eq. 14); ``distortion`` sum_i w_i sum_{j<i} w_j (m_i - m_j)^2 with
  m = (a - depth_offset) depth_scale (eq. 13 as 2DGS's CUDA code computes it: squared
  differences of the normalised depth, by running sums, 2DGS appendix).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from methods.eogs.raster_torch import (ALPHA_MAX, ALPHA_MIN, POWER_MAX, T_EPS, box_pairs,
                                       pixel_segments, segment_exclusive, support_boxes)
from methods.eogs.rasterizer import quat_to_rotmat

FILTER_INV_SQUARE = 2.0  # 2DGS (diff-surfel-rasterization auxiliary.h): sigma = sqrt(2)/2 px
# B = [e_u e_v]_xy is treated as singular (the surfel culled) below this |det B| relative to
# |e_u,xy|^2 + |e_v,xy|^2 (the sine of the angle between the projected axes, for equal scales)
DET_REL_EPS = 1e-6


@dataclass
class SurfelProjection:
    """N surfels in one affine view, in pixel units (all differentiable)."""

    center: Tensor  # [N, 2] projected centre (x, y), pixel k's centre at k + 0.5
    binv: Tensor  # [N, 4] B^-1 row-major: (s, t) = B^-1 (pixel - centre); zeros = culled
    plane: Tensor  # [N, 3] (q_a, e_u,a, e_v,a): a = q_a + s e_u,a + t e_v,a, metres
    normals: Tensor  # [N, 3] world unit normals facing the viewer

    @property
    def altitude(self) -> Tensor:
        """[N] centre altitude: the compositing sort key."""
        return self.plane[:, 0]


def project_surfels(means: Tensor, log_scales: Tensor, quats: Tensor, A: Tensor, b: Tensor,
                    width: int, height: int) -> SurfelProjection:
    """Surfels (means [N, 3], log_scales [N, 2], quats [N, 4]) through ``(u, v, a) = A x + b``
    for a ``width x height`` image: the per-surfel affine ray-splat maps of the module docstring
    (2DGS eqs. 4, 8-10 for the affine camera). Plain autograd code (gradients to the surfels and
    the camera)."""
    dt = means.dtype
    A, b = A.to(means), b.to(means)
    J = torch.tensor([width / 2.0, height / 2.0, 1.0], dtype=dt, device=means.device)
    M = A * J[:, None]  # J A
    c = b * J + torch.tensor([width / 2.0, height / 2.0, 0.0], dtype=dt, device=means.device)
    q = means @ M.T + c
    R = quat_to_rotmat(quats)
    s = torch.exp(log_scales)
    eu = s[:, :1] * (R[:, :, 0] @ M.T)
    ev = s[:, 1:2] * (R[:, :, 1] @ M.T)
    det = eu[:, 0] * ev[:, 1] - ev[:, 0] * eu[:, 1]
    with torch.no_grad():
        ok = det.abs() > DET_REL_EPS * ((eu[:, :2] ** 2).sum(1) + (ev[:, :2] ** 2).sum(1))
        ok &= torch.isfinite(det)
    det_safe = torch.where(ok, det, torch.ones_like(det))
    binv = torch.stack([ev[:, 1], -ev[:, 0], -eu[:, 1], eu[:, 0]], 1) / det_safe[:, None]
    binv = binv * ok[:, None]
    plane = torch.stack([q[:, 2], eu[:, 2], ev[:, 2]], 1)
    # the world direction toward the viewer: increasing altitude at fixed (u, v), A^-1 e_3
    with torch.no_grad():
        toward = torch.linalg.solve(A.detach(), torch.tensor([0.0, 0.0, 1.0], dtype=dt,
                                                             device=means.device))
    n = R[:, :, 2]
    with torch.no_grad():
        sign = torch.where((n @ toward) < 0, -1.0, 1.0).to(dt)
    return SurfelProjection(q[:, :2], binv, plane, n * sign[:, None])


def pair_eval(center: Tensor, binv: Tensor, plane: Tensor, opacities: Tensor, dx: Tensor,
              dy: Tensor):
    """Per-pair ``(alpha, rho, a)`` for pixel offsets ``(dx, dy)`` = pixel centre - centre
    (tensors already gathered per pair): the ray-splat intersection, the filter and the
    altitude of the module docstring (csrc/surfel_math.h's ``sf::eval`` is the same)."""
    s = binv[..., 0] * dx + binv[..., 1] * dy
    t = binv[..., 2] * dx + binv[..., 3] * dy
    rho3 = s * s + t * t
    rho2 = FILTER_INV_SQUARE * (dx * dx + dy * dy)
    surf = rho3 <= rho2
    rho = torch.where(surf, rho3, rho2)
    a = torch.where(surf, plane[..., 0] + plane[..., 1] * s + plane[..., 2] * t, plane[..., 0])
    alpha = (opacities * torch.exp(-0.5 * rho)).clamp(max=ALPHA_MAX)
    return alpha, rho, a


@torch.no_grad()
def surfel_boxes(center: Tensor, binv: Tensor, opacities: Tensor, width: int,
                 height: int) -> Tensor:
    """Inclusive pixel boxes [N, 4] (x0, x1, y0, y1; x1 < x0 when empty) of the pixels a surfel
    may reach: the union of the boxes of its 3-sigma ellipse (the conic B^-T B^-1) and of the
    filter's disk, each cut at min(4.5, ln(255 o)) (:func:`methods.eogs.raster_torch.support_boxes`;
    csrc/surfel_math.h mirrors it). Culled surfels (B^-1 = 0) get empty boxes."""
    b0, b1, b2, b3 = binv.double().unbind(1)
    conic = torch.stack([b0 * b0 + b2 * b2, b0 * b1 + b2 * b3, b1 * b1 + b3 * b3], 1)
    disk = torch.tensor([FILTER_INV_SQUARE, 0.0, FILTER_INV_SQUARE], dtype=torch.float64,
                        device=center.device).expand_as(conic)
    e = support_boxes(center, conic, opacities, width, height)
    f = support_boxes(center, disk, opacities, width, height)
    live = (b0 * b3 - b1 * b2) != 0
    ee, fe = e[:, 1] >= e[:, 0], f[:, 1] >= f[:, 0]
    big = torch.iinfo(torch.int64).max
    x0 = torch.minimum(torch.where(ee, e[:, 0], big), torch.where(fe, f[:, 0], big))
    y0 = torch.minimum(torch.where(ee, e[:, 2], big), torch.where(fe, f[:, 2], big))
    x1 = torch.maximum(torch.where(ee, e[:, 1], -1), torch.where(fe, f[:, 1], -1))
    y1 = torch.maximum(torch.where(ee, e[:, 3], -1), torch.where(fe, f[:, 3], -1))
    ok = live & (ee | fe)
    box = torch.stack([x0, x1, y0, y1], 1)
    box[~ok] = torch.tensor([0, -1, 0, -1], dtype=box.dtype, device=box.device)
    return box


def rasterize_surfels_torch(center: Tensor, binv: Tensor, plane: Tensor, normals: Tensor,
                            opacities: Tensor, features: Tensor, width: int, height: int,
                            background: Tensor, depth_offset: float = 0.0,
                            depth_scale: float = 1.0):
    """Reference rasterisation (the module docstring's rule) as packed (surfel, pixel) pairs.

    Returns ``(features [H, W, C], opacity, altitude, normal [H, W, 3], distortion, pairs)``;
    differentiable w.r.t. every input tensor (plain autograd)."""
    H, W = int(height), int(width)
    C = features.shape[1]
    dev, dt = center.device, center.dtype
    with torch.no_grad():
        box = surfel_boxes(center, binv, opacities, W, H)
        order = torch.argsort(plane[:, 0], descending=True, stable=True)
        gid, px, py = box_pairs(box, order)
        alpha, rho, _ = _pairs(center, binv, plane, opacities, gid, px, py)
        keep = (0.5 * rho <= POWER_MAX) & (alpha >= ALPHA_MIN)
        gid, pix, seg, start_idx, px, py = pixel_segments(gid[keep], (py * W + px)[keep], W)
    alpha, _, a = _pairs(center, binv, plane, opacities, gid, px, py)
    log1m = torch.log1p(-alpha).double()
    log_T = segment_exclusive(log1m, start_idx, seg)  # float64, as log1m
    with torch.no_grad():
        alive = (log_T + log1m) >= math.log(T_EPS)
    w = alpha * torch.exp(log_T).to(dt) * alive
    m = (a - depth_offset) * depth_scale
    # distortion: sum_i w_i (m_i^2 A_i + M2_i - 2 m_i M1_i), A, M1, M2 the sums over j < i
    A_ex = segment_exclusive(w, start_idx, seg)
    M1_ex = segment_exclusive(w * m, start_idx, seg)
    M2_ex = segment_exclusive(w * m * m, start_idx, seg)
    dist_pair = w * (m * m * A_ex + M2_ex - 2.0 * m * M1_ex)

    def acc(x):
        shape = (H * W,) + tuple(x.shape[1:])
        return torch.zeros(shape, dtype=x.dtype, device=dev).index_add(0, pix, x)

    opac = acc(w)
    out = acc(w[:, None] * features[gid]) + (1.0 - opac)[:, None] * background.to(dt)
    return (out.view(H, W, C), opac.view(H, W), acc(w * a).view(H, W),
            acc(w[:, None] * normals[gid]).view(H, W, 3), acc(dist_pair).view(H, W),
            alive.sum())


def _pairs(center, binv, plane, opacities, gid, px, py):
    dx = (px.to(center.dtype) + 0.5) - center[gid, 0]
    dy = (py.to(center.dtype) + 0.5) - center[gid, 1]
    return pair_eval(center[gid], binv[gid], plane[gid], opacities[gid], dx, dy)


def rasterize_surfels_per_pixel(center, binv, plane, normals, opacities, features, width,
                                height, background=None, depth_offset=0.0, depth_scale=1.0):
    """The rule as a literal per-pixel loop in float64 (tiny inputs): no boxes, no sorting
    tricks, the distortion as the explicit double sum. Returns the five per-pixel outputs."""
    c, bi, pl, nr, o, f = (t.detach().double().cpu() for t in (center, binv, plane, normals,
                                                               opacities, features))
    N, C = f.shape
    bg = torch.zeros(C, dtype=torch.float64) if background is None else \
        background.detach().double().cpu()
    order = torch.argsort(pl[:, 0], descending=True, stable=True).tolist()
    out = torch.zeros(height, width, C, dtype=torch.float64)
    opac = torch.zeros(height, width, dtype=torch.float64)
    alt = torch.zeros(height, width, dtype=torch.float64)
    nor = torch.zeros(height, width, 3, dtype=torch.float64)
    dist = torch.zeros(height, width, dtype=torch.float64)
    for y in range(height):
        for x in range(width):
            T, taken = 1.0, []
            for g in order:
                b0, b1, b2, b3 = (float(v) for v in bi[g])
                if b0 * b3 - b1 * b2 == 0.0:
                    continue
                dx, dy = x + 0.5 - float(c[g, 0]), y + 0.5 - float(c[g, 1])
                s, t = b0 * dx + b1 * dy, b2 * dx + b3 * dy
                rho3, rho2 = s * s + t * t, FILTER_INV_SQUARE * (dx * dx + dy * dy)
                if rho3 <= rho2:
                    rho, a = rho3, float(pl[g, 0] + pl[g, 1] * s + pl[g, 2] * t)
                else:
                    rho, a = rho2, float(pl[g, 0])
                alpha = min(ALPHA_MAX, float(o[g]) * math.exp(-0.5 * rho))
                if not (0.5 * rho <= POWER_MAX and alpha >= ALPHA_MIN):
                    continue
                if T * (1.0 - alpha) < T_EPS:
                    break
                w = alpha * T
                out[y, x] += w * f[g]
                opac[y, x] += w
                alt[y, x] += w * a
                nor[y, x] += w * nr[g]
                taken.append((w, (a - depth_offset) * depth_scale))
                T *= 1.0 - alpha
            out[y, x] += T * bg
            dist[y, x] = sum(wi * wj * (mi - mj) ** 2 for i, (wi, mi) in enumerate(taken)
                             for wj, mj in taken[:i])
    return out, opac, alt, nor, dist


def random_surfels(n: int, seed: int = 0, dtype=torch.float64, extent: float = 1.0,
                   scale=(0.03, 0.12), opacity=(0.1, 0.9), channels: int = 3):
    """Random surfels for tests and benchmarks: ``(means [n, 3] in [-extent, extent]^2 x
    [-0.3, 0.3] extent, log_scales [n, 2] log-uniform in ``scale``, quats [n, 4] random, opacity
    [n], features [n, C])``, deterministic in ``seed``."""
    g = torch.Generator().manual_seed(seed)

    def u(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    means = torch.stack([(2 * u(n) - 1) * extent, (2 * u(n) - 1) * extent,
                         (2 * u(n) - 1) * 0.3 * extent], 1)
    lo, hi = math.log(scale[0]), math.log(scale[1])
    log_scales = lo + (hi - lo) * u(n, 2)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    op = opacity[0] + (opacity[1] - opacity[0]) * u(n)
    feats = u(n, channels)
    return tuple(t.to(dtype).contiguous() for t in (means, log_scales, quats, op, feats))
