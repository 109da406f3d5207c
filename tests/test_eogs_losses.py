"""EOGS loss terms, shadow factor and altitude readouts against hand-computed values."""
import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from methods.eogs import losses as L
from methods.eogs.altitude import altitude_variance, composite_altitude, sigma_h
from methods.eogs.radiometry import Radiometry
from methods.eogs.shadows import shadow_factor


def t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_l1_and_photometric_by_hand():
    pred = t([[[0.2, 0.4, 0.6]]])
    target = t([[[0.1, 0.4, 1.0]]])
    assert float(L.l1(pred, target)) == pytest.approx((0.1 + 0.0 + 0.4) / 3)
    ssim = float(L.ssim(pred, target))
    assert float(L.photometric(pred, target)) == pytest.approx(0.8 * 0.5 / 3 + 0.2 * (1 - ssim))


def test_gaussian_taps_are_normalised_and_centred():
    g = L.gaussian_taps(11, 1.5)
    ref = np.exp(-np.arange(-5, 6) ** 2 / 4.5)
    assert g.numpy() == pytest.approx(ref / ref.sum())


def test_gaussian_blur_is_the_2d_window_convolution_with_zero_padding():
    rng = np.random.default_rng(1)
    img = rng.random((9, 13, 2))
    g = L.gaussian_taps(11, 1.5).numpy()
    window = np.outer(g, g)
    padded = np.pad(img, ((5, 5), (5, 5), (0, 0)))
    ref = np.zeros_like(img)
    for r in range(9):
        for c in range(13):
            ref[r, c] = (padded[r:r + 11, c:c + 11] * window[..., None]).sum((0, 1))
    assert L.gaussian_blur(t(img), 11, 1.5).numpy() == pytest.approx(ref, abs=1e-12)


def test_ssim_of_one_pixel_by_hand():
    # 1x1 image, zero padding: every blur is g0 * value with g0 the window's centre weight
    x, y = 0.3, 0.7
    g0 = 1.0 / np.exp(-np.arange(-5, 6) ** 2 / 4.5).sum() ** 2
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    mx, my = g0 * x, g0 * y
    sxx, syy, sxy = g0 * x * x - mx * mx, g0 * y * y - my * my, g0 * x * y - mx * my
    want = (2 * mx * my + c1) * (2 * sxy + c2) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    assert float(L.ssim(t([[[x]]]), t([[[y]]]))) == pytest.approx(want, rel=1e-12)


def test_ssim_matches_an_independent_scipy_version():
    rng = np.random.default_rng(3)
    a = rng.random((20, 17, 3))
    b = np.clip(a + 0.1 * rng.standard_normal(a.shape), 0, 1)

    def blur(img):  # 11 taps (radius 5 = truncate 5 / 1.5), zero padding, per channel
        return np.stack([gaussian_filter(img[..., c], 1.5, mode="constant", truncate=5 / 1.5)
                         for c in range(img.shape[2])], -1)

    mx, my = blur(a), blur(b)
    sxx, syy, sxy = blur(a * a) - mx ** 2, blur(b * b) - my ** 2, blur(a * b) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ref = ((2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2)))
    assert float(L.ssim(t(a), t(b))) == pytest.approx(ref.mean(), rel=1e-10)
    assert float(L.ssim(t(a), t(a))) == pytest.approx(1.0)


def test_ssim_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="one shape"):
        L.ssim(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))


def test_sparsity_divides_by_the_initial_count():
    assert float(L.sparsity(t([0.2, 0.5, 0.3]), 4)) == pytest.approx(0.25)


def test_consistency_terms_by_hand():
    alt = t([[10.0, 10.0], [5.0, 7.0]])
    alt_r = t([[10.2, 11.0], [5.1, 7.0]])
    inside = torch.tensor([[True, True], [True, False]])
    mask = L.consistency_mask(alt, alt_r, inside, 0.30)
    assert mask.tolist() == [[1.0, 0.0], [1.0, 0.0]]  # 1.0 m off; outside
    assert float(L.consistency_altitude(alt, alt_r, mask)) == pytest.approx((0.2 + 0.1) / 2)
    rgb = t([[[0.1, 0.2, 0.3]] * 2, [[0.5, 0.5, 0.5]] * 2])
    rgb_r = t([[[0.2, 0.2, 0.1]] * 2, [[0.5, 0.4, 0.5]] * 2])
    # pixel (0,0): 0.1 + 0 + 0.2; pixel (1,0): 0.1; mean over the mask
    assert float(L.consistency_rgb(rgb, rgb_r, mask)) == pytest.approx((0.3 + 0.1) / 2)


def test_consistency_with_an_empty_mask_is_zero_and_differentiable():
    alt = t([[1.0, 2.0]]).requires_grad_()
    zero = torch.zeros(1, 2, dtype=torch.float64)
    loss = L.consistency_altitude(alt, alt + 5.0, zero)
    loss.backward()
    assert float(loss.detach()) == 0.0 and float(alt.grad.abs().sum()) == 0.0


def test_shadow_binarisation_by_hand():
    s = t([0.5, 1.0, 0.0, 0.2])
    clipped = -math.log2(0.95)  # s in {0, 1}: log of the clipped 0.95
    mid = -(0.2 * math.log2(0.2) + 0.8 * math.log2(0.8))
    assert float(L.shadow_binarisation(s, 0.05)) == pytest.approx((1.0 + 2 * clipped + mid) / 4)


def test_shadow_factor_by_hand():
    alt, sun = t([10.0, 10.0, 3.0]), t([15.0, 7.0, 3.0])
    assert torch.allclose(shadow_factor(alt, sun, 0.4), t([math.exp(-2.0), 1.0, 1.0]))
    assert float(shadow_factor(t(0.0), t(5.0), 0.4)) == pytest.approx(0.135, abs=5e-4)  # spec 3.5


def test_composite_altitude_faithful_and_normalised():
    # two contributors of weights 0.5 (a = 14) and 0.3 (a = 9) about pivot 10; background 5
    w, a, pivot = np.array([0.5, 0.3]), np.array([14.0, 9.0]), 10.0
    m1, m2, acc = t((w * (a - pivot)).sum()), t((w * (a - pivot) ** 2).sum()), t(w.sum())
    faithful = (w * a).sum() + (1 - w.sum()) * 5.0  # spec 3.3
    assert float(composite_altitude(m1, acc, 5.0, pivot, False)) == pytest.approx(faithful)
    normalised = (w * a).sum() / w.sum()  # HLC-GS eq. 1
    assert float(composite_altitude(m1, acc, 5.0, pivot, True)) == pytest.approx(normalised,
                                                                               rel=1e-5)
    var = (w * (a - normalised) ** 2).sum() / w.sum()  # HLC-GS eq. 2 squared
    assert float(altitude_variance(m1, m2, acc)) == pytest.approx(var, rel=1e-5)
    assert float(sigma_h(m1, m2, acc)) == pytest.approx(math.sqrt(var), rel=1e-5)
    assert float(L.altitude_variance_penalty(t([var, 0.0]))) == pytest.approx(var / 2)
    # an empty pixel reads the background altitude, not the pivot or 0
    assert float(composite_altitude(t(0.0), t(0.0), 5.0, pivot, True)) == pytest.approx(5.0)


def test_radiometry_shading_and_bounded_ambient():
    r = Radiometry(2, ambient_init=0.05)
    img = torch.full((1, 2, 3), 0.5)
    shade = r.shade(0, r.correct(0, img), torch.tensor([[1.0, 0.25]]))
    assert torch.allclose(shade[0, 0], torch.full((3,), 0.5))
    assert torch.allclose(shade[0, 1], torch.full((3,), 0.25 * 0.5 + 0.75 * 0.05 * 0.5))
    b = Radiometry(2, bounded=True, bounds=(0.2, 0.6))
    assert torch.allclose(b.ambient(1), torch.full((3,), 0.4))  # starts at the midpoint
    with torch.no_grad():
        b.theta[1] = torch.tensor([-50.0, 0.0, 50.0])
    assert torch.allclose(b.ambient(1), torch.tensor([0.2, 0.4, 0.6]))
    with pytest.raises(ValueError, match="lo < hi"):
        Radiometry(1, bounded=True, bounds=(0.6, 0.2))


def test_colour_normalisation_keeps_every_render_and_makes_the_reference_identity():
    torch.manual_seed(0)
    r = Radiometry(3)
    with torch.no_grad():
        for i in range(3):
            r.W[i].copy_(torch.eye(3) + 0.2 * torch.randn(3, 3))
            r.beta[i].copy_(0.1 * torch.randn(3))
    colours = torch.rand(5, 3)
    before = [r.correct(i, colours) for i in range(3)]
    new = r.normalise_to_reference(colours, ref=0)
    assert torch.allclose(new, before[0], atol=1e-6)  # c <- W_1 c + beta_1
    assert torch.allclose(r.W[0], torch.eye(3), atol=1e-6)
    assert torch.allclose(r.beta[0], torch.zeros(3), atol=1e-6)
    for i in range(3):
        assert torch.allclose(r.correct(i, new), before[i], atol=1e-5)
