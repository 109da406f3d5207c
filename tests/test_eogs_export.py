"""DSM export (docs/eogs.md 5): nadir camera over the grid, 3x3-block splat, planted Gaussians land
in the right cell with the right height, opacity and sigma_h diagnostics."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from methods.scene import DSMGrid, Scene, SceneFrame, View
from methods.eogs.config import EOGSConfig
from methods.eogs.export import NadirView, back_project, nadir_camera, splat_points
from methods.eogs.method import EOGSMethod
from methods.eogs.model import GaussianModel, rgb_to_sh

E0, N0, SCALE = 431000.0, 3358000.0, 40.0
FRAME = SceneFrame(center=np.array([E0, N0, 0.0]), scale=SCALE)
LEFT, TOP = E0 - 16.0, N0 + 16.0
GRID = DSMGrid(crs="EPSG:32617", transform=(0.5, 0.0, LEFT, 0.0, -0.5, TOP), height=64, width=64)
MIN_ALT, MAX_ALT = 2.0, 30.0


def cell_of(e, n):
    return int(math.floor((TOP - n) / 0.5)), int(math.floor((e - LEFT) / 0.5))


def test_nadir_camera_puts_cell_centres_on_pixel_centres():
    cam = nadir_camera(FRAME, GRID, margin=1)
    assert (cam.width, cam.height) == (66, 66)
    east, north = GRID.cell_centers()
    pts = np.stack([np.full(3, 0.0) + east[[0, 10, 63]], north[[0, 40, 63]], [5.0, 12.0, 29.0]], 1)
    px = cam.to_pixels(cam.project(FRAME.to_world(pts)))
    # cell (row r, col c) is nadir pixel (c + 1, r + 1), centre at +0.5
    assert px == pytest.approx(np.array([[1.5, 1.5], [11.5, 41.5], [64.5, 64.5]]))
    assert cam.project(FRAME.to_world(pts))[:, 2] == pytest.approx([5.0, 12.0, 29.0])
    fine = nadir_camera(FRAME, GRID, pitch=0.25, margin=0)
    assert (fine.width, fine.height) == (128, 128)


def test_nadir_camera_rejects_a_rotated_grid_and_bad_pitch():
    rotated = dataclasses.replace(GRID, transform=(0.5, 0.1, LEFT, 0.0, -0.5, TOP))
    with pytest.raises(ValueError, match="north-up"):
        nadir_camera(FRAME, rotated)
    with pytest.raises(ValueError, match="pitch"):
        nadir_camera(FRAME, GRID, pitch=0.0)


def test_back_project_inverts_the_camera():
    cam = nadir_camera(FRAME, GRID)
    u = np.array([-0.5, 0.25])
    v = np.array([0.1])
    enh = back_project(cam, FRAME, u, v, np.array([[7.0, 21.0]]))
    uva = cam.project(FRAME.to_world(enh.reshape(-1, 3)))
    assert uva == pytest.approx(np.array([[-0.5, 0.1, 7.0], [0.25, 0.1, 21.0]]))


def test_splat_points_by_hand():
    grid = DSMGrid("EPSG:32617", (1.0, 0.0, 0.0, 0.0, -1.0, 5.0), height=5, width=5)
    # a point in cell (1, 1) with value 10 and one in cell (1, 2) with value 4
    out = splat_points(np.array([1.5, 2.5, 3.5]), np.array([3.5, 3.5, 3.5]),
                       np.array([10.0, 4.0, np.nan]), grid, radius=1)
    assert out[0, 0] == pytest.approx(10.0)  # only the first point's block
    assert out[1, 1] == pytest.approx(7.0) and out[2, 2] == pytest.approx(7.0)  # both
    assert out[1, 3] == pytest.approx(4.0)  # only the second (the NaN point is skipped)
    assert np.isnan(out[4, 4]) and np.isnan(out[1, 4]) and out.dtype == np.float32
    only = splat_points(np.array([1.5]), np.array([3.5]), np.array([3.0]), grid, radius=0)
    assert np.isfinite(only).sum() == 1 and only[1, 1] == 3.0


def _scene():
    view_cam = nadir_camera(FRAME, GRID, margin=4)
    img = np.zeros((view_cam.height, view_cam.width, 3), np.float32)
    view = View("v0", img, view_cam, 60.0, 180.0, np.array([0.0, -0.5, math.sqrt(0.75)]),
                "20150101", "train")
    return Scene("PLANTED", (view,), FRAME, MIN_ALT, MAX_ALT, GRID)


def _planted(points, sigma_m, opacity=0.9999, **export):
    """An EOGS model holding only the given Gaussians at UTM (E, N, h)."""
    cfg = EOGSConfig(device="cpu")
    cfg = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, density=0.001),
                              export=dataclasses.replace(cfg.export, **export))
    m = EOGSMethod()
    m.setup(_scene(), cfg, seed=0)
    pts = torch.tensor(FRAME.to_world(np.asarray(points, np.float64)), dtype=torch.float32)
    n = len(pts)
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    logit = math.log(opacity / (1 - opacity))
    m.model = GaussianModel({"means": pts, "f_dc": torch.full((n, 3), rgb_to_sh(0.5)),
                             "opacity_logit": torch.full((n,), logit),
                             "log_scales": torch.full((n, 3), math.log(sigma_m / SCALE)),
                             "quats": quats}, m.model.lrs, 1e-15)
    return m


def test_planted_opaque_gaussians_land_in_their_cells_with_their_heights():
    a = (E0 - 8.2, N0 + 7.9, 17.0)  # north-west
    b = (E0 + 6.1, N0 - 5.3, 9.5)  # south-east
    m = _planted([a] * 5 + [b] * 5, sigma_m=1.5)  # stacked copies: opaque
    res = m.export_dsm(GRID)
    dsm = res.elevation
    assert dsm.shape == GRID.shape and dsm.dtype == np.float32 and np.isfinite(dsm).all()
    for e, n, h in (a, b):
        # alpha is capped at 0.99 and compositing stops before T < 1e-4, so at least 1e-4 and
        # at most 1 % of the min_alt background remains
        assert h - 0.01 * (h - MIN_ALT) <= dsm[cell_of(e, n)] <= h - 1e-4 * (h - MIN_ALT)
    assert dsm[cell_of(E0 + 10.0, N0 + 10.0)] == pytest.approx(MIN_ALT, abs=1e-3)  # empty
    op = res.diagnostics["opacity"]
    assert op[cell_of(*a[:2])] == pytest.approx(1.0, abs=0.01)
    assert op[cell_of(E0 + 10.0, N0 + 10.0)] == pytest.approx(0.0, abs=1e-6)
    assert res.diagnostics["sigma_h"][cell_of(*a[:2])] == pytest.approx(0.0, abs=0.01)
    norm = _planted([a] * 5 + [b] * 5, sigma_m=1.5, normalise_altitude=True).export_dsm(GRID)
    for e, n, h in (a, b):
        assert norm.elevation[cell_of(e, n)] == pytest.approx(h, abs=1e-3)


@pytest.mark.parametrize("offset", [(0.2, -0.1), (-0.15, 0.2), (0.0, 0.0)])
def test_a_small_planted_gaussian_peaks_in_its_own_cell(offset):
    r, c = 20, 41
    e = LEFT + (c + 0.5) * 0.5 + offset[0]
    n = TOP - (r + 0.5) * 0.5 + offset[1]
    dsm = _planted([(e, n, 25.0)], sigma_m=0.2).export_dsm(GRID).elevation
    assert np.unravel_index(np.argmax(dsm), dsm.shape) == (r, c)
    assert dsm[r, c] > MIN_ALT + 5.0


def test_two_semi_transparent_layers_give_the_hand_computed_sigma_h():
    # alpha 0.5 each: weights 0.5 (h = 14, in front) and 0.25 (h = 10)
    e, n = LEFT + 30.5 * 0.5, TOP - 20.5 * 0.5  # centre of cell (20, 30)
    res = _planted([(e, n, 14.0), (e, n, 10.0)], sigma_m=20.0, opacity=0.5).export_dsm(GRID)
    w, h = np.array([0.5, 0.25]), np.array([14.0, 10.0])
    mean = (w * h).sum() / w.sum()
    sd = math.sqrt((w * (h - mean) ** 2).sum() / w.sum())
    cell = cell_of(e, n)
    assert res.diagnostics["opacity"][cell] == pytest.approx(0.75, abs=2e-3)
    assert res.diagnostics["sigma_h"][cell] == pytest.approx(sd, rel=1e-2)
    # EOGS's readout composites the min_alt background; the normalised one does not
    assert res.elevation[cell] == pytest.approx((w * h).sum() + 0.25 * MIN_ALT, abs=0.02)
    norm = _planted([(e, n, 14.0), (e, n, 10.0)], sigma_m=20.0, opacity=0.5,
                    normalise_altitude=True).export_dsm(GRID)
    assert norm.elevation[cell] == pytest.approx(mean, abs=0.02)


def test_export_diagnostics_hook_and_splat_helper():
    seen = {}

    class WithExtra(EOGSMethod):
        name = "eogs-test-extra"  # not registered

        def export_contributors_needed(self):
            return 4

        def export_diagnostics(self, nadir):
            out = super().export_diagnostics(nadir)
            seen["contributors"] = nadir.result.contributors
            out["first_id"] = nadir.view.splat_to_grid(nadir.result.contributors[..., 0]
                                                          .float())
            return out

    m = _planted([(E0, N0, 12.0)], sigma_m=1.0)
    m.__class__ = WithExtra
    res = m.export_dsm(GRID)
    assert set(res.diagnostics) == {"opacity", "sigma_h", "first_id"}
    assert seen["contributors"].shape[-1] == 4
    assert res.diagnostics["first_id"][cell_of(E0, N0)] == 0.0  # Gaussian 0 covers it
    assert res.diagnostics["first_id"][0, 0] == -1.0  # nothing there


def test_splat_to_grid_rejects_a_raster_of_another_shape():
    cam = nadir_camera(FRAME, GRID)
    zeros = np.zeros((cam.height, cam.width))
    view = NadirView(cam, GRID, zeros, zeros)
    with pytest.raises(ValueError, match="nadir view"):
        view.splat_to_grid(np.zeros((3, 3)))
