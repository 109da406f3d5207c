"""Each bad-input case gives a one-line error naming the file; verify lists them all."""
import json

import numpy as np
import pytest
import rasterio

from bench.dataset import DatasetError, read_aoi, verify_aoi
from metrics.raster_io import write_raster

AOI = "SYN_SUBURB"


def _one_line(exc):
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def _first_json(root):
    return sorted((root / "rpcs" / AOI).glob("*_RGB.json"))[0]


def test_absent_aoi(tiny_root):
    with pytest.raises(DatasetError, match="not found") as exc:
        read_aoi(tiny_root, "NOPE_001")
    assert "NOPE_001" in _one_line(exc)


def test_unreadable_image(tiny_copy):
    img = sorted((tiny_copy / "images" / AOI).glob("*.tif"))[0]
    img.write_bytes(b"not a tiff at all")
    with pytest.raises(DatasetError, match="not a readable image") as exc:
        read_aoi(tiny_copy, AOI)
    assert img.name in _one_line(exc)


def test_json_missing_field(tiny_copy):
    p = _first_json(tiny_copy)
    meta = json.loads(p.read_text())
    del meta["sun_azimuth"]
    p.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="missing field.*sun_azimuth") as exc:
        read_aoi(tiny_copy, AOI)
    assert p.name in _one_line(exc)


def test_rpc_missing_coefficients(tiny_copy):
    p = _first_json(tiny_copy)
    meta = json.loads(p.read_text())
    del meta["rpc"]["col_den"]
    p.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="col_den") as exc:
        read_aoi(tiny_copy, AOI)
    assert p.name in _one_line(exc)


def test_split_names_absent_image(tiny_copy):
    split = tiny_copy / "rpcs" / AOI / "train.txt"
    split.write_text(split.read_text() + "SYN_SUBURB_999_RGB.json\n")
    with pytest.raises(DatasetError, match="SYN_SUBURB_999_RGB.json") as exc:
        read_aoi(tiny_copy, AOI)
    assert "train.txt" in _one_line(exc)


def test_image_in_no_split(tiny_copy):
    split = tiny_copy / "rpcs" / AOI / "train.txt"
    lines = split.read_text().splitlines()
    split.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(DatasetError, match="neither train.txt nor test.txt"):
        read_aoi(tiny_copy, AOI)


def test_dsm_txt_disagrees(tiny_copy):
    txt = tiny_copy / "truth" / AOI / f"{AOI}_DSM.txt"
    vals = txt.read_text().split()
    vals[0] = str(float(vals[0]) + 5.0)
    txt.write_text(" ".join(vals))
    with pytest.raises(DatasetError, match="disagrees") as exc:
        read_aoi(tiny_copy, AOI)
    assert txt.name in _one_line(exc)


def test_cls_other_shape(tiny_copy):
    cls = tiny_copy / "truth" / AOI / f"{AOI}_CLS.tif"
    write_raster(cls, np.full((10, 12), 2, np.uint8), (0.5, 0, 0, 0, -0.5, 0), "EPSG:32617", nodata=0)
    with pytest.raises(DatasetError, match="shape") as exc:
        read_aoi(tiny_copy, AOI)
    assert cls.name in _one_line(exc)


def test_truth_with_holes_is_read_and_its_share_reported(tiny_copy, capsys):
    """NaN cells of a truth DSM are the reference's holes: the AOI reads, verify says how much of
    the grid has a height; a truth with fewer than 100 cells with a height is refused."""
    from bench.cli import main

    p = tiny_copy / "truth" / AOI / f"{AOI}_DSM.tif"
    with rasterio.open(p) as ds:
        dsm, tr, crs = ds.read(1), ds.transform, ds.crs
    holey = dsm.copy()
    holey[:16, :] = np.nan  # a quarter of the 64 x 64 grid
    write_raster(p, holey, tr, crs)
    scene = read_aoi(tiny_copy, AOI)
    assert scene.truth.reference_share == pytest.approx(0.75)
    assert main(["data", "verify", "--data-root", str(tiny_copy), "--aois", AOI]) == 0
    assert "75.0 % of the grid has a reference height" in capsys.readouterr().out
    few = np.full(dsm.shape, np.nan, np.float32)
    few.flat[:99] = dsm.flat[:99]
    write_raster(p, few, tr, crs)
    with pytest.raises(DatasetError, match=r"only 99 truth cells have a height \(4096 in the grid") as exc:
        read_aoi(tiny_copy, AOI)
    assert p.name in _one_line(exc)
    assert main(["data", "verify", "--data-root", str(tiny_copy), "--aois", AOI]) == 1
    assert "only 99 truth cells have a height (4096 in the grid" in capsys.readouterr().out


def test_image_size_mismatch(tiny_copy):
    p = _first_json(tiny_copy)
    meta = json.loads(p.read_text())
    meta["width"] += 3
    p.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="differs"):
        read_aoi(tiny_copy, AOI)


def test_verify_lists_every_problem(tiny_copy):
    p = _first_json(tiny_copy)
    meta = json.loads(p.read_text())
    del meta["img"]
    p.write_text(json.dumps(meta))
    img = sorted((tiny_copy / "images" / AOI).glob("*.tif"))[-1]
    img.write_bytes(b"garbage")
    txt = tiny_copy / "truth" / AOI / f"{AOI}_DSM.txt"
    txt.write_text("1 2 3")
    report = verify_aoi(tiny_copy, AOI)
    joined = "\n".join(report.problems)
    assert len(report.problems) == 3, joined
    assert "missing field(s) img" in joined and "not a readable image" in joined
    assert "expected 4 numbers" in joined
    good = verify_aoi(tiny_copy, "SYN_DOWNTOWN")
    assert good.problems == [] and len(good.residuals_px) == 8
    assert max(good.residuals_px.values()) < 0.01
