"""The satsplat / satsplat-published protocols on a hand-made scene with known answers.

The scene: a 60 x 60 truth (multiples of 0.25 m, so every sum below is exact) with two raised
buildings (class 6), water (9), a bridge (17), trees (5) and a 5-cell hole; the prediction is the
truth moved by a known integer shift and vertical offset, with planted errors (some beyond 10 m)
and 4 NaN cells. Expected values are written out by hand from the planted errors.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rasterio.transform import Affine

from metrics import (PROTOCOLS, EvaluationError, Protocol, evaluate, evaluate_common,
                     truth_from_arrays, write_raster)
from metrics.cli import main
from test_metrics_evaluate import CRS, RES, X0, Y0, planted, quarter_gt, raster

T = Affine(RES, 0, X0, 0, -RES, Y0)
ROOT = Path(__file__).resolve().parents[1]
H = W = 60
DX, DY, DZ = 3, -2, 1.75
# overlap of the shifted prediction: rows j with 0 <= j + DY < 60, columns 0 <= i + DX < 60
N_OVERLAP = 58 * 57
N_HOLES, N_PRED_NAN = 5, 4
N_ALL = N_OVERLAP - N_HOLES - N_PRED_NAN  # 3297
N_BUILDINGS = 10 * 12 + 10 * 10  # 220
N_WATER, N_BRIDGE = 8 * 10, 3 * 16

# planted errors (registered - truth) on truth cells: (rows, cols, error)
ERRORS = [
    ((5, 5), 15.0), ((5, 6), 15.0), ((55, 30), -12.0),  # ground, beyond 10 m
    ((45, slice(50, 55)), -1.25),  # ground, 5 cells
    ((12, slice(10, 22)), 0.5),  # building row, 12 cells
    ((40, 35), -11.0), ((41, 35), 20.0),  # building, beyond 10 m
    ((52, slice(5, 9)), 25.0), ((54, slice(5, 9)), -0.75),  # water, 4 + 4 cells
    ((26, slice(41, 44)), -40.0), ((26, slice(50, 52)), 1.0),  # bridge, 3 + 2 cells
    ((4, slice(42, 46)), 2.0),  # trees, 4 cells
]
# sums of |error| by hand, per group
SUM_GROUND = 15 + 15 + 12 + 5 * 1.25  # 48.25
SUM_BUILDING = 12 * 0.5 + 11 + 20  # 37
SUM_WATER = 4 * 25 + 4 * 0.75  # 103
SUM_BRIDGE = 3 * 40 + 2 * 1.0  # 122
SUM_TREES = 4 * 2.0  # 8
# with the 10 m cap
CAP_GROUND = 10 + 10 + 10 + 5 * 1.25  # 36.25
CAP_BUILDING = 12 * 0.5 + 10 + 10  # 26


def scene():
    """(truth, prediction raster, class raster, truth DSM) of the hand-made case."""
    cls = np.full((H, W), 2.0)
    cls[10:20, 10:22] = 6
    cls[35:45, 30:40] = 6
    cls[50:58, 2:12] = 9
    cls[25:28, 40:56] = 17
    cls[2:8, 40:50] = 5
    gt = quarter_gt(H, W, seed=3)
    gt[cls == 6] += 8.0
    pred = planted(gt, DX, DY, DZ)
    for (r, c), e in ERRORS:
        rows = np.arange(H)[r] + DY
        cols = np.arange(W)[c] + DX
        pred[np.ix_(np.atleast_1d(rows), np.atleast_1d(cols))] += e
    pred[40 + DY, 20 + DX:24 + DX] = np.nan  # prediction holes on truth cells (40, 20..23)
    holey = gt.copy()
    holey[30, 5:10] = np.nan  # the reference's own hole, ground
    truth = truth_from_arrays(holey, T, CRS, cls=cls)
    return truth, raster(pred), cls, holey


def test_registry_entries():
    s, p = PROTOCOLS["satsplat"], PROTOCOLS["satsplat-published"]
    assert (s.vertical, s.downsample, s.subpixel, s.clip_margin) == ("median", "aligned",
                                                                      False, None)
    assert s.excluded_classes == () and s.residual_cap is None and s.building_class == 6
    assert p.excluded_classes == (9, 17) and p.residual_cap == 10.0 and p.building_class == 6
    assert not s.forest_mask and not p.forest_mask and s.version == p.version == "1"


def test_satsplat_code_protocol_known_answer():
    truth, pred, cls, gt = scene()
    ev = evaluate(pred, truth, "satsplat")
    assert (ev.shift["dx"], ev.shift["dy"]) == (DX, DY)
    assert ev.shift["dz"] == DZ  # median: the planted outliers do not move it
    m = ev.metrics
    assert m["n_eval"] == N_ALL == 3297
    total = SUM_GROUND + SUM_BUILDING + SUM_WATER + SUM_BRIDGE + SUM_TREES  # 318.25
    assert m["mae"] == pytest.approx(318.25 / 3297, rel=1e-12)
    assert total == 318.25
    assert m["n_eval_buildings"] == N_BUILDINGS
    assert m["mae_buildings"] == pytest.approx(37 / 220, rel=1e-12)
    assert "n_capped" not in m and m["n_clipped"] == 0
    # nothing masked: water, bridge and trees are scored, the errors are not capped or clipped
    assert gt[26, 41] - 40 < np.nanmin(gt) - 10  # a clip to the truth range would change it
    assert ev.error[26, 41] == -40.0 and ev.error[52, 5] == 25.0 and ev.error[4, 42] == 2.0
    assert ev.error[5, 5] == 15.0 and ev.registered[5, 5] == np.float32(gt[5, 5] + 15)
    assert ev.masks["water"] == 0 and ev.masks["excluded_classes"] == {}
    assert ev.masks["use_forest_mask"] is False
    assert np.isnan(ev.error[30, 5]) and np.isnan(ev.error[40, 20])  # truth / prediction holes
    assert ev.protocol == {"id": "satsplat", "version": "1"}
    json.dumps(ev.to_dict())


def test_satsplat_published_excludes_9_and_17_and_caps_at_10m():
    truth, pred, cls, gt = scene()
    ev = evaluate(pred, truth, "satsplat-published")
    assert (ev.shift["dx"], ev.shift["dy"], ev.shift["dz"]) == (DX, DY, DZ)
    m = ev.metrics
    n = N_ALL - N_WATER - N_BRIDGE
    assert m["n_eval"] == n == 3169
    capped = CAP_GROUND + CAP_BUILDING + SUM_TREES  # 70.25
    assert m["mae"] == pytest.approx(70.25 / 3169, rel=1e-12) and capped == 70.25
    # the same cells without the cap would give (48.25 + 37 + 8) / 3169
    assert m["mae"] < (SUM_GROUND + SUM_BUILDING + SUM_TREES) / n - 0.005
    assert m["n_capped"] == 5  # 3 ground + 2 building cells beyond 10 m
    assert m["mae_buildings"] == pytest.approx(26 / 220, rel=1e-12)
    # cap = clip: the cell still counts, at 10 m; the registered DSM keeps the full value
    assert ev.error[5, 5] == 10.0 and ev.error[55, 30] == -10.0 and ev.error[41, 35] == 10.0
    assert ev.registered[5, 5] == np.float32(gt[5, 5] + 15)
    assert np.all(np.isnan(ev.error[cls == 9])) and np.all(np.isnan(ev.error[cls == 17]))
    assert not ev.valid[(cls == 9) | (cls == 17)].any()
    assert ev.masks["excluded_classes"] == {"9": N_WATER, "17": N_BRIDGE}
    assert ev.masks["water"] == N_WATER


def test_other_protocols_give_other_answers_on_the_same_scene():
    """The scene tells the recipes apart: EOGS's mean shift is moved by the outliers and its
    forest mask drops the trees."""
    truth, pred, cls, gt = scene()
    eo = evaluate(pred, truth, "eogs")
    assert (eo.shift["dx"], eo.shift["dy"]) == (DX, DY)
    assert abs(eo.shift["dz"] - DZ) > 1e-3
    assert eo.masks["use_forest_mask"] is True and eo.masks["forest"] == 60
    assert eo.masks["water"] == N_WATER and "mae_buildings" not in eo.metrics
    # the caller can still ask for the forest mask under satsplat
    ev = evaluate(pred, truth, "satsplat", use_forest_mask=True)
    assert ev.metrics["n_eval"] == N_ALL - 60
    assert ev.metrics["mae"] == pytest.approx((318.25 - SUM_TREES) / (N_ALL - 60), rel=1e-12)


def test_published_registration_sees_the_excluded_classes():
    """The exclusion is from the metrics only: the median is taken over water too. Water covers
    35 of 60 rows and is 3 m too high there, so the median residual is dz - 3 and every kept
    (land) cell is 3 m low; excluding the water before the median would score 0."""
    gt = quarter_gt(H, W, seed=4)
    cls = np.full((H, W), 2.0)
    cls[:35] = 9
    pred = gt - DZ
    pred[:35] += 3.0
    ev = evaluate(raster(pred), truth_from_arrays(gt, T, CRS, cls=cls), "satsplat-published")
    assert (ev.shift["dx"], ev.shift["dy"]) == (0, 0) and ev.shift["dz"] == DZ - 3.0
    assert ev.metrics["n_eval"] == 25 * 60 and ev.metrics["mae"] == 3.0
    assert ev.metrics["bias"] == -3.0


def test_pyramid_recovers_a_shift_beyond_the_search_radius():
    gt = quarter_gt(160, 160, seed=5)
    pred = planted(gt, 8, -7, -2.5)
    ev = evaluate(raster(pred), truth_from_arrays(gt, T, CRS, cls=np.full(gt.shape, 2.0)),
                  "satsplat")
    assert (ev.shift["dx"], ev.shift["dy"], ev.shift["dz"]) == (8, -7, -2.5)
    assert ev.metrics["mae"] == 0.0 and ev.metrics["n_eval"] == (160 - 7) * (160 - 8)


def test_common_mask_rescores_the_building_mae():
    truth, pred, cls, gt = scene()
    other = pred.data.copy()
    other[12 + DY, 10 + DX:22 + DX] = np.nan  # drops the 12 building cells with +0.5
    out = evaluate_common({"a": pred, "b": raster(other)}, truth, "satsplat")
    assert out["a"].metrics["n_eval_buildings"] == 208
    assert out["a"].metrics["mae_buildings"] == pytest.approx((37 - 6) / 208, rel=1e-12)
    assert out["b"].metrics["mae_buildings"] == pytest.approx(31 / 208, rel=1e-12)


def test_without_class_raster_warns_and_reports_no_building_mae():
    truth, pred, cls, gt = scene()
    bare = truth_from_arrays(gt, T, CRS)
    ev = evaluate(pred, bare, "satsplat-published")
    assert "mae_buildings" not in ev.metrics and "n_eval_buildings" not in ev.metrics
    assert any("classes 9, 17 were not excluded" in w for w in ev.warnings)
    assert any("no building MAE" in w for w in ev.warnings)
    assert ev.metrics["n_eval"] == N_ALL


def test_no_building_cell_evaluated_warns():
    truth, pred, cls, gt = scene()
    flat = np.where(cls == 6, 2.0, cls)
    ev = evaluate(pred, truth_from_arrays(gt, T, CRS, cls=flat), "satsplat")
    assert ev.metrics["n_eval_buildings"] == 0 and "mae_buildings" not in ev.metrics
    assert any("no evaluated building cell" in w for w in ev.warnings)


@pytest.mark.parametrize("case, match", [
    ("cap", "residual_cap must be > 0"),
    ("cls_shape", "cls mask shape"),
])
def test_bad_input_one_line_error(case, match):
    truth, pred, cls, gt = scene()
    proto = PROTOCOLS["satsplat-published"]
    if case == "cap":
        proto = Protocol(**{**proto.__dict__, "id": "bad", "residual_cap": 0.0})
    else:
        truth.cls = cls[:, :-1]
    with pytest.raises(EvaluationError, match=match) as exc:
        evaluate(pred, truth, proto)
    assert "\n" not in str(exc.value)


def _truth_dir(tmp_path, aoi="SAT_001"):
    truth, pred, cls, gt = scene()
    d = tmp_path / "truth"
    write_raster(d / f"{aoi}_DSM.tif", gt, T, CRS)
    write_raster(d / f"{aoi}_CLS.tif", cls.astype(np.uint8), T, CRS)
    p = write_raster(tmp_path / "pred.tif", pred.data, T, CRS)
    return d, p


def test_cli_eval_satsplat_published(tmp_path, capsys):
    d, p = _truth_dir(tmp_path)
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "SAT_001", "--protocol",
               "satsplat-published", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["protocol"] == {"id": "satsplat-published", "version": "1"}
    assert s["metrics"]["mae"] == pytest.approx(70.25 / 3169, rel=1e-6)
    assert s["metrics"]["mae_buildings"] == pytest.approx(26 / 220, rel=1e-6)
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "SAT_001", "--protocol",
               "satsplat", "--forest-mask", "--json"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["metrics"]["n_eval"] == N_ALL - 60


def test_python_m_metrics_eval_protocol_satsplat(tmp_path):
    d, p = _truth_dir(tmp_path)
    r = subprocess.run([sys.executable, "-m", "metrics", "eval", str(p), "--truth-dir", str(d),
                        "--aoi", "SAT_001", "--protocol", "satsplat"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "protocol satsplat v1" in r.stdout and "mae_buildings" in r.stdout
    assert "dx 3 px, dy -2 px, dz 1.7500 m" in r.stdout
