"""The native CPU height-layer walk (csrc/layers_cpu.cpp, ops ``torch.ops.hlc_layers.*``) as an
autograd function.

The same values and gradients as the PyTorch walk of the layer library
(:mod:`methods.layers.walk_torch`; docs/paper-readings.md states the readings), in one fused
pass per view, built into the rasterizer's CPU extension (:func:`methods.native.build.load_cpu`).
Inputs are entry-major rows [K, P] (the native ``contributor_weights`` outputs already are) or
tile-major blocks [tiles, K, 256] (the native render's ``RasterResult.listed``), so nothing is
copied; gradients come back in the inputs' layout. Called only by the layer library's backend
(:mod:`methods.layers.backend`).
"""
from __future__ import annotations

import torch
from torch import Tensor

from .build import load_cpu
from .op_errors import clean_errors

# Rows of the op's per-pixel output, in csrc/layers_cpu.cpp's order (``Pixel``).
PIXEL_FIELDS = ("opacity", "sigma_h", "B_sec", "F_far", "mu", "var", "H_dom", "C_dom", "G_dom",
                "q_foot_bar", "n_layers", "m", "dominant_entry", "sum_wd")
DIFFERENTIABLE = PIXEL_FIELDS[:4]
INTERNAL = ("mu", "var", "sum_wd")  # kept for the backward, not statistics of the paper
BLOCK_LANES = 256  # lanes of a tile-major block (csrc/layers_cpu.cpp's kLanes)
# Rows of the per-entry output (``Entry``), as LayerStats names them.
ENTRY_FIELDS = ("layers_through", "layer_end", "W", "h_bar", "q_foot", "S", "M_far", "q_rel_k")


class _LayerWalkCPU(torch.autograd.Function):
    """(pixel [14, P], entries [8, K, P] or empty) from omega, h, alpha ([K, P] rows or
    [P / 256, K, 256] blocks) and the valid count [P]. Only the first four pixel rows (O,
    sigma_h, B_sec, F_far) carry gradients, to omega and h. When a gradient may be needed, the
    forward also keeps the walk's per-entry B_sec / F_far coefficients for the backward (which
    then need not redo the walk)."""

    @staticmethod
    def forward(ctx, omega, h, alpha, count, tau_h, running_mean, footprint_alpha, q_foot_mean,
                eps, sec_rel_scale, layers, full):
        keep = any(ctx.needs_input_grad[:2])
        pixel, entries, coefficients = torch.ops.hlc_layers.forward(
            omega, h, alpha, count, tau_h, running_mean, footprint_alpha, q_foot_mean, eps,
            sec_rel_scale, layers, full, keep)
        ctx.save_for_backward(omega, h, count, pixel, coefficients)
        ctx.eps = eps
        ctx.mark_non_differentiable(entries)
        return pixel, entries

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_pixel, _):
        none = (None,) * 10
        if g_pixel is None or not any(ctx.needs_input_grad[:2]):
            return (None, None, *none)
        omega, h, count, pixel, coefficients = ctx.saved_tensors
        g_omega, g_h = torch.ops.hlc_layers.backward(
            g_pixel[:len(DIFFERENTIABLE)].contiguous(), omega, h, count, pixel, coefficients,
            ctx.eps)
        return (g_omega if ctx.needs_input_grad[0] else None,
                g_h if ctx.needs_input_grad[1] else None, *none)


def walk_rows(omega: Tensor, h: Tensor, alpha: Tensor, count: Tensor, tau_h: float,
              running_mean: bool, footprint_alpha: bool, eps: float, sec_rel_scale: float,
              layers: bool = True, per_entry: bool = False, q_foot_mean: bool = True
              ) -> tuple[dict[str, Tensor], dict[str, Tensor] | None]:
    """Per-pixel fields (:data:`PIXEL_FIELDS` but the :data:`INTERNAL` ones; the
    :data:`DIFFERENTIABLE` ones keep their graph, the rest are detached) and, with
    ``per_entry``, the per-entry rows [K, P]
    (:data:`ENTRY_FIELDS`), from contributor rows [K, P] or blocks [P / 256, K, 256] of one
    dtype (float32 or float64) and count [P] int64 (pixel p = lane p % 256 of block p // 256).
    ``running_mean`` / ``footprint_alpha`` / ``q_foot_mean``: the layer grouping, footprint and
    Q_foot,k readings (``HLCConfig.layer_grouping == "running_mean"``, ``footprint == "alpha"``,
    ``q_foot == "mean"``).
    ``layers=False`` computes O(u) and sigma_h only (the other fields are 0)."""
    load_cpu()
    pixel, entries = clean_errors(
        _LayerWalkCPU.apply, omega.contiguous(), h.contiguous(),
        alpha.detach().to(omega.dtype).contiguous(), count.to(torch.int64).contiguous(),
        float(tau_h), bool(running_mean), bool(footprint_alpha), bool(q_foot_mean), float(eps),
        float(sec_rel_scale), layers, per_entry, prefix="layer_statistics")
    out = {name: pixel[i] if name in DIFFERENTIABLE else pixel[i].detach()
           for i, name in enumerate(PIXEL_FIELDS) if name not in INTERNAL}
    if not per_entry:
        return out, None
    return out, {name: entries[i] for i, name in enumerate(ENTRY_FIELDS)}
