"""evaluate / evaluate_common: exact known answers, masks, clipping, crop, bad input."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rasterio.transform import Affine

from metrics import (PROTOCOLS, EvaluationError, Raster, error_metrics, evaluate,
                     evaluate_common, truth_from_arrays, write_raster)
from test_metrics_registration import ref_recursive, ref_shifted, surface

CRS = "EPSG:32617"
X0, Y0, RES = 436078.5, 3357752.0, 0.5
T = Affine(RES, 0, X0, 0, -RES, Y0)
H = W = 60


def quarter_gt(h=H, w=W, seed=0):
    """Truth on multiples of 0.25 m: sums and float32 casts below are exact."""
    return np.round(surface(h, w, seed) * 4) / 4


def raster(data, transform=T, crs=CRS):
    return Raster(data=np.asarray(data, dtype=np.float64), transform=transform, crs=crs)


def planted(gt, dx, dy, dz, margin=20, seed=0):
    """A prediction with pred(j + dy, i + dx) = gt(j, i) - dz on the overlap."""
    h, w = gt.shape
    f = surface(h, w, seed + 100, margin=margin)
    f[margin:margin + h, margin:margin + w] = gt
    return f[margin - dy:margin - dy + h, margin - dx:margin - dx + w] - dz


def test_protocol_registry():
    assert set(PROTOCOLS) == {"eogs", "subpixel", "satsplat", "satsplat-published"}
    for k, p in PROTOCOLS.items():
        assert p.id == k and p.version and p.as_dict() == {"id": k, "version": p.version}
    assert PROTOCOLS["eogs"].downsample == "eogs_quirk" and PROTOCOLS["eogs"].vertical == "mean"
    with pytest.raises(EvaluationError, match="unknown protocol"):
        evaluate(raster(quarter_gt()), truth_from_arrays(quarter_gt(), T, CRS), "icp")


def test_error_metrics_on_hand_made_errors():
    e = np.array([0.5, -1.0, 2.0, -3.0, 8.0])
    m = error_metrics(e)
    assert m["mae"] == pytest.approx(14.5 / 5)
    assert m["rmse"] == pytest.approx(np.sqrt((0.25 + 1 + 4 + 9 + 64) / 5))
    assert m["median_ae"] == 2.0 and m["bias"] == pytest.approx(6.5 / 5)
    # PAG counts |e| <= tau (inclusive): |e| = 1.0 is within 1 m
    assert (m["pag_1"], m["pag_2.5"], m["pag_7.5"]) == (40.0, 60.0, 80.0)
    assert m["n_eval"] == 5
    assert error_metrics(e, (3.0,))["pag_3"] == 80.0
    with pytest.raises(EvaluationError, match="no cell"):
        error_metrics(np.array([]))


def test_exact_metrics_through_evaluate():
    gt = quarter_gt()
    e = np.zeros_like(gt)
    e[5, 5:15], e[6, 5:15] = 0.5, -0.5
    e[30, 3:7], e[31, 3:7] = 2.0, -2.0
    e[50, 50], e[51, 51] = 8.0, -8.0
    ev = evaluate(raster(gt + e), truth_from_arrays(gt, T, CRS))
    assert ev.shift["dx"] == 0 and ev.shift["dy"] == 0 and ev.shift["dz"] == 0.0
    np.testing.assert_array_equal(ev.error, e.astype(np.float32))
    n = gt.size
    assert ev.metrics["mae"] == pytest.approx((20 * 0.5 + 8 * 2 + 16) / n, rel=1e-12)
    assert ev.metrics["rmse"] == pytest.approx(np.sqrt((20 * 0.25 + 8 * 4 + 128) / n))
    assert ev.metrics["pag_1"] == pytest.approx(100 * (n - 10) / n)
    assert ev.metrics["pag_2.5"] == pytest.approx(100 * (n - 2) / n)
    assert ev.metrics["pag_7.5"] == pytest.approx(100 * (n - 2) / n)
    assert ev.metrics["median_ae"] == 0.0
    assert (ev.metrics["n_eval"], ev.metrics["completeness"], ev.metrics["n_holes"]) == (n, 1.0, 0)
    assert ev.protocol == {"id": "eogs", "version": PROTOCOLS["eogs"].version}
    json.dumps(ev.to_dict())  # JSON-able


@pytest.mark.parametrize("dx,dy,dz", [(3, -2, 1.75), (-5, 4, -12.5), (0, 0, 0.25)])
def test_planted_integer_shift_and_vertical_offset_recovered(dx, dy, dz):
    gt = quarter_gt()
    ev = evaluate(raster(planted(gt, dx, dy, dz)), truth_from_arrays(gt, T, CRS))
    assert (ev.shift["dx"], ev.shift["dy"]) == (dx, dy)
    assert ev.shift["dz"] == pytest.approx(dz, abs=1e-12)
    assert ev.metrics["mae"] == 0.0
    # the shifted-in border has no prediction: exactly |dx| columns and |dy| rows are out
    assert ev.metrics["n_eval"] == (H - abs(dy)) * (W - abs(dx))


def test_planted_large_shift_on_three_levels():
    gt = quarter_gt(256, 256, seed=4)
    ev = evaluate(raster(planted(gt, 23, -31, 3.0, margin=40)),
                  truth_from_arrays(gt, Affine(RES, 0, X0, 0, -RES, Y0), CRS))
    assert (ev.shift["dx"], ev.shift["dy"]) == (23, -31)
    assert ev.shift["dz"] == pytest.approx(3.0, abs=1e-12) and ev.metrics["mae"] == 0.0


@settings(max_examples=25, deadline=None)
@given(c=st.floats(-500, 500, allow_nan=False), dx=st.integers(-4, 4), dy=st.integers(-4, 4),
       seed=st.integers(0, 3))
def test_registration_invariant_to_adding_a_constant(c, dx, dy, seed):
    gt = surface(48, 56, seed)
    rng = np.random.default_rng(seed)
    pred = planted(gt, dx, dy, 1.0, margin=6, seed=seed) + rng.normal(scale=0.5, size=gt.shape)
    truth = truth_from_arrays(gt, T, CRS)
    a, b = evaluate(raster(pred), truth), evaluate(raster(pred + c), truth)
    assert (a.shift["dx"], a.shift["dy"]) == (b.shift["dx"], b.shift["dy"]) == (dx, dy)
    assert b.shift["dz"] == pytest.approx(a.shift["dz"] - c, abs=1e-9 * (1 + abs(c)))
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(b.error[b.valid], a.error[a.valid], atol=2e-4)


def test_clipping_to_truth_range_plus_minus_10():
    gt = quarter_gt()
    pred = gt.copy()
    pred[10, 10] += 1000.0
    pred[40, 40] -= 1000.0  # the two spikes cancel in the mean: dz = 0
    ev = evaluate(raster(pred), truth_from_arrays(gt, T, CRS))
    assert ev.shift["dz"] == 0.0
    assert ev.registered[10, 10] == np.float32(gt.max() + 10)
    assert ev.registered[40, 40] == np.float32(gt.min() - 10)
    assert ev.metrics["n_clipped"] == 2
    assert ev.error[10, 10] == pytest.approx(gt.max() + 10 - gt[10, 10])
    assert ev.metrics["mae"] == pytest.approx(
        (gt.max() + 10 - gt[10, 10] + gt[40, 40] - gt.min() + 10) / gt.size)


def masks_truth(gt):
    cls = np.full(gt.shape, 2.0)
    cls[0:10, 0:10] = 9  # water
    cls[20:30, 20:40] = 5  # high vegetation
    vis = np.zeros(gt.shape, bool)
    vis[45:50, :] = True
    return truth_from_arrays(gt, T, CRS, cls=cls, visibility=vis), cls, vis


def test_masks_water_forest_vis_extra():
    gt = quarter_gt()
    truth, cls, vis = masks_truth(gt)
    extra = np.zeros(gt.shape, bool)
    extra[:, 55:] = True
    ev = evaluate(raster(gt + 3.0), truth, use_vis_mask=True, extra_mask=extra)
    expected = ~((cls == 9) | (cls == 5) | vis | extra)
    np.testing.assert_array_equal(ev.valid, expected)
    assert np.isnan(ev.error[~expected]).all() and np.isnan(ev.registered[~expected]).all()
    assert ev.shift["dz"] == pytest.approx(-3.0, abs=1e-12)
    assert ev.metrics["n_evaluable"] == int(expected.sum()) == ev.metrics["n_eval"]
    assert ev.masks["water"] == 100 and ev.masks["forest"] == 200 and ev.masks["extra"] == 300
    # forest kept, no vis mask: only water out
    ev2 = evaluate(raster(gt + 3.0), truth, use_forest_mask=False)
    np.testing.assert_array_equal(ev2.valid, cls != 9)


def test_tree_mask_wins_over_cls_forest():
    gt = quarter_gt()
    keep = np.ones(gt.shape, np.uint8)
    keep[:, :5] = 0
    cls = np.full(gt.shape, 5.0)  # all "forest" in the class raster, ignored
    ev = evaluate(raster(gt), truth_from_arrays(gt, T, CRS, cls=cls, tree_keep=keep))
    np.testing.assert_array_equal(ev.valid, keep == 1)


def test_eogs_masks_move_with_the_shift_subpixel_masks_do_not():
    gt = quarter_gt()
    truth, cls, _ = masks_truth(gt)
    excl = (cls == 9) | (cls == 5)
    pred = planted(gt, 2, 3, 0.0)
    ev = evaluate(raster(pred), truth)  # eogs: pred masked before registration
    assert (ev.shift["dx"], ev.shift["dy"]) == (2, 3)
    # valid(j, i) = pred(j + 3, i + 2) inside and not masked on the truth grid there
    exp = np.zeros(gt.shape, bool)
    exp[:H - 3, :W - 2] = ~excl[3:, 2:]
    np.testing.assert_array_equal(ev.valid, exp)
    sp = evaluate(raster(pred), truth, "subpixel")
    assert sp.shift["dx"] == pytest.approx(2, abs=0.05) and sp.protocol["id"] == "subpixel"
    assert not sp.valid[excl].any()
    assert sp.metrics["mae"] < 0.05


def test_holes_counted_in_completeness():
    gt = quarter_gt()
    truth, cls, _ = masks_truth(gt)
    pred = gt.copy()
    pred[50:52, 0:10] = np.nan  # 20 holes on evaluable cells
    pred[0:2, 0:10] = np.nan  # 20 holes on water: not evaluable
    ev = evaluate(raster(pred), truth)
    n_evaluable = int((~((cls == 9) | (cls == 5))).sum())
    assert ev.metrics["n_holes"] == 20 and ev.metrics["n_evaluable"] == n_evaluable
    assert ev.metrics["completeness"] == pytest.approx(1 - 20 / n_evaluable)
    assert ev.metrics["n_eval"] == n_evaluable - 20


def test_reference_holes_are_left_out_and_reported():
    """A truth with holes (NaN: lidar gaps, unmatched stereo cells) is scored on the cells that
    have a height: a +-0.25 m checkerboard error with equal counts of each sign over those cells
    gives dz 0 and MAE = RMSE = 0.25 exactly, whatever the prediction does in the holes."""
    protocol = "eogs"
    gt = quarter_gt()
    jj, ii = np.indices(gt.shape)
    pred = gt + np.where((jj + ii) % 2 == 0, 0.25, -0.25)
    holey = gt.copy()
    holey[10:21, :] = np.nan  # 11 whole rows of 60: equal counts of both signs remain
    pred[10:21, :] = 500.0  # garbage under the holes: must not enter anything
    ev = evaluate(raster(pred), truth_from_arrays(holey, T, CRS), protocol)
    n_ref = gt.size - 11 * W
    assert ev.shift["dx"] == 0 and ev.shift["dy"] == 0 and ev.shift["dz"] == pytest.approx(0.0)
    assert ev.metrics["mae"] == pytest.approx(0.25) and ev.metrics["rmse"] == pytest.approx(0.25)
    assert ev.metrics["n_eval"] == n_ref and ev.metrics["n_evaluable"] == n_ref
    assert ev.metrics["completeness"] == 1.0 and ev.metrics["n_holes"] == 0
    assert ev.metrics["reference_share"] == pytest.approx(n_ref / gt.size)
    assert ev.masks["reference_holes"] == 11 * W
    assert not ev.valid[10:21].any() and ev.valid[:10].all()
    assert any("18.3 % of the truth grid has no reference height" in w for w in ev.warnings)


def test_reference_holes_subpixel_protocol():
    """The subpixel protocol leaves the holes out too (its masks act on the truth grid)."""
    gt = quarter_gt()
    holey = gt.copy()
    holey[:, 30:45] = np.nan
    ev = evaluate(raster(gt + 1.0), truth_from_arrays(holey, T, CRS), "subpixel")
    assert ev.metrics["mae"] == pytest.approx(0.0, abs=1e-5)
    assert ev.metrics["n_eval"] == gt.size - 15 * H and not ev.valid[:, 30:45].any()
    assert ev.metrics["reference_share"] == pytest.approx(45 / 60)


def test_complete_reference_has_share_one_and_no_hole_warning():
    gt = quarter_gt()
    ev = evaluate(raster(gt + 1.0), truth_from_arrays(gt, T, CRS))
    assert ev.metrics["reference_share"] == 1.0 and ev.masks["reference_holes"] == 0
    assert not any("reference height" in w for w in ev.warnings)


def test_too_few_evaluated_cells_is_refused():
    """A complete truth but a prediction covering 99 cells: below the protocol's minimum."""
    gt = quarter_gt()
    pred = np.full(gt.shape, np.nan)
    pred[:9, :11] = gt[:9, :11]
    with pytest.raises(EvaluationError, match="only 99 cells are valid .* at least 100"):
        evaluate(raster(pred), truth_from_arrays(gt, T, CRS))
    pred[9, 0] = gt[9, 0]  # the 100th cell: accepted
    assert evaluate(raster(pred), truth_from_arrays(gt, T, CRS)).metrics["n_eval"] == 100


def test_crop_integer_offset_larger_grid():
    gt = quarter_gt()
    big = np.full((H + 12, W + 9), 7.0)
    big[5:5 + H, 3:3 + W] = gt + 1.0
    t_big = Affine(RES, 0, X0 - 3 * RES, 0, -RES, Y0 + 5 * RES)
    ev = evaluate(raster(big, t_big), truth_from_arrays(gt, T, CRS))
    assert (ev.shift["dx"], ev.shift["dy"]) == (0, 0) and ev.metrics["mae"] == 0.0
    assert not any("resampled" in w or "outside" in w for w in ev.warnings)


def test_crop_finer_resolution_resampled_nearest_with_warning():
    gt = quarter_gt()
    fine = np.repeat(np.repeat(gt + 1.0, 2, axis=0), 2, axis=1)
    ev = evaluate(raster(fine, Affine(RES / 2, 0, X0, 0, -RES / 2, Y0)),
                  truth_from_arrays(gt, T, CRS))
    assert ev.metrics["mae"] == 0.0 and ev.metrics["n_eval"] == gt.size
    assert any("nearest" in w for w in ev.warnings)


def test_crop_fractional_offset_warns():
    gt = quarter_gt()
    # prediction origin 0.7 px east: truth column i's centre falls in prediction column i - 1
    ev = evaluate(raster(gt, Affine(RES, 0, X0 + 0.7 * RES, 0, -RES, Y0)),
                  truth_from_arrays(gt, T, CRS))
    assert any("not aligned" in w and "nearest" in w for w in ev.warnings)
    assert ev.metrics["n_holes"] == H  # truth column 0 has no prediction pixel
    assert ev.shift["dx"] == 1 and ev.metrics["mae"] == 0.0


def test_partial_coverage_warns_with_count():
    gt = quarter_gt()
    ev = evaluate(raster(gt[:, :30]), truth_from_arrays(gt, T, CRS))
    assert any(f"{H * 30} of {H * W} truth cells lie outside" in w for w in ev.warnings)
    assert ev.metrics["completeness"] == 0.5 and ev.metrics["n_holes"] == H * 30


def test_equivalent_crs_written_differently_is_accepted_with_a_warning():
    gt = quarter_gt()
    ev = evaluate(raster(gt, crs="+proj=utm +zone=17 +ellps=WGS84 +units=m"),
                  truth_from_arrays(gt, T, CRS))
    assert ev.metrics["mae"] == 0.0
    assert any("written differently" in w for w in ev.warnings)


def test_prediction_path(tmp_path):
    gt = quarter_gt()
    p = write_raster(tmp_path / "pred.tif", gt + 2.0, T, CRS)
    ev = evaluate(p, truth_from_arrays(gt, T, CRS))
    assert ev.shift["dz"] == pytest.approx(-2.0) and ev.metrics["mae"] == 0.0


@pytest.mark.parametrize("case,match", [
    ("no_crs", "no CRS"),
    ("other_crs", "differs from the truth"),
    ("no_overlap", "does not overlap"),
    ("all_nan", "no finite prediction"),
    ("truth_inf", "1 infinite cells"),
    ("truth_too_few", "only 99 truth cells have a height \\(3600 in the grid"),
    ("mask_shape", "water mask shape"),
    ("vis_shape", "visibility mask shape"),
    ("extra_shape", "extra_mask shape"),
    ("extra_dtype", "must be boolean"),
    ("not_raster", "must be a metrics.raster_io.Raster"),
    ("all_masked", "every cell is masked"),
    ("pred_3d", "2-D DSM"),
])
def test_bad_input_raises_one_line_error(case, match):
    gt = quarter_gt()
    truth = truth_from_arrays(gt, T, CRS)
    pred = raster(gt)
    kw = {}
    if case == "no_crs":
        pred = raster(gt, crs=None)
    elif case == "other_crs":
        pred = raster(gt, crs="EPSG:32618")
    elif case == "no_overlap":
        pred = raster(gt, Affine(RES, 0, X0 + 1000, 0, -RES, Y0))
    elif case == "all_nan":
        pred = raster(np.full(gt.shape, np.nan))
    elif case == "truth_inf":
        bad = gt.copy()
        bad[3, 3] = np.inf
        truth = truth_from_arrays(bad, T, CRS)
    elif case == "truth_too_few":  # holes everywhere but 99 cells: below the protocol's 100
        bad = np.full(gt.shape, np.nan)
        bad.flat[:99] = gt.flat[:99]
        truth = truth_from_arrays(bad, T, CRS)
    elif case == "mask_shape":
        truth.water = np.zeros((H - 1, W), bool)
    elif case == "vis_shape":
        truth.visibility = np.zeros((H, W + 1), bool)
        kw["use_vis_mask"] = True
    elif case == "extra_shape":
        kw["extra_mask"] = np.zeros((2, 2), bool)
    elif case == "extra_dtype":
        kw["extra_mask"] = np.zeros(gt.shape, np.uint8)
    elif case == "not_raster":
        pred = gt
    elif case == "all_masked":
        truth.water = np.ones(gt.shape, bool)
    elif case == "pred_3d":
        pred = raster(gt[None])
    with pytest.raises(EvaluationError, match=match) as exc:
        evaluate(pred, truth, **kw)
    assert "\n" not in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_constant_prediction_is_scored_with_a_warning():
    gt = quarter_gt()
    ev = evaluate(raster(np.full(gt.shape, 30.0)), truth_from_arrays(gt, T, CRS))
    assert ev.shift["ncc"] is None and (ev.shift["dx"], ev.shift["dy"]) == (0, 0)
    assert any("NCC undefined" in w for w in ev.warnings)
    assert ev.metrics["mae"] == pytest.approx(np.mean(np.abs(gt.mean() - gt)), rel=1e-5)


def test_missing_masks_are_reported():
    gt = quarter_gt()
    ev = evaluate(raster(gt), truth_from_arrays(gt, T, CRS), use_vis_mask=True)
    assert any("no class raster or tree mask" in w for w in ev.warnings)
    assert any("visibility mask requested" in w for w in ev.warnings)


def test_strict_common_mask():
    gt = quarter_gt()
    truth = truth_from_arrays(gt, T, CRS)
    e = np.zeros_like(gt)
    e[::7, ::5] = 1.5
    e[3::7, ::5] = -1.5  # zero mean overall
    a = gt + e
    a[0:5, :] = np.nan
    b = gt.copy()
    b[:, 50:] = np.nan
    out = evaluate_common({"A": raster(a), "B": raster(b)}, truth)
    common = np.ones(gt.shape, bool)
    common[0:5, :] = False
    common[:, 50:] = False
    for k in ("A", "B"):
        np.testing.assert_array_equal(out[k].valid, common)
        assert out[k].metrics["n_eval"] == int(common.sum())
        assert out[k].masks["common"] == ["A", "B"]
    assert out["B"].metrics["mae"] == 0.0 and out["B"].metrics["n_own"] == H * 50
    single = evaluate(raster(a), truth)
    exp = error_metrics(single.error[common])
    assert out["A"].metrics["mae"] == pytest.approx(exp["mae"])
    assert out["A"].metrics["pag_1"] == pytest.approx(exp["pag_1"])
    assert out["A"].metrics["completeness"] == single.metrics["completeness"]
    disjoint = gt.copy()
    disjoint[5:, :] = np.nan
    with pytest.raises(EvaluationError, match="share no evaluated cell"):
        evaluate_common({"A": raster(a), "D": raster(disjoint)}, truth)


def test_eogs_pipeline_equals_a_direct_transcription_of_eval_dsm():
    """Masks on the prediction, recursive NCC, mean dz, float32 shift, clip, nanmean |err|."""
    rng = np.random.default_rng(11)
    h = w = 130
    gt = surface(h, w, 11).astype(np.float32)
    pred = planted(gt.astype(np.float64), -6, 9, -2.0, margin=20, seed=11)
    pred += rng.normal(scale=0.7, size=pred.shape)
    pred[rng.random(pred.shape) < 0.04] = np.nan
    pred[60, 60] = 500.0  # clipped
    cls = np.full(gt.shape, 2.0)
    cls[100:, 100:] = 9
    keep = np.ones(gt.shape, np.uint8)
    keep[10:30, 40:90] = 0
    t = Affine(RES, 0, X0, 0, -RES, Y0)
    ev = evaluate(Raster(pred.astype(np.float32), t, CRS),
                  truth_from_arrays(gt, t, CRS, cls=cls, tree_keep=keep))
    # reference, step by step as docs/eogs.md 6.2
    pm = pred.astype(np.float32)
    pm[cls == 9] = np.nan
    pm[keep <= 0.5] = np.nan
    dx, dy = ref_recursive(gt.astype(np.float64), pm.astype(np.float64))
    sh = ref_shifted(pm.astype(np.float64), dx, dy)
    both = np.isfinite(sh) & np.isfinite(gt)
    b = gt[both].astype(np.float64).mean() - sh[both].mean()
    rdsm = (sh + b).astype(np.float32)
    rdsm = np.clip(rdsm, gt.min() - 10, gt.max() + 10)
    err = rdsm - gt
    assert (ev.shift["dx"], ev.shift["dy"]) == (dx, dy) == (-6, 9)
    assert ev.shift["dz"] == pytest.approx(b, abs=1e-9)
    np.testing.assert_array_equal(ev.valid, np.isfinite(err))
    np.testing.assert_array_equal(ev.error[ev.valid], err[np.isfinite(err)])
    assert ev.metrics["mae"] == pytest.approx(float(np.nanmean(np.abs(err))), rel=1e-6)
    assert ev.metrics["n_clipped"] == 1
