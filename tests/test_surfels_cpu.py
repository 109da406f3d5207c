"""The native CPU surfel rasterizer (csrc/surfel_cpu.cpp) against the PyTorch reference: values
and gradients of every output w.r.t. every surfel parameter, pair counts, reproducibility and
the backend choice."""
import shutil

import pytest
import torch

from methods.native import build as native_build
from methods.surfels.raster_torch import random_surfels
from methods.surfels.rasterizer import project_surfels, rasterize_surfels, render_surfels

A = torch.tensor([[0.9, 0.1, 0.25], [-0.1, 0.95, 0.15], [0.0, 0.0, 30.0]])
B = torch.tensor([0.02, -0.03, 40.0])


@pytest.fixture(scope="module", autouse=True)
def native():
    if shutil.which("c++") is None and native_build.build_error() is None:
        pytest.skip("no C++ compiler on this machine: the cpu backend cannot be built")
    native_build.load_cpu()


def _run(backend, scene, W, H, seed):
    g = torch.Generator().manual_seed(seed)
    C = scene[4].shape[1]
    wts = [torch.randn(H, W, C, generator=g), torch.randn(H, W, generator=g),
           torch.randn(H, W, generator=g) / 30.0, torch.randn(H, W, 3, generator=g),
           torch.randn(H, W, generator=g) * 10.0]
    ins = [t.clone().requires_grad_(True) for t in scene]
    bg = torch.rand(C, generator=g).requires_grad_(True)
    r, _ = render_surfels(*ins, A, B, W, H, bg, 40.0, 1.0 / 30.0, backend=backend)
    outs = (r.features, r.opacity, r.altitude, r.normal, r.distortion)
    sum((w * t).sum() for w, t in zip(wts, outs)).backward()
    return [t.detach() for t in outs], [t.grad for t in ins] + [bg.grad], int(r.pairs)


def _close(a, b, rel):
    return float((a - b).abs().max()) <= rel * max(float(b.abs().max()), 1e-3)


@pytest.mark.parametrize("W, H, N, C, seed", [(37, 29, 400, 3, 0), (64, 48, 1500, 1, 1),
                                              (16, 16, 150, 5, 2)])
def test_cpu_matches_torch_values_and_gradients(W, H, N, C, seed):
    scene = random_surfels(N, seed=seed, dtype=torch.float32, scale=(0.03, 0.2), channels=C)
    (ot, gt, pt), (oc, gc, pc) = _run("torch", scene, W, H, seed), _run("cpu", scene, W, H, seed)
    assert pt == pc and pt > 10 * W * H / 16  # same pairs; overlapping scene
    assert float(ot[1].max()) > 0.95 and float(ot[4].max()) > 1e-3
    for name, a, b in zip(("features", "opacity", "altitude", "normal", "distortion"), oc, ot):
        assert _close(a, b, 2e-5), name
    for name, a, b in zip(("means", "log_scales", "quats", "opacities", "features",
                           "background"), gc, gt):
        assert float(b.abs().max()) > 0, name
        assert _close(a, b, 2e-5), name


def test_cpu_is_reproducible_and_auto_picks_it():
    scene = random_surfels(800, seed=4, dtype=torch.float32, scale=(0.03, 0.2))
    a, b = _run("cpu", scene, 40, 33, 0), _run("auto", scene, 40, 33, 0)
    for x, y in zip(a[0] + a[1], b[0] + b[1]):
        assert torch.equal(x, y)


def test_cpu_empty_and_culled_scenes():
    m, ls, q, o, f = random_surfels(3, seed=0, dtype=torch.float32)
    p = project_surfels(m + 10.0, ls, q, A, B, 8, 8)  # all outside the image
    r = rasterize_surfels(p, o, f, 8, 8, torch.ones(3), backend="cpu")
    assert int(r.pairs) == 0 and torch.equal(r.features, torch.ones(8, 8, 3))
    assert float(r.opacity.abs().max()) == 0.0
