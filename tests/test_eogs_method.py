"""EOGSMethod: registry and presets, initialisation, pruning, hooks, checkpoints, determinism and a
short training run on a tiny synthetic AOI."""
import dataclasses
import io
import math

import numpy as np
import pytest
import torch

from methods import registry
from methods.eogs.cameras import scene_box
from methods.eogs.config import (EOGS_FRAME_SCALE_M, EOGSConfig, apply_preset, scale_schedule,
                                 short_run_schedule)
from methods.eogs.hooks import MainRender
from methods.eogs.lr_schedule import is_constant, rate_factors
from methods.eogs.method import EOGSMethod
from methods.eogs.model import GaussianModel, init_box, knn_log_scale
from methods.eogs.rasterizer import listed_weights


@pytest.fixture(scope="module")
def scene():
    from bench.synthetic import synthetic_scene

    return synthetic_scene("SYN_SUBURB", preset="tiny", seed=0)


def small_config(iterations=12, density=0.04, **fixes):
    """Paper schedule scaled to ``iterations`` (stages after 10 %), fewer Gaussians, the position
    rate in the scene's own frame (EOGS's code)."""
    cfg = EOGSMethod.default_config("paper")
    return dataclasses.replace(cfg, device="cpu",
                               optim=dataclasses.replace(cfg.optim, frame_scale_m=0.0),
                               schedule=scale_schedule(cfg.schedule, iterations),
                               init=dataclasses.replace(cfg.init, density=density),
                               fixes=dataclasses.replace(cfg.fixes, **fixes))


def trained(scene, cfg, seed=0, steps=None, cls=EOGSMethod):
    m = cls()
    m.setup(scene.for_training(), cfg, seed)
    for s in range(1, (steps or m.num_steps) + 1):
        m.train_step(s)
    return m


# ---------------------------------------------------------------- registry and config
def test_registry_and_presets():
    assert "eogs" in registry.available() and registry.get("eogs") is EOGSMethod
    spec = EOGSConfig()
    assert (spec.schedule.iterations, spec.schedule.shadow_start) == (5000, 1000)
    paper = EOGSMethod.default_config("paper").schedule
    assert (paper.iterations, paper.shadow_start, paper.consistency_start) == (10_000, 1000, 1000)
    cpu = EOGSMethod.default_config("cpu").schedule
    assert cpu.shadow_start * 10 == cpu.iterations and cpu.consistency_start == cpu.shadow_start
    assert cpu.sparsity_start == -1  # "always" is not a schedule point
    tiny = EOGSMethod.default_config("tiny").schedule
    assert 20 <= tiny.iterations <= 100
    # a preset changes only the budget: the schedule and the rates (the long runs: only the
    # frame the position rate is quoted in)
    for preset in ("spec", "paper"):
        cfg = EOGSMethod.default_config(preset)
        assert cfg.optim.frame_scale_m == EOGS_FRAME_SCALE_M
        assert dataclasses.replace(cfg, schedule=spec.schedule, optim=spec.optim) == EOGSConfig()
    for preset in ("cpu", "tiny"):
        cfg = EOGSMethod.default_config(preset)
        assert dataclasses.replace(cfg, schedule=spec.schedule, optim=spec.optim) == EOGSConfig()
    with pytest.raises(ValueError, match="unknown preset"):
        apply_preset(EOGSConfig(), "fast")


def test_eogs_is_faithful_every_named_fix_off():
    for preset in ("spec", "paper", "cpu", "tiny"):
        f = EOGSMethod.default_config(preset).fixes
        assert not (f.normalised_altitude or f.bounded_ambient or f.altitude_variance
                    or f.half_initial_scale)


def test_short_run_presets_scale_every_rate_after_a_warm_up_from_eogs_rates():
    """cpu / tiny: every rate x 8, reached after a linear warm-up from EOGS's own rates over the
    first quarter of the steps; the position rate x 3 in EOGS's frame, decaying to 1/8 of that
    by the last step; no cap."""
    base = EOGSConfig().optim
    for preset, steps in (("cpu", 600), ("tiny", 40)):
        o = EOGSMethod.default_config(preset).optim
        for name in ("lr_f_dc", "lr_opacity", "lr_scaling", "lr_rotation", "lr_camera"):
            assert getattr(o, name) == pytest.approx(8 * getattr(base, name)), name
        assert o.lr_xyz == pytest.approx(3 * base.lr_xyz)
        assert o.frame_scale_m == EOGS_FRAME_SCALE_M and base.frame_scale_m == 0.0
        assert (o.lr_warmup_steps, o.lr_warmup_from, o.xyz_decay_to) == (steps // 4, 0.125, 0.125)
        assert o.max_xyz_step_m == 0.0 == base.max_xyz_step_m
        assert (o.eps, o.prune_logit) == (base.eps, base.prune_logit)
    for preset in ("spec", "paper"):  # EOGS's constant rates, in EOGS's frame
        assert is_constant(EOGSMethod.default_config(preset).optim)
        assert EOGSMethod.default_config(preset).optim == dataclasses.replace(
            base, frame_scale_m=EOGS_FRAME_SCALE_M)


def test_rate_factors_by_hand():
    o = dataclasses.replace(EOGSConfig().optim, lr_warmup_steps=5, lr_warmup_from=0.2,
                            xyz_decay_to=0.01)
    f = [rate_factors(o, s, 11) for s in range(1, 12)]
    assert [round(x, 9) for x, _ in f[:6]] == [0.2, 0.4, 0.6, 0.8, 1.0, 1.0]
    assert [round(y, 9) for _, y in f[::5]] == [1.0, 0.1, 0.01]  # 0.01 ** (t / 10), t = 0, 5, 10
    assert not is_constant(o) and is_constant(EOGSConfig().optim)


def test_training_sets_each_steps_rates(scene):
    """The optimiser steps with the scheduled rates: Gaussians' groups and every camera."""
    cfg = small_config(iterations=12)
    cfg = dataclasses.replace(cfg, optim=dataclasses.replace(
        cfg.optim, lr_warmup_steps=4, lr_warmup_from=0.5, xyz_decay_to=0.1))
    m = EOGSMethod()
    m.setup(scene.for_training(), cfg, seed=0)
    for s in range(1, 4):
        m.train_step(s)
    factor, xyz = rate_factors(cfg.optim, 3, 12)
    assert factor == pytest.approx(0.5 + 0.5 * 2 / 3)
    lrs = {g["name"]: g["lr"] for g in m.model.optimizer.param_groups}
    assert lrs["opacity_logit"] == pytest.approx(cfg.optim.lr_opacity * factor)
    assert lrs["means"] == pytest.approx(m.model.lrs["means"] * factor * xyz)
    assert all(g["lr"] == pytest.approx(cfg.optim.lr_camera * factor)
               for g in m.camera_optimizer.param_groups)


def test_budget_caps_on_the_initial_count_and_the_position_step(scene):
    """init.max_count caps the initial draw (same box, lower density); optim.max_xyz_step_m
    caps the position rate in metres per step (lr * frame scale); 0 leaves EOGS's rule."""
    cfg = small_config()
    free = EOGSMethod()
    free.setup(scene.for_training(), cfg, seed=0)
    lr_free = free.model.lrs["means"]
    assert lr_free == pytest.approx(cfg.optim.lr_xyz * free.spatial_lr_scale)
    metres = lr_free * scene.frame.scale
    capped = dataclasses.replace(
        cfg, init=dataclasses.replace(cfg.init, max_count=free.n_initial // 2),
        optim=dataclasses.replace(cfg.optim, max_xyz_step_m=metres / 4))
    m = EOGSMethod()
    m.setup(scene.for_training(), capped, seed=0)
    assert m.n_initial == free.n_initial // 2
    assert m.model.lrs["means"] * scene.frame.scale == pytest.approx(metres / 4)
    loose = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim,
                                                               max_xyz_step_m=metres * 2))
    m2 = EOGSMethod()
    m2.setup(scene.for_training(), loose, seed=0)
    assert m2.model.lrs["means"] == lr_free  # a cap above the rate changes nothing


def test_rates_in_a_reference_frame_move_the_same_metres_on_any_scene(scene):
    """optim.frame_scale_m = F: the position rate is lr_xyz * R in a frame of F metres (lr_xyz *
    R * F metres per step whatever the scene's own frame scale); 0 (the default, EOGS's rule)
    leaves it in the scene's frame and stays out of the config hash, so earlier records keep
    theirs."""
    from methods.config_tree import hash_neutral_defaults

    cfg = small_config()
    own = EOGSMethod()
    own.setup(scene.for_training(), cfg, seed=0)
    s = scene.frame.scale
    assert own.model.lrs["means"] == pytest.approx(cfg.optim.lr_xyz * own.spatial_lr_scale)
    for frame in (s / 2, 3 * s):
        ref = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, frame_scale_m=frame))
        m = EOGSMethod()
        m.setup(scene.for_training(), ref, seed=0)
        assert m.model.lrs["means"] * s == pytest.approx(
            cfg.optim.lr_xyz * m.spatial_lr_scale * frame, rel=1e-12)
        assert m.info()["position_step_m"] == pytest.approx(m.model.lrs["means"] * s)
    assert hash_neutral_defaults(cfg)["optim.frame_scale_m"] == 0.0
    with pytest.raises(ValueError, match="frame_scale_m"):
        EOGSMethod.validate_config(dataclasses.replace(
            cfg, optim=dataclasses.replace(cfg.optim, frame_scale_m=-1.0)))


def test_opacity_reset_every_n_steps(scene):
    """schedule.opacity_reset_every = N: after the pruning of steps N, 2N, ... (not the last)
    every opacity becomes min(opacity, init.opacity) with zero Adam moments; the steps between
    train as without it; 0 (EOGS) never resets and stays out of the config hash."""
    from methods.config_tree import hash_neutral_defaults

    cfg = small_config(iterations=8)
    assert cfg.schedule.opacity_reset_every == 0
    assert hash_neutral_defaults(cfg)["schedule.opacity_reset_every"] == 0
    reset = dataclasses.replace(cfg, schedule=dataclasses.replace(cfg.schedule,
                                                                  opacity_reset_every=3))
    plain, m = EOGSMethod(), EOGSMethod()
    plain.setup(scene.for_training(), cfg, seed=0)
    m.setup(scene.for_training(), reset, seed=0)
    limit = math.log(cfg.init.opacity / (1 - cfg.init.opacity))
    for step in range(1, 9):
        plain.train_step(step)
        m.train_step(step)
        logits = m.model.opacity_logit.detach()
        if step < 3:
            assert torch.equal(logits, plain.model.opacity_logit)
        if step in (3, 6):
            assert float(logits.max()) <= limit + 1e-6
            assert float(plain.model.opacity_logit.detach().max()) > limit  # something had grown
            moments = m.model.optimizer.state[m.model.params["opacity_logit"]]
            assert float(moments["exp_avg"].abs().max()) == 0.0
            assert float(moments["exp_avg_sq"].abs().max()) == 0.0
        if step == 7:  # trains on from the reset
            assert float(logits.max()) > limit


def test_scale_schedule_scales_every_point():
    s = scale_schedule(EOGSMethod.default_config("paper").schedule, 500)
    assert (s.iterations, s.shadow_start, s.consistency_start, s.altitude_variance_start) == \
        (500, 50, 50, 50)
    with pytest.raises(ValueError, match="iterations"):
        scale_schedule(s, 0)


# ---------------------------------------------------------------- initialisation
def test_init_box_grows_about_its_centre():
    lo, hi = np.array([-0.5, -0.4, 0.2]), np.array([0.5, 0.4, 0.6])
    c_lo, c_hi = init_box(lo, hi, 1.1, about_centre=True)
    assert c_lo == pytest.approx([-0.55, -0.44, 0.18]) and c_hi == pytest.approx([0.55, 0.44, 0.62])
    e_lo, e_hi = init_box(lo, hi, 1.1, about_centre=False)  # EOGS: the z range moves up
    assert e_lo[2] == pytest.approx(0.22) and e_hi[2] == pytest.approx(0.66)
    big_lo, big_hi = init_box(np.full(3, -0.99), np.full(3, 0.99), 1.1, True)
    assert np.all(big_lo == -1.0) and np.all(big_hi == 1.0)  # inside [-1, 1]^3


def test_knn_log_scale_by_hand():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0], [7.0, 0, 0]])
    got = knn_log_scale(pts, 3, 1e-7)
    # point 0: neighbours at 1, 3, 7 -> mean square (1 + 9 + 49) / 3
    assert got[0] == pytest.approx(0.5 * math.log(59 / 3))
    assert got[2] == pytest.approx(0.5 * math.log((4 + 9 + 16) / 3))


def test_setup_follows_the_spec_initialisation_and_ignores_truth(scene):
    assert scene.truth is not None
    cfg = small_config(density=0.05)
    m = EOGSMethod()
    m.setup(scene, cfg, seed=3)
    assert m.scene.truth is None
    lo, hi = init_box(*scene_box([v.camera for v in scene.views], scene.min_alt, scene.max_alt),
                      1.1, True)
    s = scene.frame.scale
    assert len(m.model) == int(0.05 * np.prod(hi - lo) * s ** 3)
    means = m.model.means.detach().numpy()
    assert np.all(means >= lo - 1e-6) and np.all(means <= hi + 1e-6)
    assert means[:, 2].min() * s < scene.min_alt and means[:, 2].max() * s > scene.max_alt
    assert torch.allclose(m.model.colours(), torch.full((len(m.model), 3), 1.1))
    assert torch.allclose(m.model.opacities(), torch.full((len(m.model),), 0.01))
    assert torch.equal(m.model.quats[:, 0], torch.ones(len(m.model)))
    ls = m.model.log_scales.detach()
    assert torch.equal(ls[:, 0], ls[:, 1]) and torch.equal(ls[:, 0], ls[:, 2])
    # half-scale fix: the same points, scales halved
    h = EOGSMethod()
    h.setup(scene.for_training(), small_config(density=0.05, half_initial_scale=True), seed=3)
    assert torch.equal(h.model.means, m.model.means)
    assert torch.allclose(h.model.log_scales, ls + math.log(0.5))
    lr = {g["name"]: g["lr"] for g in m.model.optimizer.param_groups}
    assert lr["means"] == pytest.approx(1.6e-4 * m.spatial_lr_scale)
    assert (lr["f_dc"], lr["opacity_logit"], lr["log_scales"], lr["quats"]) == \
        (2.5e-3, 0.05, 5e-3, 1e-3)
    assert m.model.optimizer.defaults["eps"] == 1e-15


def test_prune_drops_rows_from_parameters_and_adam_moments():
    n = 5
    params = {"means": torch.randn(n, 3), "f_dc": torch.randn(n, 3),
              "opacity_logit": torch.tensor([0.0, -7.0, 1.0, -6.5, 2.0]),
              "log_scales": torch.randn(n, 3), "quats": torch.randn(n, 4)}
    g = GaussianModel(params, {k: 0.01 for k in params}, 1e-15)
    (g.opacities().sum() + g.means.sum()).backward()
    g.step()
    before = g.optimizer.state[g.params["means"]]["exp_avg"].clone()
    assert g.prune(g.opacity_logit >= -6.0) == 2
    assert len(g) == 3
    kept = torch.tensor([0, 2, 4])
    assert torch.equal(g.optimizer.state[g.params["means"]]["exp_avg"], before[kept])
    assert g.optimizer.param_groups[0]["params"][0] is g.params["means"]
    g.zero_grad()
    g.means.sum().backward()
    g.step()  # keeps working after pruning


# ---------------------------------------------------------------- training behaviour
def test_train_step_order_hooks_and_colour_normalisation(scene):
    seen = {}

    class Hooked(EOGSMethod):
        name = "eogs-test-hooked"  # not registered

        def contributors_needed(self, step):
            return 3

        def extra_losses(self, step, main):
            seen.update({f.name: getattr(main, f.name) for f in dataclasses.fields(main)},
                        payload=main)
            return {"hook": 0.5 * main.opacities.sum() / len(main.opacities)}

    m = Hooked()
    m.setup(scene.for_training(), small_config(iterations=6), seed=0)
    with pytest.raises(ValueError, match="out of order"):
        m.train_step(2)
    out = m.train_step(1)
    assert {"photometric", "sparsity", "hook", "total"} <= set(out)
    assert "shadow_binarisation" not in out  # stages start after step 1 of 6 (10 %)
    assert out["total"] == pytest.approx(out["photometric"] + 0.1 * out["sparsity"] + out["hook"],
                                         rel=1e-5)
    p = seen["projection"]
    _, omega, _ = listed_weights(seen["result"], p.means2d, p.conics, seen["opacities"], p.altitude)
    assert omega.shape[-1] == 3 and seen["result"].num_contributors.max() <= 3
    assert seen["step"] == 1 and isinstance(seen["payload"], MainRender)
    assert {"projection", "opacities", "view", "camera", "gsd", "altitude"} <= set(seen)
    assert seen["gsd"] == pytest.approx(0.5, rel=0.05)  # the tiny AOI's image GSD
    out = m.train_step(2)
    assert {"shadow_binarisation", "consistency_altitude", "consistency_rgb"} <= set(out)
    for s in range(3, 7):
        m.train_step(s)
    assert torch.allclose(m.radiometry.W[0], torch.eye(3), atol=1e-6)  # spec 4.5
    assert torch.allclose(m.radiometry.beta[0], torch.zeros(3), atol=1e-6)
    assert torch.all(m.model.opacity_logit >= -6.0)  # pruned every step
    with pytest.raises(ValueError, match="out of order"):
        m.train_step(7)
    info = m.info()
    assert info["gaussians"] == len(m.model) and info["parameters"] > 14 * len(m.model)
    assert set(info["timings_s"]) >= {"main_render", "sun_render", "random_view", "losses",
                                      "backward", "optimiser"}


def test_a_camera_not_rendered_in_a_step_keeps_its_colour_model(scene):
    """EOGS gives each camera its own parameters and skips unused ones: after its own step a
    camera's colour correction and ambient factor stay put until it is rendered again (one
    stacked tensor under one Adam would keep moving them on momentum)."""
    m = EOGSMethod()
    m.setup(scene.for_training(), small_config(iterations=12), seed=0)
    r = m.radiometry

    def snapshot(i):
        return [p.detach().clone() for p in r.camera_parameters(i)]

    used = m._next_view()
    m._stack.append(used)  # put it back: step 1 renders it
    before = snapshot(used)
    m.train_step(1)
    after_own = snapshot(used)
    assert any(not torch.equal(a, b) for a, b in zip(before, after_own))  # its own step moved it
    step = 2
    while m._stack and m._stack[-1] != used:  # the rest of the shuffled stack: other cameras
        m.train_step(step)
        step += 1
    assert step > 2
    for a, b in zip(after_own, snapshot(used)):
        assert torch.equal(a, b)


@pytest.fixture
def two_threads():
    """CPU runs are bit-reproducible with several threads too: the native backward deals its
    tiles to the threads round-robin, so every partial gradient sum has a fixed order (with
    dynamic scheduling they differed by ~1e-6, which Adam's eps = 1e-15 turns into visible
    differences)."""
    n = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(n)


def test_same_seed_same_dsm_and_checkpoint_reload_exports_the_same_dsm(scene, two_threads):
    cfg = small_config(iterations=14)
    a = trained(scene, cfg, seed=5, steps=8)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    b = EOGSMethod()
    b.setup(scene.for_training(), cfg, seed=5)
    buf.seek(0)
    b.load_state_dict(torch.load(buf, weights_only=False))
    np.testing.assert_array_equal(a.export_dsm(scene.grid).elevation,
                                  b.export_dsm(scene.grid).elevation)
    for s in range(9, 15):  # resuming continues exactly as the uninterrupted run
        a.train_step(s)
        b.train_step(s)
    c = trained(scene, cfg, seed=5)
    dsm_a = a.export_dsm(scene.grid).elevation
    np.testing.assert_array_equal(dsm_a, b.export_dsm(scene.grid).elevation)
    np.testing.assert_array_equal(dsm_a, c.export_dsm(scene.grid).elevation)
    d = trained(scene, cfg, seed=6)
    assert not np.array_equal(dsm_a, d.export_dsm(scene.grid).elevation)
    with pytest.raises(ValueError, match="checkpoint"):
        b.load_state_dict({"format": "something-else"})


def test_models_loaded_from_one_state_do_not_share_it(scene, two_threads):
    """Two models resumed from the same in-memory state train independently (torch's
    Optimizer.load_state_dict would keep the state's moment tensors), and the state is left as
    it was."""
    cfg = small_config(iterations=14)
    state = trained(scene, cfg, seed=5, steps=8).state_dict()
    moments = [v.clone() for v in state["model"]["optimizer"]["state"][0].values()
               if torch.is_tensor(v) and v.numel() > 1]
    a, b = EOGSMethod(), EOGSMethod()
    for m in (a, b):
        m.setup(scene.for_training(), cfg, seed=5)
        m.load_state_dict(state)
    for s in range(9, 12):
        a.train_step(s)
    for s in range(9, 12):
        b.train_step(s)
    for k in a.model.params:
        assert torch.equal(a.model.params[k], b.model.params[k]), k
    after = [v for v in state["model"]["optimizer"]["state"][0].values()
             if torch.is_tensor(v) and v.numel() > 1]
    assert len(after) == len(moments) > 0
    assert all(torch.equal(x, y) for x, y in zip(after, moments))


def test_a_short_run_lowers_the_dsm_error(scene):
    """A bound a broken trainer fails. Untrained, the DSM is a near-flat blend of the box column
    (MAE ~3.1 m, correlation with the truth ~0); 120 steps of the short-run schedule must bring
    the error well down and the DSM into clear correlation with the true relief (measured:
    2.21 m, 0.62)."""
    m = EOGSMethod()
    cfg = dataclasses.replace(short_run_schedule(EOGSConfig(), 120), device="cpu")
    m.setup(scene.for_training(), cfg, seed=0)
    truth = scene.truth.dsm

    def scores():
        dsm = m.export_dsm(scene.grid).elevation
        corr = np.corrcoef(dsm.ravel(), truth.ravel())[0, 1]
        return float(np.abs(dsm - truth).mean()), float(corr)

    mae0, corr0 = scores()
    for s in range(1, m.num_steps + 1):
        m.train_step(s)
    mae, corr = scores()
    assert corr0 < 0.1 and corr > 0.5, (corr0, corr)
    assert mae < 0.8 * mae0, (mae0, mae)


def test_cpu_training_keeps_freed_heap_memory():
    """EOGS's CPU setup raises glibc's mmap and trim thresholds (methods/eogs/allocator.py);
    this machine is glibc Linux, so the setting must take effect, once per process."""
    from methods.eogs import allocator

    assert allocator.retain_freed_memory() is True
    assert allocator._state is True and allocator.retain_freed_memory() is True
