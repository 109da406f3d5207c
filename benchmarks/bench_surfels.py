"""Speed of the surfel rasterizer against the 3-D one (issue 28): forward + backward of the native
CPU backends at 128 x 128 / 10k, 256 x 256 / 40k and 512 x 512 / 150k primitives, in one process
on the same thread count, interleaved round by round so that a loaded machine slows both alike.

Both get 3-channel features and footprints of 2-4 px (3-sigma radius): the 3-D scenes are
:func:`methods.eogs.raster_torch.random_scene`'s, the surfels the same centres, opacities and
features with a random B (singular values matching those radii) and a random altitude plane and
normal. The 3-D backward gets upstream gradients on colour and opacity, the surfel one on all
five of its outputs (colour, opacity, altitude, normal, distortion), as ``2dgs`` trains.

    python benchmarks/bench_surfels.py [--rounds 7] [--threads 2] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time

import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import rasterize
from methods.native import build as native_build
from methods.surfels.raster_torch import SurfelProjection
from methods.surfels.rasterizer import rasterize_surfels

SIZES = [(128, 10_000), (256, 40_000), (512, 150_000)]


def surfel_scene(size: int, n: int, seed: int = 0):
    """Surfels in projected form with the 3-D scene's centres, opacities and features."""
    m, _, o, f, alt = random_scene(size, size, n, channels=3, radius=(2.0, 4.0), seed=seed)
    g = torch.Generator().manual_seed(seed + 1)
    s1 = (2.0 + 2.0 * torch.rand(n, generator=g)) / 3.0
    s2 = s1 * (0.5 + 0.5 * torch.rand(n, generator=g))
    th = math.pi * torch.rand(n, generator=g)
    c, s = torch.cos(th), torch.sin(th)
    # B = R diag(s1, s2): B^-1 = diag(1/s1, 1/s2) R^T
    binv = torch.stack([c / s1, s / s1, -s / s2, c / s2], 1)
    plane = torch.stack([alt, torch.randn(n, generator=g), torch.randn(n, generator=g)], 1)
    nrm = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=1)
    return [t.contiguous() for t in (m, binv, plane, nrm, o, f)]


def _median_ms(fn, rounds):
    ts = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def run(rounds: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    native_build.load_cpu()
    rows = []
    for size, n in SIZES:
        m, cn, o, f, alt = random_scene(size, size, n, channels=3, radius=(2.0, 4.0), seed=0)
        g3 = [t.clone().requires_grad_(True) for t in (m, cn, o, f)]
        sf = [t.clone().requires_grad_(True) for t in surfel_scene(size, n)]
        gen = torch.Generator().manual_seed(2)
        up = [torch.rand(size, size, 3, generator=gen), torch.rand(size, size, generator=gen),
              torch.rand(size, size, generator=gen), torch.rand(size, size, 3, generator=gen),
              torch.rand(size, size, generator=gen)]

        def step3d():
            r = rasterize(*g3, alt, size, size, backend="cpu")
            torch.autograd.backward([r.features, r.opacity], up[:2])
            return r

        def step_surfel():
            r = rasterize_surfels(SurfelProjection(*sf[:4]), sf[4], sf[5], size, size,
                                  depth_offset=50.0, depth_scale=0.01, backend="cpu")
            torch.autograd.backward([r.features, r.opacity, r.altitude, r.normal, r.distortion],
                                    up)
            return r

        pairs3, pairs_s = int(step3d().pairs), int(step_surfel().pairs)  # warm-up
        t3, ts = [], []
        for _ in range(rounds):  # interleaved
            t3.append(_median_ms(step3d, 1))
            ts.append(_median_ms(step_surfel, 1))
        m3, ms = statistics.median(t3), statistics.median(ts)
        rows.append({"size": size, "n": n, "gaussian3d_ms": round(m3, 2),
                     "surfel_ms": round(ms, 2), "ratio_surfel_over_3d": round(ms / m3, 2),
                     "pairs_3d": pairs3, "pairs_surfel": pairs_s,
                     "surfel_pairs_per_s": round(pairs_s / (ms / 1e3)),
                     "gaussian3d_pairs_per_s": round(pairs3 / (m3 / 1e3))})
        print(json.dumps(rows[-1]), flush=True)
    return {"threads": threads, "rounds": rounds, "machine": platform.processor() or
            platform.machine(), "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    res = run(a.rounds, a.threads)
    if a.out:
        from metrics.raster_io import atomic_write_text

        atomic_write_text(a.out, json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
