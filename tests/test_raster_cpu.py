"""The C++/OpenMP backend against the torch reference (values, gradients, contributor lists) and
the per-pixel loop; its edge cases, input checks and the backend selection."""
import shutil
import warnings

import pytest
import torch

from methods.eogs import rasterizer
from methods.eogs.raster_torch import random_scene, rasterize_per_pixel
from methods.eogs.rasterizer import contributor_weights, rasterize, render
from methods.native import backends as native_backends
from methods.native import build as native_build


@pytest.fixture(scope="module", autouse=True)
def native():
    """Build the extension once per test session (~20 s cold, cached in .cache/torch_ext)."""
    if shutil.which("c++") is None and native_build.build_error() is None:
        pytest.skip("no C++ compiler on this machine: the cpu backend cannot be built")
    native_build.load_cpu()  # a compile error fails every test of this file


def _both(scene, W, H, bg=None, K=0, seed=0):
    """Run both backends on the same float32 inputs with a random linear loss; return
    {backend: (result, grads of means2d, conics, opacities, features, background)}."""
    m, c, o, f, alt = scene
    C = f.shape[1]
    g = torch.Generator().manual_seed(seed)
    wf, wo = torch.randn(H, W, C, generator=g), torch.randn(H, W, generator=g)
    bg = torch.rand(C, generator=g) if bg is None else bg
    out = {}
    for backend in ("torch", "cpu"):
        ins = [t.clone().requires_grad_(True) for t in (m, c, o, f, bg)]
        r = rasterize(ins[0], ins[1], ins[2], ins[3], alt, W, H, background=ins[4],
                      num_contributors=K, backend=backend)
        ((r.features * wf).sum() + (r.opacity * wo).sum()).backward()
        out[backend] = (r, [t.grad for t in ins])
    return out


def _close(a, b, rel=1e-5):
    a, b = a.detach(), b.detach()
    scale = max(float(b.abs().max()), 1.0)
    return float((a - b).abs().max()) <= rel * scale


@pytest.mark.parametrize("W, H, N, C, seed", [(37, 29, 300, 3, 0), (64, 48, 900, 5, 1),
                                              (16, 16, 200, 1, 2)])
def test_cpu_matches_torch_values_and_gradients(W, H, N, C, seed):
    scene = random_scene(W, H, N, channels=C, radius=(1.0, 9.0), seed=seed, margin=6.0)
    res = _both(scene, W, H, K=8, seed=seed)
    (rt, gt), (rc, gc) = res["torch"], res["cpu"]
    assert _close(rc.features, rt.features) and _close(rc.opacity, rt.opacity)
    assert rt.opacity.max() > 0.9 and rt.num_contributors.max() == 8  # deep enough scene
    assert torch.equal(rc.contributors, rt.contributors)
    assert torch.equal(rc.num_contributors, rt.num_contributors)
    assert int(rc.pairs) == int(rt.pairs)
    for name, a, b in zip(("means2d", "conics", "opacities", "features", "background"), gc, gt):
        assert _close(a, b), name


def test_cpu_contributors_match_per_pixel_loop():
    W, H = 21, 19
    m, c, o, f, alt = random_scene(W, H, 90, radius=(1.5, 7.0), seed=4, margin=4.0)
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=40, backend="cpu")
    ref_f, ref_o, ids = rasterize_per_pixel(m, c, o, f, alt, W, H)
    assert max(len(i) for i in ids) > 5
    for p, lst in enumerate(ids):
        y, x = divmod(p, W)
        assert r.contributors[y, x, :len(lst)].tolist() == lst
        assert torch.all(r.contributors[y, x, len(lst):] == -1)
        assert int(r.num_contributors[y, x]) == len(lst)
    assert torch.allclose(r.features.double(), ref_f, atol=1e-5)
    assert torch.allclose(r.opacity.double(), ref_o, atol=1e-5)


def test_cpu_contributor_weights_sum_to_opacity():
    W, H = 40, 33
    m, c, o, f, alt = random_scene(W, H, 500, seed=6)
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=128, backend="cpu")
    assert r.num_contributors.max() < 128  # K covers every contributor
    _, _, omega, _ = contributor_weights(r.contributors, m, c, o, alt)
    assert torch.allclose(omega.sum(-1), r.opacity, atol=1e-5)


def test_cpu_early_termination_and_hidden_gaussians():
    n = 12
    m = torch.tensor([[4.5, 4.5]]).repeat(n + 1, 1)
    c = torch.tensor([[0.5, 0.0, 0.5]]).repeat(n + 1, 1)
    o = torch.full((n + 1,), 0.8)
    f = torch.arange(n + 1, dtype=torch.float32)[:, None]
    alt = torch.arange(n + 1, 0, -1, dtype=torch.float32)
    res = _both((m, c, o, f, alt), 9, 9, K=n + 1)
    (rt, gt), (rc, gc) = res["torch"], res["cpu"]
    assert int(rc.num_contributors[4, 4]) == 5  # T = 0.2^5; a 6th would go below 1e-4
    assert rc.contributors[4, 4, :6].tolist() == [0, 1, 2, 3, 4, -1]
    assert torch.equal(rc.contributors, rt.contributors)
    assert torch.equal(rc.num_contributors, rt.num_contributors)
    for a, b in zip(gc, gt):
        assert _close(a, b)


def test_cpu_empty_outside_and_culled():
    bg = torch.tensor([0.25, 0.5], requires_grad=True)
    z = torch.zeros(0)
    r = rasterize(z.view(0, 2), z.view(0, 3), z, z.view(0, 2), z, 5, 4, background=bg,
                  num_contributors=2, backend="cpu")
    assert torch.equal(r.features, bg.detach().expand(4, 5, 2))
    assert torch.all(r.opacity == 0) and torch.all(r.contributors == -1)
    r.features[..., 1].sum().backward()
    assert bg.grad.tolist() == [0.0, 20.0]
    # off the image, invalid conics, opacity below 1/255: nothing rendered, zero gradients
    m = torch.tensor([[-30.0, 5.0], [5.0, 40.0], [5.0, 5.0], [5.0, 5.0], [5.0, 5.0]],
                     requires_grad=True)
    c = torch.tensor([[0.3, 0.0, 0.3]] * 2 + [[0.0, 0.0, 0.3], [0.3, 0.4, 0.3], [0.3, 0, 0.3]],
                     requires_grad=True)
    o = torch.tensor([0.9, 0.9, 0.9, 0.9, 0.003], requires_grad=True)
    f = torch.ones(5, 2, requires_grad=True)
    r = rasterize(m, c, o, f, torch.zeros(5), 10, 10, num_contributors=2, backend="cpu")
    assert torch.all(r.opacity == 0) and torch.all(r.features == 0) and int(r.pairs) == 0
    (r.features.sum() + r.opacity.sum()).backward()
    for t in (m, c, o, f):
        assert torch.all(t.grad == 0)


def test_cpu_near_degenerate_conics_stay_finite():
    W = H = 24
    m = torch.tensor([[12.0, 12.0], [3.0, 20.0], [20.0, 4.0], [12.0, 12.0]])
    c = torch.tensor([[1e6, 0.0, 1e-6], [1e-7, 0.0, 1e-7], [3.3, 3.3 * (1 - 1e-6), 3.3],
                      [1e30, 0.0, 1e30]])
    o = torch.tensor([0.9, 0.5, 0.9, 0.9])
    f = torch.rand(4, 3, generator=torch.Generator().manual_seed(0))
    res = _both((m, c, o, f, torch.tensor([4.0, 3.0, 2.0, 1.0])), W, H, K=4)
    (rt, gt), (rc, gc) = res["torch"], res["cpu"]
    for t in [rc.features, rc.opacity] + gc:
        assert torch.isfinite(t).all()
    assert torch.equal(rc.contributors, rt.contributors)
    assert rc.opacity.min() > 0.3  # the 1e-7 conic covers the whole image
    for a, b in zip(gc, gt):
        assert _close(a, b, rel=1e-4)


def test_cpu_render_through_projection_matches_torch():
    g = torch.Generator().manual_seed(3)
    N, W, H = 400, 48, 40
    means = (torch.rand(N, 3, generator=g) - 0.5) * 1.8
    log_scales = torch.log(0.02 + 0.05 * torch.rand(N, 3, generator=g))
    quats = torch.randn(N, 4, generator=g)
    opac = torch.rand(N, generator=g)
    feats = torch.rand(N, 3, generator=g)
    A = torch.tensor([[0.9, 0.1, 0.05], [-0.08, 1.1, 0.12], [0.0, 0.0, 30.0]])
    b = torch.tensor([0.02, -0.03, 5.0])
    grads = {}
    for backend in ("torch", "cpu"):
        ins = [t.clone().requires_grad_(True) for t in (means, log_scales, quats, opac, feats)]
        r, p = render(*ins, A, b, W, H, backend=backend)
        (r.features.sum() + (r.opacity ** 2).sum()).backward()
        grads[backend] = [t.grad for t in ins]
    for a, b_ in zip(grads["cpu"], grads["torch"]):
        assert _close(a, b_, rel=2e-5)


def test_cpu_results_do_not_depend_on_thread_count():
    W, H = 80, 64
    scene = random_scene(W, H, 1500, seed=8)
    n0 = torch.get_num_threads()
    outs = []
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            outs.append(_both(scene, W, H, K=4)["cpu"])
    finally:
        torch.set_num_threads(n0)
    (r1, g1), (r2, g2) = outs
    assert torch.equal(r1.features, r2.features) and torch.equal(r1.contributors, r2.contributors)
    for a, b in zip(g1, g2):
        assert _close(a, b, rel=1e-6)


def test_cpu_rejects_bad_input():
    z = torch.zeros
    with pytest.raises(ValueError, match="float32"):
        rasterize(z(3, 2).double(), z(3, 3).double(), z(3).double(), z(3, 1).double(),
                  z(3).double(), 4, 4, backend="cpu")
    bad = z(3, 3)
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match="conics has non-finite"):
        rasterize(z(3, 2), bad, z(3), z(3, 1), z(3), 4, 4, backend="cpu")


def test_auto_backend_choice_and_fallback_warning(monkeypatch):
    m, c, o, f, alt = random_scene(16, 16, 50, seed=1)
    assert rasterizer._resolve_backend("auto", m.device, torch.float32) == "cpu"
    assert rasterizer._resolve_backend("auto", m.device, torch.float64) == "torch"
    r_auto = rasterize(m, c, o, f, alt, 16, 16)
    r_cpu = rasterize(m, c, o, f, alt, 16, 16, backend="cpu")
    assert torch.equal(r_auto.features, r_cpu.features)
    # no native build: one warning naming the reason, then the torch backend
    monkeypatch.setattr(native_build, "cpu_available", lambda: False)
    monkeypatch.setattr(native_build, "build_error", lambda backend="cpu": "no C++ compiler found")
    monkeypatch.setattr(native_backends, "_warned", set())
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler found"):
        r1 = rasterize(m, c, o, f, alt, 16, 16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rasterize(m, c, o, f, alt, 16, 16)  # warned once only
    assert _close(r1.features, r_cpu.features)


def test_missing_compiler_is_a_clear_build_error(monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler-hlcbench")
    with pytest.raises(native_build.NativeBuildError, match="no C\\+\\+ compiler"):
        native_build._build(native_build._CPU)


def test_the_covariance_dilation_is_one_named_constant():
    """0.3 px^2 on the projected covariance's diagonal: COV2D_DILATION in csrc/gauss_math.h, used
    by its one projection (projected_cov, which both backends' kernels and the CUDA check call;
    no literal there), equal to the torch front-end's."""
    import re
    from pathlib import Path

    from methods.eogs.rasterizer import COV2D_DILATION

    csrc = Path(__file__).resolve().parents[1] / "csrc"
    header = re.search(r"constexpr float COV2D_DILATION = ([0-9.]+)f;",
                       (csrc / "gauss_math.h").read_text())
    assert header is not None and float(header.group(1)) == COV2D_DILATION
    assert "+= COV2D_DILATION" in (csrc / "gauss_math.h").read_text()
    for name in ("raster_cuda.cu", "raster_cuda_check.cpp", "raster_cpu_project.cpp"):
        source = (csrc / name).read_text()
        assert "gm::project_one" in source and not re.search(r"\b0\.3f?\b", source), name


def _projection_case(seed: int, N: int = 3000):
    """Random Gaussians in a tilted affine view, with the edge cases folded in: tiny scales
    (the 0.3 px^2 dilation alone), flat ones, unnormalised and near-zero quaternions, and some
    outside the image (radius 0)."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(N, 3, generator=g) - 0.5) * torch.tensor([2.6, 2.6, 40.0])
    log_scales = torch.log(0.002 + 0.05 * torch.rand(N, 3, generator=g))
    log_scales[::7, 2] = -12.0  # flat discs
    log_scales[::11] = -15.0  # far below a pixel
    quats = torch.randn(N, 4, generator=g) * 3.0
    quats[::13] *= 1e-6
    A = torch.tensor([[0.9, 0.1, 0.015], [-0.08, 1.1, -0.02], [0.02, -0.01, 1.0]])
    b = torch.tensor([0.02, -0.03, 55.0])
    return means, log_scales, quats, A, b


@pytest.mark.parametrize("seed", [0, 1])
def test_cpu_projection_matches_torch_values_and_gradients(seed):
    """The native projection (gauss_math.h's project_one / project_one_vjp) against the torch
    code: same radii, float32-close 2-D means, conics and altitude, and gradients of a random
    linear loss to means, log-scales and quaternions."""
    means, log_scales, quats, A, b = _projection_case(seed)
    W, H = 96, 80
    g = torch.Generator().manual_seed(100 + seed)
    w = [torch.randn(len(means), k, generator=g) for k in (2, 3, 1)]
    outs, grads = {}, {}
    for backend in ("torch", "cpu"):
        ins = [t.clone().requires_grad_(True) for t in (means, log_scales, quats)]
        p = rasterizer.project_gaussians(*ins, A, b, W, H, backend=backend)
        ((p.means2d * w[0]).sum() + (p.conics * w[1]).sum() + (p.altitude * w[2][:, 0]).sum()
         ).backward()
        outs[backend], grads[backend] = p, [t.grad for t in ins]
    ref, got = outs["torch"], outs["cpu"]
    assert torch.equal(got.radii, ref.radii)
    assert 0 < int((ref.radii == 0).sum()) < len(means)  # both culled and kept cases
    for key in ("means2d", "conics", "altitude"):
        a, r = getattr(got, key).detach(), getattr(ref, key).detach()
        assert torch.allclose(a, r, rtol=2e-5, atol=1e-5 * float(r.abs().max())), key
    for name, a, r in zip(("means", "log_scales", "quats"), grads["cpu"], grads["torch"]):
        assert float(r.abs().max()) > 0
        assert torch.allclose(a, r, rtol=1e-3, atol=1e-4 * float(r.abs().max())), name


def test_projection_backend_choice():
    """"auto" takes the native projection for float32 (it differs from the torch code in the last
    bits), the torch code for float64 and for a camera with gradient; "cpu" refuses float64."""
    means, log_scales, quats, A, b = _projection_case(3, N=500)
    auto = rasterizer.project_gaussians(means, log_scales, quats, A, b, 64, 64)
    native = rasterizer.project_gaussians(means, log_scales, quats, A, b, 64, 64, backend="cpu")
    ref = rasterizer.project_gaussians(means, log_scales, quats, A, b, 64, 64, backend="torch")
    assert torch.equal(auto.conics, native.conics) and not torch.equal(native.conics, ref.conics)
    A_grad = A.clone().requires_grad_(True)
    with_grad = rasterizer.project_gaussians(means, log_scales, quats, A_grad, b, 64, 64)
    assert torch.equal(with_grad.conics.detach(), ref.conics)
    with pytest.raises(ValueError, match="backend 'cpu' needs float32"):
        rasterizer.project_gaussians(means.double(), log_scales.double(), quats.double(),
                                     A.double(), b.double(), 64, 64, backend="cpu")
