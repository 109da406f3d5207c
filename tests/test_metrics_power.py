"""Scenes and seeds a paired comparison needs (metrics/power.py): the variance components of
fabricated differences with a known spread, the sample sizes and the power worked out by hand
from eqs. (1)-(3), a simulation of the model that checks them, and the claim check's design
line on fabricated records whose every run difference is known."""
import math

import numpy as np
import pytest

from metrics.errors import EvaluationError
from metrics.power import (VarianceComponents, designs, power_of, scenes_needed,
                           variance_components)

Z = 1.959964 + 0.841621  # z_0.975 + z_0.80
OFFSETS = (-0.15, -0.05, 0.05, 0.15)  # scene effects: sample variance 0.05 / 3
W = 0.05  # each scene's two seeds at its mean +- W: within-scene variance 2 W^2 = 0.005


def known_runs(mean=-0.3):
    return {f"SYN_A@{k}": [mean + u - W, mean + u + W] for k, u in enumerate(OFFSETS, 1)}


def test_components_of_a_known_spread():
    vc = variance_components(known_runs())
    assert vc.seed_var == pytest.approx(2 * W ** 2)  # = 0.005
    # S^2 of the scene means 0.05 / 3, minus seed_var / 2 (2 seeds per scene)
    assert vc.scene_var == pytest.approx(0.05 / 3 - 0.0025)
    assert (vc.scenes, vc.seeds_min, vc.seeds_max) == (4, 2, 2)
    assert vc.variance(4, 2) == pytest.approx((0.05 / 3) / 4)  # eq. (1)


def test_unbalanced_scenes_and_a_scene_of_one_seed():
    runs = {"A": [1.0, 1.2, 1.4], "B": [0.5, 0.7], "C": [2.0]}
    vc = variance_components(runs)
    # within: A (0.04 + 0 + 0.04) / 2 df, B 0.02 / 1 df -> 0.1 / 3
    assert vc.seed_var == pytest.approx(0.1 / 3)
    means = [1.2, 0.6, 2.0]
    inv_m = (1 / 3 + 1 / 2 + 1) / 3
    assert vc.scene_var == pytest.approx(np.var(means, ddof=1) - (0.1 / 3) * inv_m)
    assert (vc.seeds_min, vc.seeds_max) == (1, 3)
    # seeds that agree more than the scenes' means allow: the scene level is 0, not negative
    vc = variance_components({"A": [0.0, 1.0], "B": [0.1, 0.9]})
    assert vc.scene_var == 0.0 and vc.seed_var == pytest.approx((0.5 + 0.32) / 2)


def test_components_need_replication_at_both_levels():
    with pytest.raises(EvaluationError, match="1 scene\\(s\\) with a difference; the scene "
                                              "level needs at least 2"):
        variance_components({"A": [0.1, 0.2]})
    with pytest.raises(EvaluationError, match="no scene with 2 seeds"):
        variance_components({"A": [0.1], "B": [0.2]})


def test_scenes_needed_by_hand():
    vc = variance_components(known_runs())
    s2, e2 = 0.05 / 3 - 0.0025, 0.005
    # eq. (3): 5 % of a 2 m MAE = 0.1 m: 7.849 x (0.014167 + 0.0025) / 0.01 = 13.08 -> 14;
    # with 3 seeds: 7.849 x (0.014167 + 0.001667) / 0.01 = 12.43 -> 13
    assert Z ** 2 * (s2 + e2 / 2) / 0.01 == pytest.approx(13.08, abs=0.01)
    assert scenes_needed(vc, 0.1, 2) == 14 and scenes_needed(vc, 0.1, 3) == 13
    # 10 %: a quarter of that: 3.27 -> 4 and 3.11 -> 4
    assert scenes_needed(vc, 0.2, 2) == 4 and scenes_needed(vc, -0.2, 3) == 4
    plans = designs(vc, 2.0)
    assert [(p.relative, p.seeds, p.scenes) for p in plans] == [
        (0.05, 2, 14), (0.05, 3, 13), (0.10, 2, 4), (0.10, 3, 4)]
    assert plans[0].delta == pytest.approx(0.1)
    # a stricter level needs more: z_0.995 = 2.576
    assert scenes_needed(vc, 0.1, 2, level=0.99) == math.ceil(
        (2.575829 + 0.841621) ** 2 * (s2 + e2 / 2) / 0.01)
    with pytest.raises(EvaluationError, match="must be finite and non-zero"):
        scenes_needed(vc, 0.0, 2)
    with pytest.raises(EvaluationError, match="baseline must be finite"):
        designs(vc, float("nan"))


def test_power_by_hand():
    vc = VarianceComponents(scene_var=0.01, seed_var=0.02, scenes=4, seeds_min=2, seeds_max=2)
    # V(4, 2) = 0.01 / 4 + 0.02 / 8 = 0.005; 0.2 / sqrt(0.005) = 2.828; Phi(2.828 - 1.960)
    assert power_of(vc, 0.2, 4, 2) == pytest.approx(0.8073, abs=1e-3)
    assert power_of(vc, 0.2, 4, 2) == pytest.approx(power_of(vc, -0.2, 4, 2))
    # n from eq. (3) reaches the asked power, one scene fewer does not
    n = scenes_needed(vc, 0.1, 2)
    assert power_of(vc, 0.1, n, 2) >= 0.8 > power_of(vc, 0.1, n - 1, 2)


def test_the_model_simulated_agrees():
    """Draws from d_sk = delta + u_s + e_sk: the estimates are unbiased on average, and a z
    test with the true variance rejects at the power eq. (2) gives for the design of eq. (3)."""
    rng = np.random.default_rng(0)
    scene_var, seed_var, delta, m = 0.04, 0.09, 0.1, 2
    truth = VarianceComponents(scene_var, seed_var, 0, m, m)
    n = scenes_needed(truth, delta, m)
    sims = 4000
    d = (delta + rng.normal(0, math.sqrt(scene_var), (sims, n, 1))
         + rng.normal(0, math.sqrt(seed_var), (sims, n, m)))
    est = [variance_components({str(k): row for k, row in enumerate(x)}) for x in d[:1000]]
    assert np.mean([e.scene_var for e in est]) == pytest.approx(scene_var, rel=0.1)
    assert np.mean([e.seed_var for e in est]) == pytest.approx(seed_var, rel=0.03)
    z = d.mean(axis=(1, 2)) / math.sqrt(truth.variance(n, m))
    rejected = float(np.mean(np.abs(z) > 1.959964))
    assert rejected == pytest.approx(power_of(truth, delta, n, m), abs=0.02)
    assert rejected >= 0.78


def test_the_claim_checks_design_line(tmp_path):
    """Records whose ΔMAE per run is exactly the known_runs() differences (constant |error|:
    EOGS 2 m everywhere, HLC-GS 2 m + d): the report's line gives the hand numbers above."""
    from bench.report.maps import RasterCache
    from bench.report.paired_sections import claim_check
    from bench.report.runs import load_selection
    from test_cli_fakemethod import fabricate

    def constant(size):
        e = np.full((32, 32), size, np.float32)
        e[::2] *= -1
        return e

    for aoi, ds in known_runs().items():
        for seed, d in enumerate(ds):
            fabricate(tmp_path, "eogs", aoi, seed, constant(2.0))
            fabricate(tmp_path, "hlcgs", aoi, seed, constant(2.0 + d))
    (t,) = claim_check(load_selection(tmp_path), RasterCache())
    (line,) = [n for n in t.notes if n.startswith("Design")]
    assert ("sd 0.119 m between scenes and 0.0707 m between seeds (4 scenes, 2 seeds)"
            in line)  # sqrt(0.014167), sqrt(0.005)
    assert "a 10 % difference (0.2 m) needs 4 scenes at 2 seeds or 4 scenes at 3 seeds" in line
    assert "a 5 % difference (0.1 m) needs 14 scenes at 2 seeds or 13 scenes at 3 seeds" in line
    # V(4, 2) = 0.016667 / 4: Phi(0.1 / 0.0645 - 1.96) = 0.34, Phi(0.2 / 0.0645 - 1.96) = 0.87
    assert "power of 34 % for 5 % and 87 % for 10 %" in line


def test_the_design_line_says_when_it_cannot_be_sized(tmp_path):
    from bench.report.maps import RasterCache
    from bench.report.paired_sections import claim_check
    from bench.report.runs import load_selection
    from test_cli_fakemethod import fabricate

    e = np.ones((32, 32), np.float32)
    for aoi in ("SYN_A", "SYN_B"):
        fabricate(tmp_path, "eogs", aoi, 0, 2 * e)
        fabricate(tmp_path, "hlcgs", aoi, 0, e)
    (t,) = claim_check(load_selection(tmp_path), RasterCache())
    assert ("Design: not estimable from these runs (variance components: no scene with 2 "
            "seeds; the seed level needs one).") in t.notes
