"""The PyTorch surfel rasterizer (the reference of every backend): the per-pixel loop, gradients
against finite differences for every surfel parameter, planted planes rendering their exact
altitude, the low-pass filter, and input checks."""
import math

import pytest
import torch

from methods.surfels.raster_torch import (FILTER_INV_SQUARE, random_surfels,
                                          rasterize_surfels_per_pixel)
from methods.surfels.rasterizer import project_surfels, rasterize_surfels, render_surfels

F64 = torch.float64
# a generic oblique affine camera: u, v across the image, a = altitude in metres
A = torch.tensor([[0.9, 0.1, 0.25], [-0.1, 0.95, 0.15], [0.0, 0.0, 30.0]], dtype=F64)
B = torch.tensor([0.02, -0.03, 40.0], dtype=F64)
OFF, SCALE = 40.0, 1.0 / 30.0


@pytest.mark.parametrize("seed", [0, 1])
def test_reference_matches_the_per_pixel_loop(seed):
    m, ls, q, o, f = random_surfels(60, seed=seed)
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=F64)
    r, p = render_surfels(m, ls, q, o, f, A, B, 17, 13, bg, OFF, SCALE, backend="torch")
    loop = rasterize_surfels_per_pixel(p.center, p.binv, p.plane, p.normals, o, f, 17, 13, bg,
                                       OFF, SCALE)
    got = (r.features, r.opacity, r.altitude, r.normal, r.distortion)
    for name, a, b in zip(("features", "opacity", "altitude", "normal", "distortion"), got, loop):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12), name
    assert r.opacity.max() > 0.8 and r.distortion.max() > 1e-4  # overlapping, deep enough
    # the normals are unit, and face the viewer (A n has a positive altitude component)
    assert torch.allclose(p.normals.norm(dim=1), torch.ones(60, dtype=F64))
    toward = torch.linalg.solve(A, torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    assert bool(((p.normals @ toward) >= 0).all())


@pytest.mark.parametrize("which", ["means", "log_scales", "quats", "opacities", "features",
                                   "background"])
def test_gradients_match_finite_differences(which):
    m, ls, q, o, f = random_surfels(14, seed=3, scale=(0.25, 0.6))
    bg = torch.tensor([0.3, 0.6, 0.1], dtype=F64)
    W, H = 9, 8
    g = torch.Generator().manual_seed(5)
    wts = [torch.randn(H, W, 3, generator=g, dtype=F64), torch.randn(H, W, generator=g,
                                                                     dtype=F64),
           torch.randn(H, W, generator=g, dtype=F64), torch.randn(H, W, 3, generator=g,
                                                                  dtype=F64),
           torch.randn(H, W, generator=g, dtype=F64)]
    inputs = {"means": m, "log_scales": ls, "quats": q, "opacities": o, "features": f,
              "background": bg}

    def fn(x):
        ins = dict(inputs, **{which: x})
        r, _ = render_surfels(ins["means"], ins["log_scales"], ins["quats"], ins["opacities"],
                              ins["features"], A, B, W, H, ins["background"], OFF, SCALE,
                              backend="torch")
        outs = (r.features, r.opacity, r.altitude / 30.0, r.normal, r.distortion * 100.0)
        return sum((w * t).sum() for w, t in zip(wts, outs))

    x = inputs[which].clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(fn(x), x)
    assert float(grad.abs().max()) > 1e-3  # the loss depends on this parameter
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-6, atol=1e-6, rtol=1e-4)


def _grid_surfels(n, lo, hi, z_of_xy, tangent_u, tangent_v, scale):
    xs = torch.linspace(lo, hi, n, dtype=F64)
    X, Y = torch.meshgrid(xs, xs, indexing="xy")
    X, Y = X.reshape(-1), Y.reshape(-1)
    means = torch.stack([X, Y, z_of_xy(X, Y)], 1)
    tu = tangent_u / tangent_u.norm()
    tv = tangent_v - (tangent_v @ tu) * tu
    tv = tv / tv.norm()
    R = torch.stack([tu, tv, torch.linalg.cross(tu, tv)], 1)  # columns t_u, t_v, t_w
    w = 0.5 * torch.sqrt((1.0 + R[0, 0] + R[1, 1] + R[2, 2]).clamp(min=1e-12))
    quat = torch.stack([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                        (R[1, 0] - R[0, 1]) / (4 * w)])
    N = means.shape[0]
    return (means, torch.full((N, 2), math.log(scale), dtype=F64), quat.expand(N, 4).clone(),
            torch.full((N,), 0.9, dtype=F64), torch.rand(N, 3, dtype=F64))


@pytest.mark.parametrize("slope", [(0.0, 0.0), (0.3, -0.2)])
def test_planted_plane_renders_its_exact_altitude(slope):
    """Surfels lying in the plane z = alpha x + beta y + 0.1 render, at every covered pixel, the
    altitude of the plane point on that pixel's view ray (a horizontal plane: one altitude)."""
    al, be = slope
    plane = lambda x, y: al * x + be * y + 0.1  # noqa: E731
    m, ls, q, o, f = _grid_surfels(25, -1.3, 1.3, plane, torch.tensor([1.0, 0.0, al], dtype=F64),
                                   torch.tensor([0.0, 1.0, be], dtype=F64), 0.1)
    W, H = 24, 20
    r, p = render_surfels(m, ls, q, o, f, A, B, W, H, backend="torch")
    assert bool((r.opacity > 0.99).all())
    got = r.altitude / r.opacity
    # the truth: solve A x + b = (u, v, a) with x on the plane, per pixel centre
    u = (2 * torch.arange(W, dtype=F64) + 1) / W - 1
    v = (2 * torch.arange(H, dtype=F64) + 1) / H - 1
    uu, vv = torch.meshgrid(u, v, indexing="xy")
    M2 = A[:2, :2] + A[:2, 2:3] * torch.tensor([[al, be]], dtype=F64)
    rhs = torch.stack([uu, vv], -1) - B[:2] - A[:2, 2] * 0.1
    xy = torch.linalg.solve(M2, rhs.reshape(-1, 2).T).T
    z = plane(xy[:, 0], xy[:, 1])
    truth = (A[2, 0] * xy[:, 0] + A[2, 1] * xy[:, 1] + A[2, 2] * z + B[2]).reshape(H, W)
    assert float((got - truth).abs().max()) < 1e-9
    if slope == (0.0, 0.0):
        assert float((truth - (30.0 * 0.1 + 40.0)).abs().max()) < 1e-12
    # the composited normal is the plane's
    n = torch.tensor([-al, -be, 1.0], dtype=F64)
    n = n / n.norm()
    assert torch.allclose(r.normal / r.opacity[..., None], n.expand(H, W, 3), atol=1e-9)
    # one depth per pixel: no distortion (up to the running sums' cancellation, m ~ 43 here)
    assert float(r.distortion.abs().max()) < 1e-9


def test_edge_on_surfel_is_seen_through_the_filter_only():
    """A surfel whose plane contains the view ray (here: vertical, seen from a nadir camera) has
    a singular ray-splat map and is culled; one a little off edge-on is thinner than a pixel
    across and shows as the filter's screen Gaussian at its centre altitude."""
    An = torch.diag(torch.tensor([1.0, 1.0, 30.0], dtype=F64))
    bn = torch.tensor([0.0, 0.0, 40.0], dtype=F64)
    m = torch.tensor([[0.01, 0.02, 0.1]], dtype=F64)
    ls = torch.log(torch.tensor([[0.2, 0.2]], dtype=F64))
    o, f = torch.tensor([0.8], dtype=F64), torch.ones(1, 1, dtype=F64)
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    vertical = torch.tensor([[c, s, 0.0, 0.0]], dtype=F64)  # 90 degrees about x: t_v = z
    r, p = render_surfels(m, ls, vertical, o, f, An, bn, 32, 32, backend="torch")
    assert float(p.binv.abs().max()) == 0.0 and float(r.opacity.max()) == 0.0
    th = math.pi / 2 - 1e-3
    near = torch.tensor([[math.cos(th / 2), math.sin(th / 2), 0.0, 0.0]], dtype=F64)
    r, p = render_surfels(m, ls, near, o, f, An, bn, 32, 32, backend="torch")
    x, y = (float(v) for v in p.center[0])
    px, py = int(x), int(y)
    d2 = (px + 0.5 - x) ** 2 + (py + 0.5 - y) ** 2
    assert math.isclose(float(r.opacity[py, px]), 0.8 * math.exp(-0.5 * FILTER_INV_SQUARE * d2),
                        rel_tol=1e-9)
    assert math.isclose(float(r.altitude[py, px] / r.opacity[py, px]), float(p.plane[0, 0]),
                        rel_tol=1e-12)


def test_bad_inputs_raise_one_line_errors():
    m, ls, q, o, f = random_surfels(5, seed=0)
    with pytest.raises(ValueError, match="log_scales must have shape"):
        project_surfels(m, torch.zeros(5, 3, dtype=F64), q, A, B, 8, 8)
    with pytest.raises(ValueError, match="width must be a positive int"):
        project_surfels(m, ls, q, A, B, 0, 8)
    p = project_surfels(m, ls, q, A, B, 8, 8)
    with pytest.raises(ValueError, match="opacities must have shape"):
        rasterize_surfels(p, o[:3], f, 8, 8, backend="torch")
    with pytest.raises(ValueError, match="features has non-finite values"):
        rasterize_surfels(p, o, f * float("nan"), 8, 8, backend="torch")
    with pytest.raises(ValueError, match="backend must be one of"):
        rasterize_surfels(p, o, f, 8, 8, backend="gpu")
    with pytest.raises(ValueError, match="needs float32 CPU tensors"):
        rasterize_surfels(p, o, f, 8, 8, backend="cpu")
