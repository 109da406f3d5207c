"""Synthetic AOIs: layout, determinism, exact camera round trip, splits and masks."""
import hashlib
import json

import numpy as np
import pytest

from bench.dataset import list_aois, read_aoi
from bench.synthetic import BUILTIN_AOIS, generate
from bench.synthetic.layout import CLS_BUILDING, CLS_TREE, CLS_WATER


def test_layout_and_listing(tiny_root):
    assert list_aois(tiny_root) == sorted(BUILTIN_AOIS)
    for aoi in BUILTIN_AOIS:
        for p in (f"truth/{aoi}/{aoi}_DSM.tif", f"truth/{aoi}/{aoi}_CLS.tif",
                  f"truth/{aoi}/{aoi}_DSM.txt", f"rpcs/{aoi}/train.txt", f"rpcs/{aoi}/test.txt"):
            assert (tiny_root / p).exists(), p
        meta = json.loads(next((tiny_root / "rpcs" / aoi).glob("*.json")).read_text())
        assert isinstance(meta["sun_elevation"], str) and isinstance(meta["sun_azimuth"], str)
        assert 35 <= float(meta["sun_elevation"]) <= 70
        assert len(meta["rpc"]["col_num"]) == 20


@pytest.mark.parametrize("aoi", BUILTIN_AOIS)
def test_truth_surface_reprojects_through_fitted_cameras(tiny_root, aoi):
    scene = read_aoi(tiny_root, aoi)
    E, N = scene.grid.cell_centers()
    EE, NN = np.meshgrid(E, N)
    pts = np.stack([EE.ravel(), NN.ravel(), scene.truth.dsm.ravel().astype(np.float64)], axis=1)
    for view in scene.views:
        meta = json.loads((tiny_root / "rpcs" / aoi / f"{view.name}.json").read_text())
        P, t = np.array(meta["synthetic"]["P"]), np.array(meta["synthetic"]["t"])
        seen = pts @ P.T + t  # where the generator's camera saw each surface point
        fitted = view.camera.to_pixels(view.camera.project(scene.frame.to_world(pts)))
        assert np.abs(fitted - seen).max() <= 0.05
        assert view.fit_residual_px < 0.01


def test_scene_contents(tiny_root):
    scene = read_aoi(tiny_root, "SYN_HILLSIDE")
    train, test = scene.train_views, scene.test_views
    assert len(test) >= 2 and len(train) + len(test) == len(scene.views) == 8
    assert not {v.name for v in train} & {v.name for v in test}
    img = scene.views[0].image
    assert img.dtype == np.float32 and img.shape[2] == 3 and 0 <= img.min() and img.max() <= 1
    assert img.std() > 0.05  # textured, not blank
    truth = scene.truth
    assert np.isfinite(truth.dsm).all()
    np.testing.assert_array_equal(truth.water, truth.cls == CLS_WATER)
    np.testing.assert_array_equal(truth.forest, truth.cls == CLS_TREE)
    assert truth.water.any() and truth.forest.any() and (truth.cls == CLS_BUILDING).any()
    # bounds come from the generator's camera metadata and contain the surface
    assert scene.min_alt < truth.dsm.min() and scene.max_alt > truth.dsm.max()
    assert scene.grid.shape == truth.dsm.shape == (64, 64) and scene.grid.gsd == 0.5
    for v in scene.views:
        np.testing.assert_allclose(np.linalg.norm(v.sun_dir), 1.0)
        assert 5 <= np.degrees(np.arccos(v.sun_dir[2])) <= 55


def test_for_training_drops_truth(tiny_root):
    scene = read_aoi(tiny_root, "SYN_SUBURB")
    assert scene.truth is not None
    assert scene.for_training().truth is None


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_deterministic_per_seed(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(a, ["SYN_SUBURB"], "tiny", seed=5)
    generate(b, ["SYN_SUBURB"], "tiny", seed=5)
    generate(c, ["SYN_SUBURB"], "tiny", seed=6)
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)
    assert not [p for p in a.iterdir() if p.name.startswith(".synth-")]  # no temp left


def test_unknown_names(tmp_path):
    with pytest.raises(KeyError, match="SYN_SUBURB"):
        generate(tmp_path, ["SYN_NOPE"], "tiny")
    with pytest.raises(KeyError, match="small"):
        generate(tmp_path, ["SYN_SUBURB"], "huge")


def test_nonlinear_cameras_exact_rpc_inexact_affine(tmp_path):
    """With a mild bend the RPC still reproduces the generator's camera exactly, while the affine
    fit shows the expected residual (the bend moves edge columns by bend * H / 4 px)."""
    from bench import rpc as rpcmod
    from bench.synthetic.camera import SynthCamera

    generate(tmp_path, ["SYN_SUBURB"], "tiny", seed=1, bend=0.05)
    with pytest.warns(UserWarning, match="fit residual"):
        scene = read_aoi(tmp_path, "SYN_SUBURB")
    for view in scene.views:
        meta = json.loads((tmp_path / "rpcs" / "SYN_SUBURB" / f"{view.name}.json").read_text())
        syn = meta["synthetic"]
        cam = SynthCamera(np.array(syn["P"]), np.array(syn["t"]), meta["width"], meta["height"],
                          syn["bend"])
        rpc = rpcmod.rpc_from_dict(meta["rpc"])
        E = np.array([431000.0, 431010.0, 430990.0])
        N = np.array([3358000.0, 3357995.0, 3358012.0])
        h = np.array([12.0, 20.0, 15.0])
        lon, lat = rpcmod.utm_to_lonlat(rpcmod.utm_crs_for(-81.7, 30.3), E, N)
        x, y = rpcmod.project(rpc, lon, lat, h)
        xg, yg = cam.project(E, N, h)
        assert np.abs(x - xg).max() < 1e-3 and np.abs(y - yg).max() < 1e-3
        assert 0.1 < view.fit_residual_px < 0.05 * meta["height"] / 4


def test_existing_aois_keep_their_index_seeds():
    # generate_aoi seeds each AOI with its index in BUILTIN_AOIS: a new AOI goes last so the
    # data of the others stays byte-identical (checked by hash when SYN_LAYERED was added)
    assert BUILTIN_AOIS[:3] == ("SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE")
    assert BUILTIN_AOIS[3] == "SYN_LAYERED"
    from bench.synthetic.layout import STYLES

    for name in BUILTIN_AOIS[:3]:  # no layering feature, so no random draw for one
        s = STYLES[name]
        assert (s.overhang_trees, s.masts, s.chimneys, s.l_shape) == (0.0, 0.0, 0.0, 0.5)


def test_layered_style_has_the_layer_mixing_configurations():
    from scipy import ndimage

    from bench.synthetic.layout import STYLES, build_world

    w = build_world(STYLES["SYN_LAYERED"], 100.0, 0.5, (0.0, 0.0), np.random.default_rng(4))
    rel = w.height - w.terrain
    bld, tree = w.cls == CLS_BUILDING, w.cls == CLS_TREE
    lab, n = ndimage.label(bld)
    sizes = np.bincount(lab.ravel())[1:]
    # masts: free-standing components of at most 3 x 3 cells, 12-25 m tall (other small
    # components are corners of roofs cut by a neighbour's lot or a crown, a few metres tall)
    thin = [k + 1 for k, s in enumerate(sizes) if s <= 9]
    assert sum(12.0 <= rel[lab == k].max() <= 25.1 for k in thin) >= 2
    # chimneys: 2-3 cell squares 1.5-4 m above the roof around them
    roof_step = rel - ndimage.grey_erosion(np.where(bld, rel, np.inf), size=(7, 7))
    assert (bld & (roof_step >= 1.5)).sum() >= 4
    # courtyards (a building around a hole) and L shapes (filling the bounding box adds cells)
    filled = ndimage.binary_fill_holes(bld)
    assert (filled & ~bld).sum() > 50
    big = [k + 1 for k, s in enumerate(sizes) if s > 100]
    boxes = ndimage.find_objects(lab)
    concave = [k for k in big if (lab[boxes[k - 1]] == k).mean() < 0.8]
    assert len(concave) >= 3
    # crowns overhanging roofs: tree cells above a building cell next to them
    higher = tree & (w.height > ndimage.grey_dilation(np.where(bld, w.height, -np.inf), size=(3, 3)))
    touching = higher & ndimage.binary_dilation(bld)
    assert touching.sum() >= 20
