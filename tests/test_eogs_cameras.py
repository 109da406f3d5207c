"""Sun and random virtual views on planted points (docs/eogs.md 2.3, 2.4, 3.4), pixel grids,
resampling and the scene box."""
import math

import numpy as np
import pytest
import torch

from methods.scene import AffineCamera
from methods.eogs.cameras import (Camera, map_pixels, pixel_uv, resample, sample_shear,
                                  scene_box, shear_map, sun_view_map)
from methods.eogs.method import image_gsd
from methods.eogs.shadows import sun_altitude

S = 50.0  # scene scale, metres
W, H = 100, 80
A_NP = np.array([[2.0, 0.1, -0.3], [0.1, -2.0, 0.8], [0.0, 0.0, S]])
B_NP = np.array([0.01, -0.02, 0.0])
D = torch.float64


def cam():
    return Camera.from_affine(AffineCamera(A_NP, B_NP, W, H), dtype=D)


def sun_dir(el_deg=40.0, az_deg=150.0):
    el, az = math.radians(el_deg), math.radians(az_deg)
    return torch.tensor([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)],
                        dtype=D)


def project(c: Camera, x):
    return x @ c.A.T + c.b


def pixels(c: Camera, uva):
    return torch.stack([(uva[..., 0] + 1) * c.width / 2, (uva[..., 1] + 1) * c.height / 2], -1)


@pytest.mark.parametrize("pivot", [0.0, 25.0])
def test_a_point_and_its_sun_ray_neighbour_share_a_sun_pixel(pivot):
    c = cam()
    d = sun_dir()
    L, t = sun_view_map(c.A, d, pivot, 2)
    sun = c.mapped(L, t, 2 * W, 2 * H)
    x = torch.tensor([[0.1, -0.2, 0.4]], dtype=D)
    for step in (0.01, 0.1, -0.05):  # world units along the sun ray
        y = x + step * d
        px, py = pixels(sun, project(sun, x)), pixels(sun, project(sun, y))
        assert torch.allclose(px, py, atol=1e-9)
        # the third output is still the altitude: the neighbour is step * s * d_z metres higher
        climb = project(sun, y)[0, 2] - project(sun, x)[0, 2]
        assert float(climb) == pytest.approx(step * S * float(d[2]))
    # and a horizontal neighbour does not
    other = x + torch.tensor([[0.02, 0.0, 0.0]], dtype=D)
    assert not torch.allclose(pixels(sun, project(sun, x)), pixels(sun, project(sun, other)))


def test_sun_view_holds_the_main_image_in_its_centre_at_the_pivot_altitude():
    c = cam()
    pivot = 20.0
    L, t = sun_view_map(c.A, sun_dir(), pivot, 2)
    sun = c.mapped(L, t, 2 * W, 2 * H)
    # a point at the pivot altitude: main pixel p -> sun pixel p + (W/2, H/2)
    x = torch.tensor([[0.1, -0.2, pivot / S]], dtype=D)
    pm, ps = pixels(c, project(c, x)), pixels(sun, project(sun, x))
    assert torch.allclose(ps, pm + torch.tensor([W / 2, H / 2], dtype=D), atol=1e-9)
    # one metre straight up: main (u, v) moves by the parallax A[:2, 2] / s, and the sun view
    # subtracts q = A d / (A d)_3 per metre, then halves (spec 2.3)
    q = c.A @ sun_dir()
    q = q / q[2]
    x1 = x + torch.tensor([[0.0, 0.0, 1.0 / S]], dtype=D)
    du = project(sun, x1) - project(sun, x)
    assert torch.allclose(du[0, :2], (c.A[:2, 2] / S - q[:2]) / 2, atol=1e-12)


def test_random_view_shears_about_the_pivot():
    c = cam()
    delta = torch.tensor([0.006, -0.004], dtype=D)
    pivot = 30.0
    L, t = shear_map(delta, pivot)
    rv = c.mapped(L, t)
    for h in (pivot, pivot + 5.0, pivot - 12.0):
        x = torch.tensor([[-0.3, 0.25, h / S]], dtype=D)
        main, virt = project(c, x)[0], project(rv, x)[0]
        assert torch.allclose(virt[:2], main[:2] + delta * (h - pivot), atol=1e-12)
        assert float(virt[2]) == pytest.approx(h)
    # EOGS's pivot 0: a point at 30 m moves by delta * 30
    L0, t0 = shear_map(delta, 0.0)
    x = torch.tensor([[0.0, 0.0, 30.0 / S]], dtype=D)
    shift = project(c.mapped(L0, t0), x)[0, :2] - project(c, x)[0, :2]
    assert torch.allclose(shift, delta * 30.0)


def test_map_pixels_agrees_with_the_virtual_camera():
    c = cam()
    L, t = sun_view_map(c.A, sun_dir(55.0, 200.0), 12.0, 2)
    sun = c.mapped(L, t, 2 * W, 2 * H)
    pts = torch.tensor([[0.1, -0.2, 0.3], [-0.4, 0.35, 0.1]], dtype=D)
    main = project(c, pts)
    uv = map_pixels(main[:, 0], main[:, 1], main[:, 2].diag(), L, t)  # pixel (i, i) <- point i
    assert torch.allclose(uv.diagonal(dim1=0, dim2=1).T, project(sun, pts)[:, :2], atol=1e-12)


def test_sun_below_the_horizon_is_an_error():
    with pytest.raises(ValueError, match="horizon"):
        sun_view_map(cam().A, torch.tensor([0.0, 0.6, -0.8], dtype=D), 0.0, 2)


def test_sample_shear_is_bounded_and_seeded():
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    draws = [sample_shear(g1, 0.01) for _ in range(200)]
    assert all(torch.equal(d, sample_shear(g2, 0.01)) for d in draws)
    stacked = torch.stack(draws)
    assert float(stacked.abs().max()) <= 0.01
    assert float(stacked.std()) > 0.003  # not stuck


def test_pixel_grid_conventions():
    u, v = pixel_uv(4, 2)
    assert u.tolist() == pytest.approx([-0.75, -0.25, 0.25, 0.75])  # (2k + 1) / W - 1
    assert v.tolist() == pytest.approx([-0.5, 0.5])
    ul, _ = pixel_uv(4, 2, eogs_linspace=True)
    assert ul.tolist() == pytest.approx([-1.0, -1 / 3, 1 / 3, 1.0])


@pytest.mark.parametrize("linspace", [False, True])
def test_resample_at_pixel_centres_returns_the_pixels(linspace):
    img = torch.arange(12, dtype=D).reshape(3, 4, 1)
    u, v = pixel_uv(4, 3, linspace, dtype=D)
    uv = torch.stack([u[None, :].expand(3, 4), v[:, None].expand(3, 4)], -1)
    got, inside = resample(img, uv, linspace)
    assert torch.allclose(got, img)
    # halfway between pixels (0,0) and (0,1)
    mid = ((uv[0, 0] + uv[0, 1]) / 2)[None, None]
    assert float(resample(img, mid, linspace)[0]) == pytest.approx(0.5)
    far = torch.tensor([[[1.5, 0.0]]], dtype=D)
    assert not bool(resample(img, far, linspace)[1])
    assert bool(inside[1, 1])


def test_sun_altitude_outside_the_sun_view_is_minus_100():
    sun_map = torch.full((4, 4), 7.0, dtype=D)
    u, v = pixel_uv(2, 2, dtype=D)
    alt = torch.zeros(2, 2, dtype=D)
    L = torch.eye(3, dtype=D)
    t_in, t_out = torch.zeros(3, dtype=D), torch.tensor([1.8, 0.0, 0.0], dtype=D)
    assert torch.allclose(sun_altitude(sun_map, u, v, alt, L, t_in), torch.full((2, 2), 7.0,
                                                                                 dtype=D))
    assert torch.allclose(sun_altitude(sun_map, u, v, alt, L, t_out),
                          torch.full((2, 2), -100.0, dtype=D))


def test_scene_box_of_a_vertical_camera():
    # u = x / 0.5, v = -y / 0.4, a = s z: the image covers |x| < 0.5, |y| < 0.4
    A = np.diag([2.0, -2.5, S])
    box_lo, box_hi = scene_box([AffineCamera(A, np.zeros(3), 10, 8)], 5.0, 15.0)
    half_px_x, half_px_y = 0.5 / 10, 0.4 / 8  # corner pixel centres, not corners
    assert box_lo == pytest.approx([-0.5 + half_px_x, -0.4 + half_px_y, 5.0 / S])
    assert box_hi == pytest.approx([0.5 - half_px_x, 0.4 - half_px_y, 15.0 / S])
    with pytest.raises(ValueError, match="max_alt"):
        scene_box([AffineCamera(A, np.zeros(3), 10, 8)], 5.0, 5.0)


def test_image_gsd_of_a_vertical_camera():
    # 100 px across 2 * 0.5 world units of 50 m: 0.5 m per pixel
    c = Camera.from_affine(AffineCamera(np.diag([2.0, -2.0, S]), np.zeros(3), 100, 100))
    assert image_gsd(c, S) == pytest.approx(0.5)
