"""Native CPU contributor weights (alpha, T, omega, h per listed contributor, HLC-GS section 3.2)
against the PyTorch reference ``raster_torch.contributor_weights``: values and gradients in
float32, padding anywhere in the list, early termination, K below the real contributor count,
finite differences of the native op itself, the layout and the input checks."""
import shutil

import pytest
import torch

from methods.eogs.raster_torch import contributor_weights as weights_torch
from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import contributor_weights, listed_weights, rasterize
from methods.native import build as native_build

OUTPUTS = ("alpha", "T", "omega", "h")


@pytest.fixture(scope="module", autouse=True)
def native():
    if shutil.which("c++") is None and native_build.build_error() is None:
        pytest.skip("no C++ compiler on this machine: the cpu backend cannot be built")
    native_build.load_cpu()  # a compile error fails every test of this file


def _lists(W, H, n, K, seed, **kw):
    scene = random_scene(W, H, n, channels=1, seed=seed, **kw)
    m, c, o, f, alt = scene
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=K, backend="cpu")
    return (m, c, o, alt), r


def _run(contrib, params, backend, weights, dtype=torch.float32):
    """Outputs and gradients of sum_j <weights_j, output_j> w.r.t. (means2d, conics, opacities,
    altitude)."""
    ins = [p.to(dtype).clone().requires_grad_(True) for p in params]
    outs = contributor_weights(contrib, *ins, backend=backend)
    loss = sum((x * w.to(dtype)).sum() for x, w in zip(outs, weights) if w is not None)
    grads = torch.autograd.grad(loss, ins, allow_unused=True)
    return outs, grads


def _weights(shape, seed, absent=()):
    g = torch.Generator().manual_seed(seed)
    return [None if name in absent else torch.randn(*shape, generator=g) for name in OUTPUTS]


def _assert_match(contrib, params, seed, absent=()):
    w = _weights(contrib.shape, seed, absent)
    (nat, gn), (ref, gr) = _run(contrib, params, "cpu", w), _run(contrib, params, "torch", w,
                                                                  torch.float64)
    for name, a, b in zip(OUTPUTS, nat, ref):
        assert a.shape == contrib.shape and a.dtype == torch.float32
        assert torch.allclose(a.double(), b, rtol=1e-5, atol=1e-6), name
    for name, a, b in zip(("means2d", "conics", "opacities", "altitude"), gn, gr):
        scale = float(b.abs().max())
        assert scale > 0, name  # the loss reaches every input
        assert torch.allclose(a.double(), b, rtol=1e-4, atol=2e-5 * scale), name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_matches_torch_with_padding(seed):
    params, r = _lists(23, 18, 150, 48, seed, radius=(2.0, 7.0))
    counts = r.num_contributors
    assert counts.max() < 48 and (counts < counts.max()).any()  # padding at the list ends
    _assert_match(r.contributors, params, seed)


def test_native_matches_torch_when_k_truncates_and_pixels_terminate():
    # opaque, large Gaussians: pixels terminate early (T < 1e-4), and K = 6 cuts longer lists
    params, r = _lists(20, 17, 300, 6, 4, radius=(4.0, 9.0), opacity=(0.6, 0.99))
    full = rasterize(*params[:3], torch.ones(300, 1), params[3], 20, 17, num_contributors=64,
                     backend="cpu")
    assert (full.num_contributors > 6).any() and full.num_contributors.max() < 64
    assert (full.opacity > 1 - 1e-3).any()  # some pixels reached early termination
    _assert_match(r.contributors, params, 5)


def test_padding_inside_a_list_and_int32_ids():
    params, r = _lists(16, 16, 120, 32, 6, radius=(2.0, 6.0))
    contrib = r.contributors.clone()
    g = torch.Generator().manual_seed(0)
    holes = (torch.rand(contrib.shape, generator=g) < 0.2) & (contrib >= 0)
    contrib[holes] = -1  # the torch rule allows -1 anywhere: zeros, and no factor in T
    assert holes.any()
    _assert_match(contrib, params, 7)
    a64 = contributor_weights(contrib, *params, backend="cpu")
    a32 = contributor_weights(contrib.int(), *params, backend="cpu")
    for x, y in zip(a64, a32):
        assert torch.equal(x, y)


def test_absent_and_expanded_gradients():
    params, r = _lists(15, 13, 100, 16, 8)
    # only omega and h carry a loss (what the HLC-GS layer statistics use)
    _assert_match(r.contributors, params, 9, absent=("alpha", "T"))
    # .sum() hands back a stride-0 gradient
    ins = [p.clone().requires_grad_(True) for p in params]
    ref = [p.double().clone().requires_grad_(True) for p in params]
    g1 = torch.autograd.grad(contributor_weights(r.contributors, *ins)[2].sum(), ins[:3])
    g2 = torch.autograd.grad(weights_torch(r.contributors, *ref)[2].sum(), ref[:3])
    for a, b in zip(g1, g2):
        assert torch.allclose(a.double(), b, rtol=1e-4, atol=1e-5 * float(b.abs().max()))


def test_pixels_without_upstream_gradient_are_skipped_exactly():
    """Most pixels of an HLC-GS view carry an exactly zero loss weight; the native backward skips
    them. Zero the upstream gradient on a pattern of whole pixels (isolated ones, full 16-lane
    runs and partial ones) and compare with the reference."""
    params, r = _lists(37, 11, 150, 12, 4)
    w = _weights(r.contributors.shape, 5, absent=("alpha", "T"))
    keep = torch.zeros(11, 37, 1)
    keep[::3, :] = 1.0  # rows 0, 3, 6, 9 keep theirs; every other 16-lane block has none
    keep[1, 5] = keep[4, 20] = 1.0  # isolated pixels with a gradient
    w = [None if x is None else x * keep for x in w]
    (nat, gn), (ref, gr) = _run(r.contributors, params, "cpu", w), \
        _run(r.contributors, params, "torch", w, torch.float64)
    for name, a, b in zip(("means2d", "conics", "opacities", "altitude"), gn, gr):
        scale = float(b.abs().max())
        assert scale > 0, name
        assert torch.allclose(a.double(), b, rtol=1e-4, atol=2e-5 * scale), name


@pytest.mark.parametrize("K", [3, 16, 64])
def test_render_listed_weights_match_contributor_weights_with_gradients(K):
    """The native render returns its listed contributors' (alpha, omega, h); omega and h
    differentiate through the render's own backward. Values and the gradients of a loss on
    omega, h and the features equal those through contributor_weights (K below and above the
    pixels' contributor counts)."""
    m, c, o, f, alt = random_scene(45, 37, 2500, channels=2, seed=3, opacity=(0.02, 0.4))
    g = torch.Generator().manual_seed(K)
    g_omega, g_h = torch.randn(37, 45, K, generator=g), torch.randn(37, 45, K, generator=g)
    g_feat = torch.randn(37, 45, 2, generator=g)
    grads, values = [], []
    for fused in (False, True):
        ins = [t.clone().requires_grad_(True) for t in (m, c, o, f, alt)]
        r = rasterize(*ins, 45, 37, num_contributors=K, backend="cpu")
        if fused:
            L = r.listed  # tile order: 3 x 3 tiles of 16 x 16 lanes, zero outside the image
            assert [t.shape for t in (L.alpha, L.omega, L.h)] == [(9, 256, K)] * 3
            assert L.count.shape == (9, 256)
            assert torch.equal(L.to_image(L.count), r.num_contributors.long())
            outside = torch.ones(48, 48, dtype=torch.bool)
            outside[:37, :45] = False
            outside = outside.reshape(3, 16, 3, 16).transpose(1, 2).reshape(9, 256)
            assert not L.count[outside].any() and not L.omega.detach()[outside].any()
            outs = listed_weights(r, ins[0], ins[1], ins[2], ins[4])
            assert not outs[0].requires_grad
        else:
            alpha, _, omega, h = contributor_weights(r.contributors, ins[0], ins[1], ins[2], ins[4])
            outs = alpha, omega, h
        loss = (outs[1] * g_omega).sum() + (outs[2] * g_h).sum() + (r.features * g_feat).sum()
        grads.append(torch.autograd.grad(loss, ins))
        values.append([x.detach() for x in outs])
    for a, b, name in zip(*values, ("alpha", "omega", "h")):
        torch.testing.assert_close(b, a, rtol=0, atol=3e-7, msg=name)
    assert float(values[1][1].sum()) > 1.0  # the lists carry real opacity
    for a, b, name in zip(*grads, ("means2d", "conics", "opacities", "features", "altitude")):
        scale = float(a.abs().max())
        assert scale > 0, name
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6 * scale, msg=name)
    # the PyTorch rasterizer keeps none: listed_weights falls back to contributor_weights
    ref = rasterize(m, c, o, f, alt, 45, 37, num_contributors=K, backend="torch")
    assert ref.listed is None
    torch.testing.assert_close(listed_weights(ref, m, c, o, alt)[1], contributor_weights(
        ref.contributors, m, c, o, alt)[2])


def test_render_without_contributor_ids_keeps_the_same_lists():
    """contributor_ids=False: the native CPU render returns no id lists but the same counts,
    listed weights and features; listed_weights reads them. The PyTorch render (which keeps no
    listed weights) returns its ids regardless."""
    m, c, o, f, alt = random_scene(45, 37, 2500, channels=2, seed=4, opacity=(0.02, 0.4))
    full = rasterize(m, c, o, f, alt, 45, 37, num_contributors=16, backend="cpu")
    lean = rasterize(m, c, o, f, alt, 45, 37, num_contributors=16, backend="cpu",
                     contributor_ids=False)
    assert lean.contributors is None and full.contributors is not None
    assert torch.equal(lean.num_contributors, full.num_contributors)
    assert torch.equal(lean.features, full.features)
    for name in ("alpha", "omega", "h", "count"):
        assert torch.equal(getattr(lean.listed, name), getattr(full.listed, name)), name
    torch.testing.assert_close(listed_weights(lean, m, c, o, alt)[1],
                               contributor_weights(full.contributors, m, c, o, alt)[2],
                               rtol=0, atol=3e-7)
    ref = rasterize(m, c, o, f, alt, 45, 37, num_contributors=16, backend="torch",
                    contributor_ids=False)
    assert ref.contributors is not None and ref.listed is None


def test_omega_sums_to_the_rendered_opacity():
    W, H = 40, 33
    m, c, o, f, alt = random_scene(W, H, 500, seed=6)
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=128, backend="cpu")
    assert r.num_contributors.max() < 128  # K covers every contributor
    alpha, T, omega, h = contributor_weights(r.contributors, m, c, o, alt, backend="cpu")
    assert torch.allclose(omega.sum(-1), r.opacity, atol=2e-6)
    valid = r.contributors >= 0
    assert torch.all(alpha[~valid] == 0) and torch.all(T[~valid] == 0)
    assert torch.all(omega[~valid] == 0) and torch.all(h[~valid] == 0)
    assert torch.equal(h[valid], alt[r.contributors[valid]])
    # T is the exclusive product of (1 - alpha): the first entry 1, then T_k+1 = T_k (1 - alpha_k)
    k1 = valid[..., 1:]
    assert torch.all(T[..., 0][valid[..., 0]] == 1)
    assert torch.allclose(T[..., 1:][k1], (T[..., :-1] * (1 - alpha[..., :-1]))[k1], rtol=1e-6)


def test_native_gradient_matches_finite_differences():
    params, r = _lists(12, 11, 40, 16, 10, radius=(3.0, 6.0), opacity=(0.2, 0.8))
    w = _weights(r.contributors.shape, 11)
    _, grads = _run(r.contributors, params, "cpu", w)

    def loss(ps):
        outs = contributor_weights(r.contributors, *ps, backend="cpu")
        return float(sum((x.double() * wj.double()).sum() for x, wj in zip(outs, w)))

    g = torch.Generator().manual_seed(12)
    checked = 0
    for j, p in enumerate(params):
        for _ in range(3):
            i = int(torch.randint(p.numel(), (1,), generator=g))
            eps = 1e-2 * max(1.0, abs(float(p.view(-1)[i])))
            hi, lo = [q.clone() for q in params], [q.clone() for q in params]
            hi[j].view(-1)[i] += eps
            lo[j].view(-1)[i] -= eps
            fd = (loss(hi) - loss(lo)) / (2 * eps)
            an = float(grads[j].view(-1)[i])
            assert abs(fd - an) <= 2e-2 * max(1.0, abs(an)), (j, i, fd, an)
            checked += an != 0.0
    assert checked >= 6  # most probes hit a listed Gaussian


def test_entry_major_layout():
    params, r = _lists(10, 9, 60, 8, 13)
    alpha, T, omega, h = contributor_weights(r.contributors, *params, backend="cpu")
    for x in (alpha, T, omega, h):
        assert x.shape == (9, 10, 8) and x.permute(2, 0, 1).is_contiguous()
    ref = weights_torch(r.contributors, *params)
    assert torch.allclose(omega, ref[2], atol=1e-6)  # the view reads like any [H, W, K] tensor


def test_auto_picks_native_for_float32_and_torch_for_float64():
    params, r = _lists(10, 9, 60, 8, 14)
    auto = contributor_weights(r.contributors, *params)
    assert auto[0].permute(2, 0, 1).is_contiguous()  # the native layout
    dbl = contributor_weights(r.contributors, *(p.double() for p in params))
    assert dbl[0].dtype == torch.float64 and dbl[0].is_contiguous()


def test_bad_input():
    params, r = _lists(10, 9, 60, 8, 15)
    bad = r.contributors.clone()
    bad[0, 0, 0] = 60  # == N
    with pytest.raises(ValueError, match="ids >= N"):
        contributor_weights(bad, *params, backend="cpu")
    with pytest.raises(ValueError, match="contributors must be"):
        contributor_weights(r.contributors.float(), *params)
    with pytest.raises(ValueError, match="conics must have shape"):
        contributor_weights(r.contributors, params[0], params[1][:5], *params[2:])
    with pytest.raises(ValueError, match="backend 'cpu' needs float32"):
        contributor_weights(r.contributors, *(p.double() for p in params), backend="cpu")


@pytest.mark.parametrize("seed,K", [(0, 3), (1, 17), (2, 200)])
def test_listing_matches_torch(seed, K):
    # the CPU forward's branch-free int32 tile lists (written out as int64) against the reference
    W, H = 45, 37
    m, c, o, f, alt = random_scene(W, H, 900, seed=seed, radius=(2.0, 10.0),
                                   opacity=(0.05, 0.99), margin=5.0)
    a = rasterize(m, c, o, f, alt, W, H, num_contributors=K, backend="cpu")
    b = rasterize(m, c, o, f, alt, W, H, num_contributors=K, backend="torch")
    assert a.contributors.dtype == torch.int64 and a.contributors.shape == (H, W, K)
    assert torch.equal(a.contributors, b.contributors)
    assert torch.equal(a.num_contributors, b.num_contributors)
    assert (int(b.num_contributors.max()) == K) == (K < 50)  # truncating and covering cases
