"""CUDA backend parity with the torch reference (values, gradients, contributor lists, the
listed contributors' weights and HLC-GS's layer statistics and losses computed from them) and
the projection kernel against the torch projection. Needs a CUDA device; skipped without one.

``HLCBENCH_GPU_TESTS_ON_CPU=1`` (the dry run of benchmarks/gpu/check.sh --cpu) runs the same
cases with the native CPU backend in place of the CUDA one, on CPU tensors, so the test code
itself is proven before device time is spent; the CUDA-kernel-only cases skip then."""
import os

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import listed_weights, project_gaussians, rasterize, render
from methods.hlcgs.objective import hlc_losses
from methods.layers.config import HLCConfig
from methods.layers.diagnostics import contributor_statistics
from methods.native import build as native_build

ON_CPU = os.environ.get("HLCBENCH_GPU_TESTS_ON_CPU") == "1"
DEVICE = BACKEND = "cpu" if ON_CPU else "cuda"
pytestmark = [pytest.mark.gpu] if ON_CPU else [
    pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]
cuda_only = pytest.mark.skipif(ON_CPU, reason="CUDA kernels only (no CPU counterpart)")
DRY_MAX_PIXELS = 16384  # the dry run proves the code on small views; the large ones are GPU work


def _size_case(W, H, *rest):
    marks = [pytest.mark.skip(reason="dry run: large views run on the GPU only")] \
        if ON_CPU and W * H > DRY_MAX_PIXELS else []
    return pytest.param(W, H, *rest, marks=marks)


@pytest.fixture(scope="module", autouse=True)
def native():
    # a build error fails every test of this file
    (native_build.load_cpu if ON_CPU else native_build.load_cuda)()


def _close(a, b, rel=1e-5):
    a, b = a.detach().float().cpu(), b.detach().float().cpu()
    return float((a - b).abs().max()) <= rel * max(float(b.abs().max()), 1.0)


def _both(scene, W, H, K, seed=0):
    m, c, o, f, alt = (t.to(DEVICE) for t in scene)
    C = f.shape[1]
    g = torch.Generator().manual_seed(seed)
    wf = torch.randn(H, W, C, generator=g).to(DEVICE)
    wo = torch.randn(H, W, generator=g).to(DEVICE)
    bg = torch.rand(C, generator=g).to(DEVICE)
    out = {}
    for backend in ("torch", BACKEND):
        ins = [t.clone().requires_grad_(True) for t in (m, c, o, f, bg)]
        r = rasterize(ins[0], ins[1], ins[2], ins[3], alt, W, H, background=ins[4],
                      num_contributors=K, backend=backend)
        ((r.features * wf).sum() + (r.opacity * wo).sum()).backward()
        out[backend] = (r, [t.grad for t in ins])
    return out


@pytest.mark.parametrize("W, H, N, C, K, seed", [
    _size_case(37, 29, 300, 3, 8, 0), _size_case(96, 80, 3000, 5, 8, 1),
    _size_case(40, 40, 500, 20, 8, 2), _size_case(256, 192, 20000, 3, 64, 3)])
def test_cuda_matches_torch(W, H, N, C, K, seed):
    scene = random_scene(W, H, N, channels=C, radius=(1.0, 9.0), seed=seed, margin=6.0)
    res = _both(scene, W, H, K=K, seed=seed)
    (rt, gt), (rc, gc) = res["torch"], res[BACKEND]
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
    assert int(res[BACKEND][0].num_contributors[4, 4]) == 5
    assert torch.equal(res[BACKEND][0].contributors.cpu(), res["torch"][0].contributors.cpu())
    z = torch.zeros(0, device=DEVICE)
    bg = torch.tensor([0.25, 0.5], device=DEVICE)
    r = rasterize(z.view(0, 2), z.view(0, 3), z, z.view(0, 2), z, 5, 4, background=bg,
                  backend=BACKEND)
    assert torch.equal(r.features, bg.expand(4, 5, 2)) and torch.all(r.opacity == 0)
    bad = torch.zeros(3, 3, device=DEVICE)
    bad[0, 0] = float("inf")
    with pytest.raises(ValueError, match="conics has non-finite"):
        rasterize(torch.zeros(3, 2, device=DEVICE), bad, torch.zeros(3, device=DEVICE),
                  torch.zeros(3, 1, device=DEVICE), torch.zeros(3, device=DEVICE), 4, 4,
                  backend=BACKEND)


def _listed(backend, scene, W, H, K, with_hlc=False, gsd=0.5, seed=0):
    """Render ``scene`` with ``backend`` listing K contributors per pixel; the listed weights
    (alpha, omega, h in image order) and, with ``with_hlc``, HLC-GS's statistics of them as its
    training step computes them (render order, then the losses, eqs. 8, 11, 13); gradients of
    a fixed random weighting of omega and h (or of the three HLC losses) with respect to the
    render's four inputs."""
    ins = [t.to(DEVICE).clone().requires_grad_(True) for t in scene[:3]]
    feats = scene[3].to(DEVICE)
    alt = scene[4].to(DEVICE).clone().requires_grad_(True)
    r = rasterize(ins[0], ins[1], ins[2], feats, alt, W, H, num_contributors=K, backend=backend)
    out = {"result": r}
    if with_hlc:
        cfg = HLCConfig(contributors=K)
        proj = type("P", (), {"means2d": ins[0], "conics": ins[1], "altitude": alt})
        stats = contributor_statistics(r, proj, ins[2], gsd, cfg, image_order=False)
        losses = hlc_losses(stats, cfg)
        (losses.dom + losses.sec + losses.far).backward()
        out["losses"] = losses
        out["stats"] = contributor_statistics(r, proj, ins[2], gsd, cfg)  # image order
    else:
        alpha, omega, h = listed_weights(r, ins[0], ins[1], ins[2], alt)
        g = torch.Generator().manual_seed(seed)
        w1, w2 = (torch.randn(omega.shape, generator=g).to(DEVICE) for _ in range(2))
        ((omega * w1).sum() + (h * w2).sum()).backward()
        out["weights"] = (alpha, omega, h)
    out["grads"] = [t.grad for t in ins + [alt]]
    return out


@pytest.mark.parametrize("W, H, N, K, seed", [(45, 37, 600, 8, 0), (128, 96, 12000, 64, 1)])
def test_listed_weights_match_torch(W, H, N, K, seed):
    """alpha, omega and h of each pixel's first K contributors (HLC-GS section 3.2) and their
    gradients (omega and h differentiable)."""
    scene = random_scene(W, H, N, radius=(1.0, 8.0), opacity=(0.02, 0.4), seed=seed,
                         margin=4.0)
    ref, got = _listed("torch", scene, W, H, K), _listed(BACKEND, scene, W, H, K)
    assert int(ref["result"].num_contributors.max()) == K  # some lists are truncated
    for name, a, b in zip(("alpha", "omega", "h"), got["weights"], ref["weights"]):
        assert a.shape == (H, W, K) and _close(a, b), name
    for name, a, b in zip(("means2d", "conics", "opacities", "altitude"), got["grads"],
                          ref["grads"]):
        assert float(b.abs().max()) > 0 and _close(a, b, rel=2e-5), name


PIXEL_FIELDS = ("valid", "opacity", "sigma_h", "rho_sigma", "H_dom", "C_dom", "G_dom", "U_dom",
                "R_hlc", "B_sec", "F_far")


@pytest.mark.parametrize("W, H, N, seed", [_size_case(64, 48, 2500, 0),
                                            _size_case(160, 128, 16000, 1)])
def test_hlcgs_listed_contributor_path_matches_torch(W, H, N, seed):
    """HLC-GS's path through the listed contributors (K = 64, as its training step runs it):
    render, listed weights, layer statistics (eqs. 2-7, 9, 10, 12), losses and their gradients
    back to the render's inputs."""
    g = torch.Generator().manual_seed(seed)
    m, c, o, f, _ = random_scene(W, H, N, radius=(2.0, 9.0), opacity=(0.2, 0.9), seed=seed,
                                 margin=4.0)
    # a few height layers 2-12 m apart with 0-1 m roughness: multi-layer pixels, as on roofs
    alt = (torch.randint(0, 4, (N,), generator=g) * (2.0 + 10.0 * torch.rand(N, generator=g))
           + torch.rand(N, generator=g))
    scene = (m, c, o, f, alt)
    ref, got = (_listed(b, scene, W, H, 64, with_hlc=True) for b in ("torch", BACKEND))
    s_ref, s_got = ref["stats"], got["stats"]
    assert int((s_ref.n_layers >= 2).sum()) > 0.1 * W * H and float(s_ref.valid.sum()) > 0
    assert torch.equal(s_got.n_layers.cpu(), s_ref.n_layers.cpu())
    assert torch.equal(s_got.m.cpu(), s_ref.m.cpu())
    for name in PIXEL_FIELDS:
        scale = 40.0 if name == "H_dom" else 1.0  # altitudes of tens of metres
        a, b = (getattr(s, name).detach().double().cpu() for s in (s_got, s_ref))
        assert float((a - b).abs().max()) <= 2e-4 * scale, name
    for term in ("dom", "sec", "far"):
        a, b = float(getattr(got["losses"], term)), float(getattr(ref["losses"], term))
        assert abs(a - b) <= 1e-4 * max(abs(b), 1e-3), term
    assert float(ref["losses"].dom) > 0 and float(ref["losses"].sec) > 0
    for name, a, b in zip(("means2d", "conics", "opacities", "altitude"), got["grads"],
                          ref["grads"]):
        assert float(b.abs().max()) > 0 and _close(a, b, rel=1e-3), name


@cuda_only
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


@cuda_only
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
