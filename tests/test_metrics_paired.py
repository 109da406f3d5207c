"""Paired bootstrap over scenes, seeds and spatial blocks (metrics/paired.py) on error maps whose
answer is known: a uniform gain, identical and exchangeable methods, a gain in one block only,
seed disagreement, the interval's coverage on spatially correlated noise; the scene level
(identical scenes, a scene effect against the exact draws, copies of one noisy scene, styles),
its reproducibility and the detectable change."""
import numpy as np
import pytest
from scipy import ndimage

from metrics import EvaluationError
from metrics.paired import (Difference, Replicates, block_sums, detectable_change,
                            paired_bootstrap)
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


# --- the hierarchy: scenes, then seeds within a scene, then blocks ---------------------------

def _uniform_scene(k, by, n_seeds=2):
    """Seed pairs whose every cell gains ``by``: ΔMAE is -by on any draw of seeds and blocks."""
    return [(_base(100 * k + s), _shrink(_base(100 * k + s), by)) for s in range(n_seeds)]


def _exact_scene_draws(values):
    """Every equally likely draw of len(values) scenes with replacement: the means."""
    import itertools
    n = len(values)
    return np.array([np.mean([values[i] for i in idx])
                     for idx in itertools.product(range(n), repeat=n)])


def test_scenes_with_identical_differences_give_a_zero_width_scene_level():
    pairs = {f"SYN_A@{k}": _uniform_scene(k, 0.1) for k in range(1, 5)}
    res = paired_bootstrap(pairs, metrics=("mae",), n_boot=300)
    for d in (res.pooled["mae"], res.per_style["SYN_A"]["mae"]):
        assert d.estimate == pytest.approx(-0.1, abs=1e-12)
        assert d.lo == pytest.approx(-0.1, abs=1e-9) and d.hi == pytest.approx(-0.1, abs=1e-9)
        assert d.sd == pytest.approx(0.0, abs=1e-9)
        assert d.replicates == Replicates(scenes=4, seeds_min=2, seeds_max=2, blocks=4 * 16)
        assert len(d.runs) == 8 and d.sign_count == 8
    assert list(res.styles) == ["SYN_A"] and res.styles["SYN_A"] == sorted(pairs)


def test_a_scene_effect_widens_the_interval_in_proportion_and_matches_the_exact_draws():
    gains = np.array([0.02, 0.05, 0.1, 0.2])  # per scene (< 0.25: |e| >= 0.5 keeps its sign)

    def run(scale):
        pairs = {f"SYN_A@{k}": _uniform_scene(k, scale * g) for k, g in enumerate(gains)}
        return paired_bootstrap(pairs, metrics=("mae",), n_boot=4000).pooled["mae"]

    one, two = run(1.0), run(2.0)
    # the draws depend on the names and the RNG seed only: twice the effects, twice the interval
    assert two.lo == pytest.approx(2 * one.lo, abs=1e-9)
    assert two.hi == pytest.approx(2 * one.hi, abs=1e-9)
    assert two.sd == pytest.approx(2 * one.sd, rel=1e-9)
    assert one.estimate == pytest.approx(-gains.mean(), abs=1e-12)
    # against all 4^4 equally likely scene draws: sd = population sd / sqrt(4)
    exact = _exact_scene_draws(-gains)
    assert one.sd == pytest.approx(np.std(-gains) / 2, rel=0.05)
    assert one.sd == pytest.approx(exact.std(), rel=0.05)
    assert np.quantile(exact, 0.01) <= one.lo <= np.quantile(exact, 0.05)
    assert np.quantile(exact, 0.95) <= one.hi <= np.quantile(exact, 0.99)
    assert one.excludes_zero and one.hi < -gains.min()


def test_copies_of_a_noisy_scene_get_independent_inner_draws():
    """No scene effect: n copies of one scene's seed and block noise average like n independent
    scenes, so the pooled sd is the scene's sd / sqrt(n)."""
    scene = [(_base(10 + s), _base(20 + s)) for s in range(3)]
    n = 4
    res = paired_bootstrap({f"SYN_A@{k}": scene for k in range(n)}, metrics=("mae",),
                           n_boot=4000)
    sds = [res.per_aoi[f"SYN_A@{k}"]["mae"].sd for k in range(n)]
    assert max(sds) / min(sds) < 1.1  # the same scene: about the same sd on any stream
    assert res.pooled["mae"].sd == pytest.approx(np.mean(sds) / np.sqrt(n), rel=0.1)


def test_a_style_of_one_scene_is_that_scene_and_plain_names_join_their_style():
    pairs = {"SYN_A": _uniform_scene(0, 0.1, 3), "SYN_A@2": _uniform_scene(2, 0.3, 2),
             "JAX_004": [(_base(7), _base(8))]}
    res = paired_bootstrap(pairs, n_boot=300)
    assert res.styles == {"JAX_004": ["JAX_004"], "SYN_A": ["SYN_A", "SYN_A@2"]}
    assert res.per_style["JAX_004"] == res.per_aoi["JAX_004"]  # every metric, exactly
    syn = res.per_style["SYN_A"]["mae"]
    assert syn.estimate == pytest.approx(-0.2, abs=1e-12)  # mean over scenes, not over runs
    assert syn.replicates == Replicates(2, 2, 3, 32)
    assert syn.replicates.text() == "2 scenes, 2-3 seeds, 32 blocks"
    assert res.per_aoi["JAX_004"]["mae"].replicates.text() == "1 scene, 1 seed, 16 blocks"
    # the two scene draws {A, A}, {A, A@2}, {A@2, A@2}: the interval spans both scenes' gains
    assert syn.lo == pytest.approx(-0.3, abs=1e-9) and syn.hi == pytest.approx(-0.1, abs=1e-9)
    pooled = res.pooled["mae"]
    assert pooled.replicates == Replicates(3, 1, 3, 48) and len(pooled.runs) == 6
    assert pooled.estimate == pytest.approx(np.mean([res.per_aoi[a]["mae"].estimate
                                                     for a in pairs]), abs=1e-12)


def test_the_hierarchy_is_reproducible_and_a_style_does_not_depend_on_the_others():
    syn = {f"SYN_A@{k}": [(_base(k), _shrink(_base(k), 0.05 * k)), (_base(9 + k), _base(19 + k))]
           for k in range(3)}
    both = paired_bootstrap({**syn, "JAX_004": [(_base(5), _base(6))]}, n_boot=400)
    again = paired_bootstrap({"JAX_004": [(_base(5), _base(6))], **syn}, n_boot=400)
    alone = paired_bootstrap(syn, n_boot=400)
    assert again.pooled == both.pooled and again.per_style == both.per_style
    assert alone.per_style["SYN_A"] == both.per_style["SYN_A"]
    other = paired_bootstrap(syn, n_boot=400, rng_seed=3)
    assert other.per_style["SYN_A"]["mae"].lo != alone.per_style["SYN_A"]["mae"].lo
    with pytest.raises(EvaluationError, match="same scene"):
        paired_bootstrap({"SYN_A": syn["SYN_A@1"], "SYN_A@0": syn["SYN_A@1"]})


def test_detectable_change_is_the_normal_theory_formula():
    d = Difference("mae", -0.1, -0.2, 0.0, (), 0.95, 1.25, sd=0.05)
    assert detectable_change(d) == pytest.approx((1.959964 + 0.841621) * 0.05, abs=1e-6)
    d90 = Difference("mae", -0.1, -0.2, 0.0, (), 0.90, 1.25, sd=0.05)
    assert detectable_change(d90, power=0.9) == pytest.approx((1.644854 + 1.281552) * 0.05,
                                                               abs=1e-6)
    with pytest.raises(EvaluationError, match="power"):
        detectable_change(d, power=80)


def test_detectable_change_on_a_known_variance():
    """Four scenes of known gains and nothing else varying: the replicates' sd is the exact
    bootstrap standard error of a mean of four, population sd / 2."""
    gains = np.array([0.0, 0.1, 0.2, 0.3])
    pairs = {f"SYN_A@{k}": _uniform_scene(k, g) for k, g in enumerate(gains)}
    d = paired_bootstrap(pairs, metrics=("mae",), n_boot=4000).pooled["mae"]
    se = np.std(gains) / 2
    assert detectable_change(d) == pytest.approx(2.801585 * se, rel=0.05)
    base = np.mean([np.mean(np.abs(b)) for p in pairs.values() for b, _ in p])
    assert d.baseline == pytest.approx(base, rel=1e-12)
