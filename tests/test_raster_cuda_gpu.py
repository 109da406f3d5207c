"""CUDA backend parity with the torch reference (values, gradients, contributor lists) and the
projection kernel against the torch projection. Needs a CUDA device; skipped without one."""
import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import project_gaussians, rasterize, render
from methods.native import build as native_build

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.fixture(scope="module", autouse=True)
def native():
    native_build.load_cuda()  # a build error fails every test of this file


def _close(a, b, rel=1e-5):
    a, b = a.detach().float().cpu(), b.detach().float().cpu()
    return float((a - b).abs().max()) <= rel * max(float(b.abs().max()), 1.0)


def _both(scene, W, H, K, seed=0):
    m, c, o, f, alt = (t.cuda() for t in scene)
    C = f.shape[1]
    g = torch.Generator().manual_seed(seed)
    wf, wo = torch.randn(H, W, C, generator=g).cuda(), torch.randn(H, W, generator=g).cuda()
    bg = torch.rand(C, generator=g).cuda()
    out = {}
    for backend in ("torch", "cuda"):
        ins = [t.clone().requires_grad_(True) for t in (m, c, o, f, bg)]
        r = rasterize(ins[0], ins[1], ins[2], ins[3], alt, W, H, background=ins[4],
                      num_contributors=K, backend=backend)
        ((r.features * wf).sum() + (r.opacity * wo).sum()).backward()
        out[backend] = (r, [t.grad for t in ins])
    return out


@pytest.mark.parametrize("W, H, N, C, seed", [(37, 29, 300, 3, 0), (96, 80, 3000, 5, 1),
                                              (40, 40, 500, 20, 2)])
def test_cuda_matches_torch(W, H, N, C, seed):
    scene = random_scene(W, H, N, channels=C, radius=(1.0, 9.0), seed=seed, margin=6.0)
    res = _both(scene, W, H, K=8, seed=seed)
    (rt, gt), (rc, gc) = res["torch"], res["cuda"]
    assert _close(rc.features, rt.features) and _close(rc.opacity, rt.opacity)
    assert torch.equal(rc.contributors.cpu(), rt.contributors.cpu())
    assert torch.equal(rc.num_contributors.cpu(), rt.num_contributors.cpu())
    assert int(rc.pairs) == int(rt.pairs)
    for name, a, b in zip(("means2d", "conics", "opacities", "features", "background"), gc, gt):
        assert _close(a, b, rel=2e-5), name


def test_cuda_early_termination_empty_and_bad_input():
    n = 12
    m = torch.tensor([[4.5, 4.5]]).repeat(n, 1)
    c = torch.tensor([[0.5, 0.0, 0.5]]).repeat(n, 1)
    scene = (m, c, torch.full((n,), 0.8), torch.arange(n, dtype=torch.float32)[:, None],
             torch.arange(n, 0, -1, dtype=torch.float32))
    res = _both(scene, 9, 9, K=n)
    assert int(res["cuda"][0].num_contributors[4, 4]) == 5
    assert torch.equal(res["cuda"][0].contributors.cpu(), res["torch"][0].contributors.cpu())
    z = torch.zeros(0, device="cuda")
    bg = torch.tensor([0.25, 0.5], device="cuda")
    r = rasterize(z.view(0, 2), z.view(0, 3), z, z.view(0, 2), z, 5, 4, background=bg,
                  backend="cuda")
    assert torch.equal(r.features, bg.expand(4, 5, 2)) and torch.all(r.opacity == 0)
    bad = torch.zeros(3, 3, device="cuda")
    bad[0, 0] = float("inf")
    with pytest.raises(ValueError, match="conics has non-finite"):
        rasterize(torch.zeros(3, 2, device="cuda"), bad, torch.zeros(3, device="cuda"),
                  torch.zeros(3, 1, device="cuda"), torch.zeros(3, device="cuda"), 4, 4,
                  backend="cuda")


def test_cuda_projection_matches_torch():
    g = torch.Generator().manual_seed(5)
    N, W, H = 2000, 64, 48
    means = ((torch.rand(N, 3, generator=g) - 0.5) * 1.8).cuda()
    log_scales = torch.log(0.01 + 0.05 * torch.rand(N, 3, generator=g)).cuda()
    quats = torch.randn(N, 4, generator=g).cuda()
    A = torch.tensor([[0.9, 0.1, 0.05], [-0.08, 1.1, 0.12], [0.0, 0.0, 30.0]]).cuda()
    b = torch.tensor([0.02, -0.03, 5.0]).cuda()
    outs, grads = {}, {}
    w = [torch.randn(N, k, generator=g).cuda() for k in (2, 3, 1)]
    for backend in ("torch", "cuda"):
        ins = [t.clone().requires_grad_(True) for t in (means, log_scales, quats)]
        p = project_gaussians(*ins, A, b, W, H, backend=backend)
        ((p.means2d * w[0]).sum() + (p.conics * w[1]).sum() + (p.altitude * w[2][:, 0]).sum()
         ).backward()
        outs[backend], grads[backend] = p, [t.grad for t in ins]
    for key in ("means2d", "conics", "altitude"):
        assert _close(getattr(outs["cuda"], key), getattr(outs["torch"], key)), key
    assert torch.equal(outs["cuda"].radii.cpu(), outs["torch"].radii.cpu())
    for a, b_ in zip(grads["cuda"], grads["torch"]):
        assert _close(a, b_, rel=1e-4)


def test_auto_picks_cuda_and_render_runs():
    m, c, o, f, alt = (t.cuda() for t in random_scene(32, 32, 200, seed=3))
    r_auto = rasterize(m, c, o, f, alt, 32, 32)
    r_cuda = rasterize(m, c, o, f, alt, 32, 32, backend="cuda")
    assert torch.equal(r_auto.features, r_cuda.features)
    means = torch.rand(100, 3, device="cuda") - 0.5
    res, proj = render(means, torch.full((100, 3), -3.0, device="cuda"),
                       torch.tensor([[1.0, 0, 0, 0]], device="cuda").repeat(100, 1),
                       torch.full((100,), 0.5, device="cuda"), torch.rand(100, 3, device="cuda"),
                       torch.eye(3, device="cuda"), torch.zeros(3, device="cuda"), 32, 32)
    assert res.features.is_cuda and torch.isfinite(res.features).all()
