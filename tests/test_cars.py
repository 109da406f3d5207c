"""The `cars` method (methods/cars, docs/classical.md): the CARS configuration it writes for a
scene, the pairs, the subprocess contract (through a fake `cars` command), the resampling of a
CARS-like DSM to the grid, the filled share, the one-line 'not installed' error, and one real
CARS run on a tiny AOI where CARS is installed (skipped, saying so, where it is not)."""
import json
import os
import stat
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.warp import transform as warp_transform

from bench import records
from bench.cli import main
from bench.dataset import read_aoi
from methods import registry
from methods.cars import pipeline as cp
from methods.cars.config import CARSConfig, preset_config
from methods.cars.method import CARSMethod
from methods.names import FILLED
from methods.scene import DSMGrid

AOI = "SYN_SUBURB"
UTM = "EPSG:32617"


@pytest.fixture(scope="module")
def scene(tiny_root):
    return read_aoi(tiny_root, AOI).for_training()


@pytest.fixture
def no_cars(monkeypatch):
    """No $HLCBENCH_CARS and a PATH without a `cars`: the PATH's folders that hold none (the
    others, git among them, stay: the run record's provenance asks git and caches the answer)."""
    monkeypatch.delenv(cp.ENV_VAR, raising=False)
    keep = [d for d in os.environ.get("PATH", "").split(os.pathsep)
            if d and not (Path(d) / "cars").exists()]
    monkeypatch.setenv("PATH", os.pathsep.join(keep))


def _fake_cars(tmp_path: Path, body: str) -> Path:
    """An executable `cars` run by this Python: ``body`` sees ``cfg`` (the config dict), ``out``
    (its output directory, a Path) and ``argv``."""
    path = tmp_path / "fakebin" / "cars"
    path.parent.mkdir(exist_ok=True)
    path.write_text(f"#!{sys.executable}\n" + textwrap.dedent("""\
        import json, os, sys, time
        from pathlib import Path
        argv = sys.argv
        cfg = json.loads(Path(argv[1]).read_text())
        out = Path(cfg["output"]["directory"])
        """) + textwrap.dedent(body))
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


# A fake CARS that records what it was given and writes a plane DSM h = 20 + 0.1 (E - E0) at 1 m
# in the grid's CRS (CARS's compound CRS), with the left third of its cells marked filled (3).
PLANE_CARS = """\
    import numpy as np, rasterio
    from rasterio.transform import from_origin
    record = {"argv": argv, "cfg": cfg, "threads": os.environ.get("OMP_NUM_THREADS"),
              "cwd": os.getcwd(), "rpcs": {}}
    for name, s in cfg["input"]["sensors"].items():
        with rasterio.open(s["image"]) as ds:
            record["rpcs"][name] = ds.rpcs.to_dict()
            record.setdefault("dtypes", []).append(ds.dtypes[0])
            record.setdefault("min", []).append(int(ds.read(1).min()))
    Path(os.environ["FAKE_CARS_RECORD"]).write_text(json.dumps(record))
    e0, n0 = [float(x) for x in os.environ["FAKE_CARS_ORIGIN"].split(",")]
    w = h = 60
    east = e0 + np.arange(w) + 0.5
    dsm = np.tile(20.0 + 0.1 * (east - e0), (h, 1)).astype(np.float32)
    dsm[:5, :] = -32768.0  # no data rows
    filling = np.ones((h, w), np.uint8)
    filling[:, : w // 3] = 3
    filling[:5, :] = 0
    (out / "dsm").mkdir(parents=True)
    crs = "EPSG:%d" % cfg["output"]["epsg"]
    prof = dict(driver="GTiff", width=w, height=h, count=1, crs=crs,
                transform=from_origin(e0, n0, 1.0, 1.0))
    with rasterio.open(out / "dsm" / "dsm.tif", "w", dtype="float32", nodata=-32768, **prof) as ds:
        ds.write(dsm, 1)
    with rasterio.open(out / "dsm" / "filling.tif", "w", dtype="uint8", nodata=0, **prof) as ds:
        ds.write(filling, 1)
    print("fake cars done")
    """


# ---------------------------------------------------------------------------- registry, config
def test_registered_with_presets():
    assert "cars" in registry.available() and registry.get("cars") is CARSMethod
    for preset, pairs in (("tiny", 2), ("cpu", 4), ("paper", 6), ("spec", 6)):
        assert CARSMethod.default_config(preset).max_pairs == pairs
    with pytest.raises(ValueError, match="unknown preset"):
        preset_config("huge")
    with pytest.raises(ValueError, match="max_pairs must be >= 1"):
        CARSMethod.validate_config(replace(CARSConfig(), max_pairs=0))
    with pytest.raises(ValueError, match="min_angle_deg < max_angle_deg"):
        CARSMethod.validate_config(replace(CARSConfig(), min_angle_deg=50.0))


def test_reader_carries_the_rpc(tiny_root, scene):
    """Every view gets the RPC of its JSON (as floats, the rpcm dict form)."""
    for v in scene.views:
        meta = json.loads((tiny_root / "rpcs" / AOI / f"{v.name}.json").read_text())
        assert v.rpc is not None and set(v.rpc) == set(meta["rpc"])
        for k, val in meta["rpc"].items():
            np.testing.assert_allclose(v.rpc[k], np.asarray(val, dtype=float))


# ---------------------------------------------------------------------------- not installed
def test_not_installed_is_one_line(no_cars, scene):
    with pytest.raises(cp.CARSNotInstalled) as exc:
        CARSMethod().setup(scene, CARSConfig(), 0)
    msg = str(exc.value)
    assert msg.startswith("cars: CARS is not installed") and "\n" not in msg
    assert cp.ENV_VAR in msg and "pip install cars==" in msg


def test_env_var_naming_nothing(monkeypatch, tmp_path, scene):
    monkeypatch.setenv(cp.ENV_VAR, str(tmp_path / "nope" / "cars"))
    with pytest.raises(cp.CARSNotInstalled, match=r"HLCBENCH_CARS=.*is not an executable file"):
        CARSMethod().setup(scene, CARSConfig(), 0)


def test_bench_run_without_cars_fails_that_job_only(no_cars, tiny_root, tmp_path, capsys):
    """`bench run --methods cars` plans and runs; the job's record fails with the one line."""
    code = main(["run", "--methods", "cars", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--out", str(tmp_path / "runs")])
    capsys.readouterr()
    assert code == 1
    (r,) = records.load_records(tmp_path / "runs")
    err = r.record["error"]
    assert r.record["status"] == "failed" and err["type"] == "CARSNotInstalled"
    assert err["message"].startswith("cars: CARS is not installed") and "\n" not in err["message"]


# ---------------------------------------------------------------------------- pairs
def test_pairs_are_training_views_by_angle(scene):
    cfg = CARSConfig(max_pairs=3, min_angle_deg=5.0, max_angle_deg=30.0, target_angle_deg=15.0)
    pairs = cp.choose_pairs(scene.train_views, cfg)
    names = {v.name for v in scene.train_views}
    angles = cp.convergence_angles(scene.train_views)
    assert 1 <= len(pairs) <= 3
    for a, b, ang in pairs:
        assert {a, b} <= names and 5.0 <= ang <= 30.0 and angles[(a, b)] == ang
    # nearest the target first; no other pair in range is nearer than the last one kept
    gaps = [abs(ang - 15.0) for *_, ang in pairs]
    assert gaps == sorted(gaps)
    kept = {(a, b) for a, b, _ in pairs}
    assert all(abs(ang - 15.0) >= gaps[-1] for k, ang in angles.items()
               if k not in kept and 5.0 <= ang <= 30.0)
    with pytest.raises(ValueError, match="no pair of the .* training views converges"):
        cp.choose_pairs(scene.train_views, replace(cfg, min_angle_deg=80.0, max_angle_deg=90.0))


# ---------------------------------------------------------------------------- the config
def test_config_for_a_scene(scene):
    cfg = CARSConfig(max_pairs=2, roi_margin_m=10.0, elevation_margin_m=10.0)
    pairs = cp.choose_pairs(scene.train_views, cfg)
    images = {v.name: f"/x/{v.name}.tif" for v in scene.train_views}
    conf = cp.build_config(scene, cfg, images, pairs, workers=3, out_dir="/x/out")
    assert set(conf["input"]["sensors"]) == {v.name for v in scene.train_views}
    assert not {v.name for v in scene.test_views} & set(conf["input"]["sensors"])
    for name, s in conf["input"]["sensors"].items():
        assert s == {"image": images[name], "geomodel": {"path": images[name],
                                                         "model_type": "RPC"}}
    assert conf["input"]["pairing"] == [[a, b] for a, b, _ in pairs]
    assert conf["input"]["initial_elevation"] is None
    assert conf["orchestrator"] == {"mode": "multiprocessing", "nb_workers": 3}
    assert conf["output"] == {"directory": "/x/out", "geoid": False, "epsg": 32617}
    span = scene.max_alt - scene.min_alt
    sm = conf["tie_points"]["applications"]["1"]["sparse_matching"]
    assert sm["elevation_delta_upper_bound"] == -sm["elevation_delta_lower_bound"] \
        == int(np.ceil(span + 10))
    assert sm["disparity_bounds_estimation"]["lower_margin"] == 10
    # the ROI: the grid's bounds plus the margin, in longitude / latitude
    ring = np.array(conf["input"]["roi"]["features"][0]["geometry"]["coordinates"][0])
    e, n = warp_transform("EPSG:4326", scene.grid.crs, ring[:, 0].tolist(), ring[:, 1].tolist())
    left, bottom, right, top = scene.grid.bounds
    np.testing.assert_allclose([min(e), min(n), max(e), max(n)],
                               [left - 10, bottom - 10, right + 10, top + 10], atol=1e-3)
    json.dumps(conf)  # plain JSON


def test_sensor_image_carries_the_rpc(scene, tmp_path):
    v = scene.train_views[0]
    path = cp.write_sensor_image(v, tmp_path / "v.tif")
    with rasterio.open(path) as ds:
        arr = ds.read(1)
        rpc = ds.rpcs
    assert arr.dtype == np.uint16 and arr.shape == v.image.shape[:2] and arr.min() >= 1
    gray = v.image.mean(axis=-1)
    np.testing.assert_allclose((arr - 1) / 65534.0, gray, atol=1e-4)
    assert rpc.line_off == pytest.approx(v.rpc["row_offset"])
    assert rpc.samp_off == pytest.approx(v.rpc["col_offset"])
    np.testing.assert_allclose(rpc.line_num_coeff, v.rpc["row_num"], rtol=1e-12)
    np.testing.assert_allclose(rpc.samp_den_coeff, v.rpc["col_den"], rtol=1e-12)


# ---------------------------------------------------------------------------- resampling
GRID = DSMGrid(crs=UTM, transform=(0.5, 0.0, 431000.0, 0.0, -0.5, 3358020.0), height=40,
               width=50)


def _plane(e, n):
    return 15.0 + 0.2 * (e - 431000.0) - 0.1 * (n - 3358000.0)


def test_resampling_to_the_grid_other_resolution():
    """A 1 m DSM of a plane, offset from the grid: bilinear reproduces the plane on the 0.5 m
    grid; cells beyond its extent or over its holes are NaN."""
    e0, n0 = 430995.3, 3358024.7
    w, h = 30, 25
    ee = e0 + np.arange(w) + 0.5
    nn = n0 - np.arange(h) - 0.5
    dsm = _plane(ee[None, :], nn[:, None]).astype(np.float32)
    dsm[:, 20:] = np.nan  # a hole: no height beyond E = 431015.3
    src = {"dsm": dsm, "transform": tuple(Affine(1.0, 0, e0, 0, -1.0, n0))[:6], "crs": UTM,
           "filling": None}
    elev, filled = cp.to_grid(src, GRID)
    assert filled is None and elev.shape == GRID.shape
    E, N = np.meshgrid(*GRID.cell_centers())
    inside = (E > e0 + 1) & (E < e0 + 19) & (N < n0 - 1) & (N > n0 - h + 1)
    assert inside.sum() > 500
    np.testing.assert_allclose(elev[inside], _plane(E, N)[inside], atol=1e-3)
    assert np.all(np.isnan(elev[E > e0 + 20.5]))  # the hole stays a hole
    assert np.all(np.isnan(elev[N < n0 - h - 0.5]))  # beyond its extent


def test_resampling_from_another_crs():
    """The same plane given in longitude / latitude (about 1 m cells) lands on the UTM grid."""
    lon0, lat0 = warp_transform(UTM, "EPSG:4326", [430990.0], [3358030.0])
    dlon, dlat = 1.04e-5, 0.9e-5
    w, h = 40, 40
    lon = lon0[0] + (np.arange(w) + 0.5) * dlon
    lat = lat0[0] - (np.arange(h) + 0.5) * dlat
    LON, LAT = np.meshgrid(lon, lat)
    e, n = warp_transform("EPSG:4326", UTM, LON.ravel().tolist(), LAT.ravel().tolist())
    dsm = _plane(np.array(e), np.array(n)).reshape(h, w).astype(np.float32)
    src = {"dsm": dsm, "transform": tuple(Affine(dlon, 0, lon0[0], 0, -dlat, lat0[0]))[:6],
           "crs": "EPSG:4326", "filling": None}
    elev, _ = cp.to_grid(src, GRID)
    E, N = np.meshgrid(*GRID.cell_centers())
    ok = np.isfinite(elev)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(elev[ok], _plane(E, N)[ok], atol=0.02)


def test_filled_raster_and_share():
    """filling.tif codes: 0 no data, 1 matched, >= 2 filled; nearest onto the grid."""
    e0, n0 = 431000.0, 3358020.0
    dsm = np.full((20, 25), 10.0, np.float32)
    codes = np.ones((20, 25), np.uint8)
    codes[:, :5] = 3   # interpolated: 5 of 25 columns
    codes[:, 5:10] = 2  # another filling
    codes[:, 20:] = 0   # no data
    dsm[:, 20:] = np.nan
    src = {"dsm": dsm, "transform": (1.0, 0.0, e0, 0.0, -1.0, n0), "crs": UTM, "filling": codes}
    elev, filled = cp.to_grid(src, GRID)
    E, _ = np.meshgrid(*GRID.cell_centers())
    assert np.all(filled[E < e0 + 10] == 1.0) and np.all(filled[(E > e0 + 10) & (E < e0 + 19)] == 0)
    assert np.all(np.isnan(filled[E > e0 + 20]))
    assert cp.filled_share(filled) == pytest.approx(10 / 20, abs=1 / 40)
    assert cp.filled_share(None) is None


# ---------------------------------------------------------------------------- the subprocess
def test_fake_cars_end_to_end(monkeypatch, tmp_path, scene):
    """The method with a fake `cars`: what it is given (only the chosen training views, each
    with its RPC in the TIFF tags, one config argument, one thread per worker), and the
    plane it writes read back on the grid with its filled share."""
    fake = _fake_cars(tmp_path, PLANE_CARS)
    record = tmp_path / "record.json"
    left, bottom, right, top = scene.grid.bounds
    monkeypatch.setenv(cp.ENV_VAR, str(fake))
    monkeypatch.setenv("FAKE_CARS_RECORD", str(record))
    monkeypatch.setenv("FAKE_CARS_ORIGIN", f"{left - 5},{top + 5}")
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    m = CARSMethod()
    m.setup(scene, CARSConfig(max_pairs=2, workers=3), 0)
    assert m.num_steps == 1
    assert m.train_step(1) == {}
    got = json.loads(record.read_text())
    assert len(got["argv"]) == 2 and got["argv"][1].endswith(cp.CONFIG_FILE)
    assert got["threads"] == "1" and got["cfg"]["orchestrator"]["nb_workers"] == 3
    used = {n for pair in got["cfg"]["input"]["pairing"] for n in pair}
    assert used == set(got["cfg"]["input"]["sensors"]) == {n for p in m.pairs for n in p[:2]}
    train = {v.name: v for v in scene.train_views}
    assert used <= set(train)
    for name, rpc in got["rpcs"].items():
        assert float(rpc["line_off"]) == pytest.approx(train[name].rpc["row_offset"])
    assert set(got["dtypes"]) == {"uint16"} and min(got["min"]) >= 1
    assert list((tmp_path / "tmp").iterdir()) == []  # the work folder is gone after a success
    res = m.export_dsm(scene.grid)
    E, N = np.meshgrid(*scene.grid.cell_centers())
    want = 20.0 + 0.1 * (E - (left - 5))
    ok = np.isfinite(res.elevation)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(res.elevation[ok], want[ok], atol=1e-3)
    filled = res.diagnostics[FILLED]
    assert np.all(filled[E < left - 5 + 19] == 1.0) and np.all(filled[E > left - 5 + 21] == 0.0)
    info = m.info()
    assert info["filled_share"] == pytest.approx(np.nanmean(filled))
    assert info["workers"] == 3 and info["cars_dsm_gsd_m"] == 1.0 and len(info["pairs"]) == 2
    assert info["cars_largest_process_rss_mib"] > 0
    # the checkpoint re-exports the same DSM
    m2 = CARSMethod()
    m2.setup(scene, CARSConfig(max_pairs=2, workers=3), 0)
    m2.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(m2.export_dsm(scene.grid).elevation, res.elevation)


def test_fake_cars_failure_names_the_log(monkeypatch, tmp_path, scene):
    fake = _fake_cars(tmp_path, """\
        print("│ error: The DSM generated at resolution 1 is empty  │")
        sys.exit(3)
        """)
    monkeypatch.setenv(cp.ENV_VAR, str(fake))
    m = CARSMethod()
    m.setup(scene, CARSConfig(max_pairs=1), 0)
    with pytest.raises(cp.CARSFailed) as exc:
        m.train_step(1)
    msg = str(exc.value)
    assert "\n" not in msg and "exited with code 3" in msg and "resolution 1 is empty" in msg
    log = Path(msg.rsplit("its log: ", 1)[1])
    assert log.name == cp.LOG_FILE and log.is_file()  # kept for the user to read
    assert "resolution 1 is empty" in log.read_text()


def test_fake_cars_without_dsm_and_timeout(monkeypatch, tmp_path, scene):
    quiet = _fake_cars(tmp_path, "print('nothing written')\n")
    monkeypatch.setenv(cp.ENV_VAR, str(quiet))
    m = CARSMethod()
    m.setup(scene, CARSConfig(max_pairs=1), 0)
    with pytest.raises(cp.CARSFailed, match=r"wrote no dsm/dsm.tif .*its log: .*cars\.log"):
        m.train_step(1)
    slow = _fake_cars(tmp_path, "time.sleep(30)\n")
    monkeypatch.setenv(cp.ENV_VAR, str(slow))
    m = CARSMethod()
    m.setup(scene, CARSConfig(max_pairs=1, timeout_s=1.0), 0)
    with pytest.raises(cp.CARSFailed, match=r"ran past timeout_s=1 s and was stopped; its log"):
        m.train_step(1)


# ---------------------------------------------------------------------------- real CARS
def _cars_or_reason():
    try:
        return cp.find_cars(), ""
    except cp.CARSNotInstalled as exc:
        return None, str(exc)


_CARS, _WHY = _cars_or_reason()


@pytest.mark.slow
@pytest.mark.skipif(_CARS is None, reason=f"needs CARS: {_WHY}")
def test_real_cars_tiny(tiny_root, tmp_path, capsys):
    """CARS itself on one tiny AOI through `bench run` (about 3 minutes on 2 cores)."""
    code = main(["run", "--methods", "cars", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--out", str(tmp_path)])
    capsys.readouterr()
    (r,) = records.load_records(tmp_path)
    rec = r.record
    assert code == 0 and rec["status"] == "ok", rec.get("error")
    assert rec["steps"] == 1 and len(rec["method_info"]["pairs"]) == 2
    assert 0 < rec["metrics"]["mae"] < 4 and rec["metrics"]["completeness"] > 0.8
    assert 0 <= rec["method_info"]["filled_share"] < 0.6
    assert "diag_filled.tif" in rec["outputs"]
