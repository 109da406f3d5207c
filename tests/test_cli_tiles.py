"""`bench run --tile-size` end to end on the tiny synthetic AOIs with stand-in methods: a
stand-in that returns the truth on each tile gives a mosaic equal to the truth (seams and every
diagnostic layer included), a killed tiled run redoes only its unfinished tiles, the local and
the Dask executor give bit-identical mosaics, bad tilings and large images are refused with one
line (exit 2) before any training, and a tiled run reads only the windows its tiles need."""
import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench import records
from bench.cli import main
from test_cli_fakemethod import bench_process
from methods.base import DSMResult, Method
from methods.registry import available, register
from metrics.raster_io import read_raster

AOI = "SYN_HILLSIDE"
TILES = ["--tile-size", "16", "--tile-overlap", "4"]  # 3 x 3 tiles on the 32 m tiny AOIs


@dataclass
class TruthConfig:
    truth_file: str = ""
    iterations: int = 2
    device: str = "cpu"


class TruthStandIn(Method):
    """Exports the truth DSM (read from ``truth_file``, which the method is told by the test,
    never given by the harness) on whatever grid it is asked for; ``H_dom`` is the truth
    + 1.5 m, ``C_dom`` a function of the cell's place on the truth grid, ``opacity`` 1. Its
    Gaussian count is its grid's cell count."""

    name = "test-truth"
    config_class = TruthConfig

    @classmethod
    def default_config(cls, preset: str = "cpu"):
        return TruthConfig()

    def setup(self, scene, config, seed):
        assert scene.truth is None
        self.config, self.cells = config, scene.grid.height * scene.grid.width

    @property
    def num_steps(self):
        return self.config.iterations

    def train_step(self, step):
        return {"total": 1.0 / step}

    def export_dsm(self, grid):
        truth = read_raster(self.config.truth_file)
        t = truth.transform
        col0 = int(round((grid.transform[2] - t.c) / t.a))
        row0 = int(round((grid.transform[5] - t.f) / t.e))
        elev = truth.data[row0:row0 + grid.height, col0:col0 + grid.width]
        rows, cols = np.mgrid[row0:row0 + grid.height, col0:col0 + grid.width]
        return DSMResult(elevation=elev, diagnostics={
            "opacity": np.ones(grid.shape, np.float32), "H_dom": elev + np.float32(1.5),
            "C_dom": ((rows * 1000 + cols) / 1e5).astype(np.float32)})

    def state_dict(self):
        return {"cells": self.cells}

    def load_state_dict(self, state):
        self.cells = state["cells"]

    def info(self):
        return {"gaussians": self.cells}


if TruthStandIn.name not in available():
    register(TruthStandIn)


def run(capsys, *argv):
    code = main(["run", *map(str, argv)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def tile_records(folder: Path) -> dict:
    tiles = folder.parent / f"{folder.name}.tiles"
    return {p.name: records.read_record(p) for p in sorted(tiles.iterdir())
            if not p.name.startswith(".")}


def test_truth_on_each_tile_gives_the_truth(tiny_root, tmp_path, capsys):
    truth_file = tiny_root / "truth" / AOI / f"{AOI}_DSM.tif"
    code, out, err = run(capsys, "--methods", "test-truth", "--aois", AOI, "--data-root",
                         tiny_root, "--out", tmp_path, "--set", f"truth_file={truth_file}",
                         *TILES)
    assert code == 0, err
    assert "10 job(s) (9 of them tiles of 1 tiled run(s)): 10 to run" in err
    (r,) = records.load_records(tmp_path)  # the tiles' records are not runs of their own
    rec, folder = r.record, r.folder
    truth = read_raster(truth_file).data
    rows, cols = np.mgrid[0:truth.shape[0], 0:truth.shape[1]]
    np.testing.assert_array_equal(read_raster(folder / "dsm.tif").data, truth)
    np.testing.assert_array_equal(read_raster(folder / "diag_H_dom.tif").data,
                                  truth + np.float32(1.5))
    np.testing.assert_array_equal(read_raster(folder / "diag_C_dom.tif").data,
                                  ((rows * 1000 + cols) / 1e5).astype(np.float32))
    assert (read_raster(folder / "diag_opacity.tif").data == 1.0).all()
    assert (read_raster(folder / "coverage.tif").data == 1).all()
    assert rec["metrics"]["mae"] == 0.0 and rec["metrics"]["pag_2.5"] == 100.0
    assert rec["seam"]["mae_band"] == 0.0 and rec["seam"]["mae_elsewhere"] == 0.0
    assert rec["seam"]["n_band"] > 0 and rec["seam"]["band_cells"] == 3
    t = rec["tiling"]
    assert (t["size_m"], t["overlap_m"], t["rows"], t["cols"]) == (16.0, 4.0, 3, 3)
    assert t["row_spans"] == [[0, 27], [19, 27], [38, 26]]
    assert [e["name"] for e in t["tiles"]] == [f"r0{i}c0{j}" for i in range(3) for j in range(3)]
    assert rec["method_info"]["gaussians"] == sum(e["window"][2] * e["window"][3]
                                                  for e in t["tiles"])
    assert rec["method_info"]["tiles"] == 9 and rec["steps"] == 2
    tiles = tile_records(folder)
    assert list(tiles) == [e["name"] for e in t["tiles"]]
    for e in t["tiles"]:
        tr = tiles[e["name"]]
        assert tr["status"] == "ok" and tr["metrics"] is None and tr["seed"] == 0
        assert tr["tile"]["window"] == e["window"] and tr["tile"]["seed"] == e["seed"]
        assert tr["dsm_grid"]["shape"] == e["window"][2:]
        assert e["times_s"] == tr["times_s"] and e["gaussians"] == tr["method_info"]["gaussians"]
        assert tr["run_hash"] == rec["run_hash"]
    assert rec["times_s"]["train"] == pytest.approx(sum(e["times_s"]["train"]
                                                        for e in t["tiles"]))
    assert rec["times_s"]["total"] > rec["times_s"]["mosaic"] > 0
    assert out.count(f"| {AOI} |") == 1  # one row, the mosaic's
    assert f"| {AOI} | test-truth tiling=16 m / 4 m truth_file=" in out


def test_whole_and_tiled_runs_are_different_runs(tiny_root, tmp_path, capsys):
    common = ["--methods", "test-plane", "--aois", AOI, "--data-root", tiny_root, "--out",
              tmp_path]
    assert run(capsys, *common)[0] == 0
    assert run(capsys, *common, *TILES)[0] == 0
    code, _, err = run(capsys, *common, "--tile-size", "16", "--tile-overlap", "2")
    assert code == 0
    recs = {r.record["run_hash"]: r.record for r in records.load_records(tmp_path)}
    assert len(recs) == 3  # whole, and two tilings: three run folders
    assert sorted(r.get("tiling", {}).get("overlap_m", -1) for r in recs.values()) == \
        [-1, 2.0, 4.0]
    code, _, err = run(capsys, *common, *TILES)  # finished: nothing runs again
    assert code == 0 and "10 job(s) (9 of them tiles of 1 tiled run(s)): 0 to run, 10 " \
                         "already finished" in err
    from bench.report.runs import load_selection

    sel = load_selection(tmp_path)
    assert len(sel.variants["test-plane"]) == 3  # never mixed as seeds of one variant
    assert sel.reference_variant["test-plane"] == "{}"  # the whole AOI, fewest changes


def test_report_shows_the_tiling_and_the_seam_metric(tiny_root, tmp_path, capsys):
    from bench.mosaic import seam_metric

    runs = tmp_path / "runs"
    common = ["--methods", "test-noisy", "--aois", AOI, "--data-root", tiny_root, "--out", runs]
    assert run(capsys, *common)[0] == 0
    assert run(capsys, *common, *TILES)[0] == 0
    recs = {bool(r.record.get("tiling")): r for r in records.load_records(runs)}
    tiled, whole = recs[True], recs[False]
    figures = tmp_path / "figures"
    assert main(["report", "--runs", str(runs), "--figures", str(figures)]) == 0
    text = capsys.readouterr().out
    section = text.split("\n## Tiled runs\n")[1].split("\n## ")[0]
    row = next(ln for ln in section.splitlines() if ln.startswith(f"| {AOI} |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    seam = tiled.record["seam"]
    t = tiled.record["tiling"]
    w = whole.record
    band = seam_metric(read_raster(whole.folder / "error.tif").data,
                       w["evaluation"]["shift"], t["row_spans"], t["col_spans"])["mae_band"]
    want = ["test-noisy tiling=16 m / 4 m", "3 x 3", f"{tiled.record['metrics']['mae']:.2f}",
            f"{seam['mae_band']:.2f}", f"{seam['mae_elsewhere']:.2f}", f"{seam['ratio']:.3f}",
            f"{w['metrics']['mae']:.2f}", f"{band:.2f}"]
    assert [c.replace("**", "") for c in cells[1:9]] == want
    assert abs(band - seam["mae_band"]) > 1e-3  # the two runs' errors on the band differ
    (png,) = [p for p in figures.iterdir() if p.name.startswith("tiles_")]
    assert png.stat().st_size > 5000 and png.name in text


def test_real_eogs_trains_on_tiles(tiny_root, tmp_path, capsys):
    """The EOGS backbone on the tiles' cropped views and own frames, through the harness."""
    code, _, err = run(capsys, "--methods", "eogs", "--aois", "SYN_SUBURB", "--data-root",
                       tiny_root, "--preset", "tiny", "--set", "iterations=3", "--threads", "1",
                       "--tile-size", "24", "--tile-overlap", "4", "--out", tmp_path)
    assert code == 0, err
    (r,) = records.load_records(tmp_path)
    rec = r.record
    assert rec["tiling"]["rows"] == rec["tiling"]["cols"] == 2
    counts = [e["gaussians"] for e in rec["tiling"]["tiles"]]
    assert all(n > 0 for n in counts) and rec["method_info"]["gaussians"] == sum(counts)
    assert 0 < rec["metrics"]["mae"] < 50 and rec["metrics"]["completeness"] > 0.5
    assert {"dsm.tif", "diag_opacity.tif", "diag_sigma_h.tif", "coverage.tif"} <= \
        set(rec["outputs"])


def test_killed_tiled_run_redoes_only_unfinished_tiles(tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    args = ["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
            "--out", str(out), "--set", "iterations=8", "--set", "sleep=0.1", *TILES]
    proc = bench_process(args, tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    method_dir = out / AOI / "test-plane"
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            done = list(method_dir.glob("*.tiles/*/record.json"))
            if len(done) >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = {p.parent.name: p.read_bytes() for p in method_dir.glob("*.tiles/*/record.json")}
    assert 3 <= len(before) < 9
    assert records.load_records(out) == []  # no mosaic yet
    code, _, err = run(capsys, *args[1:])
    assert code == 0, err
    assert (f"10 job(s) (9 of them tiles of 1 tiled run(s)): {10 - len(before)} to run, "
            f"{len(before)} already finished") in err
    after = {p.parent.name: p.read_bytes() for p in method_dir.glob("*.tiles/*/record.json")}
    assert len(after) == 9
    for name, text in before.items():
        assert after[name] == text  # a finished tile is not trained again
    pids = {json.loads(t)["pid"] for n, t in after.items() if n not in before}
    assert pids == {os.getpid()}  # the others ran in this process
    assert not [p for p in method_dir.glob("*.tiles/.*") if ".tmp-" in p.name]
    (r,) = records.load_records(out)
    assert r.record["status"] == "ok" and len(r.record["tiling"]["tiles"]) == 9


def test_failed_tile_fails_the_mosaic_and_is_retried(tiny_root, tmp_path, capsys):
    common = ["--methods", "test-plane", "--aois", AOI, "--data-root", tiny_root, "--out",
              tmp_path, "--set", "iterations=3", *TILES]
    from test_cli_fakemethod import FakePlane

    original = FakePlane.export_dsm

    def fail_on_one_tile(self, grid):
        if grid.width == 26 and grid.height == 26:  # tile r02c02 alone has this shape
            raise RuntimeError("planned failure of one tile")
        return original(self, grid)

    FakePlane.export_dsm = fail_on_one_tile
    try:
        code, _, err = run(capsys, *common)
    finally:
        FakePlane.export_dsm = original
    assert code == 1
    assert "tile r02c02 failed" in err and "planned failure of one tile" in err
    code, _, err = run(capsys, *common)
    assert code == 0 and "10 job(s) (9 of them tiles of 1 tiled run(s)): 2 to run, 8" in err


def test_local_and_dask_give_bit_identical_mosaics(tiny_root, tmp_path, capsys):
    argv = ["--methods", "test-noisy", "--aois", "SYN_SUBURB", "--data-root", tiny_root,
            "--seeds", "0,1", *TILES]
    assert run(capsys, *argv, "--out", tmp_path / "local")[0] == 0
    code, _, err = run(capsys, *argv, "--out", tmp_path / "dask", "--executor", "dask",
                       "--workers", "2")
    assert code == 0, err
    local = {(r.record["seed"]): r for r in records.load_records(tmp_path / "local")}
    dask = {(r.record["seed"]): r for r in records.load_records(tmp_path / "dask")}
    assert set(local) == set(dask) == {0, 1}
    for seed, lr in local.items():
        dr = dask[seed]
        for field in ("metrics", "seam", "run_hash", "diagnostics"):
            assert lr.record[field] == dr.record[field], field
        assert [e["seed"] for e in lr.record["tiling"]["tiles"]] == \
            [e["seed"] for e in dr.record["tiling"]["tiles"]]
        for name, digest in lr.record["outputs"].items():
            if name.endswith(".tif"):
                assert dr.record["outputs"][name] == digest, name
                np.testing.assert_array_equal(read_raster(lr.folder / name).data,
                                              read_raster(dr.folder / name).data)
    # the tiles trained with their own seeds: the two seeds' mosaics differ, so do the tiles
    a = read_raster(local[0].folder / "dsm.tif").data
    assert not np.array_equal(a, read_raster(local[1].folder / "dsm.tif").data)


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("argv, message", [
    (["--tile-size", "8", "--tile-overlap", "4"],
     "--tile-size 8: must be more than twice --tile-overlap 4"),
    (["--tile-size", "40"], "--tile-size 40: AOI SYN_SUBURB is 32 x 32 m, not larger than one "
                            "tile; train it whole"),
    (["--tile-size", "32"], "--tile-size 32: AOI SYN_SUBURB is 32 x 32 m, not larger than one "
                            "tile"),
    (["--tile-size", "0.2"], "on a grid of 0.5 m cells: 0 / 0 cells"),
    (["--tile-overlap", "4"], "--tile-overlap needs --tile-size"),
    (["--whole-aoi", "--tile-size", "16"], "--whole-aoi trains whole AOIs"),
    (["--tile-size", "16", "--curve-every", "2"], "--curve-every with --tile-size"),
    (["--tile-size", "-5"], "--tile-size -5: must be > 0 metres"),
])
def test_bad_tiling_is_one_line_before_any_work(argv, message, tmp_path, capsys):
    out = tmp_path / "runs"
    code, _, err = run(capsys, "--methods", "test-plane", "--data-preset", "tiny", "--aois",
                       "SYN_SUBURB", *argv, "--out", out)
    assert code == 2
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not out.exists()


def _no_truth_copy(tiny_root, dst, aoi="SYN_SUBURB"):
    for sub in ("images", "rpcs"):
        shutil.copytree(tiny_root / sub / aoi, dst / sub / aoi)
    return dst


def test_a_tile_that_no_view_sees_is_refused(tiny_root, tmp_path, capsys):
    """An AOI whose bounds box reaches 40 m east of its images: its eastern tiles are seen by
    no view."""
    from rasterio.crs import CRS

    from bench.data_import.bounds import Bounds, bounds_geojson
    from bench.dataset import read_aoi
    from bench.rpc import utm_to_lonlat

    grid = read_aoi(tiny_root, "SYN_SUBURB").grid
    left, bottom, right, top = grid.bounds
    lon, lat = utm_to_lonlat(CRS.from_user_input(grid.crs), np.array([left, right + 40.0]),
                             np.array([bottom, top]))
    data = _no_truth_copy(tiny_root, tmp_path / "data")
    (data / "rpcs" / "SYN_SUBURB" / "aoi.geojson").write_text(
        bounds_geojson(Bounds(lon[0], lat[0], lon[1], lat[1]), {}))
    out = tmp_path / "runs"
    code, _, err = run(capsys, "--methods", "test-plane", "--data-root", data, "--out", out,
                       *TILES)
    assert code == 2 and err.count("\n") == 1, err
    assert "of AOI SYN_SUBURB (E " in err and "is seen by no training view: the best sees" in err
    assert not out.exists()
    # the whole AOI is a legal (if poor) run: the check belongs to the tiling
    assert run(capsys, "--methods", "test-plane", "--data-root", data, "--out", out)[0] == 0


def test_an_image_whose_header_claims_200000_px_is_refused_from_its_header(tiny_root, tmp_path,
                                                                          capsys):
    """A GeoTIFF whose header says 200,000 x 200,000 px (sparse: no block written) in place of
    an 80 px view: `data verify` and `bench run` name it in one line without reading it
    (reading it would allocate 112 GiB)."""
    import rasterio

    data = _no_truth_copy(tiny_root, tmp_path / "data")
    img = sorted((data / "images" / "SYN_SUBURB").glob("*.tif"))[0]
    img.unlink()
    with rasterio.open(img, "w", driver="GTiff", width=200_000, height=200_000, count=3,
                       dtype="uint8", tiled=True, blockxsize=1024, blockysize=1024,
                       sparse_ok=True, BIGTIFF="YES") as ds:
        ds.update_tags(note="no pixel written")
    assert img.stat().st_size < 2 * 2**20
    t0 = time.perf_counter()
    code = main(["data", "verify", "--data-root", str(data)])
    out = capsys.readouterr().out
    assert code == 1 and f"{img}: size 200000x200000 differs from " in out
    for extra in ([], TILES):
        code, _, err = run(capsys, "--methods", "test-plane", "--data-root", data, "--out",
                           tmp_path / "runs", *extra)
        assert code == 2 and err.count("\n") == 1, err
        assert f"error: {img}: size 200000x200000 differs from {img.stem}.json's width x " \
               "height" in err
    assert time.perf_counter() - t0 < 60
    assert records.load_records(tmp_path / "runs") == []


def test_a_tiled_run_reads_only_the_windows_it_needs(tiny_root, tmp_path, capsys, monkeypatch):
    """With the read limit below one whole image and above every tile's window, the whole AOI
    is refused in one line, `data verify` checks the images from their headers, and the tiled
    run goes through."""
    from bench.dataset import IMAGE_READ_LIMIT_ENV, read_aoi, read_bytes
    from bench.tile_jobs import aoi_layouts
    from bench.tile_scene import view_crops
    from bench.tiling import Tiling

    data = _no_truth_copy(tiny_root, tmp_path / "data")
    shutil.copytree(tiny_root / "truth" / "SYN_SUBURB", data / "truth" / "SYN_SUBURB")
    geometry = read_aoi(data, "SYN_SUBURB", pixels=False)
    whole = min(read_bytes(v.camera.width, v.camera.height) for v in geometry.views)
    layout = aoi_layouts(Tiling(16.0, 4.0), True, {"SYN_SUBURB": (data, "SYN_SUBURB")})[
        "SYN_SUBURB"]
    window = max(read_bytes(*c.window[2:]) for t in layout.tiles
                 for c in view_crops(geometry, t.grid(geometry.grid)) if c.window)
    assert window < whole
    monkeypatch.setenv(IMAGE_READ_LIMIT_ENV, repr((window + whole) / 2 / 2**30))
    common = ["--methods", "test-plane", "--data-root", data, "--out", tmp_path / "runs"]
    code, _, err = run(capsys, *common)
    assert code == 2 and err.count("\n") == 1 and "over the read limit of" in err, err
    assert "a tiled run (bench run --tile-size) reads only the windows its tiles need" in err
    assert main(["data", "verify", "--data-root", str(data)]) == 0
    verify = capsys.readouterr().out
    assert verify.count("checked from its header only") == len(geometry.views)
    code, _, err = run(capsys, *common, *TILES)
    assert code == 0, err
    (r,) = records.load_records(tmp_path / "runs")
    assert r.record["status"] == "ok" and r.record["metrics"]["mae"] > 0
    monkeypatch.setenv(IMAGE_READ_LIMIT_ENV, "lots")
    code, _, err = run(capsys, *common, "--force")
    assert code == 2 and f"{IMAGE_READ_LIMIT_ENV}='lots': expected a number of GiB > 0" in err


def test_a_presets_default_tiling_tiles_larger_aois_only(tiny_root, tmp_path, capsys,
                                                          monkeypatch):
    """The mechanism of the presets' defaults (bench.tiling.PRESET_TILING): a preset's tiling
    tiles the AOIs larger than one tile without --tile-size, an AOI that fits in one tile
    runs whole (no error, unlike an explicit --tile-size), --whole-aoi trains whole, and a
    preset without an entry trains whole."""
    from bench import tiling

    monkeypatch.setitem(tiling.PRESET_TILING, "tiny", tiling.Tiling(16.0, 4.0))
    common = ["--methods", "test-plane", "--aois", "SYN_SUBURB", "--data-root", tiny_root,
              "--dry-run"]
    code, out, err = run(capsys, *common, "--preset", "tiny", "--out", tmp_path / "a")
    assert code == 0 and "10 job(s) (9 of them tiles of 1 tiled run(s))" in err
    assert out.count(".tiles/r0") == 9
    code, out, err = run(capsys, *common, "--preset", "tiny", "--whole-aoi", "--out",
                         tmp_path / "b")
    assert code == 0 and "1 job(s): 1 to run" in err and ".tiles/" not in out
    code, out, err = run(capsys, *common, "--preset", "cpu", "--out", tmp_path / "c")
    assert code == 0 and "1 job(s): 1 to run" in err
    monkeypatch.setitem(tiling.PRESET_TILING, "tiny", tiling.Tiling(40.0, 4.0))
    code, out, err = run(capsys, *common, "--preset", "tiny", "--out", tmp_path / "d")
    assert code == 0 and "1 job(s): 1 to run" in err and ".tiles/" not in out
    # and a preset's tiling yields to an accuracy curve, which needs the whole AOI
    monkeypatch.setitem(tiling.PRESET_TILING, "tiny", tiling.Tiling(16.0, 4.0))
    code, out, err = run(capsys, *common, "--preset", "tiny", "--curve-every", "2", "--out",
                         tmp_path / "e")
    assert code == 0 and "1 job(s): 1 to run" in err


def test_a_tile_reuses_the_same_tile_of_its_source_run(tiny_root, tmp_path, capsys):
    common = ["--aois", AOI, "--data-root", tiny_root, "--out", tmp_path, *TILES]
    assert run(capsys, "--methods", "test-plane", *common)[0] == 0
    assert run(capsys, "--methods", "test-reuse", *common)[0] == 0
    by_method = {r.record["method"]: r for r in records.load_records(tmp_path)}
    src, reuse = by_method["test-plane"], by_method["test-reuse"]
    src_tiles, reuse_tiles = tile_records(src.folder), tile_records(reuse.folder)
    assert list(src_tiles) == list(reuse_tiles)
    for name, rec in reuse_tiles.items():
        used = Path(rec["reused_checkpoint"]["run"])
        assert used == (src.folder.parent / f"{src.folder.name}.tiles" / name).resolve()
        assert rec["steps"] == 0 and rec["tile"]["window"] == src_tiles[name]["tile"]["window"]
    np.testing.assert_array_equal(read_raster(reuse.folder / "dsm.tif").data,
                                  read_raster(src.folder / "dsm.tif").data)
    # a whole-AOI reuse run finds no whole source run: the tiles are not it
    assert run(capsys, "--methods", "test-reuse", "--aois", AOI, "--data-root", tiny_root,
               "--out", tmp_path)[0] == 0
    whole = [r for r in records.load_records(tmp_path)
             if r.record["method"] == "test-reuse" and not r.record.get("tiling")]
    assert whole[0].record["reused_checkpoint"] is None and whole[0].record["steps"] == 6
