"""Mask semantics: CLS 9 water, CLS 5 forest, tree-mask PNG (1 = keep), vis mask (1 = exclude)."""
import numpy as np
import pytest
from PIL import Image

from metrics.raster_io import read_raster, write_raster
from metrics.truth import TruthError, read_truth

AOI = "SYN_HILLSIDE"


def test_cls_masks(tiny_root):
    t = read_truth(tiny_root / "truth" / AOI, AOI)
    assert t.forest_source == "cls" and t.visibility is None
    np.testing.assert_array_equal(t.water, t.cls == 9)
    np.testing.assert_array_equal(t.forest, t.cls == 5)


def test_cls_v2_wins(tiny_copy):
    tdir = tiny_copy / "truth" / AOI
    cls = read_raster(tdir / f"{AOI}_CLS.tif")
    v2 = np.full(cls.data.shape, 9, np.uint8)
    write_raster(tdir / f"{AOI}_CLS_v2.tif", v2, cls.transform, cls.crs, nodata=0)
    t = read_truth(tdir, AOI)
    assert t.water.all() and t.files["cls"].endswith("_CLS_v2.tif")


def test_tree_and_vis_masks_from_masks_dir(tiny_copy):
    tdir = tiny_copy / "truth" / AOI
    dsm = read_raster(tdir / f"{AOI}_DSM.tif")
    h, w = dsm.data.shape
    keep = np.ones((h, w), np.uint8)
    keep[:5, :7] = 0  # 0 = tree
    (tiny_copy / "masks" / "tree_masks").mkdir(parents=True)
    Image.fromarray(keep).save(tiny_copy / "masks" / "tree_masks" / f"{AOI}.png")
    vis = np.zeros((h, w), np.float32)
    vis[-3:, :] = 1.0  # 1 = exclude
    vis[0, 0] = np.nan  # NaN is kept, as EOGS
    write_raster(tiny_copy / "masks" / "vis_masks" / f"{AOI}.tif", vis, dsm.transform, dsm.crs)
    t = read_truth(tdir, AOI, tiny_copy / "masks")
    assert t.forest_source == "tree_mask"
    assert t.forest.sum() == 35 and t.forest[:5, :7].all()
    assert t.visibility.sum() == 3 * w and not t.visibility[0, 0]


def test_tree_mask_of_other_shape(tiny_copy):
    (tiny_copy / "masks" / "tree_masks").mkdir(parents=True)
    p = tiny_copy / "masks" / "tree_masks" / f"{AOI}.png"
    Image.fromarray(np.ones((3, 3), np.uint8)).save(p)
    with pytest.raises(TruthError, match=r"shape \(3, 3\)") as exc:
        read_truth(tiny_copy / "truth" / AOI, AOI, tiny_copy / "masks")
    assert p.name in str(exc.value)


def test_iarpa_style_grid_without_txt(tiny_copy):
    tdir = tiny_copy / "truth" / AOI
    with_txt = read_truth(tdir, AOI).grid4
    (tdir / f"{AOI}_DSM.txt").unlink()
    t = read_truth(tdir, AOI)
    assert t.grid4 == pytest.approx(with_txt) and "dsm_txt" not in t.files
