"""Paired bootstrap over seeds and spatial blocks (metrics/paired.py) on error maps whose answer
is known: a uniform gain, identical and exchangeable methods, a gain in one block only, seed
disagreement, and the interval's coverage on spatially correlated noise."""
import numpy as np
import pytest
from scipy import ndimage

from metrics import EvaluationError
from metrics.paired import block_sums, paired_bootstrap
from metrics.scores import error_metrics

SHAPE = (64, 64)


def _base(seed, shape=SHAPE):
    """Signed errors with |e| >= 0.5 everywhere (so |e| - 0.1 keeps the sign)."""
    rng = np.random.default_rng(seed)
    mag = 0.5 + rng.gamma(2.0, 0.5, shape)
    return np.where(rng.random(shape) < 0.5, -mag, mag)


def _shrink(e, by):
    return np.sign(e) * (np.abs(e) - by)


def test_block_sums_by_hand():
    e = np.array([[1.0, -2.0, 3.0], [np.nan, 0.5, -4.0]])
    valid = np.isfinite(e)
    s = block_sums(e, valid, 2, [1.0])
    # blocks of 2 x 2 from the corner: cols 0-1 and col 2
    np.testing.assert_allclose(s[0], [3, 3.5, 1 + 4 + 0.25, 2])
    np.testing.assert_allclose(s[1], [2, 7.0, 9 + 16, 0])


def test_uniformly_better_candidate_gives_a_tight_interval_excluding_zero():
    pairs = {"A": [(_base(s), _shrink(_base(s), 0.1)) for s in range(3)]}
    res = paired_bootstrap(pairs, n_boot=300)
    d = res.per_aoi["A"]["mae"]
    assert d.estimate == pytest.approx(-0.1, abs=1e-12)
    assert d.lo == pytest.approx(-0.1, abs=1e-9) and d.hi == pytest.approx(-0.1, abs=1e-9)
    assert d.excludes_zero and d.improves and not d.worsens
    assert d.sign_count == 3 and d.sign_share == 1.0 and len(d.runs) == 3
    # PAG can only rise when every |e| falls; RMSE falls
    assert res.per_aoi["A"]["rmse"].hi < 0 and res.per_aoi["A"]["pag_2.5"].estimate > 0
    assert res.pooled["mae"].estimate == pytest.approx(-0.1, abs=1e-12)


def test_estimate_is_the_mean_over_seeds_of_the_common_mask_difference():
    b0, b1 = _base(0), _base(1)
    c0, c1 = _shrink(b0, 0.2), 1.5 * b1
    c0[:8] = np.nan  # a hole of the candidate: out of the common mask of seed 0
    b1[-4:] = np.nan  # one of the baseline's in seed 1
    res = paired_bootstrap({"A": [(b0, c0), (b1, c1)]}, n_boot=50)
    want = []
    for b, c in ((b0, c0), (b1, c1)):
        v = np.isfinite(b) & np.isfinite(c)
        mb, mc = error_metrics(b[v]), error_metrics(c[v])
        want.append({k: mc[k] - mb[k] for k in ("mae", "rmse", "pag_2.5", "pag_7.5")})
    for k in ("mae", "rmse", "pag_2.5", "pag_7.5"):
        d = res.per_aoi["A"][k]
        assert d.runs == pytest.approx((want[0][k], want[1][k]), abs=1e-12)
        assert d.estimate == pytest.approx((want[0][k] + want[1][k]) / 2, abs=1e-12)
        vb = [error_metrics(b[np.isfinite(b) & np.isfinite(c)])[k] for b, c in ((b0, c0), (b1, c1))]
        assert d.baseline == pytest.approx(np.mean(vb), abs=1e-12)
        assert d.relative == pytest.approx(d.estimate / d.baseline)


def test_identical_methods_and_exchangeable_methods_contain_zero():
    same = {"A": [(_base(s), _base(s)) for s in range(2)]}
    d = paired_bootstrap(same, n_boot=200).per_aoi["A"]["mae"]
    assert (d.estimate, d.lo, d.hi) == (0.0, 0.0, 0.0) and not d.excludes_zero
    # two independent draws of the same error distribution: no difference in expectation
    noisy = {"A": [(_base(10 + s), _base(20 + s)) for s in range(3)]}
    res = paired_bootstrap(noisy, n_boot=500)
    for k in ("mae", "rmse", "pag_2.5"):
        d = res.per_aoi["A"][k]
        assert d.lo < 0 < d.hi, (k, d)
        assert not d.improves and not d.worsens


def test_a_gain_in_one_block_only_gives_a_wide_interval():
    b = _base(3)
    c = b.copy()
    c[16:32, 16:32] = _shrink(b[16:32, 16:32], 0.4)  # one 16 x 16 block of 16
    d = paired_bootstrap({"A": [(b, c)]}, n_boot=1000).per_aoi["A"]["mae"]
    assert d.estimate == pytest.approx(-0.4 / 16, abs=1e-12)
    # the improved block is left out of about e^-1 of the replicates: 0 is inside
    assert d.hi == pytest.approx(0.0, abs=1e-12) and not d.excludes_zero
    assert d.hi - d.lo > abs(d.estimate)  # wider than the effect itself
    # the same gain spread over every block is certain
    spread = paired_bootstrap({"A": [(b, _shrink(b, 0.4 / 16))]}, n_boot=200).per_aoi["A"]["mae"]
    assert spread.excludes_zero and spread.hi - spread.lo < 1e-9


def test_seeds_that_disagree_widen_the_interval_and_lower_the_sign_share():
    pairs = {"A": [(b, _shrink(b, by)) for b, by in
                   ((_base(0), 0.3), (_base(1), 0.1), (_base(2), -0.1))]}
    d = paired_bootstrap(pairs, n_boot=2000).per_aoi["A"]["mae"]
    assert d.estimate == pytest.approx(-0.1, abs=1e-12)
    assert d.sign_count == 2 and d.sign_share == pytest.approx(2 / 3)
    # resampling 3 seeds reaches the all-worst and all-best draws (each with p = 1/27)
    assert d.lo == pytest.approx(-0.3, abs=0.02) and d.hi == pytest.approx(0.1, abs=0.02)
    assert not d.excludes_zero


def test_pooled_is_the_mean_of_the_aois_and_per_aoi_draws_do_not_depend_on_the_others():
    a = [(_base(0), _shrink(_base(0), 0.2))]
    b = [(_base(1), _base(2))]
    both = paired_bootstrap({"A": a, "B": b}, n_boot=400)
    alone = paired_bootstrap({"B": b}, n_boot=400)
    assert both.per_aoi["B"]["mae"] == alone.per_aoi["B"]["mae"]
    est = (both.per_aoi["A"]["mae"].estimate + both.per_aoi["B"]["mae"].estimate) / 2
    assert both.pooled["mae"].estimate == pytest.approx(est)
    assert len(both.pooled["mae"].runs) == 2 and both.seeds == {"A": 1, "B": 1}
    again = paired_bootstrap({"A": a, "B": b}, n_boot=400)
    assert again.pooled == both.pooled  # fixed RNG seed: reproducible
    other = paired_bootstrap({"A": a, "B": b}, n_boot=400, rng_seed=7)
    assert other.pooled["mae"].lo != both.pooled["mae"].lo


def _correlated_pair(rng, shape, mu, sigma_cells, sd):
    """|e_c| - |e_b| = mu + smooth zero-mean noise of standard deviation ``sd``."""
    b = 3.0 + rng.gamma(2.0, 0.5, shape)
    g = ndimage.gaussian_filter(rng.standard_normal(shape), sigma_cells, mode="wrap")
    return b, b + mu + sd * g / g.std()


def test_block_bootstrap_covers_correlated_noise_and_the_cell_bootstrap_does_not():
    """Coverage of the 95 % interval for the MAE difference over fresh noise fields: about
    nominal with blocks larger than the correlation length, far too narrow cell by cell."""
    mu, hits_block, hits_cell, n_rep = -0.05, 0, 0, 100
    rng = np.random.default_rng(123)
    for _ in range(n_rep):
        b, c = _correlated_pair(rng, (128, 128), mu, 1.5, 0.3)
        blk = paired_bootstrap({"A": [(b, c)]}, metrics=("mae",), block=16, n_boot=300,
                               rng_seed=int(rng.integers(1 << 30))).per_aoi["A"]["mae"]
        cell = paired_bootstrap({"A": [(b, c)]}, metrics=("mae",), block=1, n_boot=200,
                                rng_seed=int(rng.integers(1 << 30))).per_aoi["A"]["mae"]
        hits_block += blk.lo <= mu <= blk.hi
        hits_cell += cell.lo <= mu <= cell.hi
    # measured: 0.89 and 0.31 (blocks slightly narrow: neighbouring blocks still correlate)
    assert hits_block / n_rep >= 0.85
    assert hits_cell / n_rep <= 0.5


def test_bad_input_is_a_one_line_error():
    b = _base(0)
    with pytest.raises(EvaluationError, match="same 2-D shape"):
        paired_bootstrap({"A": [(b, b[:10])]})
    with pytest.raises(EvaluationError, match="one truth grid"):
        paired_bootstrap({"A": [(b, b), (b[:10], b[:10])]})
    with pytest.raises(EvaluationError, match="no cell"):
        paired_bootstrap({"A": [(b, np.full_like(b, np.nan))]})
    with pytest.raises(EvaluationError, match="no seed pair"):
        paired_bootstrap({"A": []})
    with pytest.raises(EvaluationError, match="block"):
        paired_bootstrap({"A": [(b, b)]}, block=0)
    with pytest.raises(EvaluationError, match="unknown metric"):
        paired_bootstrap({"A": [(b, b)]}, metrics=("mad",))
    with pytest.raises(EvaluationError, match="level"):
        paired_bootstrap({"A": [(b, b)]}, level=95)
