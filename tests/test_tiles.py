"""Tiles of an AOI (bench/tiling.py, bench/tile_scene.py) and their mosaic (bench/mosaic.py):
the layout covers the grid with exact overlaps, a cropped camera (affine and RPC) maps a ground
point to the full view's pixel minus the crop's corner, the crops' pixels are the full image's
(sliced or read by window), the blend is a partition of unity whose weights fall to zero at
interior tile edges, and the seam metric scores the band around those edges."""
import numpy as np
import pytest

from bench.dataset import read_aoi
from bench.mosaic import Blend, interior_edges, seam_band, tile_weights
from bench.tile_scene import (MIN_VIEW_SHARE, TileError, check_tile, tile_scene, view_crops)
from bench.tiling import (PRESET_TILING, Tile, Tiling, TilingError, cut,
                          requested_tiling, spans)
from methods.scene import DSMGrid

AOI = "SYN_HILLSIDE"


@pytest.fixture(scope="module")
def scene(tiny_root):
    return read_aoi(tiny_root, AOI)


@pytest.fixture(scope="module")
def layout(scene):
    return cut(scene.grid, Tiling(16.0, 4.0))


# ---------------------------------------------------------------------------- layout
@pytest.mark.parametrize("n, size, overlap", [(64, 32, 8), (65, 32, 8), (100, 30, 0),
                                              (33, 32, 8), (500, 144, 16), (57, 20, 9)])
def test_spans_cover_the_axis_with_exact_overlaps(n, size, overlap):
    s = spans(n, size, overlap)
    assert s[0][0] == 0 and s[-1][0] + s[-1][1] == n
    lengths = [ln for _, ln in s]
    assert max(lengths) <= size and max(lengths) - min(lengths) <= 1
    for (a, la), (b, _) in zip(s, s[1:]):
        assert a + la - b == overlap  # each neighbour overlaps by exactly the overlap
    # no fewer tiles would do: k - 1 tiles of `size` cells cannot cover the axis
    k = len(s)
    assert (k - 1) * size - (k - 2) * overlap < n


def test_an_axis_no_longer_than_a_tile_is_one_tile():
    assert spans(20, 32, 8) == ((0, 20),)
    assert spans(32, 32, 8) == ((0, 32),)


def test_layout_of_the_tiny_grid(scene, layout):
    assert scene.grid.shape == (64, 64) and scene.grid.gsd == 0.5
    assert layout.size_cells == 32 and layout.overlap_cells == 8
    assert layout.row_spans == layout.col_spans == ((0, 27), (19, 27), (38, 26))
    assert [t.name for t in layout.tiles[:4]] == ["r00c00", "r00c01", "r00c02", "r01c00"]
    t = layout.tile("r01c02")
    g = t.grid(scene.grid)
    a, _, c, _, e, f = scene.grid.transform
    assert (g.height, g.width) == (27, 26)
    assert g.transform == (a, 0.0, c + 38 * a, 0.0, e, f + 19 * e)


def test_tile_seeds_derive_from_the_job_seed(layout):
    seeds = [t.seed(0) for t in layout.tiles]
    assert len(set(seeds)) == len(seeds)  # every tile its own stream
    assert seeds == [t.seed(0) for t in layout.tiles]  # and always the same one
    assert seeds != [t.seed(1) for t in layout.tiles]
    assert all(0 <= s < 2**31 for s in seeds)


def test_requested_tiling_and_its_errors():
    assert requested_tiling(None, None, False, "cpu") == (PRESET_TILING.get("cpu"), False)
    assert requested_tiling(72.0, None, False, "cpu") == (Tiling(72.0, 9.0), True)
    assert requested_tiling(72.0, 8.0, False, "paper") == (Tiling(72.0, 8.0), True)
    assert requested_tiling(None, None, True, "cpu") == (None, False)
    for args, msg in [((10.0, 5.0, False), "must be more than twice --tile-overlap 5"),
                      ((0.0, None, False), "--tile-size 0: must be > 0"),
                      ((10.0, -1.0, False), "--tile-overlap -1: must be >= 0"),
                      ((None, 4.0, False), "--tile-overlap needs --tile-size"),
                      ((10.0, None, True), "--whole-aoi trains whole AOIs")]:
        with pytest.raises(TilingError, match=msg):
            requested_tiling(*args, "cpu")


# ---------------------------------------------------------------------------- a tile's scene
def test_cropped_cameras_map_ground_points_exactly(scene, layout):
    """A ground point in the tile lands on the full view's pixel minus the crop's corner,
    through the cropped affine camera (in the tile's own frame) and through the shifted RPC."""
    from bench.rpc import project, rpc_from_dict, utm_to_lonlat
    from rasterio.crs import CRS

    tile = layout.tile("r01c02")
    ts = tile_scene(scene, tile)
    assert ts.frame.scale < scene.frame.scale  # a frame of its own, not the AOI's
    assert not np.allclose(ts.frame.center, scene.frame.center)
    left, bottom, right, top = ts.grid.bounds
    rng = np.random.default_rng(3)
    pts = np.stack([rng.uniform(left, right, 25), rng.uniform(bottom, top, 25),
                    rng.uniform(scene.min_alt, scene.max_alt, 25)], axis=1)
    crs = CRS.from_user_input(scene.grid.crs)
    lon, lat = utm_to_lonlat(crs, pts[:, 0], pts[:, 1])
    full = {v.name: v for v in scene.views}
    assert len(ts.views) == len(scene.views)
    for v in ts.views:
        x0, y0, w, h = ts.info["crops"][v.name]
        assert (v.camera.width, v.camera.height) == (w, h) and v.image.shape == (h, w, 3)
        f = full[v.name]
        want = f.camera.to_pixels(f.camera.project(scene.frame.to_world(pts))) - [x0, y0]
        got = v.camera.to_pixels(v.camera.project(ts.frame.to_world(pts)))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        # the altitude row stays (0, 0, s) in the tile's frame (the fit's, rescaled)
        np.testing.assert_allclose(v.camera.A[2], f.camera.A[2] * ts.frame.scale
                                   / scene.frame.scale, rtol=1e-12, atol=1e-12)
        assert v.camera.A[2, 2] == pytest.approx(ts.frame.scale, rel=1e-9)
        fx, fy = project(rpc_from_dict(f.rpc), lon, lat, pts[:, 2])
        cx, cy = project(rpc_from_dict(v.rpc), lon, lat, pts[:, 2])
        np.testing.assert_allclose(cx, fx - x0, rtol=0, atol=1e-6)
        np.testing.assert_allclose(cy, fy - y0, rtol=0, atol=1e-6)
        assert (v.rpc["col_offset"], v.rpc["row_offset"]) == \
            (f.rpc["col_offset"] - x0, f.rpc["row_offset"] - y0)
        assert v.rpc["col_num"] == f.rpc["col_num"]
        # everything else of the view is the full view's
        assert (v.sun_elevation, v.sun_azimuth, v.acquisition_date, v.split) == \
            (f.sun_elevation, f.sun_azimuth, f.acquisition_date, f.split)
        np.testing.assert_array_equal(v.sun_dir, f.sun_dir)
        np.testing.assert_array_equal(v.image, f.image[y0:y0 + h, x0:x0 + w])
    crops = list(ts.info["crops"].values())
    assert any(c[0] > 0 for c in crops) and any(c[1] > 0 for c in crops)  # real shifts
    assert ts.truth is None and ts.grid == tile.grid(scene.grid)
    assert (ts.min_alt, ts.max_alt) == (scene.min_alt, scene.max_alt)


def test_crop_holds_the_tiles_box_where_the_image_does(scene, layout):
    """A view whose image holds the tile's whole projected box (share 1) has it all in its
    crop too; a border tile's box leaves some images (share < 1), clipped to the image."""
    from bench.tile_scene import box_corners

    for name in ("r01c01", "r02c00"):
        ts = tile_scene(scene, layout.tile(name))
        shares = {c.view: c.share for c in view_crops(scene, ts.grid)}
        corners = box_corners(ts.grid, scene.min_alt, scene.max_alt)
        for v in ts.views:
            xy = v.camera.to_pixels(v.camera.project(ts.frame.to_world(corners)))
            inside = (xy.min() >= 0.0 and (xy[:, 0] <= v.camera.width).all()
                      and (xy[:, 1] <= v.camera.height).all())
            assert inside == (shares[v.name] == 1.0), (name, v.name, shares[v.name])
        if name == "r01c01":
            assert min(shares.values()) == 1.0
        else:
            assert min(shares.values()) < 1.0


def test_windows_read_from_the_files_equal_the_full_images(tiny_root, scene, layout):
    geometry = read_aoi(tiny_root, AOI, pixels=False)
    assert all(v.image.size == 0 for v in geometry.views)
    tile = layout.tile("r01c01")
    a, b = tile_scene(scene, tile), tile_scene(geometry, tile)
    assert [v.name for v in a.views] == [v.name for v in b.views]
    for va, vb in zip(a.views, b.views):
        np.testing.assert_array_equal(va.image, vb.image)
        np.testing.assert_array_equal(va.camera.A, vb.camera.A)


def _straddling(scene):
    """A 16 m grid moved east over the views' edge until some views see too little of it."""
    g = scene.grid
    a, b, c, d, e, f = g.transform
    for dx in np.arange(0.0, 30.0, 0.5):  # from the AOI's last 16 m eastwards
        grid = DSMGrid(g.crs, (a, b, c + 16.0 + dx, d, e, f), 32, 32)
        crops = view_crops(scene, grid)
        kept = [cr for cr in crops if cr.window is not None]
        if 0 < len(kept) < len(crops):
            return grid, crops
    raise AssertionError("no position where only some views see the grid")


def test_a_view_that_sees_too_little_is_left_out(scene):
    import dataclasses

    grid, crops = _straddling(scene)
    for cr in crops:
        assert (cr.window is None) == (cr.share < MIN_VIEW_SHARE)
    assert any(cr.window is None and cr.share > 0 for cr in crops)  # sees some, too little
    tile = Tile("r00c00", 0, 0, 0, 0, 32, 32)
    ts = tile_scene(dataclasses.replace(scene, grid=grid), tile)
    assert [v.name for v in ts.views] == [cr.view for cr in crops if cr.window is not None]
    assert all(ts.info["crops"][cr.view] is None for cr in crops if cr.window is None)


def test_a_tile_that_no_training_view_sees_is_refused(scene):
    import dataclasses

    g = scene.grid
    a, b, c, d, e, f = g.transform
    far = dataclasses.replace(scene, grid=DSMGrid(g.crs, (a, b, c + 500.0, d, e, f), 32, 32))
    tile = Tile("r00c00", 0, 0, 0, 0, 32, 32)
    with pytest.raises(TileError, match="tile r00c00 of AOI SYN_HILLSIDE .* is seen by no "
                                        "training view: the best sees 0 %"):
        check_tile(far, tile, view_crops(far, far.grid))
    with pytest.raises(TileError):
        tile_scene(far, tile)


# ---------------------------------------------------------------------------- the mosaic
def test_weights_sum_to_one_and_fall_to_zero_at_interior_edges(layout):
    total = np.zeros(layout.shape)
    for t in layout.tiles:
        total[t.row0:t.row0 + t.rows, t.col0:t.col0 + t.cols] += tile_weights(layout, t)
    np.testing.assert_allclose(total, 1.0, rtol=0, atol=1e-12)
    o = layout.overlap_cells
    w = tile_weights(layout, layout.tile("r01c01"))  # neighbours on all four sides
    np.testing.assert_allclose(w[13, :o], (np.arange(o) + 0.5) / o)
    np.testing.assert_allclose(w[13, -o:], (o - np.arange(o) - 0.5) / o)
    assert w[13, o:-o].min() == 1.0
    corner = tile_weights(layout, layout.tile("r00c00"))  # the AOI's border keeps weight 1
    assert corner[0, 0] == 1.0 and corner[0, -1] == pytest.approx(0.5 / o)


def test_blend_of_disagreeing_tiles_crossfades_across_the_overlap():
    g = DSMGrid("EPSG:32617", (0.5, 0.0, 0.0, 0.0, -0.5, 0.0), 10, 40)
    lay = cut(g, Tiling(12.0, 4.0))  # 24-cell tiles, 8 cells of overlap, one tile row
    assert lay.col_spans == ((0, 24), (16, 24)) and lay.row_spans == ((0, 10),)
    blend = Blend(lay)
    for t, value in zip(lay.tiles, (10.0, 20.0)):
        blend.add(t, np.full((t.rows, t.cols), value))
    out = blend.result()
    ramp = (np.arange(8) + 0.5) / 8  # the right tile's weight across the overlap
    np.testing.assert_allclose(out[4, 16:24], 10.0 * (1 - ramp) + 20.0 * ramp, rtol=1e-6)
    assert (out[:, :16] == 10.0).all() and (out[:, 24:] == 20.0).all()


def test_blend_skips_nan_and_agreeing_tiles_give_their_value_exactly(layout):
    rng = np.random.default_rng(0)
    field = rng.normal(30.0, 10.0, layout.shape).astype(np.float32)
    field[5, 5] = np.nan  # a hole of every tile that covers it
    blend = Blend(layout)
    for t in layout.tiles:
        vals = field[t.row0:t.row0 + t.rows, t.col0:t.col0 + t.cols].copy()
        if t.name == "r00c01":
            vals[:, :4] = np.nan  # a hole of one tile only, in its overlap with r00c00
        blend.add(t, vals)
    out = blend.result()
    np.testing.assert_array_equal(out, field)  # NaN where every tile has NaN, bit for bit


def test_seam_band_and_metric(layout):
    rows, cols = interior_edges(layout.row_spans, layout.col_spans)
    assert rows == cols == [19, 27, 38, 46]
    # cell centres within 3 cells of 19, 27, 38 or 46
    band = seam_band(layout.shape, layout.row_spans, layout.col_spans, 3)
    assert band[:, 16:22].all() and band[:, 24:30].all() and band[:, 35:41].all()
    assert not band[0, 15] and not band[0, 22] and not band[0, 23] and not band[0, 30]
    assert band[16].all() and not band[10, 10] and not band[0, 0]
    from metrics.analyses import seam_scores

    err = np.where(band, 2.0, -0.5)
    err[0, 0] = np.nan
    got = seam_scores(err, band)
    assert got["mae_band"] == 2.0 and got["mae_elsewhere"] == 0.5 and got["ratio"] == 4.0
    assert got["n_band"] == int(band.sum()) and got["n"] == band.size - 1
