"""`bench data import` on vendor-style images the tests make from the synthetic views (exact
cameras written as RPCs): crops and exact shifted RPCs, sidecars and metadata, the altitude
range, the split, dropped views, bad input, and an AOI without truth run end to end."""
import json
import shlex
import warnings
from pathlib import Path

import numpy as np
import pytest
import rasterio

from bench import records
from bench import rpc as rpcmod
from bench.cli import main
from bench.data_import.bounds import Bounds
from bench.data_import.build import held_out, ViewRow
from bench.data_import.crop import to_uint8
from bench.dataset import read_aoi
from metrics.raster_io import read_raster, write_raster
from vendor_images import AOI, UTM, centre_bounds, source_views, write_vendor

NAME = "MY_AOI"


@pytest.fixture(scope="module")
def views(tiny_root):
    return source_views(tiny_root)


@pytest.fixture(scope="module")
def box(tiny_root):
    return centre_bounds(tiny_root)


def alt_range(views):
    return f"--alt-range={views[0]['min_alt']:g},{views[0]['max_alt']:g}"


def do_import(capsys, images, out, bounds, *extra):
    code = main(["data", "import", "--images", *map(str, images), "--aoi", NAME,
                 "--bounds=" + ",".join(map(repr, bounds)), "--out", str(out), *map(str, extra)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def imported(out):
    rdir = Path(out) / "rpcs" / NAME
    return {p.stem: json.loads(p.read_text()) for p in sorted(rdir.glob("*.json"))}


@pytest.fixture(scope="module")
def tags_import(views, box, tmp_path_factory):
    """RPCs in the TIFF tags, sun and date in NITF tags; 2 views held out."""
    tmp = tmp_path_factory.mktemp("imp")
    paths = write_vendor(views, tmp / "vendor")
    code = main(["data", "import", "--images", str(tmp / "vendor"), "--aoi", NAME,
                 "--bounds=" + ",".join(map(repr, box[0])), alt_range(views), "--test", "2",
                 "--out", str(tmp / "root")])
    assert code == 0
    return tmp / "root", paths


def edge_points(bounds, n=5):
    return Bounds(*bounds).edge_points(n)


def test_crops_have_exact_shifted_rpcs(tags_import, views, box):
    root, paths = tags_import
    metas = imported(root)
    assert sorted(metas) == sorted(paths)
    by_name = {Path(v["img"]).stem: v for v in views}
    lon, lat = edge_points(box[0])
    for name, meta in metas.items():
        src = by_name[name]
        orig, crop = rpcmod.rpc_from_dict(src["rpc"]), rpcmod.rpc_from_dict(meta["rpc"])
        x0, y0, w, h = meta["import"]["window"]
        assert (meta["width"], meta["height"]) == (w, h) and 0 < w < src["width"]
        for alt in (meta["min_alt"], meta["max_alt"]):
            hh = np.full_like(lon, alt)
            xo, yo = rpcmod.project(orig, lon, lat, hh)
            xc, yc = rpcmod.project(crop, lon, lat, hh)
            np.testing.assert_allclose(xc, xo - x0, rtol=0, atol=1e-6)
            np.testing.assert_allclose(yc, yo - y0, rtol=0, atol=1e-6)
            # the crop's pixels localise to the same ground points as the uncropped ones
            lc, pc = rpcmod.localize(crop, xc, yc, hh)
            lo, po = rpcmod.localize(orig, xc + x0, yc + y0, hh)
            np.testing.assert_allclose(lc, lo, rtol=0, atol=1e-12)
            np.testing.assert_allclose(pc, po, rtol=0, atol=1e-12)
            np.testing.assert_allclose(lc, lon, rtol=0, atol=1e-10)
            # the whole footprint lies inside the crop, with the padding where the image has it
            assert xc.min() >= min(8, x0) - 1e-9 and yc.min() >= min(8, y0) - 1e-9
            assert xc.max() <= w - min(8, src["width"] - x0 - w) + 1e-9
            assert yc.max() <= h - min(8, src["height"] - y0 - h) + 1e-9
        with rasterio.open(root / "images" / NAME / meta["img"]) as ds:
            np.testing.assert_array_equal(ds.read(), src["pixels"][:, y0:y0 + h, x0:x0 + w])
            assert rpcmod.rpc_to_dict(ds.rpcs) == meta["rpc"]  # the crop carries its RPC too
        assert float(meta["sun_elevation"]) == float(src["sun_elevation"])
        assert float(meta["sun_azimuth"]) == float(src["sun_azimuth"])
        assert meta["acquisition_date"] == src["acquisition_date"]
        assert (meta["min_alt"], meta["max_alt"]) == (src["min_alt"], src["max_alt"])
        # off-nadir angle measured through the RPC = the generator's
        assert meta["import"]["off_nadir_deg"] == pytest.approx(
            src["synthetic"]["off_nadir_deg"], abs=0.01)


def test_read_back_split_and_grid_on_the_bounds(tags_import, box):
    root, paths = tags_import
    scene = read_aoi(root, NAME)
    assert scene.truth is None and len(scene.views) == len(paths)
    test = (root / "rpcs" / NAME / "test.txt").read_text().split()
    assert len(test) == 2 and len(scene.test_views) == 2
    # held out: evenly spaced in date order (here views 2 and 6 of 8, counted from 0)
    metas = imported(root)
    order = sorted(metas, key=lambda n: (metas[n]["acquisition_date"], n))
    assert sorted(test) == sorted(f"{order[i]}.json" for i in (2, 6))
    # the DSM grid covers the bounds box (in UTM), at the median image GSD (0.5 m)
    g = scene.grid
    assert g.gsd == 0.5 and scene.info["grid_extent"] == "aoi.geojson"
    lon, lat = edge_points(box[0])
    e, n = rpcmod.lonlat_to_utm(UTM, lon, lat)
    left, bottom, right, top = g.bounds
    assert left <= e.min() < left + 0.5 and right - 0.5 < e.max() <= right
    assert bottom <= n.min() < bottom + 0.5 and top - 0.5 < n.max() <= top
    assert rasterio.crs.CRS.from_wkt(g.crs) == UTM
    # a finer grid on request
    fine = read_aoi(root, NAME, grid_gsd=0.25).grid
    assert fine.gsd == 0.25 and fine.width == pytest.approx(2 * g.width, abs=2)


def test_summary_lists_views_with_fit_and_off_nadir(box, tmp_path, capsys):
    """Cameras with a mild bend (RPCs exact, no affine camera fits them exactly): the summary
    gives each view's off-nadir angle and the reader's fit residual of its crop."""
    from bench.synthetic import generate

    generate(tmp_path / "bent", [AOI], "tiny", 0, bend=0.1)
    views = source_views(tmp_path / "bent")
    write_vendor(views, tmp_path / "vendor")
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root", box[0],
                               alt_range(views))
    assert code == 0, err
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = read_aoi(tmp_path / "root", NAME)
    # views over the reader's 0.5 px warning are notes of the summary, naming the final file
    warned = sorted(str(w.message) for w in caught if "fit residual" in str(w.message))
    assert warned and sorted(ln[len("note: "):] for ln in out.splitlines()
                             if ln.startswith("note: ")) == warned
    metas = imported(tmp_path / "root")
    for v in scene.views:
        line = next(ln for ln in out.splitlines() if ln.startswith(v.name))
        cells = line.split()
        assert cells[1] == "train"
        assert f"{metas[v.name]['import']['off_nadir_deg']:.1f}" in cells
        assert f"{v.fit_residual_px:.3f}" in cells and v.fit_residual_px > 0.01
    assert f"{NAME}: 8 view(s) kept (8 train, 0 test), 0 dropped" in out
    assert f"python -m bench run --data-root {tmp_path / 'root'} --aois {NAME}" in out


def test_import_is_deterministic(tags_import, views, box, tmp_path):
    root, _ = tags_import
    write_vendor(views, tmp_path / "vendor")
    assert main(["data", "import", "--images", str(tmp_path / "vendor"), "--aoi", NAME,
                 "--bounds=" + ",".join(map(repr, box[0])), alt_range(views),
                 "--test", "2", "--out", str(tmp_path / "root")]) == 0
    for sub in ("images", "rpcs"):
        a = {p.name: p.read_bytes() for p in (root / sub / NAME).iterdir()}
        b = {p.name: p.read_bytes() for p in (tmp_path / "root" / sub / NAME).iterdir()}
        assert a.keys() == b.keys()
        for k in a:
            if k == "aoi.geojson" or k.endswith(".json"):  # they name the source folder
                a[k] = a[k].replace(str(root.parent / "vendor").encode(), b"SRC")
                b[k] = b[k].replace(str(tmp_path / "vendor").encode(), b"SRC")
            assert a[k] == b[k], k


@pytest.mark.parametrize("kind,sun", [("rpb", "imd"), ("txt", "nitf")])
def test_rpc_sidecars_read_like_the_tags(kind, sun, tags_import, views, box, tmp_path, capsys):
    """Hand-written .RPB (with the sun and date in a Maxar .IMD, as Maxar deliver them) or
    _RPC.TXT sidecars, no RPC tags in the TIFFs: the same AOI as from the tags. (Where GDAL
    finds an .IMD it reads the RPC from the vendor's .RPB / _RPC.XML, not from _RPC.TXT.)"""
    root, _ = tags_import
    paths = write_vendor(views, tmp_path / "vendor", rpc=kind, sun=sun)
    with rasterio.open(next(iter(paths.values()))) as ds:
        assert "RPC" in ds.tag_namespaces()  # GDAL took the sidecar
        assert len(ds.files) == (3 if sun == "imd" else 2)  # image, RPC (and IMD) sidecar
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root", box[0],
                               alt_range(views), "--test", "2")
    assert code == 0, err
    a, b = imported(root), imported(tmp_path / "root")
    assert a.keys() == b.keys()
    for name in a:
        for key in ("width", "height", "min_alt", "max_alt", "acquisition_date"):
            assert a[name][key] == b[name][key], (name, key)
        # GDAL hands TIFF-tag RPCs over with 15 significant digits, sidecars with all 17
        for k, v in a[name]["rpc"].items():
            np.testing.assert_allclose(b[name]["rpc"][k], v, rtol=1e-14, atol=1e-18)
        assert a[name]["import"]["window"] == b[name]["import"]["window"]
        assert float(a[name]["sun_elevation"]) == float(b[name]["sun_elevation"])
        assert float(a[name]["sun_azimuth"]) == float(b[name]["sun_azimuth"])
    assert (tmp_path / "root" / "rpcs" / NAME / "test.txt").read_text() == \
        (root / "rpcs" / NAME / "test.txt").read_text()


def test_sun_csv_fills_in_and_wins(views, box, tmp_path, capsys):
    half = len(views) // 2
    write_vendor(views[:half], tmp_path / "vendor", sun="none")
    write_vendor(views[half:], tmp_path / "vendor", sun="nitf")
    rows = ["image,elevation,azimuth,date"]
    rows += [f"{Path(v['img']).stem}.tif,{40 + i},{100 + i},2020-01-0{i + 1}T10:30:00Z"
             for i, v in enumerate(views[:half])]
    last = Path(views[-1]["img"]).stem
    rows.append(f"{last},33.5,-10,")  # overrides that view's tags (date from its tags)
    (tmp_path / "sun.csv").write_text("\n".join(rows) + "\n")
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root", box[0],
                               alt_range(views), "--sun", tmp_path / "sun.csv")
    assert code == 0, err
    metas = imported(tmp_path / "root")
    for i, v in enumerate(views[:half]):
        m = metas[Path(v["img"]).stem]
        assert (float(m["sun_elevation"]), float(m["sun_azimuth"])) == (40 + i, 100 + i)
        assert m["acquisition_date"] == f"2020010{i + 1}103000"
        assert m["import"]["sun_source"] == "sun.csv"
    m = metas[last]
    assert (float(m["sun_elevation"]), float(m["sun_azimuth"])) == (33.5, 350.0)
    assert m["acquisition_date"] == views[-1]["acquisition_date"]
    assert m["import"]["sun_source"] == "sun.csv + image metadata"
    m = metas[Path(views[half]["img"]).stem]
    assert float(m["sun_elevation"]) == float(views[half]["sun_elevation"])


def test_dem_gives_the_altitude_range(views, box, tmp_path, capsys):
    """DEM cells over the bounds (plus 10 % each side) set the range, widened by the margin;
    a spike farther out does not count."""
    write_vendor(views, tmp_path / "vendor")
    (_, corners) = box
    cx, cy = corners.mean(axis=0)
    res = 1.0
    side = 200
    east = cx - side / 2 + res * (np.arange(side) + 0.5)
    north = cy + side / 2 - res * (np.arange(side) + 0.5)
    E, N = np.meshgrid(east, north)
    dem = (12.0 + 0.05 * (E - cx)).astype(np.float32)  # 12 m at the centre, tilted east
    dem[(np.abs(E - cx) > 40) | (np.abs(N - cy) > 40)] = 500.0  # far outside the bounds
    dem[0, 0] = -9999.0
    write_raster(tmp_path / "dem.tif", dem, (res, 0, cx - side / 2, 0, -res, cy + side / 2),
                 UTM, nodata=-9999.0)
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root", box[0],
                               "--dem", tmp_path / "dem.tif", "--dem-margin", "5")
    assert code == 0, err
    # the window: bounds (a 16 m square, slightly larger as a lon/lat box) + 10 % each side,
    # rounded out to whole DEM cells, so the heights are 12 +- 0.05 * ~11 m
    meta = next(iter(imported(tmp_path / "root").values()))
    assert meta["min_alt"] == np.floor(12.0 - 0.05 * 11 - 5) == 6.0
    assert meta["max_alt"] == np.ceil(12.0 + 0.05 * 11 + 5) == 18.0
    assert "DEM dem.tif" in out


def test_views_dropped_with_reasons(views, box, tmp_path, capsys):
    names = [Path(v["img"]).stem for v in views]

    def edit(name, d):
        d = dict(d)
        if name == names[0]:  # the image is 0.01 degree (about 1 km) east
            d["lon_offset"] += 0.01
        if name == names[1]:  # shifted by 50 px: the AOI only partly inside
            d["col_offset"] += 50
        return d

    write_vendor(views, tmp_path / "vendor", rpc_edit=edit)
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root", box[0],
                               alt_range(views))
    assert code == 0, err
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("SYN_")}
    assert "dropped" in lines[names[0]] and "AOI outside the image" in lines[names[0]]
    assert "dropped" in lines[names[1]] and "% inside the image" in lines[names[1]]
    assert set(imported(tmp_path / "root")) == set(names[2:])
    assert f"{len(names) - 2} view(s) kept" in out and "2 dropped" in out
    # too small a crop: a threshold that keeps the two views with the largest smaller side
    sides = {n: min(m["width"], m["height"]) for n, m in imported(tmp_path / "root").items()}
    cut = sorted(sides.values())[-2]
    code, out, err = do_import(capsys, [tmp_path / "vendor"], tmp_path / "root2", box[0],
                               alt_range(views), "--min-crop", cut)
    assert code == 0, err
    small = {ln.split()[0] for ln in out.splitlines()
             if f"px smaller than --min-crop {cut} px" in ln and "dropped" in ln}
    assert small == {n for n, s in sides.items() if s < cut} and len(small) >= 1
    assert set(imported(tmp_path / "root2")) == {n for n, s in sides.items() if s >= cut}


def test_uint16_images_are_stretched_to_8_bit():
    rng = np.random.default_rng(0)
    data = rng.integers(0, 2048, (3, 20, 30)).astype(np.uint16)
    valid = np.ones(data.shape, bool)
    valid[:, 0, 0] = False
    out = to_uint8(data, valid)
    lo, hi = np.percentile(data[valid], (0.5, 99.5))
    expect = np.clip(np.round((data.astype(float) - lo) / (hi - lo) * 255), 0, 255)
    expect[~valid] = 0
    np.testing.assert_array_equal(out, expect.astype(np.uint8))
    assert out.dtype == np.uint8 and out.max() == 255 and out[valid].min() == 0
    u8 = rng.integers(0, 256, (3, 4, 4)).astype(np.uint8)
    np.testing.assert_array_equal(to_uint8(u8, np.ones(u8.shape, bool)), u8)


def test_multiband_uint16_images_need_bands_and_are_stretched(views, box, tmp_path, capsys):
    """4-band 16-bit images without colour interpretation: --bands picks R,G,B; the crop is
    the 8-bit stretch of those bands over the crop."""
    write_vendor(views, tmp_path / "u16", dtype=np.uint16)
    for p in sorted((tmp_path / "u16").glob("*.tif")):  # add a fourth band
        with rasterio.open(p) as ds:
            data, rpc, tags = ds.read(), ds.rpcs, ds.tags()
        with rasterio.open(p, "w", driver="GTiff", width=data.shape[2], height=data.shape[1],
                           count=4, dtype="uint16", rpcs=rpc) as ds:
            ds.write(np.concatenate([data, data[:1] // 2]))
            ds.update_tags(**tags)
    code, _, err = do_import(capsys, [tmp_path / "u16"], tmp_path / "r0", box[0],
                             alt_range(views))
    assert code == 2
    _one_error_line(err, "4 bands", "--bands")
    code, _, err = do_import(capsys, [tmp_path / "u16"], tmp_path / "root", box[0],
                             alt_range(views), "--bands", "3,2,1")
    assert code == 0, err
    for name, meta in imported(tmp_path / "root").items():
        src = next(v for v in views if v["img"] == meta["img"])
        x0, y0, w, h = meta["import"]["window"]
        raw = src["pixels"][::-1, y0:y0 + h, x0:x0 + w].astype(np.uint16) * 100
        with rasterio.open(tmp_path / "root" / "images" / NAME / meta["img"]) as ds:
            got = ds.read()
        np.testing.assert_array_equal(got, to_uint8(raw, np.ones(raw.shape, bool)))
        assert meta["import"]["bands"] == [3, 2, 1] and meta["import"]["source_dtype"] == "uint16"


def test_held_out_views_spread_over_dates():
    rows = [ViewRow(f"v{i}", "", True, date=f"2015{i:02d}01000000") for i in range(1, 11)]
    assert held_out(rows, 0) == set()
    assert held_out(rows, 1) == {"v5"}
    assert held_out(rows, 2) == {"v3", "v8"}
    assert held_out(rows[::-1], 2) == {"v3", "v8"}  # by date, not by input order


def _one_error_line(err, *needles):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_bad_input_one_line_exit_2(views, box, tmp_path, capsys):
    alt = [alt_range(views)]
    good = tmp_path / "good"
    write_vendor(views, good)
    # an image without any RPC
    write_vendor(views[:1], tmp_path / "norpc", rpc="none")
    code, _, err = do_import(capsys, [*sorted(good.glob("*.tif"))[1:],
                                      *sorted((tmp_path / "norpc").glob("*.tif"))],
                             tmp_path / "r1", box[0], *alt)
    assert code == 2
    _one_error_line(err, str(tmp_path / "norpc"), "no RPC")
    # bounds outside every image (0.1 degree west)
    far = [box[0][0] - 0.1, box[0][1], box[0][2] - 0.1, box[0][3]]
    code, _, err = do_import(capsys, [good], tmp_path / "r2", far, *alt)
    assert code == 2
    _one_error_line(err, "no image covers the AOI", "AOI outside the image")
    # a sun CSV that misses an image without sun metadata
    write_vendor(views, tmp_path / "nosun", sun="none")
    stems = [Path(v["img"]).stem for v in views]
    (tmp_path / "sun.csv").write_text("".join(f"{s},50,150,20150101\n" for s in stems[1:]))
    code, _, err = do_import(capsys, [tmp_path / "nosun"], tmp_path / "r3", box[0], *alt,
                             "--sun", tmp_path / "sun.csv")
    assert code == 2
    _one_error_line(err, f"{stems[0]}.tif", "no sun elevation",
                    f"not in --sun {tmp_path / 'sun.csv'}")
    # bad bounds, bad altitude range, a DEM that misses the bounds
    code, _, err = do_import(capsys, [good], tmp_path / "r4", [1.0, 2.0, 0.5, 3.0], *alt)
    assert code == 2
    _one_error_line(err, "LON_MIN < LON_MAX")
    code, _, err = do_import(capsys, [good], tmp_path / "r4", box[0], "--alt-range", "20,10")
    assert code == 2
    _one_error_line(err, "--alt-range", "MIN < MAX")
    write_raster(tmp_path / "dem.tif", np.zeros((4, 4), np.float32),
                 (1, 0, 500000, 0, -1, 3000000), UTM)
    code, _, err = do_import(capsys, [good], tmp_path / "r4", box[0], "--dem",
                             tmp_path / "dem.tif")
    assert code == 2
    _one_error_line(err, "dem.tif", "does not cover the bounds")
    # nothing was written by the failed imports
    for r in ("r1", "r2", "r3", "r4"):
        assert not (tmp_path / r / "rpcs").exists()
    # an existing AOI is replaced only with --force
    assert do_import(capsys, [good], tmp_path / "r5", box[0], *alt)[0] == 0
    code, _, err = do_import(capsys, [good], tmp_path / "r5", box[0], *alt)
    assert code == 2
    _one_error_line(err, f"AOI {NAME} exists already")
    assert do_import(capsys, [good], tmp_path / "r5", box[0], *alt, "--force")[0] == 0
    assert [p.name for p in (tmp_path / "r5").iterdir() if p.name.startswith(".")] == []


def test_grid_gsd_refused_for_an_aoi_with_truth(tiny_root, capsys):
    code = main(["run", "--data-root", str(tiny_root), "--aois", AOI, "--grid-gsd", "1",
                 "--dry-run"])
    assert code == 2
    _one_error_line(capsys.readouterr().err, "--grid-gsd", AOI, "truth")


def readme_commands() -> list[list[str]]:
    """The `python -m bench` commands of the README's "Your own images" section."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("### Your own images", 1)[1].split("\n#", 1)[0]
    joined = section.replace("\\\n", " ")
    return [shlex.split(ln.strip())[3:] for ln in joined.splitlines()
            if ln.strip().startswith("python -m bench ")]


def test_own_images_to_dsm_end_to_end(views, tmp_path, capsys, monkeypatch):
    """The README's commands, as they stand there (run in a scratch folder, with a short
    schedule): images -> imported AOI -> EOGS and HLC-GS runs -> DSMs, no truth."""
    imp, run = readme_commands()
    assert imp[:2] == ["data", "import"] and run[0] == "run"
    write_vendor(views, tmp_path / "scenes")
    monkeypatch.chdir(tmp_path)
    assert main(imp) == 0, capsys.readouterr().err
    name = imp[imp.index("--aoi") + 1]
    assert "--test" in imp and len(read_aoi("data", name).test_views) == 1
    code = main(run + ["--preset", "tiny", "--set", "iterations=4"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    recs = {r.record["method"]: r for r in records.load_records(tmp_path / "runs")}
    assert sorted(recs) == ["eogs", "hlcgs"]
    gsd = float(run[run.index("--grid-gsd") + 1])
    bounds = Bounds(*map(float, next(a for a in imp if a.startswith("--bounds="))
                        .split("=", 1)[1].split(",")))
    e, n = rpcmod.lonlat_to_utm(UTM, *bounds.edge_points())
    for method, r in recs.items():
        rec = r.record
        assert rec["status"] == "ok" and rec["steps"] == 4 and rec["metrics"] is None
        assert rec["metrics_note"] == \
            f"no ground truth for {name}: DSM exported, no metrics computed"
        assert f"| {name} | {method} iterations=4 | no truth |" in cap.out
        assert rec["data"]["grid_gsd"] == gsd and rec["dsm_grid"]["extent"] == "aoi.geojson"
        dsm = read_raster(r.folder / "dsm.tif")
        assert dsm.transform.a == gsd and list(dsm.data.shape) == rec["dsm_grid"]["shape"]
        left, top = dsm.transform.c, dsm.transform.f
        assert left <= e.min() < left + gsd and top - gsd < n.max() <= top
        assert np.isfinite(dsm.data).mean() > 0.5
        for diag in rec["diagnostics"]:
            assert read_raster(r.folder / f"diag_{diag}.tif").data.shape == dsm.data.shape
        assert not (r.folder / "error.tif").exists()
    assert {"opacity", "sigma_h", "R_HLC"} <= set(recs["hlcgs"].record["diagnostics"])
    # the same AOI on the default grid is another job (the grid is part of the run hash)
    default = [a for i, a in enumerate(run) if "--grid-gsd" not in (a, run[i - 1])]
    assert main(default + ["--preset", "tiny", "--set", "iterations=4", "--dry-run"]) == 0
    assert "2 job(s): 2 to run, 0 already finished" in capsys.readouterr().err
