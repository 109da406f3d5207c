"""The native CPU surfel rasterizer op (``torch.ops.hlc_surfel``, csrc/surfel_cpu.cpp) as an
autograd function. Called only by :func:`methods.surfels.rasterizer.rasterize_surfels`, which
checks the inputs; the extension is built with the CPU rasterizer by :mod:`methods.native.build`.
"""
from __future__ import annotations

import torch

from .build import load_cpu
from .raster_ops import _grad_or_zeros


class _RasterizeSurfelsCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, center, binv, plane, normals, opacities, features, background, width,
                height, depth_offset, depth_scale):
        (out, opacity, alt, normal, dist, stats, recs, order, nrm_s, feat_s, offs, ids, T_final,
         last, M1, M2) = torch.ops.hlc_surfel.forward(center, binv, plane, normals, opacities,
                                                      features, background, width, height,
                                                      depth_offset, depth_scale)
        ctx.save_for_backward(recs, order, nrm_s, feat_s, offs, ids, T_final, last, opacity, M1,
                              M2, background)
        ctx.meta = (center.shape[0], depth_offset, depth_scale, out.shape)
        ctx.mark_non_differentiable(stats)
        ctx.set_materialize_grads(False)
        return out, opacity, alt, normal, dist, stats[0]

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out, g_opacity, g_alt, g_normal, g_dist, _):
        (recs, order, nrm_s, feat_s, offs, ids, T_final, last, opacity, M1, M2,
         background) = ctx.saved_tensors
        N, off, scale, out_shape = ctx.meta
        hw = T_final.shape
        g_out = _grad_or_zeros(g_out, out_shape)
        grads = [None] * 6
        if any(ctx.needs_input_grad[:6]):
            grads = list(torch.ops.hlc_surfel.backward(
                recs, order, nrm_s, feat_s, offs, ids, T_final, last, opacity, M1, M2, g_out,
                _grad_or_zeros(g_opacity, hw), _grad_or_zeros(g_alt, hw),
                _grad_or_zeros(g_normal, (*hw, 3)), _grad_or_zeros(g_dist, hw), background,
                off, scale, N))
            grads = [g if need else None for g, need in zip(grads, ctx.needs_input_grad[:6])]
        g_bg = (T_final.unsqueeze(-1) * g_out).sum((0, 1)) if ctx.needs_input_grad[6] else None
        return (*grads, g_bg, None, None, None, None)


def rasterize_surfels_cpu(center, binv, plane, normals, opacities, features, width, height,
                          background, depth_offset, depth_scale):
    """``(features, opacity, altitude, normal, distortion, pairs)`` of the native CPU op."""
    load_cpu()
    return _RasterizeSurfelsCPU.apply(*(t.contiguous() for t in (
        center, binv, plane, normals, opacities, features, background)), int(width),
        int(height), float(depth_offset), float(depth_scale))
