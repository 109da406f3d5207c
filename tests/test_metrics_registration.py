"""Registration: EOGS downsample quirk, vectorised NCC against a slow reference, shift search."""
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from metrics.registration import (downsample2x, multiscale_shift, ncc_at, ncc_window,
                                  parabolic_offset, register, shift_bilinear, shift_integer)


# ---- slow reference: a direct transcription of the definitions (docs/eogs.md 6.2.4) ----------

def ref_valnan(u, i, j):
    h, w = u.shape
    return u[j, i] if 0 <= i < w and 0 <= j < h else np.nan


def ref_downsample(u):
    h, w = u.shape
    out = np.zeros(((h + 1) // 2, (w + 1) // 2))
    for j in range(h):
        for i in range(w):
            v, count = 0.0, 0
            for k in range(2):
                for l in range(2):
                    t = ref_valnan(u, i + k, j + l)
                    if np.isfinite(t):
                        v += t
                        count += 1
            out[j // 2, i // 2] = v / count if count else np.nan
    return out


def ref_shifted(v, dx, dy):
    """v(j + dy, i + dx) on v's grid, NaN outside (built by explicit index arithmetic)."""
    h, w = v.shape
    jj, ii = np.meshgrid(np.arange(h) + dy, np.arange(w) + dx, indexing="ij")
    inside = (jj >= 0) & (jj < h) & (ii >= 0) & (ii < w)
    out = np.full((h, w), np.nan)
    out[inside] = v[jj[inside], ii[inside]]
    return out


def ref_ncc(u, v, dx, dy):
    vs = ref_shifted(v, dx, dy)
    m = np.isfinite(u) & np.isfinite(vs)
    if not m.any():
        return -np.inf
    a, b = u[m], vs[m]
    a, b = a - a.mean(), b - b.mean()  # two-pass, as EOGS mean_std
    su, sv = np.sqrt(np.mean(a * a)), np.sqrt(np.mean(b * b))
    denom = su * sv
    if not np.isfinite(denom) or denom <= 1e-12:
        return -np.inf
    return np.mean(a * b) / denom


def ref_compute_ncc(u, v, r, dx0, dy0):
    dx, dy, best = dx0, dy0, -np.inf
    for y in range(dy0 - r, dy0 + r + 1):
        for x in range(dx0 - r, dx0 + r + 1):
            c = ref_ncc(u, v, x, y)
            if c > best:
                dx, dy, best = x, y, c
    return dx, dy


def ref_recursive(u, v, r=5, dx=0, dy=0):
    if min(u.shape) > 100:
        dx, dy = ref_recursive(ref_downsample(u), ref_downsample(v), r, dx // 2, dy // 2)
        dx, dy = 2 * dx, 2 * dy
    return ref_compute_ncc(u, v, r, dx, dy)


def surface(h, w, seed, margin=0):
    """Smooth terrain plus box 'buildings', (h + 2 margin) x (w + 2 margin)."""
    rng = np.random.default_rng(seed)
    H, W = h + 2 * margin, w + 2 * margin
    f = gaussian_filter(rng.normal(size=(H, W)), 4) * 60 + 40
    for _ in range(max(4, H * W // 800)):
        r, c = rng.integers(0, H - 8), rng.integers(0, W - 8)
        f[r:r + rng.integers(4, 12), c:c + rng.integers(4, 12)] += rng.uniform(4, 15)
    return f


# ---- downsample ---------------------------------------------------------------------------

def test_downsample_quirk_takes_the_block_shifted_by_one_pixel():
    u = np.arange(16, dtype=float).reshape(4, 4)
    d = downsample2x(u, "eogs_quirk")
    # coarse (0,0) = mean of rows 1-2, cols 1-2; coarse (1,1) = u[3,3] alone (rest outside)
    assert d[0, 0] == np.mean([5, 6, 9, 10])
    assert d[0, 1] == np.mean([7, 11])
    assert d[1, 0] == np.mean([13, 14])
    assert d[1, 1] == 15.0
    a = downsample2x(u, "aligned")
    assert a[0, 0] == np.mean([0, 1, 4, 5]) and a[1, 1] == np.mean([10, 11, 14, 15])


def test_downsample_odd_shape_and_nan():
    u = np.arange(15, dtype=float).reshape(5, 3)
    u[1, 1] = np.nan
    d = downsample2x(u, "eogs_quirk")
    assert d.shape == (3, 2)
    assert d[0, 0] == np.mean([5, 7, 8])  # block (1,1): NaN left out
    assert d[2, 1] == 14.0  # last row/col: block starts at (4, 2), only u[4,2] inside
    assert d[2, 0] == np.mean([13, 14])


def test_downsample_bit_identical_to_reference_loop():
    rng = np.random.default_rng(3)
    u = rng.normal(size=(13, 17)) * 30 + 50
    u[rng.random(u.shape) < 0.2] = np.nan
    u[:3, :3] = np.nan  # a whole block missing -> NaN
    np.testing.assert_array_equal(downsample2x(u, "eogs_quirk"), ref_downsample(u))


# ---- NCC ----------------------------------------------------------------------------------

def test_ncc_equals_slow_reference_at_every_shift():
    rng = np.random.default_rng(5)
    u = surface(30, 40, 1)
    v = u + rng.normal(scale=2.0, size=u.shape) + 7.0
    u[rng.random(u.shape) < 0.1] = np.nan
    v[rng.random(v.shape) < 0.15] = np.nan
    win = ncc_window(u, v, (2, -1), 5)
    ref = np.array([[ref_ncc(u, v, x, y) for x in range(-3, 8)] for y in range(-6, 5)])
    np.testing.assert_allclose(win, ref, rtol=1e-10, atol=1e-12)


def test_ncc_undefined_where_constant_or_no_overlap():
    u = surface(20, 20, 2)
    v = np.full_like(u, 3.0)
    assert np.all(ncc_window(u, v, (0, 0), 2) == -np.inf)
    w = u.copy()
    w[:, 10:] = np.nan
    # at dx >= 10 the overlap of u with the shifted w is empty
    assert ncc_at(u, w, [(10, 0), (12, 3)]).tolist() == [-np.inf, -np.inf]
    assert np.isfinite(ncc_at(u, w, [(0, 0)])[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multiscale_search_equals_slow_reference(seed):
    rng = np.random.default_rng(seed)
    h, w, m = 130, 150, 24
    f = surface(h, w, seed, margin=m)
    dx, dy = rng.integers(-14, 15, size=2)
    gt = f[m:m + h, m:m + w]
    pred = f[m - dy:m - dy + h, m - dx:m - dx + w] + rng.normal(scale=0.8, size=(h, w))
    pred[rng.random(pred.shape) < 0.05] = np.nan
    got = multiscale_shift(gt, pred, 5, 100, "eogs_quirk")[:2]
    assert got == ref_recursive(gt, pred)
    assert got == (dx, dy)


def test_four_levels_recover_large_shifts_on_512px():
    # levels 512, 256, 128, 64: a shift within +-5 px at the coarsest level (+-40 px here) is
    # found; the +-75 px bound of the cascade is only reached when each level's NCC peaks there
    h = 512
    m = 80
    f = surface(h, h, 7, margin=m)
    gt = f[m:m + h, m:m + h]
    for dx, dy in [(34, -29), (-37, 38)]:
        pred = f[m - dy:m - dy + h, m - dx:m - dx + h]
        assert multiscale_shift(gt, pred)[:2] == (dx, dy)


# ---- shifts and sub-pixel -----------------------------------------------------------------

def test_shift_integer_convention():
    a = np.arange(12, dtype=float).reshape(3, 4)
    s = shift_integer(a, 1, -1)  # out(j, i) = a(j - 1, i + 1)
    assert np.isnan(s[0]).all() and np.isnan(s[:, 3]).all()
    assert s[1, 0] == a[0, 1] and s[2, 2] == a[1, 3]


def test_shift_bilinear_exact_on_integers_and_planes():
    a = np.add.outer(np.arange(6.0) * 2, np.arange(7.0) * 3)  # plane 2 j + 3 i
    np.testing.assert_array_equal(shift_bilinear(a, 2, -1), shift_integer(a, 2, -1))
    s = shift_bilinear(a, 0.25, 0.5)
    np.testing.assert_allclose(s[:-1, :-1], a[:-1, :-1] + 2 * 0.5 + 3 * 0.25)
    assert np.isnan(s[-1]).all() and np.isnan(s[:, -1]).all()


def test_parabolic_offset():
    # samples of -(x - 0.3)^2 at -1, 0, 1 -> vertex at 0.3
    c = [-(x - 0.3) ** 2 for x in (-1, 0, 1)]
    assert parabolic_offset(*c) == pytest.approx(0.3)
    assert parabolic_offset(0.0, 0.0, 0.0) == 0.0  # flat: no maximum
    assert parabolic_offset(-np.inf, 1.0, 0.5) == 0.0
    assert parabolic_offset(0.0, 0.1, 10.0) == 0.0  # not a maximum at 0


def smooth(jj, ii):
    return (10 * np.sin(jj / 9.0) + 8 * np.cos(ii / 7.0) + 5 * np.sin((jj + ii) / 13.0)
            + 0.02 * jj * ii / 10)


def test_register_subpixel_recovers_fractional_shift_and_median_offset():
    h = w = 90
    dx, dy, dz = 2.3, -1.6, 4.0
    jj, ii = np.mgrid[0:h, 0:w].astype(float)
    gt = smooth(jj, ii)
    pred = smooth(jj - dy, ii - dx) - dz  # pred(j + dy, i + dx) = gt(j, i) - dz
    reg = register(gt, pred, downsample="aligned", subpixel=True, vertical="median")
    assert reg.dx == pytest.approx(dx, abs=0.06)
    assert reg.dy == pytest.approx(dy, abs=0.06)
    assert reg.dz == pytest.approx(dz, abs=0.05)
    eogs = register(gt, pred)
    assert (eogs.dx, eogs.dy) == (2.0, -2.0)  # integer search: nearest integer shift


def test_register_mean_vertical_shift_and_constant_prediction():
    gt = surface(40, 40, 9)
    reg = register(gt, gt - 2.5)
    assert (reg.dx, reg.dy) == (0.0, 0.0) and reg.dz == pytest.approx(2.5, abs=1e-12)
    flat = register(gt, np.full_like(gt, 30.0))
    assert (flat.dx, flat.dy, flat.ncc) == (0.0, 0.0, None)
    assert flat.dz == pytest.approx(gt.mean() - 30.0)
    assert "NCC undefined" in flat.warnings[0]
