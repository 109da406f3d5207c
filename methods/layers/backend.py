"""The layer library's front-end to the native walk: which implementation runs
(:func:`resolve_backend`), the layout the native op reads (:func:`native_rows`) and the call
itself (:func:`walk_native`). The only module of the library that imports native code."""
from __future__ import annotations

import torch
from torch import Tensor

from methods.native import backends, layer_ops

from .config import HLCConfig
from .contributors import entry_rows
from .pixel_walk import PixelWalk

BACKENDS = ("auto", "torch", "cpu")


def resolve_backend(backend: str, x: Tensor) -> str:
    """"cpu" (the native walk, csrc/layers_cpu.cpp) or "torch" for contributor tensor ``x``:
    "auto" takes the native one for float32/float64 CPU tensors when the extension builds (with a
    one-time warning when it does not), "torch" and "cpu" force one."""
    native_ok = x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
    return backends.resolve(backend, BACKENDS, "cpu", native_ok, "layer_statistics",
                            "float32/float64 CPU tensors", f"{x.dtype} on {x.device}")


def native_rows(x: Tensor) -> Tensor:
    """[..., K] -> the native walk's input, without a copy where the storage allows: the blocks
    [tiles, K, 256] of which x is a [tiles, 256, K] view (the native render's lists, see
    ``rasterizer.RasterResult.listed``), else [K, P] rows (free for entry-major storage)."""
    if x.dim() == 3 and x.shape[1] == layer_ops.BLOCK_LANES and x.transpose(1, 2).is_contiguous():
        return x.transpose(1, 2)
    return entry_rows(x, x.shape[-1])


def walk_native(omega: Tensor, h: Tensor, alpha: Tensor, count: Tensor, tau_h: float,
                cfg: HLCConfig, layers: bool = True, per_entry: bool = False):
    """The native walk (:func:`methods.native.layer_ops.walk_rows`) of :func:`native_rows`
    inputs with ``cfg``'s readings: a :class:`~methods.layers.pixel_walk.PixelWalk` and the
    per-entry rows, as :func:`methods.layers.walk_torch.walk_torch` returns them."""
    pixel, entries = layer_ops.walk_rows(omega, h, alpha, count, tau_h,
                                         cfg.layer_grouping == "running_mean",
                                         cfg.footprint == "alpha", cfg.eps, cfg.sec_rel_scale,
                                         layers, per_entry, q_foot_mean=cfg.q_foot == "mean")
    return PixelWalk(**pixel), entries
