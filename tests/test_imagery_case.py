"""A real-imagery case end to end, on images the tests make: 16-bit single-band (panchromatic)
GeoTIFFs with the RPC in their TIFF tags and no sun metadata, imported with a `--sun` file, then
trained and scored against a reference DSM with holes (nodata cells, as a lidar gap or a stereo
DSM's unmatched cells), then reported."""
import json
from pathlib import Path

import numpy as np
import pytest
import rasterio

from bench import records
from bench.cli import main
from metrics.raster_io import read_raster, write_raster
from vendor_images import AOI, UTM, centre_bounds, source_views, write_vendor

NAME = "PAN_AOI"
NODATA = -9999.0


@pytest.fixture(scope="module")
def case(tiny_root, tmp_path_factory):
    """Vendor images, a sun CSV, the imported AOI and a holed truth under ``root``."""
    tmp = tmp_path_factory.mktemp("pan")
    views = source_views(tiny_root)
    write_vendor(views, tmp / "scenes", sun="none", dtype=np.uint16, panchromatic=True)
    rows = ["image,elevation,azimuth,date"] + [
        f"{Path(v['img']).stem}.tif,{float(v['sun_elevation'])},{float(v['sun_azimuth'])},"
        f"{d[:4]}-{d[4:6]}-{d[6:8]}T16:00:00"
        for v in views for d in [v["acquisition_date"]]]
    (tmp / "sun.csv").write_text("\n".join(rows) + "\n")
    bounds, corners = centre_bounds(tiny_root, side=20.0)
    lo, hi = views[0]["min_alt"], views[0]["max_alt"]
    code = main(["data", "import", "--images", str(tmp / "scenes"), "--aoi", NAME,
                 "--bounds=" + ",".join(map(repr, bounds)), f"--alt-range={lo:g},{hi:g}",
                 "--sun", str(tmp / "sun.csv"), "--test", "1", "--out", str(tmp / "root")])
    assert code == 0
    # the truth: the synthetic truth over the box's square, with a quarter of it nodata
    src = read_raster(Path(tiny_root) / "truth" / AOI / f"{AOI}_DSM.tif")
    t = src.transform
    c0 = int(round((corners[:, 0].min() - t.c) / t.a))
    r0 = int(round((t.f - corners[:, 1].max()) / -t.e))
    n = int(round(20.0 / t.a))
    dsm = src.data[r0:r0 + n, c0:c0 + n].copy()
    holes = np.zeros(dsm.shape, bool)
    holes[: n // 4, :] = True  # a gap along one side, like a lidar strip missing
    holes[n // 2:n // 2 + 3, n // 2:n // 2 + 10] = True  # and an unmatched patch
    dsm[holes] = NODATA
    tdir = tmp / "root" / "truth" / NAME
    write_raster(tdir / f"{NAME}_DSM.tif", dsm, (t.a, 0.0, t.c + c0 * t.a, 0.0, t.e,
                                                   t.f + r0 * t.e), UTM, nodata=NODATA)
    return tmp / "root", holes


def test_import_reads_16_bit_pan_rpc_tags_and_the_sun_file(case):
    root, _ = case
    metas = [json.loads(p.read_text()) for p in sorted((root / "rpcs" / NAME).glob("*.json"))]
    assert metas and all(m["import"]["source_dtype"] == "uint16" for m in metas)
    assert all(m["import"]["bands"] == [1] and m["import"]["sun_source"] == "sun.csv"
               for m in metas)
    with rasterio.open(root / "images" / NAME / metas[0]["img"]) as ds:
        assert ds.count == 1 and ds.dtypes[0] == "uint8"


def test_run_and_report_on_a_reference_with_holes(case, tmp_path, capsys):
    root, holes = case
    out = tmp_path / "runs"
    code = main(["run", "--data-root", str(root), "--aois", NAME, "--methods", "eogs",
                 "--preset", "tiny", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    (r,) = records.load_records(out)
    m = r.record["metrics"]
    n_ref = int((~holes).sum())
    assert m["reference_share"] == pytest.approx(n_ref / holes.size)
    assert m["n_evaluable"] == n_ref and 0 < m["n_eval"] <= n_ref
    assert np.isfinite(m["mae"]) and m["mae"] > 0
    err = read_raster(r.folder / "error.tif").data
    assert not np.isfinite(err[holes]).any()  # no hole is ever scored
    assert int(np.isfinite(err).sum()) == m["n_eval"]  # (the shift moves the mask's edge)
    assert np.isfinite(err[~holes]).mean() > 0.75
    capsys.readouterr()
    assert main(["report", "--runs", str(out)]) == 0
    share = 100 * n_ref / holes.size
    assert (f"Reference DSM with holes, scored on the cells that have a height: {NAME} "
            f"{share:.1f} % of its grid") in capsys.readouterr().out
