"""The native rasterizer ops (``torch.ops.hlc_raster*``) as autograd functions: CPU and CUDA
rasterisation, the projection (CPU or CUDA) and the CPU contributor weights. Called only by the
rasterizer front-end (:mod:`methods.eogs.rasterizer`, which checks and converts the inputs);
the extension itself is built by :mod:`methods.native.build`.
"""
from __future__ import annotations

import torch
from torch import Tensor

from .build import load_cpu, load_cuda
from .op_errors import clean_errors


def _grad_or_zeros(g: Tensor | None, shape, device=None) -> Tensor:
    """An output's upstream gradient as the ops take it (float32, contiguous); zeros of
    ``shape`` when autograd passed None (an output that got no gradient)."""
    return torch.zeros(shape, device=device) if g is None else g.to(torch.float32).contiguous()


class _RasterizeCPU(torch.autograd.Function):
    """Native CPU rasterisation. With num_contributors = K > 0 it also returns the listed
    contributors' (alpha, omega, h) [tiles, K, 256] as composited (tile-major, see
    ``rasterizer.RasterResult.listed``) and their counts [tiles, 256]; omega and h are
    differentiable (their gradients enter the same backward pass, as per-pair weight and altitude
    gradients), alpha is not."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, background, altitude, width, height,
                num_contributors, contributor_ids):
        (out, opacity, T_final, last, contrib, ncontrib, l_alpha, l_omega, l_h, l_count, ntaken,
         stats, recs, order, feats_sorted, offsets, ids) = torch.ops.hlc_raster.forward(
            means2d, conics, opacities, features, altitude, background, width, height,
            num_contributors, contributor_ids)
        ctx.save_for_backward(recs, order, feats_sorted, offsets, ids, T_final, last, background,
                              ntaken)
        ctx.num_gaussians = means2d.shape[0]
        ctx.shapes = (out.shape, l_omega.shape)
        ctx.mark_non_differentiable(contrib, ncontrib, l_alpha, l_count, stats)
        # Unused outputs get None, not materialised zeros: an HLC-free backward then knows the
        # listed weights carry no gradient without scanning two [tiles, K, 256] zero tensors.
        ctx.set_materialize_grads(False)
        return out, opacity, contrib, ncontrib, stats[0], l_alpha, l_omega, l_h, l_count

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out, g_opacity, _c, _n, _p, _a, g_omega, g_h, _lc):
        recs, order, feats_sorted, offsets, ids, T_final, last, background, ntaken = \
            ctx.saved_tensors
        out_shape, listed_shape = ctx.shapes

        g_out = _grad_or_zeros(g_out, out_shape)
        g_opacity = _grad_or_zeros(g_opacity, T_final.shape)
        listed = (g_omega is not None or g_h is not None) and listed_shape.numel() > 0
        empty = g_out.new_zeros(0)
        g_omega = _grad_or_zeros(g_omega, listed_shape) if listed else empty
        g_h = _grad_or_zeros(g_h, listed_shape) if listed else empty
        grads = [None] * 5
        if any(ctx.needs_input_grad[:4]) or (listed and ctx.needs_input_grad[5]):
            grads = list(torch.ops.hlc_raster.backward(
                recs, order, feats_sorted, offsets, ids, T_final, last, g_out, g_opacity,
                background, ntaken, g_omega, g_h, ctx.num_gaussians))
            grads = [g if need else None
                     for g, need in zip(grads, ctx.needs_input_grad[:4] + ctx.needs_input_grad[5:6])]
            if not listed:
                grads[4] = None
        g_bg = None
        if ctx.needs_input_grad[4]:  # d/d background of T_final * background
            g_bg = (T_final.unsqueeze(-1) * g_out).sum((0, 1))
        return (*grads[:4], g_bg, grads[4], None, None, None, None)


class _RasterizeCUDA(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, background, altitude, width, height,
                num_contributors):
        (out, opacity, T_final, last, contrib, ncontrib, taken, records, ranges,
         pair_ids) = torch.ops.hlc_raster_cuda.forward(means2d, conics, opacities, features,
                                                       altitude, background, width, height,
                                                       num_contributors)
        ctx.save_for_backward(records, ranges, pair_ids, features, background, T_final, last)
        ctx.num_gaussians = means2d.shape[0]
        ctx.mark_non_differentiable(contrib, ncontrib, taken)
        return out, opacity, contrib, ncontrib, taken[0]

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out, g_opacity, *_):
        records, ranges, pair_ids, features, background, T_final, last = ctx.saved_tensors
        g_out = g_out.to(torch.float32).contiguous()
        g_opacity = g_opacity.to(torch.float32).contiguous()
        grads = [None] * 4
        if any(ctx.needs_input_grad[:4]):
            grads = list(torch.ops.hlc_raster_cuda.backward(
                records, ranges, pair_ids, features, background, T_final, last, g_out,
                g_opacity, ctx.num_gaussians))
            grads = [g if need else None for g, need in zip(grads, ctx.needs_input_grad[:4])]
        g_bg = None
        if ctx.needs_input_grad[4]:
            g_bg = (T_final.unsqueeze(-1) * g_out).sum((0, 1))
        return (*grads, g_bg, None, None, None, None)


class _Project(torch.autograd.Function):
    """The native projection (``project`` / ``project_backward`` of the op namespace ``ops``,
    CPU or CUDA); gradients to means, log_scales and quats, not to the camera."""

    @staticmethod
    def forward(ctx, ops, means, log_scales, quats, A, b, width, height):
        means2d, conics, altitude, radii = ops.project(means, log_scales, quats, A, b, width,
                                                       height)
        ctx.save_for_backward(means, log_scales, quats, A, b)
        ctx.ops, ctx.size = ops, (width, height)
        ctx.mark_non_differentiable(radii)
        return means2d, conics, altitude, radii

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_means2d, g_conics, g_altitude, _):
        means, log_scales, quats, A, b = ctx.saved_tensors
        n, dev = means.shape[0], means.device
        g = ctx.ops.project_backward(
            means, log_scales, quats, A, b, *ctx.size, _grad_or_zeros(g_means2d, (n, 2), dev),
            _grad_or_zeros(g_conics, (n, 3), dev), _grad_or_zeros(g_altitude, (n,), dev))
        return None, g[0], g[1], g[2], None, None, None, None


class _ContributorWeightsCPU(torch.autograd.Function):
    """alpha, T, omega, h [H, W, K] of listed contributors (HLC-GS section 3.2), native CPU.

    The op computes them entry-major [K, H, W]; they are returned as [H, W, K] views of that
    storage (strides (W, 1, H W)), so entry-major consumers (the layer statistics) copy nothing.
    """

    @staticmethod
    def forward(ctx, contributors, means2d, conics, opacities, altitude):
        alpha, T, omega, h, records = torch.ops.hlc_raster.contrib_weights_forward(
            contributors, means2d, conics, opacities, altitude)
        alpha, T, omega, h = (t.permute(1, 2, 0) for t in (alpha, T, omega, h))
        ctx.save_for_backward(contributors, records, alpha, T)
        ctx.set_materialize_grads(False)
        return alpha, T, omega, h

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_alpha, g_T, g_omega, g_h):
        contributors, records, alpha, T = ctx.saved_tensors
        if not any(ctx.needs_input_grad[1:5]) or all(
                g is None for g in (g_alpha, g_T, g_omega, g_h)):
            return None, None, None, None, None
        shape = contributors.shape
        zero = torch.zeros((), dtype=torch.float32).expand(shape)  # strides 0: an absent gradient
        grads = [zero if g is None else g.to(torch.float32)
                 for g in (g_alpha, g_T, g_omega, g_h)]
        g_m, g_c, g_o, g_a = torch.ops.hlc_raster.contrib_weights_backward(
            contributors, records, alpha.permute(2, 0, 1), T.permute(2, 0, 1), *grads)
        return (None, *(g if need else None for g, need in zip((g_m, g_c, g_o, g_a),
                                                              ctx.needs_input_grad[1:5])))


def contributor_weights_cpu(contributors: Tensor, means2d: Tensor, conics: Tensor,
                            opacities: Tensor, altitude: Tensor):
    """Native CPU ``raster_torch.contributor_weights`` (float32 inputs, contributors int64 or
    int32 [H, W, K]); same values (up to float32 rounding of exp) and gradients. The outputs are
    [H, W, K] views of entry-major storage."""
    load_cpu()
    return clean_errors(_ContributorWeightsCPU.apply, contributors.contiguous(),
                        means2d.contiguous(), conics.contiguous(), opacities.contiguous(),
                        altitude.contiguous(), prefix="contributor_weights")


def _rasterize_native(fn, means2d, conics, opacities, features, altitude, width, height,
                      background, num_contributors, *options):
    out, opacity, contrib, ncontrib, pairs, *listed = clean_errors(
        fn.apply, means2d.contiguous(), conics.contiguous(), opacities.contiguous(),
        features.contiguous(), background.contiguous(), altitude.contiguous(), int(width),
        int(height), int(num_contributors), *options)
    if num_contributors <= 0:
        contrib = ncontrib = None
        listed = None
    elif contrib.numel() == 0:  # the native CPU render without contributor_ids
        contrib = None
    return out, opacity, contrib, ncontrib, pairs, (tuple(listed) if listed else None)


def rasterize_cpu(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                  altitude: Tensor, width: int, height: int, background: Tensor,
                  num_contributors: int = 0, contributor_ids: bool = True):
    """Native CPU rasterisation; same returns as ``raster_torch.rasterize_torch``, plus the
    listed contributors' (alpha, omega, h, count) (tile-major, see
    ``rasterizer.RasterResult.listed``). ``contributor_ids=False`` skips the [H, W, K] id lists
    (contributors None): the listed weights are what they would serve.

    Inputs must be float32 CPU tensors (the front-end in rasterizer.py checks and converts).
    """
    load_cpu()
    return _rasterize_native(_RasterizeCPU, means2d, conics, opacities, features, altitude,
                             width, height, background, num_contributors, bool(contributor_ids))


def rasterize_cuda(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                   altitude: Tensor, width: int, height: int, background: Tensor,
                   num_contributors: int = 0):
    """Native CUDA rasterisation (float32 CUDA tensors, at most 64 channels); same returns."""
    load_cuda()
    return _rasterize_native(_RasterizeCUDA, means2d, conics, opacities, features, altitude,
                             width, height, background, num_contributors)


def project_native(means: Tensor, log_scales: Tensor, quats: Tensor, A: Tensor, b: Tensor,
                   width: int, height: int):
    """The native projection on the inputs' device (float32 CPU or CUDA tensors): (means2d,
    conics, altitude, radii); gradients to means, log_scales and quats (not to the camera)."""
    if means.is_cuda:
        load_cuda()
        ops = torch.ops.hlc_raster_cuda
    else:
        load_cpu()
        ops = torch.ops.hlc_raster
    return clean_errors(_Project.apply, ops, means.contiguous(), log_scales.contiguous(),
                        quats.contiguous(), A.contiguous(), b.contiguous(), int(width),
                        int(height), prefix="project_gaussians")
