"""``2dgs``: presets and schedule, the depth-to-normal map, the density control, and a tiny-preset
end-to-end run (train, export, checkpoint)."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from methods import registry
from methods.eogs.cameras import Camera
from methods.eogs.model import GaussianModel
from methods.surfels.config import SurfelConfig, apply_preset
from methods.eogs.density import DensityConfig, DensityControl
from methods.surfels.method import Surfel2DGSMethod, surface_normals


def test_presets_scale_2dgs_schedule():
    spec = Surfel2DGSMethod.default_config("spec").schedule
    assert (spec.iterations, spec.distortion_start, spec.normal_start) == (30000, 3000, 7000)
    assert (spec.densify_from, spec.densify_until, spec.densify_interval,
            spec.opacity_reset_interval) == (500, 15000, 100, 3000)
    cpu = Surfel2DGSMethod.default_config("cpu")
    assert (cpu.schedule.iterations, cpu.schedule.distortion_start,
            cpu.schedule.normal_start) == (600, 60, 140)
    assert cpu.optim.lr_warmup_steps == 150  # the short-run rates of every method
    assert cpu.losses.normal == 0.05 and cpu.losses.distortion == 100.0
    with pytest.raises(ValueError, match="unknown preset"):
        apply_preset(SurfelConfig(), "huge")
    assert registry.create("2dgs").name == "2dgs"


def test_surface_normals_of_a_tilted_plane():
    A = torch.tensor([[0.9, 0.1, 0.25], [-0.1, 0.95, 0.15], [0.0, 0.0, 30.0]],
                     dtype=torch.float64)
    b = torch.tensor([0.02, -0.03, 40.0], dtype=torch.float64)
    cam = Camera(A, b, 12, 10)
    al, be = 0.3, -0.2  # z = al x + be y: altitude per pixel by solving on the plane
    u = (2 * torch.arange(12, dtype=torch.float64) + 1) / 12 - 1
    v = (2 * torch.arange(10, dtype=torch.float64) + 1) / 10 - 1
    uu, vv = torch.meshgrid(u, v, indexing="xy")
    M2 = A[:2, :2] + A[:2, 2:3] * torch.tensor([[al, be]], dtype=torch.float64)
    xy = torch.linalg.solve(M2, (torch.stack([uu, vv], -1) - b[:2]).reshape(-1, 2).T).T
    alt = (A[2, 2] * (al * xy[:, 0] + be * xy[:, 1]) + b[2]).reshape(10, 12)
    n = surface_normals(cam, alt)
    want = torch.tensor([-al, -be, 1.0], dtype=torch.float64)
    want = want / want.norm()
    assert torch.allclose(n[1:-1, 1:-1], want.expand(8, 10, 3), atol=1e-12)
    assert float(n[0].abs().max()) == 0.0


def _model(scales):
    n = len(scales)
    params = {"means": torch.zeros(n, 3), "f_dc": torch.zeros(n, 3),
              "opacity_logit": torch.zeros(n), "log_scales": torch.log(torch.tensor(scales)),
              "quats": torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)}
    lrs = {k: 0.01 for k in params}
    return GaussianModel(params, lrs, 1e-15)


def test_density_control_clones_splits_prunes_and_resets():
    m = _model([[0.001, 0.001], [0.5, 0.2], [0.001, 0.001], [0.5, 0.5]])
    with torch.no_grad():
        m.params["opacity_logit"][2] = -5.0  # below the 0.05 cull
    st = DensityControl(4, "cpu")
    st.add_stats(torch.tensor([[1e-3, 0.0], [1e-3, 0.0], [0.0, 0.0], [0.0, 1e-5]]),
                 torch.ones(4), torch.ones(4, dtype=torch.bool))
    info = st.densify_and_prune(m, SurfelConfig().densify, 1.0, False, torch.Generator())
    # 0 cloned (small, hot), 1 split in two (big, hot) and removed, 2 culled, 3 kept (cold)
    assert info == {"cloned": 1, "split": 1, "pruned": 1, "count": 5}
    s = torch.exp(m.log_scales)
    assert torch.allclose(s[-2:], torch.tensor([[0.5, 0.2]]).repeat(2, 1) / 1.6)
    assert bool((m.means[-2:, 2] == 0).all())  # split samples stay in the disk's plane
    assert len(st.grad_sum) == 5 and float(st.grad_sum.abs().sum()) == 0.0
    st.reset_opacity(m, 0.01)
    assert float(m.opacities().detach().max()) <= 0.01 + 1e-7


@pytest.fixture(scope="module")
def scene():
    from bench.synthetic import synthetic_scene

    return synthetic_scene("SYN_SUBURB", preset="tiny", seed=0)


def test_tiny_preset_trains_exports_and_restores(scene):
    cfg = Surfel2DGSMethod.default_config("tiny")
    cfg = dataclasses.replace(cfg, device="cpu",
                              init=dataclasses.replace(cfg.init, eogs=dataclasses.replace(
                                  cfg.init.eogs, density=0.05)))
    m = Surfel2DGSMethod()
    m.setup(scene.for_training(), cfg, 0)
    first = m.train_step(1)
    for s in range(2, m.num_steps + 1):
        last = m.train_step(s)
    assert {"photometric", "distortion", "normal", "total"} <= set(last)
    assert last["photometric"] < first["photometric"]
    assert m.densify_log and len(m.model) > 0
    dsm = m.export_dsm(scene.grid)
    e = dsm.elevation
    assert e.shape == (scene.grid.height, scene.grid.width) and np.isfinite(e).mean() > 0.99
    assert scene.min_alt - 1 <= np.nanmin(e) and np.nanmax(e) <= scene.max_alt + 1
    assert set(dsm.diagnostics) == {"opacity", "distortion"}
    m2 = Surfel2DGSMethod()
    m2.setup(scene.for_training(), cfg, 0)
    m2.load_state_dict(m.state_dict())
    assert np.array_equal(m2.export_dsm(scene.grid).elevation, e, equal_nan=True)
    with pytest.raises(TypeError, match="SurfelConfig"):
        Surfel2DGSMethod().setup(scene.for_training(), object(), 0)
    with pytest.raises(ValueError, match="out of order"):
        m.train_step(3)
    assert math.isfinite(m.info()["extent"])
