"""The native CPU rasterizer of an earlier commit, built beside today's so that benchmarks time both
in one process (interleaved: a loaded machine then slows both alike) and compare their results.

``load(rev)`` extracts that commit's ``csrc/`` rasterizer sources with ``git show``, renames its op
namespace ``hlc_raster`` to ``hlc_raster_base`` and builds it into the project's cache (once per
revision); :func:`render_step` runs its forward and backward on the inputs of
``benchmarks/bench_raster.py``. The default revision is the last commit with the row kernels
(16-lane tile rows, before issue 37); ``HLCBENCH_RASTER_BASELINE`` names another. Skips (raises
``FileNotFoundError``) without git or that commit.
"""
from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path

import torch

from methods.native import build as native_build

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REV = "3c0706a"  # main before issue 37: the row kernels
SOURCES = ("raster_cpu_ops.cpp", "raster_cpu_binning.cpp", "raster_cpu_forward.cpp",
           "raster_cpu_backward.cpp", "raster_cpu_weights.cpp", "raster_cpu_project.cpp")
HEADERS = ("raster_cpu.h", "gauss_math.h")

_loaded: dict[str, bool] = {}


def revision() -> str:
    return os.environ.get("HLCBENCH_RASTER_BASELINE", DEFAULT_REV)


def load(rev: str | None = None) -> str:
    """Build (first call) and load the rasterizer of ``rev``; returns the resolved commit."""
    rev = rev or revision()
    try:
        sha = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=REPO,
                             capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise FileNotFoundError(f"baseline revision {rev!r} not found: {exc}") from None
    if _loaded.get(sha):
        return sha
    from torch.utils import cpp_extension

    src = native_build.cache_root() / f"raster_base-{sha[:12]}"
    (src / "csrc").mkdir(parents=True, exist_ok=True)
    for name in SOURCES + HEADERS:
        text = subprocess.run(["git", "show", f"{sha}:csrc/{name}"], cwd=REPO,
                              capture_output=True, text=True, check=True).stdout
        text = text.replace("TORCH_LIBRARY(hlc_raster,", "TORCH_LIBRARY(hlc_raster_base,")
        path = src / "csrc" / name
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
    native_build._ninja_on_path()
    cpp_extension.load(name=f"hlc_raster_base_{sha[:12]}",
                       sources=[str(src / "csrc" / n) for n in SOURCES],
                       extra_cflags=["-O3", "-march=native", "-fno-trapping-math",
                                     "-fno-math-errno", "-fopenmp"],
                       extra_ldflags=["-fopenmp"], extra_include_paths=[str(src / "csrc")],
                       build_directory=str(src), is_python_module=False, verbose=False)
    _loaded[sha] = True
    return sha


def render_step(means2d, conics, opacities, features, altitude, width, height, background,
                grad_features, grad_opacity, num_contributors=0):
    """The baseline's forward and backward: ((features, opacity, contributors, pairs),
    (grad means2d, conics, opacities, features))."""
    ops = torch.ops.hlc_raster_base
    out = ops.forward(means2d, conics, opacities, features, altitude, background, width, height,
                      num_contributors, num_contributors > 0)
    (feat, opacity, T_final, last, contrib, _nc, _la, _lo, _lh, _lc, ntaken, stats, recs, order,
     feats_sorted, offsets, ids) = out
    empty = torch.zeros(0)
    grads = ops.backward(recs, order, feats_sorted, offsets, ids, T_final, last, grad_features,
                         grad_opacity, background, ntaken, empty, empty, means2d.shape[0])
    return (feat, opacity, contrib, stats[0]), grads[:4]


class _RasterizeRowKernels(torch.autograd.Function):
    """The earlier commit's CPU rasterisation as an autograd function (its op signatures), with
    the returns of today's ``raster_ops._RasterizeCPU``: what :func:`use_row_kernels` swaps in."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, background, altitude, width, height,
                num_contributors, contributor_ids):
        (out, opacity, T_final, last, contrib, ncontrib, l_alpha, l_omega, l_h, l_count, ntaken,
         stats, recs, order, feats_sorted, offsets, ids) = torch.ops.hlc_raster_base.forward(
            means2d, conics, opacities, features, altitude, background, width, height,
            num_contributors, contributor_ids)
        ctx.save_for_backward(recs, order, feats_sorted, offsets, ids, T_final, last, background,
                              ntaken)
        ctx.num_gaussians = means2d.shape[0]
        ctx.shapes = (out.shape, l_omega.shape)
        ctx.mark_non_differentiable(contrib, ncontrib, l_alpha, l_count, stats)
        ctx.set_materialize_grads(False)
        return out, opacity, contrib, ncontrib, stats[0], l_alpha, l_omega, l_h, l_count

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out, g_opacity, _c, _n, _p, _a, g_omega, g_h, _lc):
        recs, order, feats_sorted, offsets, ids, T_final, last, background, ntaken = \
            ctx.saved_tensors
        out_shape, listed_shape = ctx.shapes

        def grad(g, shape):
            return torch.zeros(shape) if g is None else g.to(torch.float32).contiguous()

        g_out, g_opacity = grad(g_out, out_shape), grad(g_opacity, T_final.shape)
        listed = (g_omega is not None or g_h is not None) and listed_shape.numel() > 0
        empty = g_out.new_zeros(0)
        g_omega = grad(g_omega, listed_shape) if listed else empty
        g_h = grad(g_h, listed_shape) if listed else empty
        grads = list(torch.ops.hlc_raster_base.backward(
            recs, order, feats_sorted, offsets, ids, T_final, last, g_out, g_opacity, background,
            ntaken, g_omega, g_h, ctx.num_gaussians))
        grads = [g if need else None
                 for g, need in zip(grads, ctx.needs_input_grad[:4] + ctx.needs_input_grad[5:6])]
        if not listed:
            grads[4] = None
        g_bg = (T_final.unsqueeze(-1) * g_out).sum((0, 1)) if ctx.needs_input_grad[4] else None
        return (*grads[:4], g_bg, grads[4], None, None, None, None)


@contextlib.contextmanager
def use_row_kernels():
    """Inside, every native CPU render (``methods.native.raster_ops.rasterize_cpu``) runs the
    earlier commit's kernels (:func:`load` first)."""
    from methods.native import raster_ops

    saved = raster_ops._RasterizeCPU
    raster_ops._RasterizeCPU = _RasterizeRowKernels
    try:
        yield
    finally:
        raster_ops._RasterizeCPU = saved
