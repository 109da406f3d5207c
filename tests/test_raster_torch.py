"""The pure-PyTorch rasterizer (the specification) against a literal per-pixel loop, gradcheck
in float64 (with and without the projection), and its edge cases. No native build needed."""
import math

import numpy as np
import pytest
import torch

from methods.eogs.raster_torch import (ALPHA_MIN, T_EPS, random_scene, rasterize_per_pixel,
                                       support_boxes)
from methods.eogs.rasterizer import (contributor_weights, project_gaussians, rasterize,
                                     render)


def _padded(ids, H, W, K):
    out = torch.full((H * W, K), -1, dtype=torch.int64)
    for p, lst in enumerate(ids):
        out[p, :min(K, len(lst))] = torch.tensor(lst[:K], dtype=torch.int64)
    return out.view(H, W, K)


@pytest.mark.parametrize("seed", [0, 1])
def test_torch_backend_matches_per_pixel_loop(seed):
    H, W, N = 14, 11, 40
    m, c, o, f, alt = random_scene(W, H, N, channels=4, radius=(1.5, 6.0), seed=seed,
                                   dtype=torch.float64, margin=3.0)
    bg = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    r = rasterize(m, c, o, f, alt, W, H, background=bg, num_contributors=64, backend="torch")
    ref_f, ref_o, ids = rasterize_per_pixel(m, c, o, f, alt, W, H, bg)
    assert torch.allclose(r.features, ref_f, atol=1e-12)
    assert torch.allclose(r.opacity, ref_o, atol=1e-12)
    assert ref_o.max() > 0.5  # the scene is not trivially empty
    assert torch.equal(r.contributors, _padded(ids, H, W, 64))
    counts = torch.tensor([len(i) for i in ids], dtype=torch.int32).view(H, W)
    assert torch.equal(r.num_contributors, counts)
    assert int(r.pairs) == int(counts.sum())


def test_contributors_truncate_to_k():
    H, W = 10, 10
    m, c, o, f, alt = random_scene(W, H, 60, seed=3, dtype=torch.float64, radius=(3.0, 8.0))
    _, _, ids = rasterize_per_pixel(m, c, o, f, alt, W, H)
    assert max(len(i) for i in ids) > 3
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=3, backend="torch")
    assert torch.equal(r.contributors, _padded(ids, H, W, 3))
    assert r.num_contributors.max() == 3


def test_support_boxes_contain_every_contributing_pixel():
    H, W = 16, 16
    m, c, o, f, alt = random_scene(W, H, 50, seed=5, dtype=torch.float64, radius=(1.0, 7.0),
                                   opacity=(0.004, 0.99), margin=4.0)
    box = support_boxes(m, c, o, W, H)
    _, _, ids = rasterize_per_pixel(m, c, o, f, alt, W, H)
    for p, lst in enumerate(ids):
        y, x = divmod(p, W)
        for g in lst:
            x0, x1, y0, y1 = box[g].tolist()
            assert x0 <= x <= x1 and y0 <= y <= y1


def test_gradcheck_rasterize_float64():
    H, W, N = 7, 8, 6
    m, c, o, f, alt = random_scene(W, H, N, channels=2, radius=(3.0, 6.0),
                                   opacity=(0.2, 0.8), seed=7, dtype=torch.float64)
    bg = torch.tensor([0.3, -0.2], dtype=torch.float64)
    ins = [t.clone().requires_grad_(True) for t in (m, c, o, f, bg)]

    def fn(m_, c_, o_, f_, bg_):
        r = rasterize(m_, c_, o_, f_, alt, W, H, background=bg_, backend="torch")
        return r.features, r.opacity

    assert torch.autograd.gradcheck(fn, ins, eps=1e-6, atol=1e-6)


def _camera(dtype=torch.float64):
    A = torch.tensor([[0.9, 0.1, 0.05], [-0.08, 1.1, 0.12], [0.0, 0.0, 30.0]], dtype=dtype)
    b = torch.tensor([0.02, -0.03, 5.0], dtype=dtype)
    return A, b


def test_gradcheck_render_through_projection():
    g = torch.Generator().manual_seed(11)
    N, W, H = 5, 9, 8
    means = (torch.rand(N, 3, generator=g, dtype=torch.float64) - 0.5) * 1.2
    log_scales = torch.log(0.05 + 0.1 * torch.rand(N, 3, generator=g, dtype=torch.float64))
    quats = torch.randn(N, 4, generator=g, dtype=torch.float64)
    opac = 0.2 + 0.6 * torch.rand(N, generator=g, dtype=torch.float64)
    feats = torch.rand(N, 3, generator=g, dtype=torch.float64)
    A, b = _camera()
    ins = [t.clone().requires_grad_(True) for t in (means, log_scales, quats, opac, feats)]

    def fn(mu, ls, q, o_, f_):
        r, p = render(mu, ls, q, o_, f_, A, b, W, H, backend="torch")
        return r.features, r.opacity, p.altitude

    r, _ = render(*ins, A, b, W, H, backend="torch")
    assert r.opacity.max() > 0.3
    assert torch.autograd.gradcheck(fn, ins, eps=1e-6, atol=1e-6)


def test_projection_conventions():
    A, b = _camera()
    W, H = 40, 30
    # a point that lands on u = (2k + 1)/W - 1, v = (2j + 1)/H - 1 sits on pixel (k, j)'s centre
    k, j = 7, 12
    uv = torch.tensor([(2 * k + 1) / W - 1, (2 * j + 1) / H - 1], dtype=torch.float64)
    z = 0.3
    xy = torch.linalg.solve(A[:2, :2], uv - b[:2] - A[:2, 2] * z)
    mean = torch.tensor([[xy[0], xy[1], z]], dtype=torch.float64)
    log_scales = torch.log(torch.tensor([[0.02, 0.05, 0.01]], dtype=torch.float64))
    q = torch.tensor([[0.9, 0.1, -0.3, 0.2]], dtype=torch.float64)
    p = project_gaussians(mean, log_scales, q * 3.0, A, b, W, H)  # quats normalised inside
    assert torch.allclose(p.means2d, torch.tensor([[k + 0.5, j + 0.5]], dtype=torch.float64))
    assert torch.allclose(p.altitude, (A @ mean[0] + b)[2:])
    # 2-D covariance: top-left 2x2 of J A Sigma A^T J + 0.3 I, Sigma = R S S^T R^T
    qn = (q / q.norm())[0].numpy()
    w, x, y, zq = qn
    R = np.array([[1 - 2 * (y * y + zq * zq), 2 * (x * y - w * zq), 2 * (x * zq + w * y)],
                  [2 * (x * y + w * zq), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - w * x)],
                  [2 * (x * zq - w * y), 2 * (y * zq + w * x), 1 - 2 * (x * x + y * y)]])
    S = np.diag(np.exp(log_scales[0].numpy()))
    J = np.diag([W / 2, H / 2, 1.0])
    cov = (J @ A.numpy() @ R @ S @ S.T @ R.T @ A.numpy().T @ J)[:2, :2] + 0.3 * np.eye(2)
    inv = np.linalg.inv(cov)
    assert np.allclose(p.conics[0].numpy(), [inv[0, 0], inv[0, 1], inv[1, 1]], rtol=1e-10)
    lam = np.linalg.eigvalsh(cov).max()
    assert int(p.radii[0]) == math.ceil(3 * math.sqrt(lam))
    # the same through explicit covariances
    p2 = project_gaussians(mean, None, None, A, b, W, H,
                           covariances=torch.tensor(R @ S @ S.T @ R.T)[None])
    assert torch.allclose(p2.conics, p.conics, rtol=1e-10)
    # the brightest pixel of a rendered Gaussian is the one whose centre is the mean
    res, _ = render(mean, log_scales, q, torch.tensor([0.9], dtype=torch.float64),
                    torch.ones(1, 1, dtype=torch.float64), A, b, W, H, backend="torch")
    assert divmod(int(res.opacity.argmax()), W) == (j, k)


def test_projection_culls_outside_and_degenerate():
    A, b = _camera()
    means = torch.tensor([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                         dtype=torch.float64)
    cov = torch.zeros(3, 3, 3, dtype=torch.float64)
    cov[0] = torch.eye(3) * 1e-4
    cov[1] = torch.eye(3) * 1e-4
    cov[2] = -torch.eye(3)  # not positive semi-definite: culled
    p = project_gaussians(means, None, None, A, b, 20, 20, covariances=cov)
    assert p.radii.tolist()[0] > 0 and p.radii.tolist()[1:] == [0, 0]
    assert torch.equal(p.conics[2], torch.zeros(3, dtype=torch.float64))


def test_near_degenerate_covariances_stay_finite():
    A, b = _camera(torch.float32)
    g = torch.Generator().manual_seed(2)
    N = 6
    means = (torch.rand(N, 3, generator=g) - 0.5) * 0.5
    log_scales = torch.tensor([[-30.0, -30.0, -30.0], [-30.0, 0.0, -30.0], [3.0, -25.0, -25.0],
                               [-1.0, -1.0, -40.0], [0.5, 0.5, 0.5], [-5.0, -5.0, -5.0]])
    quats = torch.tensor([[1.0, 0, 0, 0], [0.0, 0, 0, 0], [1e-20, 1e-20, 0, 0],
                          [0.3, 0.3, 0.3, 0.3], [1.0, 2.0, 3.0, 4.0], [-1.0, 0, 0, 0]])
    covs = torch.zeros(N, 3, 3)
    covs[:, 0, 0], covs[:, 1, 1] = 1e-3, 1e-3
    covs[:, 0, 1] = covs[:, 1, 0] = 1e-3 * (1 - 1e-7)  # nearly singular 3-D covariance
    opac = torch.full((N,), 0.7)
    feats = torch.rand(N, 3, generator=g)
    for kw in ({}, {"covariances": covs}):
        ins = [t.clone().requires_grad_(True) for t in (means, log_scales, quats, opac, feats)]
        r, p = render(*ins, A, b, 24, 24, backend="torch", **kw)
        (r.features.sum() + r.opacity.sum()).backward()
        for t in (r.features, r.opacity, p.conics, p.means2d):
            assert torch.isfinite(t).all()
        for t in ins:
            assert t.grad is None or torch.isfinite(t.grad).all()


def test_early_termination():
    # 12 identical Gaussians stacked at one pixel, alpha 0.8 each at the centre: T = 0.2^k,
    # the 6th would bring T to 6.4e-5 < 1e-4, so exactly 5 contribute there.
    n = 12
    m = torch.tensor([[4.5, 4.5]], dtype=torch.float64).repeat(n, 1)
    c = torch.tensor([[0.5, 0.0, 0.5]], dtype=torch.float64).repeat(n, 1)
    o = torch.full((n,), 0.8, dtype=torch.float64, requires_grad=True)
    f = torch.arange(n, dtype=torch.float64)[:, None].clone().requires_grad_(True)
    alt = torch.arange(n, 0, -1, dtype=torch.float64)  # id 0 in front
    r = rasterize(m, c, o, f, alt, 9, 9, num_contributors=n, backend="torch")
    assert int(r.num_contributors[4, 4]) == 5
    assert r.contributors[4, 4, :6].tolist() == [0, 1, 2, 3, 4, -1]
    assert math.isclose(float(r.opacity[4, 4].detach()), 1 - 0.2**5, rel_tol=1e-12)
    w = [0.8 * 0.2**i for i in range(5)]
    assert math.isclose(float(r.features[4, 4, 0].detach()), sum(i * wi for i, wi in enumerate(w)),
                        rel_tol=1e-12)
    assert 0.2**5 >= T_EPS > 0.2**6
    r.features[4, 4, 0].backward()
    assert torch.all(f.grad[5:] == 0) and torch.all(f.grad[:5] > 0)


def test_hidden_and_outside_gaussians_get_no_weight():
    # a wall of wide, opaque Gaussians in front ends every pixel before the one behind; another
    # lies in front but off the image (its 3-sigma ellipse ends 2 px left of it)
    W = H = 8
    front = 10
    m = torch.tensor([[4.0, 4.0]] * front + [[4.0, 4.0], [-23.0, 3.0]], dtype=torch.float64)
    c = torch.tensor([[0.005, 0.0, 0.005]] * front + [[0.02, 0.0, 0.02]] * 2,
                     dtype=torch.float64)
    o = torch.tensor([0.98] * front + [0.9, 0.9], dtype=torch.float64, requires_grad=True)
    f = torch.rand(front + 2, 3, dtype=torch.float64, requires_grad=True)
    alt = torch.tensor([10.0] * front + [1.0, 50.0], dtype=torch.float64)
    alone = rasterize(m[front:], c[front:], o[front:].detach(), f[front:].detach(),
                      alt[front:], W, H, backend="torch")
    assert alone.opacity.min() > 0.5 and alone.opacity.max() < 0.95  # only the hidden one
    r = rasterize(m, c, o, f, alt, W, H, num_contributors=12, backend="torch")
    assert not (r.contributors >= front).any()
    assert torch.all(r.num_contributors < front)  # terminated inside the wall
    (r.features.sum() + r.opacity.sum()).backward()
    # (the global cumulative sum of the packed pairs leaks ~1e-12 of gradient across pixels)
    assert torch.all(f.grad[front:] == 0) and torch.all(o.grad[front:].abs() < 1e-9)
    assert torch.all(r.opacity > 0.99)  # T_final < 1e-4 / (1 - 0.98)


def test_empty_image_and_background():
    bg = torch.tensor([0.25, 0.5], dtype=torch.float64, requires_grad=True)
    z = torch.zeros(0, dtype=torch.float64)
    r = rasterize(z.view(0, 2), z.view(0, 3), z, z.view(0, 2), z, 5, 4, background=bg,
                  num_contributors=2, backend="torch")
    assert torch.equal(r.opacity, torch.zeros(4, 5, dtype=torch.float64))
    assert torch.equal(r.features, bg.detach().expand(4, 5, 2))
    assert torch.all(r.contributors == -1) and torch.all(r.num_contributors == 0)
    r.features[..., 1].sum().backward()
    assert bg.grad.tolist() == [0.0, 20.0]


def test_background_weighted_by_final_transmittance():
    m, c, o, f, alt = random_scene(12, 12, 20, channels=2, seed=4, dtype=torch.float64)
    bg = torch.tensor([2.0, -1.0], dtype=torch.float64)
    r0 = rasterize(m, c, o, f, alt, 12, 12, backend="torch")
    r1 = rasterize(m, c, o, f, alt, 12, 12, background=bg, backend="torch")
    assert torch.allclose(r1.features - r0.features, (1 - r0.opacity)[..., None] * bg)


def test_contributor_weights_reproduce_the_rasterizer():
    H, W = 12, 13
    m, c, o, f, alt = random_scene(W, H, 40, channels=1, seed=9, dtype=torch.float64,
                                   radius=(2.0, 6.0))
    ins = [t.clone().requires_grad_(True) for t in (m, c, o, alt)]
    r = rasterize(ins[0], ins[1], ins[2], f, ins[3], W, H, num_contributors=64,
                  backend="torch")
    alpha, T, omega, h = contributor_weights(r.contributors, *ins)
    valid = r.contributors >= 0
    assert torch.allclose(omega.sum(-1), r.opacity, atol=1e-12)
    assert torch.allclose(omega, alpha * T)
    assert torch.all(alpha[valid] >= ALPHA_MIN) and torch.all(T[valid] >= T_EPS)
    assert torch.all(alpha[~valid] == 0) and torch.all(T[~valid] == 0)
    assert torch.all(h[~valid] == 0)
    assert torch.equal(h[valid], alt[r.contributors[valid]])
    # the altitude-weighted sum of the weights is the rendered altitude
    ra = rasterize(m, c, o, alt[:, None], alt, W, H, backend="torch")
    assert torch.allclose((omega * h).sum(-1), ra.features[..., 0], atol=1e-10)
    # and the gradients agree with the rasterizer's
    g1 = torch.autograd.grad(omega.sum(), ins[:3])
    g2 = torch.autograd.grad(r.opacity.sum(), ins[:3])
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, atol=1e-10)
    assert torch.autograd.grad((omega * h).sum(), ins[3])[0].abs().sum() > 0


@pytest.mark.parametrize("call, match", [
    (lambda z: rasterize(z(5, 2), z(4, 3), z(5), z(5, 3), z(5), 4, 4), "conics"),
    (lambda z: rasterize(z(5, 2), z(5, 3), z(5, 1), z(5, 3), z(5), 4, 4), "opacities"),
    (lambda z: rasterize(z(5, 2), z(5, 3), z(5), z(5, 3), z(5), 0, 4), "width"),
    (lambda z: rasterize(z(5, 2), z(5, 3), z(5), z(5, 3), z(5), 4, 4, background=z(2)),
     "background"),
    (lambda z: rasterize(z(5, 2), z(5, 3), z(5), z(5, 3), z(5), 4, 4, backend="gpu"),
     "backend"),
    (lambda z: rasterize(z(5, 2), z(5, 3), z(5), z(5, 3), z(5), 4, 4, num_contributors=-1),
     "num_contributors"),
    (lambda z: rasterize(z(5, 2).double(), z(5, 3), z(5), z(5, 3), z(5), 4, 4), "float"),
    (lambda z: rasterize(z(5, 2) / 0, z(5, 3), z(5), z(5, 3), z(5), 4, 4, backend="torch"),
     "means2d has non-finite"),
    (lambda z: project_gaussians(z(5, 3), z(5, 3), z(5, 3), z(3, 3), z(3), 4, 4), "quats"),
])
def test_bad_input_names_the_problem(call, match):
    with pytest.raises(ValueError, match=match):
        call(lambda *s: torch.zeros(*s))
