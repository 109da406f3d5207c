"""The native CPU layer walk (csrc/layers_cpu.cpp) against the PyTorch reference walk: values of
every statistic and the gradients of every differentiable one, on views that exercise the
block tail, empty pixels, truncated and full lists, both groupings and both footprints."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from methods.hlcgs.objective import hlc_losses
from methods.layers.backend import resolve_backend
from methods.layers.config import HLCConfig
from methods.layers.statistics import height_dispersion, layer_statistics

PIXEL = ("opacity", "sigma_h", "rho_sigma", "rho_tail", "H_dom", "C_dom", "G_dom", "q_foot_bar",
         "q_rel", "U_dom", "R_hlc", "B_sec", "F_far", "n_layers", "m", "dominant_entry", "valid")
ENTRY = ("layers_through", "layer_end", "W", "h_bar", "q_foot", "S", "M_far", "q_rel_k")


def view(H, W, K, dtype, seed=0, entry_major=False):
    """An H x W view with 0..K contributors per pixel (some empty, some full), altitudes falling
    front to back in 0.1-0.7 m steps with 1-6 m jumps; garbage (finite) in the padding."""
    g = torch.Generator().manual_seed(seed)
    count = torch.randint(0, K + 1, (H, W), generator=g)
    count.view(-1)[:7] = K
    count.view(-1)[7:11] = 0
    alpha = torch.rand(H, W, K, generator=g, dtype=torch.float64) * 0.6 + 0.02
    T = torch.cumprod(torch.cat([torch.ones(H, W, 1, dtype=torch.float64), 1 - alpha[..., :-1]], -1), -1)
    jumps = (torch.rand(H, W, K, generator=g) < 0.2) * (1 + 5 * torch.rand(H, W, K, generator=g, dtype=torch.float64))
    h = 35.0 - torch.cumsum(torch.rand(H, W, K, generator=g, dtype=torch.float64) * 0.6 + 0.1 + jumps, -1)
    listed = torch.arange(K) < count.unsqueeze(-1)
    omega = torch.where(listed, alpha * T, torch.full_like(alpha, 7.0))
    h = torch.where(listed, h, torch.full_like(h, -999.0))
    out = [x.to(dtype) for x in (alpha, omega, h)]
    if entry_major:  # the layout of the native contributor_weights: [H, W, K] views of [K, H, W]
        out = [x.permute(2, 0, 1).contiguous().permute(1, 2, 0) for x in out]
    return (*out, count)


def run(backend, alpha, omega, h, count, cfg, per_entry=True):
    omega = omega.detach().clone().requires_grad_(True) if omega.is_contiguous() else \
        omega.detach().permute(2, 0, 1).clone().permute(1, 2, 0).requires_grad_(True)
    h = h.detach().clone().requires_grad_(True) if h.is_contiguous() else \
        h.detach().permute(2, 0, 1).clone().permute(1, 2, 0).requires_grad_(True)
    s = layer_statistics(alpha, omega, h, count, 0.4, cfg, per_entry=per_entry, backend=backend)
    losses = hlc_losses(s, cfg)
    # Every differentiable output carries weight: the three loss terms and O(u) itself.
    (losses.dom + losses.sec + 0.5 * losses.far + 1e-3 * s.opacity.sum()).backward()
    return s, omega.grad, h.grad


CONFIGS = {
    "default": HLCConfig(),
    "previous-nofoot": HLCConfig(layer_grouping="previous", footprint="none"),
    "tight": HLCConfig(tau_h_min=0.3, tau_c=0.2, tau_g=0.05, tau_u=0.9),
    "q_foot-sum": HLCConfig(q_foot="sum"),
}


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 2e-4)])
def test_native_walk_matches_the_reference(name, dtype, tol):
    cfg = CONFIGS[name]
    # 19 x 29 = 551 pixels: two full blocks of 256 lanes and a partial one.
    alpha, omega, h, count = view(19, 29, 24, dtype, seed=3)
    ref, g_omega_ref, g_h_ref = run("torch", alpha, omega, h, count, cfg)
    nat, g_omega, g_h = run("cpu", alpha, omega, h, count, cfg)
    assert int((ref.n_layers > 2).sum()) > 50  # the data exercises multi-layer pixels
    for f in PIXEL + ENTRY:
        a, b = getattr(ref, f).double(), getattr(nat, f).double()
        assert a.shape == b.shape, f
        # H_dom and h_bar are altitudes of tens of metres: their float32 rounding is larger.
        scale = 40.0 if f in ("H_dom", "h_bar") else 1.0
        torch.testing.assert_close(b, a, atol=tol * scale, rtol=0, msg=f)
    scale = float(g_omega_ref.abs().max())
    assert scale > 0 and float(g_h_ref.abs().max()) > 0
    torch.testing.assert_close(g_omega, g_omega_ref, atol=tol * scale, rtol=0)
    torch.testing.assert_close(g_h, g_h_ref, atol=tol * float(g_h_ref.abs().max()), rtol=0)


def test_entry_major_inputs_give_the_same_result_and_entry_major_gradients():
    cfg = HLCConfig()
    pix = view(9, 31, 16, torch.float32, seed=5)
    ent = view(9, 31, 16, torch.float32, seed=5, entry_major=True)
    a, ga, gha = run("cpu", *pix, cfg)
    b, gb, ghb = run("cpu", *ent, cfg)
    for f in PIXEL:
        torch.testing.assert_close(getattr(b, f), getattr(a, f), msg=f)
    torch.testing.assert_close(gb, ga)
    torch.testing.assert_close(ghb, gha)


def _tile_major(x, H, W, fill):
    """[H, W, ...] -> [tiles, 256, ...] in the native render's tile order (padding lanes = fill);
    tensors with a K axis come back as [tiles, 256, K] views of [tiles, K, 256] storage."""
    th, tw = -(-H // 16), -(-W // 16)
    pad = torch.full((th * 16, tw * 16, *x.shape[2:]), fill, dtype=x.dtype)
    pad[:H, :W] = x
    t = pad.reshape(th, 16, tw, 16, *x.shape[2:]).transpose(1, 2).reshape(th * tw, 256, *x.shape[2:])
    return t.transpose(1, 2).contiguous().transpose(1, 2) if x.dim() == 3 else t


def test_tile_major_inputs_give_the_same_statistics_and_tile_major_gradients():
    """The native render's tile order (RasterResult.listed): the walk reads the [tiles, K, 256]
    blocks in place; mapped back to the image, the statistics and gradients equal those of the
    same contributors in [H, W, K] (padding lanes: no contributors, so invalid)."""
    from functools import partial

    from methods.eogs.rasterizer import tiles_to_image

    cfg = HLCConfig()
    H, W = 37, 45  # 3 x 3 tiles, the last row and column partial
    img = view(H, W, 20, torch.float32, seed=7)
    tiles = [_tile_major(x, H, W, 0.0) for x in img[:3]] + [_tile_major(img[3], H, W, 0)]
    assert tiles[1].transpose(1, 2).is_contiguous()
    ref, g_ref, gh_ref = run("cpu", *img, cfg, per_entry=False)
    omega = tiles[1].detach().transpose(1, 2).clone().requires_grad_(True)
    h = tiles[2].detach().transpose(1, 2).clone().requires_grad_(True)
    s = layer_statistics(tiles[0], omega.transpose(1, 2), h.transpose(1, 2), tiles[3], 0.4, cfg,
                         per_entry=False, backend="cpu")
    losses = hlc_losses(s, cfg)
    (losses.dom + losses.sec + 0.5 * losses.far + 1e-3 * s.opacity.sum()).backward()
    to_image = partial(tiles_to_image, H, W)
    back = s.map_pixels(to_image)
    assert float(s.valid.sum()) == float(ref.valid.sum()) > 0  # padding lanes are not valid
    for f in PIXEL:
        torch.testing.assert_close(getattr(back, f), getattr(ref, f), msg=f)
    assert omega.grad.shape == (9, 20, 256) and float(g_ref.abs().max()) > 0
    torch.testing.assert_close(to_image(omega.grad.transpose(1, 2)), g_ref)
    torch.testing.assert_close(to_image(h.grad.transpose(1, 2)), gh_ref)


def test_per_entry_false_keeps_the_pixel_fields_and_drops_the_entry_fields():
    cfg = HLCConfig()
    alpha, omega, h, count = view(7, 11, 12, torch.float32, seed=1)
    for backend in ("torch", "cpu"):
        full, g_full, _ = run(backend, alpha, omega, h, count, cfg)
        light, g_light, _ = run(backend, alpha, omega, h, count, cfg, per_entry=False)
        for f in PIXEL:
            torch.testing.assert_close(getattr(light, f), getattr(full, f), msg=f)
        torch.testing.assert_close(g_light, g_full)
        assert all(getattr(light, f) is None for f in ENTRY)
        with pytest.raises(ValueError, match="per_entry=True"):
            light.by_layer("W")


def test_height_dispersion_native_matches_reference():
    alpha, omega, h, count = view(13, 23, 20, torch.float64, seed=2)
    out = {}
    for backend in ("torch", "cpu"):
        o = omega.clone().requires_grad_(True)
        hh = h.clone().requires_grad_(True)
        sigma, O = height_dispersion(o, hh, count, 1e-8, backend=backend)
        (sigma.sum() + 0.1 * O.sum()).backward()
        out[backend] = (sigma.detach(), O.detach(), o.grad, hh.grad)
    for a, b in zip(out["torch"], out["cpu"]):
        torch.testing.assert_close(b, a, atol=1e-10, rtol=0)
    assert float(out["cpu"][0].max()) > 1.0  # multi-layer pixels disperse by metres


def test_backend_choice():
    x = torch.zeros(2, 3)
    assert resolve_backend("torch", x) == "torch"
    assert resolve_backend("auto", x) == "cpu"  # the extension builds on every supported machine
    assert resolve_backend("auto", x.half()) == "torch"
    with pytest.raises(ValueError, match="float32/float64 CPU"):
        resolve_backend("cpu", x.half())
    with pytest.raises(ValueError, match="backend must be one of"):
        resolve_backend("gpu", x)


def test_native_rejects_bad_counts_with_one_line_errors():
    alpha, omega, h, count = view(3, 4, 5, torch.float32)
    with pytest.raises(ValueError, match=r"\[0, 5\]"):
        layer_statistics(alpha, omega, h, count * 0 + 6, 0.4, HLCConfig(), backend="cpu")
    cfg = dataclasses.replace(HLCConfig(), layer_grouping="previous")
    s = layer_statistics(alpha, omega, h, count * 0, 0.4, cfg, backend="cpu")
    assert not s.n_layers.any() and not s.opacity.any() and not s.R_hlc.any()
