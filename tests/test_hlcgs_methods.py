"""HLC-GS, its ablations, dispersion-reg, eogs-replacement and hlcgs-replacement on the EOGS
backbone: registry, presets, the training hooks and the DSM-level diagnostics on planted
Gaussians; hlcgs-replacement reusing a finished hlcgs run through `bench run`."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from methods.scene import DSMGrid, Scene, SceneFrame, View
from methods.dispersion_reg.loss import dispersion_loss
from methods.eogs.config import EOGSConfig
from methods.eogs.export import nadir_camera
from methods.eogs.method import EOGSMethod
from methods.eogs.model import GaussianModel, rgb_to_sh
from methods.hlcgs.objective import hlc_losses
from methods.layers.backbone import HLCGSConfig
from methods.layers.config import HLCConfig
from methods.layers.diagnostics import contributor_statistics, layer_rasters
from methods.layers.schedule import eta
from methods.registry import get
from methods.layers.replacement import dominant_readout

E0, N0, SCALE = 431000.0, 3358000.0, 40.0
FRAME = SceneFrame(center=np.array([E0, N0, 0.0]), scale=SCALE)
LEFT, TOP = E0 - 16.0, N0 + 16.0
GRID = DSMGrid(crs="EPSG:32617", transform=(0.5, 0.0, LEFT, 0.0, -0.5, TOP), height=64, width=64)
MIN_ALT, MAX_ALT = 2.0, 30.0
CELL = (20, 30)
E_C, N_C = LEFT + 30.5 * 0.5, TOP - 20.5 * 0.5  # centre of CELL


def _scene():
    cam = nadir_camera(FRAME, GRID, margin=4)
    img = np.full((cam.height, cam.width, 3), 0.5, np.float32)
    view = View("v0", img, cam, 60.0, 180.0, np.array([0.0, -0.5, math.sqrt(0.75)]), "20150101", "train")
    return Scene("PLANTED", (view,), FRAME, MIN_ALT, MAX_ALT, GRID)


def _config(cls=HLCGSConfig, **hlc):
    cfg = cls(device="cpu")
    cfg = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, density=0.001))
    if hlc:
        cfg = dataclasses.replace(cfg, hlc=dataclasses.replace(cfg.hlc, **hlc))
    return cfg


def _plant(m, points, sigma_m=20.0, opacity=0.5):
    """Replace ``m``'s Gaussians by isotropic ones at UTM (E, N, h), front to back as given."""
    pts = torch.tensor(FRAME.to_world(np.asarray(points, np.float64)), dtype=torch.float32)
    n = len(pts)
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    m.model = GaussianModel({"means": pts, "f_dc": torch.full((n, 3), rgb_to_sh(0.5)),
                             "opacity_logit": torch.full((n,), math.log(opacity / (1 - opacity))),
                             "log_scales": torch.full((n, 3), math.log(sigma_m / SCALE)),
                             "quats": quats}, m.model.lrs, 1e-15)
    m.n_initial = n
    return m


TWO_LAYERS = [(E_C, N_C, 14.0), (E_C, N_C, 10.0)]  # alpha 0.5 each: omega 0.5 (14 m), 0.25 (10 m)


def _method(name, cfg):
    m = get(name)()
    m.setup(_scene(), cfg, seed=0)
    return _plant(m, TWO_LAYERS)


def test_registry_and_presets():
    for name in ("hlcgs", "hlcgs-no-rm", "hlcgs-no-drc", "hlcgs-no-sls", "dispersion-reg", "eogs-replacement"):
        assert isinstance(get(name).default_config("cpu"), HLCGSConfig), name
    paper = get("hlcgs").default_config("paper")
    assert (paper.schedule.iterations, paper.hlc.t_start, paper.hlc.warmup) == (10_000, 3000, 1000)
    assert paper.hlc == HLCConfig()
    cpu = get("hlcgs").default_config("cpu")
    ratio = cpu.schedule.iterations / 10_000
    assert (cpu.hlc.t_start, cpu.hlc.warmup) == (round(3000 * ratio), round(1000 * ratio))
    assert get("hlcgs-no-rm").default_config("cpu").hlc == dataclasses.replace(cpu.hlc, use_risk_map=False)
    assert get("hlcgs-no-drc").default_config("cpu").hlc == dataclasses.replace(cpu.hlc, lambda_dom=0.0)
    assert get("hlcgs-no-sls").default_config("cpu").hlc == dataclasses.replace(
        cpu.hlc, lambda_sec=0.0, lambda_far=0.0)
    assert get("eogs-replacement").checkpoint_source == "eogs"
    rep = _method("eogs-replacement", _config(t_start=1))
    disp = _method("dispersion-reg", _config(t_start=3))
    assert rep.contributors_needed(5) == 0  # trains exactly as EOGS
    K = HLCConfig().contributors
    assert (disp.contributors_needed(2), disp.contributors_needed(3)) == (0, K)
    assert rep.export_contributors_needed() == disp.export_contributors_needed() == K
    with pytest.raises(TypeError, match="HLCGSConfig"):
        get("hlcgs")().setup(_scene(), EOGSConfig(device="cpu"), 0)


def test_nadir_layer_diagnostics_of_two_planted_layers():
    m = _method("hlcgs", _config())
    res = m.export_dsm(GRID)
    d = res.diagnostics
    assert {"H_dom", "C_dom", "G_dom", "R_HLC", "opacity", "sigma_h"} <= set(d)
    assert "R_HLC_pre" not in d  # HLC never started
    # Layers: W = 0.5 (14 m) and 0.25 (10 m), footprint 0.5 each; S = W sqrt(0.5).
    S1, S2 = 0.5 * math.sqrt(0.5), 0.25 * math.sqrt(0.5)
    C, G = S1 / (S1 + S2), (S1 - S2) / S1
    assert d["H_dom"][CELL] == pytest.approx(14.0, abs=1e-3)
    assert d["C_dom"][CELL] == pytest.approx(C, abs=2e-3)
    assert d["G_dom"][CELL] == pytest.approx(G, abs=2e-3)
    # U_dom > 0 (Q_rel = C * 0.5 < tau_u), so the risk is positive wherever O >= 0.5.
    assert d["R_HLC"][CELL] > 0
    # EOGS's own readout composites the min_alt background: 0.5*14 + 0.25*10 + 0.25*2.
    assert res.elevation[CELL] == pytest.approx(10.0, abs=0.02)


def test_layer_rasters_are_nan_without_contributors():
    m = _method("hlcgs", _config())
    m.model.params["means"].data[:, 0] += 10.0  # move both Gaussians far out of every view
    seen = {}
    orig = type(m).nadir_statistics

    def spy(self, nadir):
        seen["stats"] = orig(self, nadir)
        return seen["stats"]

    m.nadir_statistics = spy.__get__(m)
    res = m.export_dsm(GRID)
    assert (seen["stats"].n_layers == 0).all()
    for name in ("H_dom", "C_dom", "G_dom", "R_HLC"):
        assert torch.isnan(layer_rasters(seen["stats"])[name]).all()
        assert np.isnan(res.diagnostics[name]).all()


class _Spy:
    """Wraps extra_losses to keep the main-render pieces it saw."""

    def __init__(self, m):
        self.seen = []
        inner = m.extra_losses

        def extra(step, main):
            out = inner(step, main)
            self.seen.append((step, main, {k: v.detach() for k, v in out.items()}))
            return out

        m.extra_losses = extra


def test_hlcgs_training_terms_are_eta_times_the_weighted_losses():
    m = _method("hlcgs", _config(t_start=2, warmup=4))
    spy = _Spy(m)
    assert m.contributors_needed(1) == 0 and m.contributors_needed(2) == m.config.hlc.contributors
    out1 = m.train_step(1)
    assert not any(k.startswith("hlc") for k in out1)
    out2 = m.train_step(2)
    step, main, terms = spy.seen[-1]
    assert step == 2 and set(terms) == {"hlc_dom", "hlc_sec", "hlc_far"}
    hc = m.config.hlc
    with torch.no_grad():
        stats = contributor_statistics(main.result, main.projection, main.opacities, main.gsd, hc)
        ref = hlc_losses(stats, hc)
    e = eta(2, hc)
    assert e == pytest.approx(1.5e-2 / 4)
    assert terms["hlc_far"].item() == pytest.approx(e * 0.35 * ref.far.item(), rel=1e-5)
    assert terms["hlc_sec"].item() == pytest.approx(e * 1.25 * ref.sec.item(), rel=1e-5)
    assert terms["hlc_dom"].item() == pytest.approx(e * 0.75 * ref.dom.item(), rel=1e-5, abs=1e-12)
    # The back layer (10 m, 4 m below the dominant one) is far: SLS is active.
    assert ref.far.item() > 0.05 and out2["hlc_far"] > 0
    info = m.info()["hlc_stats"]
    assert info["steps"] == 1 and info["L_far"] == pytest.approx(ref.far.item(), rel=1e-5)
    assert 0 < info["valid_share"] <= 1 and info["mean_risk"] > 0
    assert info["listed_opacity_share"] == pytest.approx(1.0, abs=1e-4)  # 2 Gaussians, K >= 2


def test_pre_hlc_risk_is_captured_once_exported_and_checkpointed():
    m = _method("hlcgs", _config(t_start=2))
    m.train_step(1)
    before = m.export_dsm(GRID).diagnostics["R_HLC"]
    m.train_step(2)  # captures the risk of the model as it was after step 1
    pre = m.export_dsm(GRID).diagnostics["R_HLC_pre"]
    np.testing.assert_array_equal(pre, before)
    m.train_step(3)
    np.testing.assert_array_equal(m.export_dsm(GRID).diagnostics["R_HLC_pre"], before)
    other = _method("hlcgs", _config(t_start=2))
    other.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(other.export_dsm(GRID).diagnostics["R_HLC_pre"], before)
    shifted = dataclasses.replace(GRID, transform=(0.5, 0.0, LEFT + 1.0, 0.0, -0.5, TOP))
    assert "R_HLC_pre" not in other.export_dsm(shifted).diagnostics  # captured on another grid


def test_dispersion_reg_term():
    m = _method("dispersion-reg", _config(t_start=1, warmup=2))
    spy = _Spy(m)
    m.train_step(1)
    step, main, terms = spy.seen[-1]
    assert set(terms) == {"dispersion"}
    res, proj, cam = main.result, main.projection, main.camera
    from methods.eogs.rasterizer import contributor_weights, rasterize

    with torch.no_grad():  # the reference: the id lists of a PyTorch render of the same view
        ids = rasterize(proj.means2d, proj.conics, main.opacities, proj.altitude[:, None],
                        proj.altitude, cam.width, cam.height, backend="torch",
                        num_contributors=m.config.hlc.contributors)
        assert torch.equal(ids.num_contributors, res.num_contributors)
        _, _, omega, h = contributor_weights(ids.contributors, proj.means2d, proj.conics,
                                             main.opacities, proj.altitude, backend="torch")
        ref = dispersion_loss(omega, h, ids.num_contributors.long(), m.config.hlc)
    assert terms["dispersion"].item() == pytest.approx(eta(1, m.config.hlc) * ref.item(), rel=1e-5)
    # Both Gaussians have pixel opacity a(u): omega = a, a (1 - a), so sigma_h = 4 sqrt(1 - a) /
    # (2 - a), from 1.886 m at the centre (a = 0.5) to 1.970 m at the edge of Omega (O = 0.5).
    sd = lambda a: 4 * math.sqrt(1 - a) / (2 - a)  # noqa: E731
    assert sd(0.5) - 1e-4 < ref.item() < sd(1 - math.sqrt(0.5))


def test_dispersion_loss_by_hand():
    D = torch.float64
    # Pixel 0: O = 0.75, sigma = 4 sqrt(0.5 * 0.25) / 0.75; pixel 1: O = 0.9, sigma = 0;
    # pixel 2: O = 0.3 < 0.5, not valid.
    omega = torch.tensor([[0.5, 0.25], [0.9, 0.0], [0.2, 0.1]], dtype=D)
    h = torch.tensor([[14.0, 10.0], [5.0, 0.0], [30.0, 0.0]], dtype=D)
    loss = dispersion_loss(omega, h, torch.tensor([2, 1, 2]), HLCConfig())
    s0 = 4 * math.sqrt(0.5 * 0.25) / 0.75
    assert loss.item() == pytest.approx(0.75 * s0 / (0.75 + 0.9), rel=1e-6)


def test_dominant_readout_by_hand():
    alt = torch.tensor([10.0, 10.0, 10.0, 10.0])
    H = torch.tensor([14.0, 14.0, 14.0, 0.0])
    C = torch.tensor([0.45, 0.44, 0.9, 0.0])
    G = torch.tensor([0.15, 0.9, 0.1, 0.0])
    n = torch.tensor([2, 2, 2, 0])
    out, replaced = dominant_readout(alt, H, C, G, n, 0.45, 0.15)
    assert replaced.tolist() == [True, False, False, False]  # thresholds are inclusive
    assert out.tolist() == [14.0, 10.0, 10.0, 10.0]
    with pytest.raises(ValueError, match="C_dom shape"):
        dominant_readout(alt, H, C[:2], G, n, 0.45, 0.15)


def test_replacement_reads_the_dominant_height_where_confident():
    m = _method("eogs-replacement", _config())
    res = m.export_dsm(GRID)
    assert "_replaced_elevation" not in res.diagnostics
    assert res.diagnostics["replaced"][CELL] == 1.0
    assert res.elevation[CELL] == pytest.approx(14.0, abs=1e-3)  # H_dom instead of EOGS's 10.0
    # G_dom = 0.5 < tau_g = 0.6: nothing replaced, the EOGS DSM exactly.
    strict = _method("eogs-replacement", _config(tau_g=0.6))
    base = EOGSMethod.export_dsm(strict, GRID).diagnostics["_replaced_elevation"]
    out = strict.export_dsm(GRID)
    assert np.nanmax(out.diagnostics["replaced"]) == 0.0
    np.testing.assert_allclose(out.elevation, base, atol=1e-5)


def test_replacement_loads_a_finished_eogs_state_dict():
    eogs = EOGSMethod()
    eogs.setup(_scene(), dataclasses.replace(EOGSConfig(device="cpu"),
                                             init=dataclasses.replace(EOGSConfig().init, density=0.001)), 0)
    _plant(eogs, TWO_LAYERS)
    eogs.train_step(1)
    eogs_dsm = eogs.export_dsm(GRID).elevation
    rep = get("eogs-replacement")()
    rep.setup(_scene(), _config(tau_g=0.6), 0)
    rep.load_state_dict(eogs.state_dict())
    np.testing.assert_allclose(rep.export_dsm(GRID).elevation, eogs_dsm, atol=1e-4)
    rep_conf = get("eogs-replacement")()
    rep_conf.setup(_scene(), _config(), 0)
    rep_conf.load_state_dict(eogs.state_dict())
    out = rep_conf.export_dsm(GRID)
    assert out.diagnostics["replaced"][CELL] == 1.0
    assert out.elevation[CELL] == pytest.approx(out.diagnostics["H_dom"][CELL], abs=1e-4)
    assert abs(out.elevation[CELL] - eogs_dsm[CELL]) > 2.0


def test_hlcgs_replacement_trains_as_hlcgs_and_reads_out_like_eogs_replacement():
    from bench.hashing import to_plain

    cls = get("hlcgs-replacement")
    assert cls.checkpoint_source == "hlcgs" and cls.name == "hlcgs-replacement"
    for preset in ("cpu", "paper", "tiny"):
        assert cls.default_config(preset) == get("hlcgs").default_config(preset)
    cfg = cls.default_config("cpu")
    src = to_plain(get("hlcgs").default_config("cpu"))
    assert cls.accepts_checkpoint(src, cfg)
    assert not cls.accepts_checkpoint(dict(src, schedule=dict(src["schedule"], iterations=7)), cfg)
    K = HLCConfig().contributors
    hr, er = _method("hlcgs-replacement", _config(t_start=3)), _method("eogs-replacement", _config(t_start=3))
    assert (hr.contributors_needed(2), hr.contributors_needed(3)) == (0, K)  # HLC's schedule
    assert er.contributors_needed(3) == 0
    # the same planted model: the same replacement DSM as eogs-replacement's, H_dom (14 m) where
    # confident, while hlcgs itself reads the blend (10 m)
    out, ref = hr.export_dsm(GRID), er.export_dsm(GRID)
    plain = _method("hlcgs", _config()).export_dsm(GRID)
    assert out.diagnostics["replaced"][CELL] == 1.0 and "_replaced_elevation" not in out.diagnostics
    assert out.elevation[CELL] == pytest.approx(14.0, abs=1e-3)
    assert plain.elevation[CELL] == pytest.approx(10.0, abs=0.1)
    np.testing.assert_allclose(out.elevation, ref.elevation, atol=1e-5)
    np.testing.assert_array_equal(out.diagnostics["replaced"], ref.diagnostics["replaced"])
    # nothing confident enough (G_dom = 0.5 < tau_g = 0.6): hlcgs's own DSM
    strict = _method("hlcgs-replacement", _config(tau_g=0.6)).export_dsm(GRID)
    assert np.nanmax(strict.diagnostics["replaced"]) == 0.0
    np.testing.assert_allclose(strict.elevation, plain.elevation, atol=1e-5)


def test_hlcgs_replacement_keeps_the_pre_hlc_risk_of_the_hlcgs_state():
    m = _method("hlcgs", _config(t_start=2))
    m.train_step(1)
    m.train_step(2)  # captures R_HLC_pre
    pre = m.export_dsm(GRID).diagnostics["R_HLC_pre"]
    rep = _method("hlcgs-replacement", _config(t_start=2))
    rep.load_state_dict(m.state_dict())
    out = rep.export_dsm(GRID)
    np.testing.assert_array_equal(out.diagnostics["R_HLC_pre"], pre)
    assert "replaced" in out.diagnostics and "replaced" not in m.export_dsm(GRID).diagnostics


def test_hlcgs_replacement_reuses_the_hlcgs_run_and_only_re_exports(tiny_root, tmp_path, capsys):
    from bench import records
    from bench.cli import main
    from metrics.raster_io import read_raster

    code = main(["run", "--methods", "hlcgs-replacement,hlcgs", "--aois", "SYN_SUBURB",
                 "--data-root", str(tiny_root), "--preset", "tiny", "--set", "iterations=8",
                 "--set", "tau_c=0.25", "--set", "tau_g=0.0",  # ~7 % of cells kept, ~24 % replaced
                 "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    got = {r.record["method"]: r for r in records.load_records(tmp_path)}
    src, rep = got["hlcgs"], got["hlcgs-replacement"]
    assert src.record["steps"] == 8 and rep.record["steps"] == 0  # the source ran first
    assert rep.record["reused_checkpoint"]["run"] == str(src.folder.resolve())
    a, b = (read_raster(r.folder / "dsm.tif").data for r in (src, rep))
    replaced = read_raster(rep.folder / "diag_replaced.tif").data
    h_dom = read_raster(rep.folder / "diag_H_dom.tif").data
    np.testing.assert_array_equal(h_dom, read_raster(src.folder / "diag_H_dom.tif").data)
    untouched = replaced == 0
    assert untouched.any() and (replaced == 1).any()
    np.testing.assert_allclose(b[untouched], a[untouched], atol=1e-4)  # hlcgs's own readout
    full = replaced == 1
    np.testing.assert_allclose(b[full], h_dom[full], atol=1e-3)  # H_dom where every pixel took it


def test_far_layer_loss_gradient_suppresses_the_back_layer():
    """Through the real rasterizer and contributor weights: more opacity in the front (dominant)
    layer or less in the far back layer lowers L_far and L_sec."""
    m = _method("hlcgs", _config())
    cam = m.cameras[0]
    logit = m.model.params["opacity_logit"]
    res, proj, opac = m._render(cam, m.model.colours(), 1, torch.zeros(3), 32)
    stats = contributor_statistics(res, proj, opac, 0.5, m.config.hlc)
    losses = hlc_losses(stats, m.config.hlc)
    g_far, = torch.autograd.grad(losses.far, logit, retain_graph=True)
    g_sec, = torch.autograd.grad(losses.sec, logit)
    assert g_far[0] < 0 < g_far[1]  # Gaussian 0 at 14 m in front, Gaussian 1 at 10 m behind
    assert g_sec[0] < 0 < g_sec[1]


# ---------------------------------------------------------------------------- gradient diagnostics
def _short_run(name, record=True, iterations=4, **hlc):
    """``iterations`` steps on the planted layers, HLC from step 2, shadows and consistency from
    step 3 (so EOGS's part of the loss has several terms): the losses of every step and the
    method."""
    cfg = _config(t_start=2, warmup=2, **hlc)
    cfg = dataclasses.replace(cfg, schedule=dataclasses.replace(
        cfg.schedule, iterations=iterations, shadow_start=2, consistency_start=2))
    m = _method(name, cfg)
    m.gradient_diagnostics = record
    return m, [m.train_step(t) for t in range(1, iterations + 1)]


def test_hlc_gradients_are_recorded_at_t_start_middle_and_last_step():
    from methods.hlcgs.gradient_diagnostics import diagnostic_steps

    hc = HLCConfig(t_start=12, warmup=4)
    assert diagnostic_steps(hc, 40) == (12, 26, 40)
    assert diagnostic_steps(hc, 12) == (12,) and diagnostic_steps(hc, 11) == ()
    assert diagnostic_steps(hc, 13) == (12, 13)
    m, outs = _short_run("hlcgs", iterations=5)
    got = m.info()["hlc_gradients"]
    assert got["parameters"] == ["means", "f_dc", "opacity_logit", "log_scales", "quats"]
    entries = got["steps"]
    assert [e["step"] for e in entries] == [2, 3, 5]
    hc = m.config.hlc
    for e in entries:
        g = e["grad_norm"]
        assert set(g) == {"L_dom", "L_sec", "L_far", "hlc_dom", "hlc_sec", "hlc_far", "eogs", "total"}
        assert all(math.isfinite(v) and v >= 0 for v in g.values()), g
        assert e["eta"] == eta(e["step"], hc)
        # the weighted norms are |eta lambda| times the unweighted ones
        for term, loss, lam in (("hlc_dom", "L_dom", hc.lambda_dom), ("hlc_sec", "L_sec", hc.lambda_sec),
                                ("hlc_far", "L_far", hc.lambda_far)):
            assert g[term] == pytest.approx(e["eta"] * lam * g[loss], rel=1e-12)
        # the planted back layer is far (SLS acts) and DRC acts on part of Omega
        assert g["L_sec"] > 0 and g["L_far"] > 0 and g["L_dom"] > 0 and g["eogs"] > 0
        assert 0 < e["drc_active_share"] < 1 and 0 < e["omega_share"] <= 1
        # the total's gradient is the sum of the parts': its norm lies within the triangle bounds
        parts = g["eogs"] + g["hlc_dom"] + g["hlc_sec"] + g["hlc_far"]
        assert g["total"] <= parts * (1 + 1e-9)
        assert g["total"] >= g["eogs"] - g["hlc_dom"] - g["hlc_sec"] - g["hlc_far"] - 1e-9
    assert "gradient_diagnostics" in m.info()["timings_s"]


def test_hlc_gradients_check_the_total_against_one_autograd_call():
    """The recorded total is the norm of the step's own gradient (what total.backward() gives)."""
    from methods.hlcgs.gradient_diagnostics import eogs_part, gradient_norms
    from methods.layers.diagnostics import contributor_statistics as cs

    m = _method("hlcgs", _config(t_start=1))
    res, proj, opac = m._render(m.cameras[0], m.model.colours(), 1, torch.zeros(3), 64)
    hc = m.config.hlc
    losses = hlc_losses(cs(res, proj, opac, 0.5, hc), hc)
    photometric = (res.features[..., :3] - 0.2).abs().mean()
    terms = {"photometric": photometric, "hlc_dom": 0.1 * losses.dom, "hlc_sec": 0.2 * losses.sec,
             "hlc_far": 0.3 * losses.far}
    weights = dict.fromkeys(terms, 1.0)
    cfg = dataclasses.replace(hc, lambda_dom=0.1, lambda_sec=0.2, lambda_far=0.3)
    norms = gradient_norms(losses, eogs_part(terms, weights), list(m.model.params.values()), cfg, 1.0)
    total = sum(terms.values())
    grads = torch.autograd.grad(total, list(m.model.params.values()), allow_unused=True,
                                retain_graph=True)
    ref = math.sqrt(sum(float((g.double() ** 2).sum()) for g in grads if g is not None))
    assert norms["total"] == pytest.approx(ref, rel=1e-5)
    g_eogs = torch.autograd.grad(photometric, list(m.model.params.values()), allow_unused=True)
    assert norms["eogs"] == pytest.approx(
        math.sqrt(sum(float((g.double() ** 2).sum()) for g in g_eogs if g is not None)), rel=1e-6)


def test_no_drc_has_a_zero_weighted_dom_gradient_but_not_sec():
    m, _ = _short_run("hlcgs-no-drc", iterations=3, lambda_dom=0.0)
    entries = m.info()["hlc_gradients"]["steps"]
    assert [e["step"] for e in entries] == [2, 3]
    for e in entries:
        g = e["grad_norm"]
        assert g["hlc_dom"] == 0.0 and g["hlc_sec"] > 0 and g["hlc_far"] > 0
        assert g["L_dom"] > 0  # still measured, unweighted: what DRC would push with


def test_recording_hlc_gradients_leaves_training_unchanged():
    a, out_a = _short_run("hlcgs", record=True)
    b, out_b = _short_run("hlcgs", record=False)
    assert "hlc_gradients" in a.info() and "hlc_gradients" not in b.info()
    assert out_a == out_b  # every loss term of every step, bit for bit
    for k in a.model.params:
        assert torch.equal(a.model.params[k], b.model.params[k]), k
    for p, q in zip(a.radiometry.parameters(), b.radiometry.parameters()):
        assert torch.equal(p, q)


def test_hlc_gradients_reach_the_record_and_the_report(tiny_root, tmp_path, capsys):
    from bench import records
    from bench.cli import main
    from bench.report.hlc_gradients import hlc_gradient_table
    from bench.report.runs import load_selection

    code = main(["run", "--methods", "hlcgs,hlcgs-no-drc", "--aois", "SYN_SUBURB",
                 "--data-root", str(tiny_root), "--preset", "tiny", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    got = {r.record["method"]: r.record for r in records.load_records(tmp_path, strict=True)}
    for name in ("hlcgs", "hlcgs-no-drc"):  # tiny: 40 steps, T_start 12
        entries = got[name]["method_info"]["hlc_gradients"]["steps"]
        assert [e["step"] for e in entries] == [12, 26, 40], name
    no_drc = got["hlcgs-no-drc"]["method_info"]["hlc_gradients"]["steps"]
    assert all(e["grad_norm"]["hlc_dom"] == 0.0 < e["grad_norm"]["hlc_sec"] for e in no_drc)
    (table,) = hlc_gradient_table(load_selection(tmp_path))
    df = table.values()
    assert list(df["Step"]) == ["12 (T_start)", "26 (middle)", "40 (last)"] * 2
    assert list(df["Method"]) == ["HLC-GS w/o DRC"] * 3 + ["HLC-GS"] * 3
    rec = {e["step"]: e for e in got["hlcgs"]["method_info"]["hlc_gradients"]["steps"]}
    row = df[df["Method"] == "HLC-GS"].iloc[0]  # one seed: the means are the values
    g = rec[12]["grad_norm"]
    assert row["gradient norm ‖∇ η λ_sec L_sec‖"] == pytest.approx(g["hlc_sec"])
    assert row["ratio dom / sec"] == pytest.approx(g["hlc_dom"] / g["hlc_sec"])
    assert row["DRC active (% of Ω)"] == pytest.approx(100 * rec[12]["drc_active_share"])
    assert (df[df["Method"] == "HLC-GS w/o DRC"]["ratio dom / sec"] == 0).all()
    assert "HLC gradient diagnostics" in table.to_markdown()
    assert hlc_gradient_table(load_selection(tmp_path / "none"))[0].startswith(
        "HLC gradient diagnostics: omitted")
