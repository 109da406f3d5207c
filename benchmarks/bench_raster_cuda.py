"""CUDA rasterizer timings (issue 8), forward + backward, 3-channel features, radii 2-4 px:
512 x 512 / 150k and 800 x 800 / 600k Gaussians, and the CPU backend on the first for the
ratio. Skipped without a CUDA device. The comparison with gsplat's orthographic rasterizer on
3-D affine views is benchmarks/gpu/render_bench.py (run by benchmarks/gpu/check.sh).

    python -m pytest benchmarks/bench_raster_cuda.py --benchmark-only -s
"""
from __future__ import annotations

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import rasterize
from methods.native import build as native_build

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

SIZES = [(512, 150_000), (800, 600_000)]


def _scene(size, n, device):
    m, c, o, f, alt = random_scene(size, size, n, channels=3, radius=(2.0, 4.0), seed=0)
    ins = [t.to(device).requires_grad_(True) for t in (m, c, o, f)]
    g = torch.Generator().manual_seed(1)
    gf = torch.rand(size, size, 3, generator=g).to(device)
    go = torch.rand(size, size, generator=g).to(device)
    return ins, alt.to(device), gf, go


def _step(ins, alt, gf, go, size, backend):
    for t in ins:
        t.grad = None
    r = rasterize(*ins, alt, size, size, backend=backend)
    torch.autograd.backward([r.features, r.opacity], [gf, go])
    if ins[0].is_cuda:
        torch.cuda.synchronize()
    return r


@pytest.mark.parametrize("size, n", SIZES, ids=[f"{s}px-{n // 1000}k" for s, n in SIZES])
def test_cuda_forward_backward(benchmark, size, n):
    native_build.load_cuda()
    ins, alt, gf, go = _scene(size, n, "cuda")
    r = _step(ins, alt, gf, go, size, "cuda")
    torch.cuda.reset_peak_memory_stats()
    benchmark.pedantic(_step, args=(ins, alt, gf, go, size, "cuda"), rounds=20, warmup_rounds=3,
                       iterations=1)
    med = benchmark.stats.stats.median
    benchmark.extra_info.update({"pairs": int(r.pairs), "pairs_per_s": int(r.pairs) / med,
                                 "peak_gpu_mb": torch.cuda.max_memory_allocated() / 2**20})
    print(f"\ncuda {size}x{size}/{n}: median {1e3 * med:.2f} ms, "
          f"{int(r.pairs) / med / 1e9:.2f} G pairs/s, peak "
          f"{torch.cuda.max_memory_allocated() / 2**20:.0f} MB")


def test_cpu_same_inputs_512(benchmark):
    native_build.load_cpu()
    ins, alt, gf, go = _scene(512, 150_000, "cpu")
    benchmark.pedantic(_step, args=(ins, alt, gf, go, 512, "cpu"), rounds=5, warmup_rounds=1,
                       iterations=1)
