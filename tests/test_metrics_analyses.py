"""Confidence bins, error quartiles, risk localisation and ROI metrics on hand-made arrays."""
import numpy as np
import pytest
from rasterio.transform import Affine
from rasterio.windows import Window

from metrics import EvaluationError
from metrics.analyses import (confidence_bins, error_quartiles, relief_slope, risk_localisation,
                              roi_metrics)


def test_confidence_bins_edges_and_values():
    c = np.array([0.0, 0.19, 0.2, 0.39, 0.4, 0.79, 0.8, 1.0, np.nan, 0.5])
    em = np.array([1.0, -3.0, 2.0, 2.0, -5.0, 0.5, 1.0, -2.0, 9.0, 9.0])
    ed = np.array([2.0, 2.0, -1.0, 3.0, 4.0, 1.5, 0.0, 1.0, 9.0, 9.0])
    valid = np.ones(10, bool)
    valid[9] = False  # excluded by valid; index 8 excluded by NaN confidence
    df = confidence_bins(c, em, ed, valid)
    assert df["confidence"].tolist() == ["0.0-0.2", "0.2-0.4", "0.4-0.6", "0.6-0.8", "0.8-1.0"]
    # [0, .2): 0.0, 0.19 | [.2, .4): 0.2, 0.39 | [.4, .6): 0.4 | [.6, .8): 0.79 | [.8, 1]: 0.8, 1.0
    assert df["n"].tolist() == [2, 2, 1, 1, 2]
    assert df["coverage_pct"].tolist() == [25.0, 25.0, 12.5, 12.5, 25.0]
    assert df["method_mae"].tolist() == [2.0, 2.0, 5.0, 0.5, 1.5]
    assert df["dominant_mae"].tolist() == [2.0, 2.0, 4.0, 1.5, 0.5]


def test_confidence_bins_empty_bin_and_range_check():
    c = np.array([[0.1, 0.9]])
    e = np.array([[1.0, 2.0]])
    df = confidence_bins(c, e, e, np.ones((1, 2), bool))
    assert df["n"].tolist() == [1, 0, 0, 0, 1] and np.isnan(df["method_mae"][1])
    df3 = confidence_bins(c, e, e, np.ones((1, 2), bool), edges=(0, 0.25, 1))
    assert df3["confidence"].tolist() == ["0-0.25", "0.25-1"] and df3["n"].tolist() == [1, 1]
    with pytest.raises(EvaluationError, match="outside"):
        confidence_bins(np.array([1.2, 0.5]), np.ones(2), np.ones(2), np.ones(2, bool))
    with pytest.raises(EvaluationError, match="shape"):
        confidence_bins(np.ones(3), np.ones(2), np.ones(2), np.ones(2, bool))


def test_error_quartiles_ranked_by_baseline_abs_error():
    rng = np.random.default_rng(0)
    base = np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0, 7.0, -8.0])
    cand = base / 2
    perm = rng.permutation(8)
    df = error_quartiles(base[perm], cand[perm], np.ones(8, bool))
    assert df["quartile"].tolist() == ["Q1", "Q2", "Q3", "Q4"]
    assert df["n"].tolist() == [2, 2, 2, 2]
    assert df["baseline_mae"].tolist() == [1.5, 3.5, 5.5, 7.5]
    assert df["candidate_mae"].tolist() == [0.75, 1.75, 2.75, 3.75]
    assert df["delta_mae"].tolist() == [0.75, 1.75, 2.75, 3.75]
    assert df["abs_error_lo"].tolist() == [1.0, 3.0, 5.0, 7.0]
    assert df["abs_error_hi"].tolist() == [2.0, 4.0, 6.0, 8.0]


def test_error_quartiles_uneven_count_ties_and_masks():
    base = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 4.0, 5.0, 6.0, np.nan])
    cand = np.arange(11.0)
    valid = np.ones(11, bool)
    df = error_quartiles(base, cand, valid)
    assert df["n"].tolist() == [3, 3, 2, 2]  # 10 finite cells; first groups get the extra
    # ties keep raster order: Q1 = cells 0, 1, 2; Q2 = 3, 4, 5
    assert df["candidate_mae"].tolist() == [1.0, 4.0, 6.5, 8.5]
    with pytest.raises(EvaluationError, match="at least 4"):
        error_quartiles(base[:3], cand[:3], valid[:3])


def test_risk_localisation_top_fractions_and_ratio():
    n = 10
    risk = np.arange(n, dtype=float)[::-1].copy()  # cell 0 is the riskiest
    base = np.full(n, 2.0)
    cand = np.full(n, 1.5)
    cand[0] = 0.0  # top-10 % cell improves by 2.0, the rest by 0.5
    cand[1] = 3.0  # cell 1 gets worse by 1.0
    df = risk_localisation(risk, base, cand, np.ones(n, bool))
    assert df["region"].tolist() == ["top 10%", "rest 90%", "top 20%", "rest 80%"]
    assert df["n"].tolist() == [1, 9, 2, 8]
    top10, rest90, top20, rest80 = (df.iloc[i] for i in range(4))
    assert top10["mae_reduction"] == 2.0
    assert rest90["mae_reduction"] == pytest.approx((-1.0 + 8 * 0.5) / 9)
    assert top10["reduction_ratio"] == pytest.approx(2.0 / ((-1.0 + 8 * 0.5) / 9))
    assert np.isnan(rest90["reduction_ratio"])
    assert top20["mae_reduction"] == pytest.approx(0.5) and rest80["mae_reduction"] == 0.5
    # PAG_2.5: baseline |e| = 2 everywhere -> 100 %; candidate cell 1 at 3.0 fails
    assert top20["baseline_pag"] == 100.0 and top20["candidate_pag"] == 50.0
    assert top20["pag_gain"] == -50.0 and rest80["pag_gain"] == 0.0
    with pytest.raises(EvaluationError, match="fraction"):
        risk_localisation(risk, base, cand, np.ones(n, bool), fractions=(1.5,))


def test_roi_window_and_utm_box_select_the_same_cells():
    err = np.arange(36, dtype=float).reshape(6, 6) - 10
    valid = np.ones((6, 6), bool)
    valid[2, 2] = False
    t = Affine(0.5, 0, 1000.0, 0, -0.5, 2000.0)
    a = roi_metrics(err, valid, window=(1, 2, 3, 2))  # cols 1-3, rows 2-3
    cells = np.array([err[3, 1], err[2, 1], err[2, 3], err[3, 2], err[3, 3]])
    assert a["n_eval"] == 5 and a["n_roi"] == 6 and a["roi"] == [2, 4, 1, 4]
    assert a["mae"] == pytest.approx(np.mean(np.abs(cells)))
    # the same cells by their centres: x in [1000.5, 1002], y in [1998, 1999]
    b = roi_metrics(err, valid, utm_box=(1000.6, 1998.1, 1001.9, 1998.9), transform=t)
    assert b["mae"] == a["mae"] and b["n_eval"] == 5
    c = roi_metrics(err, valid, window=Window(1, 2, 3, 2))
    assert c["mae"] == a["mae"]


def test_roi_bad_input():
    err, valid = np.zeros((4, 4)), np.ones((4, 4), bool)
    with pytest.raises(EvaluationError, match="exactly one"):
        roi_metrics(err, valid)
    with pytest.raises(EvaluationError, match="not inside"):
        roi_metrics(err, valid, window=(2, 2, 5, 1))
    with pytest.raises(EvaluationError, match="transform"):
        roi_metrics(err, valid, utm_box=(0, 0, 1, 1))
    with pytest.raises(EvaluationError, match="no cell centre"):
        roi_metrics(err, valid, utm_box=(0, 0, 1, 1), transform=Affine(1, 0, 100, 0, -1, 100))
    with pytest.raises(EvaluationError, match="no valid cell"):
        roi_metrics(err, np.zeros((4, 4), bool), window=(0, 0, 2, 2))


def test_class_breakdown_hand_values():
    from metrics.analyses import class_breakdown

    cls = np.array([[2, 2, 6], [6, 5, 9]])
    err = np.array([[1.0, -3.0, -2.0], [-4.0, np.nan, 0.5]])
    valid = np.array([[True, True, True], [True, True, False]])
    df = class_breakdown(err, cls, valid).set_index("class")
    assert df.loc["ground", "cells"] == 2 and df.loc["ground", "bias"] == -1.0
    assert df.loc["ground", "mae"] == 2.0
    assert df.loc["building", "bias"] == -3.0 and df.loc["building", "mae"] == 3.0
    assert df.loc["tree", "cells"] == 0 and np.isnan(df.loc["tree", "bias"])  # NaN error
    assert df.loc["water", "cells"] == 0  # not valid


def test_height_edges_mark_both_sides_of_a_step():
    from metrics.analyses import height_edges

    truth = np.array([[0.0, 0.0, 0.0, 10.0, 10.0, 11.5],
                      [0.0, 0.0, 0.0, 10.0, 10.0, 11.5]])
    e = height_edges(truth, 2.0)
    # the 10 m step between cols 2 and 3; the 1.5 m step (cols 4-5) is under step_m
    assert e.tolist() == [[False, False, True, True, False, False]] * 2
    assert height_edges(truth, 1.0)[:, 4:].all()
    vertical = np.array([[5.0], [5.0], [9.0]])
    assert height_edges(vertical, 2.0)[:, 0].tolist() == [False, True, True]
    with pytest.raises(EvaluationError, match="step_m"):
        height_edges(truth, 0.0)


def test_edge_error_share_by_hand():
    from metrics.analyses import edge_error_share

    truth = np.zeros((1, 8))
    truth[0, 4:] = 10.0  # edge cells: cols 3 and 4
    err = np.array([[1.0, -1.0, 2.0, 4.0, -4.0, 2.0, 1.0, np.nan]])
    valid = np.ones((1, 8), bool)
    valid[0, 0] = False
    r0 = edge_error_share(err, truth, valid, k=0, step_m=2.0)
    # 6 cells count (col 0 not valid, col 7 NaN): |e| = 1, 2, 4, 4, 2, 1 (sum 14)
    assert (r0["n"], r0["n_near"]) == (6, 2)
    assert r0["error_share"] == pytest.approx(8 / 14) and r0["cell_share"] == pytest.approx(2 / 6)
    assert r0["mae_near"] == 4.0 and r0["mae_far"] == pytest.approx(6 / 4)
    r1 = edge_error_share(err, truth, valid, k=1, step_m=2.0)  # cols 2-5 near
    assert r1["n_near"] == 4 and r1["error_share"] == pytest.approx(12 / 14)
    assert r1["mae_far"] == 1.0
    r2 = edge_error_share(err, truth, valid, k=2, step_m=2.0)  # cols 1-6: every counted cell
    assert r2["error_share"] == 1.0 and r2["cell_share"] == 1.0 and np.isnan(r2["mae_far"])
    # Chebyshev distance: a 5 x 5 truth with one raised centre; edges are the centre and its 4
    # neighbours, one dilation reaches every cell but the corners (distance 2 from each edge)
    t = np.zeros((5, 5))
    t[2, 2] = 5.0
    e = np.ones((5, 5))
    e[[0, 0, 4, 4], [0, 4, 0, 4]] = 3.0
    near = edge_error_share(e, t, np.ones((5, 5), bool), k=1)
    assert near["n_near"] == 21 and near["mae_far"] == 3.0
    flat = edge_error_share(np.ones((5, 5)), np.zeros((5, 5)), np.ones((5, 5), bool))
    assert flat["n_near"] == 0 and flat["error_share"] == 0.0
    zero = edge_error_share(np.zeros((1, 8)), truth, np.ones((1, 8), bool))
    assert np.isnan(zero["error_share"])
    with pytest.raises(EvaluationError, match="one shape"):
        edge_error_share(err, truth[:, :4], valid)
    with pytest.raises(EvaluationError, match="k must be"):
        edge_error_share(err, truth, valid, k=-1)
    with pytest.raises(EvaluationError, match="no valid cell"):
        edge_error_share(err, truth, np.zeros((1, 8), bool))


def test_relief_slope_measures_compressed_relief_on_flat_interiors():
    """A 20 x 20 cell block 12 m high on sloping ground: a prediction that keeps 60 % of every
    height above the ground reads slope 0.6 (the terrain slope does not count as relief, the
    block's edges do not enter), the truth itself 1, and too few flat cells give NaN."""
    yy, xx = np.mgrid[0:60, 0:60]
    ground = 30.0 + 0.05 * xx
    truth = ground.copy()
    truth[20:40, 20:40] = 12.0 + ground[20:40, 20:40].max()  # a flat roof above the ground
    valid = np.ones(truth.shape, bool)
    exact = relief_slope(truth, truth, valid, cell_m=0.5, ground_window_m=30.0, flat_tol_m=0.5)
    assert exact["slope"] == pytest.approx(1.0, abs=1e-9) and exact["cells"] > 400
    local_ground = truth.copy()
    local_ground[20:40, 20:40] = ground[20:40, 20:40]
    squashed = local_ground + 0.6 * (truth - local_ground)
    out = relief_slope(squashed, truth, valid, cell_m=0.5, ground_window_m=30.0, flat_tol_m=0.5)
    assert out["slope"] == pytest.approx(0.6, abs=0.02)
    few = np.zeros_like(valid)
    few[0, :5] = True
    assert np.isnan(relief_slope(truth, truth, few, cell_m=0.5)["slope"])
    with pytest.raises(EvaluationError, match="differ"):
        relief_slope(truth[:10], truth, valid, cell_m=0.5)
