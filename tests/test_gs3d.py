"""``3dgs``: spherical harmonics on the affine camera, the model's append / reset, 3DGS's density
control on hand-made Gaussians, the presets, and a short seeded run with a checkpoint round trip
on a tiny synthetic AOI."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from methods import registry
from methods.eogs.model import GaussianModel, rgb_to_sh
from methods.gs3d.config import (GS3D_ITERATIONS, DensityConfig, GS3DConfig, apply_preset,
                                 schedule_for)
from methods.gs3d.density import DensityControl, logit
from methods.gs3d.method import GS3DMethod
from methods.gs3d.sh import C0, sh_basis, sh_colours, view_direction


# ---------------------------------------------------------------- spherical harmonics
def test_sh_basis_is_orthonormal_on_the_sphere():
    # Fibonacci sphere: a near-uniform quadrature, mean of f * 4 pi = the integral
    n = 20000
    k = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + 5 ** 0.5) * k
    r = (1 - z * z).sqrt()
    dirs = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)
    Y = torch.vmap(lambda d: sh_basis(d, 3))(dirs)
    gram = 4 * math.pi * Y.T @ Y / n
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=2e-3)


def test_sh_colours_degree_zero_and_band_use():
    f_dc = torch.tensor([[0.3, -2.0, 1.0]])
    f_rest = torch.zeros(1, 15, 3)
    d = torch.tensor([0.0, 0.0, -1.0])
    expected = (C0 * f_dc + 0.5).clamp_min(0.0)  # the second channel clamps to 0
    assert torch.allclose(sh_colours(f_dc, f_rest, d, 3), expected)
    assert float(sh_colours(f_dc, f_rest, d, 0)[0, 1]) == 0.0
    # band 1 coefficient of z (index 2 of the basis = f_rest[:, 1]) acts from degree 1 on
    f_rest[0, 1] = torch.tensor([1.0, 1.0, 1.0])
    assert torch.allclose(sh_colours(f_dc, f_rest, d, 0), expected)
    with_z = sh_colours(f_dc, f_rest, d, 1)
    assert torch.allclose(with_z[0, 0], expected[0, 0] - 0.4886025119029199, atol=1e-6)


def test_view_direction_is_the_affine_ray_and_points_down():
    A = torch.tensor([[0.9, 0.1, 0.2], [-0.05, 1.1, -0.3], [0.0, 0.0, 50.0]], dtype=torch.float64)
    d = view_direction(A)
    assert torch.allclose(A[:2] @ d, torch.zeros(2, dtype=torch.float64), atol=1e-12)
    assert float(d.norm()) == pytest.approx(1.0) and float(d[2]) < 0
    assert torch.allclose(view_direction(torch.stack([A[1], A[0], A[2]])), d)  # sign rule


# ---------------------------------------------------------------- model append / replace
def _model(n=3, lr=0.1):
    params = {"means": torch.zeros(n, 3), "f_dc": torch.zeros(n, 3),
              "opacity_logit": torch.zeros(n), "log_scales": torch.zeros(n, 3),
              "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1), "f_rest": torch.zeros(n, 15, 3)}
    return GaussianModel(params, {k: lr for k in params}, 1e-15)


def test_append_keeps_moments_and_zeroes_new_rows():
    m = _model()
    sum(p.sum() for p in m.params.values()).backward()
    m.step()
    before = m.optimizer.state[m.means]["exp_avg"].clone()
    m.append({k: torch.ones_like(p[:2]) for k, p in m.params.items()})
    assert len(m) == 5 and m.names[-1] == "f_rest" and m.params["f_rest"].shape == (5, 15, 3)
    state = m.optimizer.state[m.means]
    assert torch.equal(state["exp_avg"][:3], before)
    assert torch.equal(state["exp_avg"][3:], torch.zeros(2, 3))
    assert torch.equal(m.means[3:].detach(), torch.ones(2, 3))
    m.replace("opacity_logit", torch.full((5,), -2.0))
    assert torch.equal(m.opacity_logit.detach(), torch.full((5,), -2.0))
    assert float(m.optimizer.state[m.opacity_logit]["exp_avg"].abs().sum()) == 0.0
    with pytest.raises(ValueError, match="every parameter"):
        m.append({"means": torch.zeros(1, 3)})


# ---------------------------------------------------------------- density control
def _density_case():
    """Gaussian 0: small, high gradient (clone); 1: large, high gradient (split);
    2: small, low gradient (kept); 3: transparent (pruned)."""
    m = _model(4)
    with torch.no_grad():
        m.params["log_scales"].copy_(torch.log(torch.tensor(
            [[0.001] * 3, [0.05, 0.02, 0.01], [0.001] * 3, [0.001] * 3])))
        m.params["means"].copy_(torch.tensor([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0]]))
        m.params["opacity_logit"].copy_(torch.tensor([0.0, 0.5, 1.0, logit(0.001)]))
        m.params["f_dc"].copy_(torch.arange(12.0).view(4, 3))
    dc = DensityControl(4, "cpu")
    # pixel gradients; x W/2 = x 50 in NDC: 1e-5 px -> 5e-4 >= 2e-4, 1e-6 -> 5e-5 < 2e-4
    grads = torch.tensor([[1e-5, 0.0], [0.0, 1e-5], [1e-6, 0.0], [1e-5, 0.0]])
    radii = torch.tensor([3, 5, 2, 4], dtype=torch.int32)
    dc.add_stats(grads, radii, 100, 100)
    dc.add_stats(grads, torch.tensor([3, 0, 2, 4], dtype=torch.int32), 100, 100)
    return m, dc


def test_density_stats_are_ndc_gradient_means_over_visible_views():
    _, dc = _density_case()
    assert torch.allclose(dc.mean_grads(), torch.tensor([5e-4, 5e-4, 5e-5, 5e-4]))
    assert torch.equal(dc.views, torch.tensor([2.0, 1.0, 2.0, 2.0]))
    assert torch.equal(dc.max_radii, torch.tensor([3.0, 5.0, 2.0, 4.0]))


def test_densify_clones_splits_and_prunes():
    m, dc = _density_case()
    extent = 1.0  # percent_dense x extent = 0.01: Gaussian 1 (max scale 0.05) splits
    counts = dc.densify_and_prune(m, DensityConfig(), extent, False,
                                  torch.Generator().manual_seed(0))
    # 0 and 3 cloned, 1 split into 2 (original gone), 3 and its clone pruned (opacity 0.001 <
    # 0.005: 3DGS densifies before it prunes)
    assert counts == {"cloned": 2, "split": 1, "pruned": 2}
    assert len(m) == 5  # 4 + 2 clones + 2 halves - the split original - 2 pruned
    f = m.params["f_dc"].detach()
    # survivors in order: 0, 2, the clone of 0, the two halves of 1
    assert torch.equal(f[:, 0], torch.tensor([0.0, 6.0, 0.0, 3.0, 3.0]))
    assert torch.equal(m.means[2].detach(), torch.tensor([0.1, 0.0, 0.0]))
    halves = torch.exp(m.log_scales[3:].detach())
    assert torch.allclose(halves, torch.tensor([0.05, 0.02, 0.01]).repeat(2, 1) / 1.6)
    # split samples are drawn from the Gaussian: within a few of its (identity-rotated) std
    offsets = m.means[3:].detach() - torch.tensor([0.2, 0.0, 0.0])
    assert bool((offsets.abs() < 4 * torch.tensor([0.05, 0.02, 0.01])).all())
    assert not torch.equal(offsets[0], offsets[1])
    assert len(dc.grad_sum) == 5 and float(dc.views.sum()) == 0.0  # statistics restart


def test_densify_world_size_prune_and_budget():
    m, dc = _density_case()
    # after a reset has passed: Gaussian 1 (0.05 > 0.1 x extent 0.3) is pruned, not split...
    counts = dc.densify_and_prune(m, DensityConfig(grad_threshold=1.0), 0.3, True,
                                  torch.Generator().manual_seed(0))
    assert counts == {"cloned": 0, "split": 0, "pruned": 2} and len(m) == 2
    # ... and a budget of one more Gaussian takes the largest-gradient candidate only
    m, dc = _density_case()
    dc.grad_sum[0] *= 2  # Gaussian 0 (a clone: cost 1) beats Gaussian 1 (a split: cost 1)
    counts = dc.densify_and_prune(m, DensityConfig(max_gaussians=5), 1.0, False,
                                  torch.Generator().manual_seed(0))
    assert counts["cloned"] == 1 and counts["split"] == 0


def test_opacity_reset_caps_opacity():
    m, dc = _density_case()
    dc.reset_opacity(m, 0.01)
    op = torch.sigmoid(m.opacity_logit.detach())
    assert torch.allclose(op[:3], torch.full((3,), 0.01)) and float(op[3]) == pytest.approx(0.001)


# ---------------------------------------------------------------- config and presets
def test_presets_scale_3dgs_schedule():
    spec = GS3DMethod.default_config("spec")
    assert spec == GS3DConfig() and spec.schedule.iterations == GS3D_ITERATIONS
    paper = GS3DMethod.default_config("paper").schedule
    assert (paper.iterations, paper.densify_until, paper.opacity_reset_interval) == \
        (10_000, 5000, 1000)
    cpu = GS3DMethod.default_config("cpu")
    s = cpu.schedule
    assert (s.iterations, s.densify_from, s.densify_until, s.densify_interval) == (600, 10, 300, 2)
    assert (s.opacity_reset_interval, s.sh_degree_interval) == (60, 20)
    assert cpu.optim.lr_f_dc == pytest.approx(8 * 2.5e-3)
    assert cpu.optim.xyz_decay_to == pytest.approx(0.01 / 8)  # ends at 3DGS's final rate
    tiny = GS3DMethod.default_config("tiny").schedule
    assert min(tiny.densify_interval, tiny.opacity_reset_interval, tiny.sh_degree_interval) >= 1
    assert registry.get("3dgs") is GS3DMethod


def test_config_validation():
    bad = dataclasses.replace(GS3DConfig(), sh_degree=4)
    with pytest.raises(ValueError, match="sh_degree"):
        GS3DMethod.validate_config(bad)


# ---------------------------------------------------------------- training
@pytest.fixture(scope="module")
def scene():
    from bench.synthetic import synthetic_scene

    return synthetic_scene("SYN_SUBURB", preset="tiny", seed=0)


def _config(iterations=24):
    """The tiny preset's rates on a shorter schedule (densification at every step before step
    12, opacity resets every 2 steps, all SH bands from step 3), fewer Gaussians."""
    cfg = GS3DMethod.default_config("tiny")
    return dataclasses.replace(cfg, device="cpu",
                               schedule=schedule_for(GS3DConfig().schedule, iterations),
                               init=dataclasses.replace(cfg.init, density=0.04))


def _run(scene, cfg, seed=0, steps=None):
    m = GS3DMethod()
    m.setup(scene.for_training(), cfg, seed)
    for s in range(1, (steps or m.num_steps) + 1):
        m.train_step(s)
    return m


def test_training_densifies_is_seeded_and_checkpoints(scene):
    cfg = _config()
    a = _run(scene, cfg)
    info = a.info()
    assert info["densification"]["events"] > 0 and info["gaussians"] != info["initial_gaussians"]
    assert info["sh_degree"] == 3
    dsm_a = a.export_dsm(scene.grid).elevation
    assert dsm_a.shape == scene.grid.shape and np.isfinite(dsm_a).mean() > 0.9
    b = _run(scene, cfg)
    assert np.array_equal(dsm_a, b.export_dsm(scene.grid).elevation, equal_nan=True)
    c = _run(scene, cfg, seed=1)
    assert not np.array_equal(dsm_a, c.export_dsm(scene.grid).elevation, equal_nan=True)
    # resume half-way from a checkpoint: the same run
    half = _run(scene, cfg, steps=cfg.schedule.iterations // 2)
    state = half.state_dict()
    d = GS3DMethod()
    d.setup(scene.for_training(), cfg, 0)
    d.load_state_dict(state)
    for s in range(d.step + 1, d.num_steps + 1):
        d.train_step(s)
    assert np.array_equal(dsm_a, d.export_dsm(scene.grid).elevation, equal_nan=True)


def test_no_satellite_terms_in_the_loss(scene):
    m = GS3DMethod()
    m.setup(scene.for_training(), _config(), 0)
    out = m.train_step(1)
    assert set(out) == {"photometric", "total"}
