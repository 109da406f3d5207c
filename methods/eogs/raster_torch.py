"""Pure-PyTorch reference rasterizer: the specification and test oracle of the native backends.

Implements the rasterisation rule of docs/eogs.md section 3.2 (vanilla 3DGS compositing with an
affine camera) as "packed pairs": every candidate (Gaussian, pixel) pair is enumerated, tested,
sorted by pixel in front-to-back order, and composited with a segmented cumulative sum in log
space. Autograd provides the backward pass. Memory grows with the number of candidate pairs, so
it is meant for tests and small images; it runs on any device and in float64.

The rule, identical in every backend (the math is csrc/gauss_math.h for the native ones):

* pixel (x, y) has its centre at (x + 0.5, y + 0.5) in continuous pixel coordinates;
* power = 0.5 (a dx^2 + c dy^2) + b dx dy, with (a, b, c) the conic and (dx, dy) = centre - mean;
* alpha = min(0.99, o exp(-power)); the pair contributes iff power <= 4.5 (the pixel centre lies
  in the 3-sigma ellipse) and alpha >= 1/255. Vanilla 3DGS instead lets a Gaussian reach every
  pixel of the 16 x 16 tiles its 3-sigma square touches, which makes the image depend on the
  tiling; keeping the ellipse test makes the result a per-pixel function (it only matters beyond
  3 sigma where alpha < 0.011, i.e. for opacities above 0.35);
* a Gaussian whose conic is not positive definite is culled;
* Gaussians are composited front to back by decreasing altitude (ties: lower index first);
  a pixel stops before the pair that would bring its transmittance below 1e-4;
* features = sum_i w_i f_i + T_final background, opacity = sum_i w_i = 1 - T_final, with
  w_i = alpha_i T_i and T_i = prod_{j < i} (1 - alpha_j).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_EPS = 1e-4
POWER_MAX = 4.5  # 0.5 * 3^2: the 3-sigma ellipse


def gaussian_power(conics: Tensor, dx: Tensor, dy: Tensor) -> Tensor:
    """power = 0.5 (a dx^2 + c dy^2) + b dx dy, broadcasting ``conics[..., 0:3]`` with dx, dy."""
    a, b, c = conics[..., 0], conics[..., 1], conics[..., 2]
    return 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy


def pair_alpha(opacities: Tensor, power: Tensor) -> Tensor:
    """alpha = min(0.99, o exp(-power)) (docs/eogs.md 3.2 item 5)."""
    return (opacities * torch.exp(-power)).clamp(max=ALPHA_MAX)


@torch.no_grad()
def support_boxes(means2d: Tensor, conics: Tensor, opacities: Tensor, width: int,
                  height: int) -> Tensor:
    """Inclusive pixel boxes [x0, x1, y0, y1] (int64 [N, 4]) of the pixels a Gaussian may reach.

    Mirrors ``gm::support_extent`` + ``gm::pixel_range`` in csrc/gauss_math.h: the axis-aligned
    box of the ellipse power <= min(4.5, ln(255 o)), in float64, inflated by a small margin (the
    per-pixel test decides; the box only has to be conservative). Empty boxes have x1 < x0.
    """
    m = means2d.double()
    a, b, c = conics.double().unbind(1)
    o = opacities.double()
    det = a * c - b * b
    ok = (a > 0) & (c > 0) & (det > 0) & (o >= ALPHA_MIN)
    P = torch.log(torch.where(ok, o, torch.ones_like(o)) / ALPHA_MIN).clamp(max=POWER_MAX)
    P = P * 1.0001 + 1e-4
    k = torch.sqrt(2.0 * P / torch.where(ok, det, torch.ones_like(det)))
    rx = k * torch.sqrt(c.clamp(min=0)) + 1e-3
    ry = k * torch.sqrt(a.clamp(min=0)) + 1e-3
    x0 = torch.ceil(m[:, 0] - rx - 0.5).clamp(min=0)
    x1 = torch.floor(m[:, 0] + rx - 0.5).clamp(max=width - 1)
    y0 = torch.ceil(m[:, 1] - ry - 0.5).clamp(min=0)
    y1 = torch.floor(m[:, 1] + ry - 0.5).clamp(max=height - 1)
    ok = ok & (x0 <= x1) & (y0 <= y1)
    box = torch.stack([x0, x1, y0, y1], 1)
    box[~ok] = torch.tensor([0.0, -1.0, 0.0, -1.0], dtype=box.dtype, device=box.device)
    return box.long()


def front_to_back(altitude: Tensor) -> Tensor:
    """Compositing order: decreasing altitude, ties by increasing index."""
    return torch.argsort(altitude, descending=True, stable=True)


@torch.no_grad()
def box_pairs(box: Tensor, order: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Every (primitive, pixel) pair of the pixel boxes ``box`` [N, 4] (x0, x1, y0, y1,
    inclusive; empty when x1 < x0), primitives in ``order``, each box row by row: ids ``gid``
    and pixel columns / rows ``px``, ``py``."""
    x0, x1, y0, y1 = box.unbind(1)
    wx = (x1 - x0 + 1).clamp(min=0)
    cnt = wx * (y1 - y0 + 1).clamp(min=0)
    cnt_o = cnt[order]
    total = int(cnt_o.sum())
    gid = torch.repeat_interleave(order, cnt_o, output_size=total)
    starts = torch.cumsum(cnt_o, 0) - cnt_o
    off = torch.arange(total, device=box.device) - torch.repeat_interleave(starts, cnt_o,
                                                                            output_size=total)
    wxg = wx[gid]
    return gid, x0[gid] + off % wxg, y0[gid] + off // wxg


@torch.no_grad()
def pixel_segments(gid: Tensor, pix: Tensor, width: int):
    """Pairs (ids ``gid``, flat pixel indices ``pix``) in front-to-back order, regrouped by
    pixel: a stable sort keeps that order within each pixel. Returns ``(gid, pix, seg,
    start_idx, px, py)``: ``seg`` the pixel segment of each pair, ``start_idx`` the first pair of
    each segment, ``px`` / ``py`` the pixel's column and row."""
    pix, perm = torch.sort(pix, stable=True)
    gid = gid[perm]
    is_start = torch.ones(gid.numel(), dtype=torch.bool, device=gid.device)
    is_start[1:] = pix[1:] != pix[:-1]
    seg = torch.cumsum(is_start, 0) - 1
    start_idx = torch.nonzero(is_start).squeeze(1)
    return gid, pix, seg, start_idx, pix % width, torch.div(pix, width, rounding_mode="floor")


def segment_exclusive(x: Tensor, start_idx: Tensor, seg: Tensor) -> Tensor:
    """Exclusive prefix sums of ``x`` within each pixel's segment of consecutive pairs (a global
    cumulative sum in float64, so that float32 inputs lose nothing to the long running total)."""
    xd = x.double()
    cs = torch.cumsum(xd, 0) - xd
    return (cs - cs[start_idx][seg]).to(x.dtype)


def rasterize_torch(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                    altitude: Tensor, width: int, height: int, background: Tensor,
                    num_contributors: int = 0):
    """Reference rasterisation (see the module docstring for the rule).

    Returns ``(features [H,W,C], opacity [H,W], contributors [H,W,K] int64 or None,
    num_contributors [H,W] int32 or None, pairs)`` where ``pairs`` is the number of
    contributing (Gaussian, pixel) pairs (int64 scalar tensor). Differentiable w.r.t. means2d,
    conics, opacities, features and background.
    """
    H, W = int(height), int(width)
    N, C = features.shape
    dev, dt = means2d.device, means2d.dtype
    K = int(num_contributors)
    with torch.no_grad():
        box = support_boxes(means2d, conics, opacities, W, H)
        gid, px, py = box_pairs(box, front_to_back(altitude))
        power = _pair_power(means2d, conics, gid, px, py)
        alpha = pair_alpha(opacities[gid], power)
        keep = (power <= POWER_MAX) & (alpha >= ALPHA_MIN)
        del power, alpha
        gid, pix, seg, start_idx, px, py = pixel_segments(gid[keep], (py * W + px)[keep], W)
        M = gid.numel()
    power = _pair_power(means2d, conics, gid, px, py)
    alpha = pair_alpha(opacities[gid], power)
    log1m = torch.log1p(-alpha).double()
    log_T = segment_exclusive(log1m, start_idx, seg)
    with torch.no_grad():
        alive = (log_T + log1m) >= math.log(T_EPS)  # stop before T would drop below 1e-4
    w = alpha * torch.exp(log_T).to(dt) * alive
    out = torch.zeros(H * W, C, dtype=features.dtype, device=dev).index_add(
        0, pix, w[:, None] * features[gid])
    acc = torch.zeros(H * W, dtype=dt, device=dev).index_add(0, pix, w)
    out = out + (1.0 - acc)[:, None] * background.to(features.dtype)
    contrib = ncontrib = None
    if K > 0:
        with torch.no_grad():
            rank = torch.arange(M, device=dev) - start_idx[seg]
            sel = alive & (rank < K)
            contrib = torch.full((H * W, K), -1, dtype=torch.int64, device=dev)
            contrib[pix[sel], rank[sel]] = gid[sel]
            ncontrib = torch.bincount(pix[alive], minlength=H * W).clamp(max=K).to(torch.int32)
            contrib, ncontrib = contrib.view(H, W, K), ncontrib.view(H, W)
    return out.view(H, W, C), acc.view(H, W), contrib, ncontrib, alive.sum()


def _pair_power(means2d: Tensor, conics: Tensor, gid: Tensor, px: Tensor, py: Tensor) -> Tensor:
    dx = (px.to(means2d.dtype) + 0.5) - means2d[gid, 0]
    dy = (py.to(means2d.dtype) + 0.5) - means2d[gid, 1]
    return gaussian_power(conics[gid], dx, dy)


def contributor_weights(contributors: Tensor, means2d: Tensor, conics: Tensor, opacities: Tensor,
                        altitude: Tensor):
    """Per-contributor alpha_i(u), T_i(u), omega_i(u) = alpha_i T_i and altitude h_i, [H, W, K].

    HLC-GS paper section 3.2 (the ordered set G(u) of a pixel's contributors, their pixel
    opacities alpha_i(u), compositing weights omega_i(u) and altitudes h_i). ``contributors``
    [H, W, K] int64 holds Gaussian ids in compositing order, -1 padded (as returned by
    ``rasterize(..., num_contributors=K)``); padding gives zeros everywhere. Plain autograd code:
    gradients reach means2d, conics, opacities and altitude. When K covers every contributor,
    omega summed over K equals the rasteriser's accumulated opacity.
    """
    if contributors.dim() != 3:
        raise ValueError(f"contributor_weights: contributors must be [H, W, K], got "
                         f"{tuple(contributors.shape)}")
    H, W, _ = contributors.shape
    valid = contributors >= 0
    ids = contributors.clamp(min=0)
    m = means2d[ids]
    px = torch.arange(W, device=m.device, dtype=m.dtype).view(1, W, 1) + 0.5
    py = torch.arange(H, device=m.device, dtype=m.dtype).view(H, 1, 1) + 0.5
    power = gaussian_power(conics[ids], px - m[..., 0], py - m[..., 1])
    alpha = pair_alpha(opacities[ids], power) * valid
    one_minus = 1.0 - alpha
    T = torch.cat([torch.ones_like(alpha[..., :1]), torch.cumprod(one_minus, -1)[..., :-1]], -1)
    T = T * valid
    omega = alpha * T
    h = altitude[ids] * valid
    return alpha, T, omega, h


@torch.no_grad()
def rasterize_per_pixel(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                        altitude: Tensor, width: int, height: int, background: Tensor | None = None):
    """The rule of the module docstring as a literal per-pixel loop in float64 (tiny inputs only).

    No boxes, no tiles, no sorting tricks: the independent statement the backends are tested
    against. Returns ``(features [H,W,C], opacity [H,W], contributors)`` as float64 tensors and a
    list of lists (row-major pixels) of Gaussian ids in compositing order.
    """
    m, cn, o, f, alt = (t.detach().double().cpu() for t in (means2d, conics, opacities,
                                                             features, altitude))
    N, C = f.shape
    bg = torch.zeros(C, dtype=torch.float64) if background is None else \
        background.detach().double().cpu()
    order = front_to_back(alt).tolist()
    out = torch.zeros(height, width, C, dtype=torch.float64)
    acc = torch.zeros(height, width, dtype=torch.float64)
    ids: list[list[int]] = []
    for y in range(height):
        for x in range(width):
            T, px_ids = 1.0, []
            for g in order:
                dx, dy = x + 0.5 - float(m[g, 0]), y + 0.5 - float(m[g, 1])
                a, b, c = (float(v) for v in cn[g])
                if not (a > 0 and c > 0 and a * c - b * b > 0):
                    continue  # not positive definite: culled
                power = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                alpha = min(ALPHA_MAX, float(o[g]) * math.exp(-power))
                if not (power <= POWER_MAX and alpha >= ALPHA_MIN):
                    continue
                if T * (1.0 - alpha) < T_EPS:
                    break
                out[y, x] += alpha * T * f[g]
                acc[y, x] += alpha * T
                T *= 1.0 - alpha
                px_ids.append(g)
            out[y, x] += T * bg
            ids.append(px_ids)
    return out, acc, ids


def random_scene(width: int, height: int, n: int, channels: int = 3, radius=(2.0, 4.0),
                 opacity=(0.05, 0.95), seed: int = 0, dtype: torch.dtype = torch.float32,
                 margin: float = 0.0):
    """Random 2-D Gaussians for tests and benchmarks: ``(means2d, conics, opacities, features,
    altitude)``.

    Anisotropic, randomly rotated, 3-sigma major radius uniform in ``radius`` (pixels), minor
    radius 0.5-1 times the major one; means uniform over the image grown by ``margin`` pixels on
    each side; opacities uniform in ``opacity``; features uniform in [0, 1); altitude uniform in
    [0, 100) metres. Deterministic in ``seed``.
    """
    g = torch.Generator().manual_seed(seed)

    def u(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    means = torch.stack([u(n) * (width + 2 * margin) - margin,
                         u(n) * (height + 2 * margin) - margin], 1)
    s1 = (radius[0] + (radius[1] - radius[0]) * u(n)) / 3.0
    s2 = s1 * (0.5 + 0.5 * u(n))
    th = u(n) * math.pi
    cth, sth = torch.cos(th), torch.sin(th)
    sxx = cth**2 * s1**2 + sth**2 * s2**2
    syy = sth**2 * s1**2 + cth**2 * s2**2
    sxy = cth * sth * (s1**2 - s2**2)
    det = sxx * syy - sxy**2
    conics = torch.stack([syy / det, -sxy / det, sxx / det], 1)
    opac = opacity[0] + (opacity[1] - opacity[0]) * u(n)
    feats = u(n, channels)
    alt = 100.0 * u(n)
    return tuple(t.to(dtype).contiguous() for t in (means, conics, opac, feats, alt))
