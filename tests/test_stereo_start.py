"""The stereo start (methods/eogs/stereo_init.py, bench/stereo_prior.py, docs/stereo.md): surface
Gaussians at a planted DSM's heights, flat, coloured from the views; holes and the box outside
the grid get EOGS's fog only; every backbone method takes it through its one ``stereo`` field;
a user's DSM in another CRS lands on the right cells; the harness finds a finished `cars` run's
DSM (sha256 checked) or a GeoTIFF, and refuses the truth."""
import dataclasses
import json

import numpy as np
import pytest
import rasterio
import torch
from affine import Affine
from rasterio.warp import transform as warp_transform

from bench import records
from bench.cli import main
from bench.dataset import read_aoi
from bench.stereo_prior import dsm_on_grid
from methods import registry
from methods.eogs.cameras import scene_box
from methods.eogs.model import init_box, sh_to_rgb
from methods.eogs.stereo_init import cells_of, prior_source, with_prior_source
from methods.scene import PriorDSM

AOI = "SYN_SUBURB"
UTM = "EPSG:32617"


@pytest.fixture(scope="module")
def scene(tiny_root):
    return read_aoi(tiny_root, AOI).for_training()


def planted(scene) -> np.ndarray:
    """A ramp over the grid (min_alt + 3 m .. + 9 m from west to east) with two holes: a block
    in the middle and the whole first row."""
    g = scene.grid
    E, N = np.meshgrid(*g.cell_centers())
    left, _, right, _ = g.bounds
    dsm = (scene.min_alt + 3.0 + 6.0 * (E - left) / (right - left)).astype(np.float32)
    dsm[10:22, 12:30] = np.nan
    dsm[0, :] = np.nan
    return dsm


def started(method: str, scene, dsm, **init) -> object:
    cls = registry.get(method)
    cfg = with_prior_source(cls.default_config("tiny"), "planted")
    cfg = dataclasses.replace(cfg, device="cpu")
    if init:
        path = "init.eogs" if method.startswith("2dgs") else "init"
        node = cfg.init.eogs if path == "init.eogs" else cfg.init
        node = dataclasses.replace(node, **init)
        cfg = dataclasses.replace(cfg, init=(dataclasses.replace(cfg.init, eogs=node)
                                             if path == "init.eogs" else node))
    m = cls()
    m.setup(dataclasses.replace(scene, prior=PriorDSM(dsm, "planted")), cfg, 0)
    return m


def _utm(m, rows=slice(None)) -> np.ndarray:
    return m.scene.frame.to_utm(m.model.means[rows].detach().double().numpy())


def test_every_surface_gaussian_sits_at_the_planted_height(scene):
    dsm = planted(scene)
    m = started("eogs", scene, dsm)
    info = m.info()["stereo_start"]
    n = info["surface"]
    assert n == int(np.isfinite(dsm).sum()) and info["fog"] == len(m.model) - n > 0
    assert info["hole_share"] == pytest.approx(float(np.isnan(dsm).mean()), abs=1e-4)
    enh = _utm(m, slice(0, n))
    rows, cols = cells_of(scene.grid, enh[:, 0], enh[:, 1])
    assert (rows >= 0).all()
    # one surface Gaussian per cell with a height, at its centre and at its height
    assert len({(r, c) for r, c in zip(rows, cols)}) == n
    e_c, n_c = scene.grid.cell_centers()
    np.testing.assert_allclose(enh[:, 0], e_c[cols], atol=2e-3)
    np.testing.assert_allclose(enh[:, 1], n_c[rows], atol=2e-3)
    np.testing.assert_allclose(enh[:, 2], dsm[rows, cols], atol=2e-3)
    assert np.isfinite(dsm[rows, cols]).all()  # no surface Gaussian over a hole
    # flat and level: identity rotation, vertical scale = flatness x horizontal
    s = m.model.log_scales[:n].detach().exp().numpy() * m.scene.frame.scale
    np.testing.assert_allclose(s[:, 0], 0.5 * scene.grid.gsd, rtol=1e-5)
    np.testing.assert_allclose(s[:, 2], 0.1 * s[:, 0], rtol=1e-5)
    q = m.model.quats[:n].detach().numpy()
    assert np.all(q == np.array([1.0, 0.0, 0.0, 0.0], np.float32))
    assert np.allclose(m.model.opacities()[:n].detach().numpy(), 0.5)
    assert np.allclose(m.model.opacities()[n:].detach().numpy(), m.config.init.opacity)


def test_holes_get_fog_only_and_at_eogs_density(scene):
    """Over hole cells there are only fog Gaussians, as many as EOGS's own fog puts there;
    over cells with a height the fog is thinned to stereo_fog of that."""
    dsm = planted(scene)
    m = started("eogs", scene, dsm, stereo_fog=0.1)
    n = m.info()["stereo_start"]["surface"]
    fog = _utm(m, slice(n, None))
    rows, cols = cells_of(scene.grid, fog[:, 0], fog[:, 1])
    inside = rows >= 0
    hole = np.zeros(len(fog), bool)
    hole[inside] = np.isnan(dsm[rows[inside], cols[inside]])
    covered = inside & ~hole
    # EOGS's fog: density x the columns' volume (cell area x the initialisation box's height)
    lo, hi = init_box(*scene_box([v.camera for v in scene.views], scene.min_alt, scene.max_alt),
                      m.config.init.box_margin, m.config.init.box_about_centre)
    per_cell = m.config.init.density * scene.grid.gsd ** 2 * (hi[2] - lo[2]) * scene.frame.scale
    n_hole, n_cov = int(np.isnan(dsm).sum()), int(np.isfinite(dsm).sum())
    want_hole, want_cov = per_cell * n_hole, 0.1 * per_cell * n_cov
    assert abs(hole.sum() - want_hole) < 5 * np.sqrt(want_hole)
    assert abs(covered.sum() - want_cov) < 5 * np.sqrt(want_cov)
    # the fog over covered cells is above and below the surface, not on it
    above = fog[covered, 2] > dsm[rows[covered], cols[covered]] + 1.0
    assert 0.05 < above.mean() < 0.95
    # outside the grid (the views' footprints beyond it) the fog is EOGS's, not thinned
    outside_area = (np.prod((hi - lo)[:2]) * scene.frame.scale ** 2
                    - scene.grid.gsd ** 2 * dsm.size)
    want_out = m.config.init.density * outside_area * (hi[2] - lo[2]) * scene.frame.scale
    assert abs((~inside).sum() - want_out) < 5 * np.sqrt(want_out)


def test_the_start_takes_the_run_s_seed(scene):
    dsm = planted(scene)
    a, b = started("eogs", scene, dsm), started("eogs", scene, dsm)
    assert torch.equal(a.model.means, b.model.means)
    c = registry.get("eogs")()
    cfg = dataclasses.replace(with_prior_source(registry.get("eogs").default_config("tiny"),
                                                "planted"), device="cpu")
    c.setup(dataclasses.replace(scene, prior=PriorDSM(dsm, "planted")), cfg, 1)
    n = a.info()["stereo_start"]["surface"]
    assert torch.equal(a.model.means[:n], c.model.means[:n])  # the surface has no draw
    assert not torch.equal(a.model.means[n:n + 100], c.model.means[n:n + 100])


def test_colours_are_the_views_median(scene):
    """Each view painted one grey: a surface Gaussian's colour is the median over the views
    that see it (all of them here)."""
    greys = np.linspace(0.1, 0.7, len(scene.train_views))
    views = [dataclasses.replace(v, image=np.full_like(v.image, g))
             for v, g in zip(scene.train_views, greys)]
    flat = dataclasses.replace(scene, views=tuple(views) + scene.test_views)
    dsm = np.full(scene.grid.shape, 0.5 * (scene.min_alt + scene.max_alt), np.float32)
    m = started("eogs", flat, dsm)
    n = m.info()["stereo_start"]["surface"]
    rgb = sh_to_rgb(m.model.params["f_dc"][:n].detach()).numpy()
    xw = m.model.means[:n].detach().double().numpy()
    seen = []
    for v in views:  # a view holds a point whose pixel position lies between pixel centres
        xy = v.camera.to_pixels(v.camera.project(xw))
        seen.append((xy[:, 0] >= 0.5) & (xy[:, 0] <= v.camera.width - 0.5)
                    & (xy[:, 1] >= 0.5) & (xy[:, 1] <= v.camera.height - 0.5))
    seen = np.stack(seen, axis=1)
    assert seen.all(axis=1).mean() > 0.9 and not seen.all()  # some edge points: fewer views
    want = np.array([np.median(greys[k]) for k in seen])
    np.testing.assert_allclose(rgb, np.repeat(want[:, None], 3, axis=1), atol=1e-5)
    # EOGS's fog keeps EOGS's colour
    np.testing.assert_allclose(sh_to_rgb(m.model.params["f_dc"][n:].detach()).numpy(),
                               m.config.init.colour, atol=1e-5)


def test_stride_thins_the_surface(scene):
    dsm = planted(scene)
    m = started("eogs", scene, dsm, stereo_stride=2)
    n = m.info()["stereo_start"]["surface"]
    assert n == int(np.isfinite(dsm[::2, ::2]).sum())
    s = m.model.log_scales[:n].detach().exp().numpy() * m.scene.frame.scale
    np.testing.assert_allclose(s[:, 0], 0.5 * 2 * scene.grid.gsd, rtol=1e-5)


@pytest.mark.parametrize("method", ["hlcgs", "3dgs", "2dgs"])
def test_every_backbone_method_takes_the_start(scene, method):
    dsm = planted(scene)
    m = started(method, scene, dsm)
    n = m.info()["stereo_start"]["surface"]
    assert n == int(np.isfinite(dsm).sum()) and m.n_initial == len(m.model)
    enh = _utm(m, slice(0, n))
    rows, cols = cells_of(scene.grid, enh[:, 0], enh[:, 1])
    np.testing.assert_allclose(enh[:, 2], dsm[rows, cols], atol=2e-3)
    if method == "2dgs":  # surfels: flat, facing up; the fog's rotations random, as 2DGS's
        q = m.model.quats.detach().numpy()
        assert np.all(q[:n] == np.array([1.0, 0.0, 0.0, 0.0], np.float32))
        assert not np.allclose(q[n:, 1:], 0.0)
        assert m.model.log_scales.shape[1] == 2


def test_the_stereo_variants_ask_for_cars_the_plain_methods_for_nothing():
    for name in ("eogs-stereo", "hlcgs-stereo", "2dgs-stereo"):
        cls = registry.get(name)
        assert cls.prior_source(cls.default_config("cpu")) == "cars"
    for name in ("eogs", "hlcgs", "2dgs", "3dgs", "cars"):
        cls = registry.get(name)
        assert cls.prior_source(cls.default_config("cpu")) == ""
    cfg = registry.get("2dgs").default_config("tiny")
    assert prior_source(with_prior_source(cfg, "x.tif")) == "x.tif"
    assert cfg.init.eogs.stereo == ""


def test_asking_without_a_prior_is_one_line(scene):
    cls = registry.get("eogs-stereo")
    cfg = dataclasses.replace(cls.default_config("tiny"), device="cpu")
    with pytest.raises(ValueError, match=r"init.stereo='cars' asks for a stereo start, but "
                                         r"scene .* carries no prior DSM"):
        cls().setup(scene, cfg, 0)


# ---------------------------------------------------------------------------- a user's DSM
def _plane(E, N):
    return 10.0 + 0.3 * (E - 500000.0 - 3000.0) - 0.2 * (N - 4000000.0)


def write_lonlat_dsm(path, scene, hole_box=None, nodata=-9999.0) -> None:
    """A DSM in EPSG:4326 (lon / lat) over the AOI grid plus a margin, whose height at each
    pixel centre is _plane of its UTM position; ``hole_box`` (UTM left, bottom, right, top)
    written as nodata."""
    left, bottom, right, top = scene.grid.bounds
    lon, lat = warp_transform(UTM, "EPSG:4326", [left - 8, right + 8], [bottom - 8, top + 8])
    res = 2.5e-6  # degrees, about 0.2-0.3 m
    w = int(np.ceil((lon[1] - lon[0]) / res))
    h = int(np.ceil((lat[1] - lat[0]) / res))
    lons = lon[0] + (np.arange(w) + 0.5) * res
    lats = lat[1] - (np.arange(h) + 0.5) * res
    LON, LAT = np.meshgrid(lons, lats)
    E, N = warp_transform("EPSG:4326", UTM, LON.ravel().tolist(), LAT.ravel().tolist())
    E, N = np.asarray(E).reshape(h, w), np.asarray(N).reshape(h, w)
    dsm = _plane(E, N).astype(np.float32)
    if hole_box is not None:
        l, b, r, t = hole_box
        dsm[(E > l) & (E < r) & (N > b) & (N < t)] = nodata
    with rasterio.open(path, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32",
                       crs="EPSG:4326", transform=Affine(res, 0.0, lon[0], 0.0, -res, lat[1]),
                       nodata=nodata) as ds:
        ds.write(dsm, 1)


def test_a_user_dsm_in_another_crs_lands_on_the_right_cells(scene, tmp_path):
    left, bottom, right, top = scene.grid.bounds
    hole = (left + 4, bottom + 4, left + 12, bottom + 10)
    path = tmp_path / "dsm_lonlat.tif"
    write_lonlat_dsm(path, scene, hole)
    got = dsm_on_grid(path, scene.grid)
    E, N = np.meshgrid(*scene.grid.cell_centers())
    want = _plane(E, N)
    # a cell whose bilinear support touches the hole is NaN; the others are the plane
    in_hole = (E > hole[0] + 0.5) & (E < hole[2] - 0.5) & (N > hole[1] + 0.5) & (N < hole[3] - 0.5)
    assert np.isnan(got[in_hole]).all()
    far = ~((E > hole[0] - 1) & (E < hole[2] + 1) & (N > hole[1] - 1) & (N < hole[3] + 1))
    assert np.isfinite(got[far]).all()
    np.testing.assert_allclose(got[far], want[far], atol=0.02)
    # a cell off by one column would be 0.15 m off (0.3 m/m x 0.5 m): the test sees it
    assert np.abs(np.roll(want, 1, axis=1) - want)[:, 1:].min() > 0.1


# ---------------------------------------------------------------------------- the harness
def _run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out + out.err


def _base(tiny_root, tmp_path):
    return ["run", "--aois", AOI, "--data-root", str(tiny_root), "--preset", "tiny",
            "--out", str(tmp_path / "runs"), "--threads", "1",
            "--set", "schedule.iterations=3"]


def test_bench_run_from_a_user_dsm(scene, tiny_root, tmp_path, capsys):
    path = tmp_path / "dsm_lonlat.tif"
    write_lonlat_dsm(path, scene)
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs,3dgs", "--set",
                                                    f"stereo={path}"], capsys)
    assert code == 0, text
    recs = {r.record["method"]: r.record for r in records.load_records(tmp_path / "runs")}
    for method, rec in recs.items():
        start = rec["stereo_start"]
        assert start["source"] == "file" and start["path"] == str(path.resolve())
        from metrics.truth import file_digest

        assert start["sha256"] == file_digest(path) and start["hole_share"] == 0.0
        assert rec["method_info"]["stereo_start"]["surface"] == scene.grid.height * \
            scene.grid.width
    # the file's sha256 is in the run hash: the plain run is another run folder, and so is a
    # start from another file
    assert main(_base(tiny_root, tmp_path) + ["--methods", "eogs", "--dry-run"]) == 0
    plain = capsys.readouterr().out.strip().split("\t")[4]
    write_lonlat_dsm(path, scene, hole_box=(0, 0, 1e9, 1e9 + 1))  # same path, other bytes
    assert main(_base(tiny_root, tmp_path) + ["--methods", "eogs", "--set", f"stereo={path}",
                                              "--dry-run"]) == 0
    other = capsys.readouterr().out.strip().split("\t")
    assert other[0] == "run" and other[4] != plain
    assert recs["eogs"]["run_hash"][:8] not in (plain, other[4])


def test_bench_run_refuses_the_truth_and_a_missing_file(tiny_root, tmp_path, capsys):
    truth = tiny_root / "truth" / AOI / f"{AOI}_DSM.tif"
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs", "--set",
                                                    f"stereo={truth}", "--dry-run"], capsys)
    assert code == 2 and "is the AOI's truth" in text and "never takes the truth" in text
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs", "--set",
                                                    f"stereo={tmp_path / 'no.tif'}"], capsys)
    assert code == 2 and "no.tif: file not found" in text
    assert not (tmp_path / "runs" / AOI).exists()


def test_eogs_stereo_without_a_cars_run_is_refused_before_work(tiny_root, tmp_path, capsys):
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs-stereo"], capsys)
    assert code == 2
    assert "needs a finished cars run" in text and "add cars to --methods" in text
    assert not (tmp_path / "runs" / AOI).exists()


def test_eogs_stereo_starts_from_the_cars_run_and_checks_its_sha256(scene, tiny_root, tmp_path,
                                                                    capsys, monkeypatch):
    from test_cars import PLANE_CARS, _fake_cars

    from methods.cars import pipeline as cp

    fake = _fake_cars(tmp_path, PLANE_CARS)
    left, bottom, right, top = scene.grid.bounds
    monkeypatch.setenv(cp.ENV_VAR, str(fake))
    monkeypatch.setenv("FAKE_CARS_RECORD", str(tmp_path / "fake.json"))
    monkeypatch.setenv("FAKE_CARS_ORIGIN", f"{left - 5},{top + 5}")
    # eogs-stereo is named first: the cars job still runs first
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs-stereo,cars"], capsys)
    assert code == 0, text
    recs = {r.record["method"]: r for r in records.load_records(tmp_path / "runs")}
    cars, stereo = recs["cars"], recs["eogs-stereo"]
    start = stereo.record["stereo_start"]
    assert start["source"] == "cars" and start["run"] == str(cars.folder.resolve())
    assert start["sha256"] == cars.record["outputs"]["dsm.tif"]
    assert stereo.record["method_info"]["stereo_start"]["surface"] > 0
    # the stereo run's surface is the cars DSM (the fake's plane)
    assert stereo.record["started"] >= cars.record["finished"]
    # a replaced cars DSM is refused with one line, and the job fails alone
    with rasterio.open(cars.folder / "dsm.tif", "r+") as ds:
        ds.write(ds.read(1) + 1.0, 1)
    code, text = _run(_base(tiny_root, tmp_path) + ["--methods", "eogs-stereo", "--force"],
                      capsys)
    assert code == 1
    (failed,) = [r for r in records.load_records(tmp_path / "runs")
                 if r.record["method"] == "eogs-stereo"]
    msg = failed.record["error"]["message"]
    assert "dsm.tif" in msg and "its record lists" in msg and "\n" not in msg


def test_cars_jobs_come_first_and_are_the_stereo_jobs_dependencies(tiny_root):
    from bench.executors import dependencies
    from bench.jobs import expand_jobs

    jobs = expand_jobs(["hlcgs-stereo", "eogs", "cars"], [AOI], [0, 1], "tiny", [], tiny_root)
    assert [j.method for j in jobs] == ["cars", "cars", "hlcgs-stereo", "hlcgs-stereo",
                                        "eogs", "eogs"]
    deps = dependencies(jobs)
    cars = [j for j in jobs if j.method == "cars"]
    for j in jobs:
        if j.method == "hlcgs-stereo":
            assert deps[id(j)] == cars  # either seed's cars run may serve (CARS has no seed)
        else:
            assert id(j) not in deps
