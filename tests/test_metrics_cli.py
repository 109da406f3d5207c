"""`python -m metrics eval` on tiny GeoTIFFs written to tmp_path; truth-reader mask files."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rasterio.transform import Affine

from metrics import read_raster, read_truth, write_raster
from metrics.cli import main
from test_metrics_evaluate import CRS, RES, X0, Y0, planted, quarter_gt

T = Affine(RES, 0, X0, 0, -RES, Y0)
ROOT = Path(__file__).resolve().parents[1]


def make_truth_dir(tmp_path, aoi="TINY_001", with_txt=True):
    gt = quarter_gt(48, 48, seed=2)
    d = tmp_path / "truth"
    write_raster(d / f"{aoi}_DSM.tif", gt, T, CRS)
    cls = np.full(gt.shape, 2, np.uint8)
    cls[:6, :6] = 9
    cls[30:40, 30:40] = 5
    write_raster(d / f"{aoi}_CLS.tif", cls, T, CRS)
    if with_txt:
        (d / f"{aoi}_DSM.txt").write_text(f"{X0} {Y0 - 48 * RES} 48 {RES}\n")
    return d, gt, cls


def test_cli_eval_prints_metrics_and_writes_outputs(tmp_path, capsys):
    d, gt, cls = make_truth_dir(tmp_path)
    pred = planted(gt, 2, -1, 1.5)
    p = write_raster(tmp_path / "pred.tif", pred, T, CRS)
    out = tmp_path / "out"
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "TINY_001", "--out", str(out),
               "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["protocol"]["id"] == "eogs" and s["aoi"] == "TINY_001"
    assert (s["shift"]["dx"], s["shift"]["dy"]) == (2, -1)
    assert s["shift"]["dz"] == pytest.approx(1.5) and s["metrics"]["mae"] == 0.0
    assert s["masks"]["water"] == 36 and s["masks"]["forest"] == 100
    rd = read_raster(out / "TINY_001_rdsm.tif")
    err = read_raster(out / "TINY_001_rdsm_diff.tif")
    assert rd.transform == T and rd.crs.to_string() == CRS
    valid = np.isfinite(err.data)
    assert valid.sum() == s["metrics"]["n_eval"]
    np.testing.assert_array_equal(rd.data[valid], gt[valid].astype(np.float32))
    assert json.loads((out / "TINY_001_eval.json").read_text())["metrics"] == s["metrics"]
    assert not list(out.glob("*.tmp"))


def test_cli_text_output_flags_and_masks_dir(tmp_path, capsys):
    d, gt, cls = make_truth_dir(tmp_path, with_txt=False)
    masks = tmp_path / "masks"
    (masks / "tree_masks").mkdir(parents=True)
    keep = np.ones(gt.shape, np.uint8)
    keep[:, :4] = 0
    Image.fromarray(keep).save(masks / "tree_masks" / "TINY_001.png")
    vis = np.zeros(gt.shape, np.float32)
    vis[-3:, :] = 1
    write_raster(masks / "vis_masks" / "TINY_001.tif", vis, T, CRS)
    p = write_raster(tmp_path / "pred.tif", gt + 0.5, T, CRS)
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "TINY_001", "--masks-dir",
               str(masks), "--vis-mask", "--protocol", "subpixel"])
    text = capsys.readouterr().out
    assert rc == 0 and "protocol subpixel" in text and "mae" in text
    # tree mask (4 columns) + water (36 cells, 24 of them already in the tree columns) + vis rows
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "TINY_001", "--masks-dir",
               str(masks), "--vis-mask", "--json"])
    s = json.loads(capsys.readouterr().out)
    excl = (cls == 9) | (keep == 0) | (vis > 0.5)
    assert s["metrics"]["n_eval"] == int((~excl).sum())
    assert s["masks"]["forest_source"] == "tree_mask"
    rc = main(["eval", str(p), "--truth-dir", str(d), "--aoi", "TINY_001", "--no-forest-mask",
               "--json"])
    s = json.loads(capsys.readouterr().out)
    assert s["metrics"]["n_eval"] == int((cls != 9).sum())


def test_cli_bad_input_one_line_error(tmp_path, capsys):
    d, gt, _ = make_truth_dir(tmp_path)
    p = write_raster(tmp_path / "nocrs.tif", gt, T, None)
    assert main(["eval", str(p), "--truth-dir", str(d), "--aoi", "TINY_001"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "no CRS" in err and "\n" not in err
    assert main(["eval", str(p), "--truth-dir", str(d), "--aoi", "NOPE"]) == 2
    assert "ground-truth DSM not found" in capsys.readouterr().err


def test_python_dash_m_metrics(tmp_path):
    d, gt, _ = make_truth_dir(tmp_path)
    p = write_raster(tmp_path / "pred.tif", gt - 1.0, T, CRS)
    r = subprocess.run([sys.executable, "-m", "metrics", "eval", str(p), "--truth-dir", str(d),
                        "--aoi", "TINY_001", "--json"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["shift"]["dz"] == pytest.approx(1.0)


def test_truth_water_png_replaces_cls_water_only_next_to_cls_tif(tmp_path):
    d, gt, cls = make_truth_dir(tmp_path)
    water = np.full(gt.shape, 255, np.uint8)
    water[-2:, :] = 0  # 0 = water
    Image.fromarray(water).save(d / "TINY_001_WATER.png")
    t = read_truth(d, "TINY_001")
    np.testing.assert_array_equal(t.water, water == 0)
    assert "water_png" in t.files
    write_raster(d / "TINY_001_CLS_v2.tif", cls, T, CRS)  # v2 wins and ignores WATER.png
    t2 = read_truth(d, "TINY_001")
    np.testing.assert_array_equal(t2.water, cls == 9)


def test_metrics_imports_neither_methods_nor_bench_nor_torch():
    code = ("import sys, metrics, metrics.cli, metrics.timing; "
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'methods', 'bench', 'torch'}); "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
