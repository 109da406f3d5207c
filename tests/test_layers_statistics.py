"""HLC-GS height-layer statistics (paper eqs. 2-14) on hand-built contributor lists."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from methods.hlcgs.objective import hlc_losses
from methods.layers.config import HLCConfig
from methods.layers.contributors import entry_mask
from methods.layers.statistics import layer_statistics
from methods.layers.walk_torch import assign_layers

D = torch.float64
GSD = 0.5  # tau_h = clip(2 * 0.5, 0.5, 1.5) = 1.0 m
EPS = HLCConfig().eps


@pytest.fixture(params=["torch", "cpu"])
def backend(request):
    """Every statistics test runs on the PyTorch reference and on the native CPU walk."""
    return request.param


def composite(alpha_rows):
    """(alpha, omega) [P, K] from per-pixel alpha lists (zero-padded), front to back."""
    K = max(len(r) for r in alpha_rows)
    a = torch.zeros(len(alpha_rows), K, dtype=D)
    for p, r in enumerate(alpha_rows):
        a[p, : len(r)] = torch.tensor(r, dtype=D)
    T = torch.cumprod(torch.cat([torch.ones(len(alpha_rows), 1, dtype=D), 1 - a[:, :-1]], 1), 1)
    return a, a * T


def pad(rows, K, fill=0.0):
    out = torch.full((len(rows), K), fill, dtype=D)
    for p, r in enumerate(rows):
        out[p, : len(r)] = torch.tensor(r, dtype=D)
    return out


# Pixel 0: clean single layer. Pixel 1: two separated layers (hand-computed below).
CLEAN_H, CLEAN_A = [20.0, 19.8, 19.6], [0.9, 0.9, 0.9]
TWO_H, TWO_A = [30.0, 29.6, 25.0, 24.8], [0.6, 0.5, 0.8, 0.5]


def two_pixel_view():
    alpha, omega = composite([CLEAN_A, TWO_A])
    h = pad([CLEAN_H, TWO_H], 4, fill=-999.0)  # padding holds garbage on purpose
    alpha[0, 3] = 0.7
    omega[0, 3] = 0.3
    count = torch.tensor([3, 4])
    return alpha, omega, h, count


def test_clean_single_layer_pixel_has_zero_risk_and_no_far_layer(backend):
    alpha, omega, h, count = two_pixel_view()
    s = layer_statistics(alpha, omega, h, count, GSD, HLCConfig(), backend=backend)
    assert s.n_layers[0] == 1
    assert s.C_dom[0].item() == pytest.approx(1.0, abs=1e-6)
    assert s.G_dom[0].item() == pytest.approx(1.0, abs=1e-6)
    # Q_rel = C_dom * Q_foot_bar = 0.9 >= tau_u: reliable, so U_dom = 0.
    assert s.q_foot_bar[0].item() == pytest.approx(0.9, abs=1e-6)
    assert s.U_dom[0].item() == 0.0
    # Its sigma_h is the smaller of the two, below Q_0.75, so rho_sigma = rho_tail = 0.
    assert s.rho_sigma[0].item() == 0.0 and s.rho_tail[0].item() == 0.0
    assert s.R_hlc[0].item() == 0.0
    assert not s.M_far[0].any()
    assert s.layer_end[0].tolist() == [0.0, 0.0, 1.0, 0.0]  # the layer closes at its last entry
    assert s.B_sec[0].item() == 0.0 and s.F_far[0].item() == 0.0


def test_two_separated_layers_match_hand_computation(backend):
    alpha, omega, h, count = two_pixel_view()
    cfg = HLCConfig()
    s = layer_statistics(alpha, omega, h, count, GSD, cfg, backend=backend)
    # omega = alpha * T: 0.6, 0.5*0.4 = 0.2, 0.8*0.2 = 0.16, 0.5*0.04 = 0.02.
    w = [0.6, 0.2, 0.16, 0.02]
    assert s.layer_id[1].tolist() == [0, 0, 1, 1]
    W1, W2 = 0.8, 0.18
    O = 0.98
    h1 = (0.6 * 30.0 + 0.2 * 29.6) / (W1 + EPS)
    h2 = (0.16 * 25.0 + 0.02 * 24.8) / (W2 + EPS)
    qf1 = (0.6 * 0.6 + 0.2 * 0.5) / (W1 + EPS)
    qf2 = (0.16 * 0.8 + 0.02 * 0.5) / (W2 + EPS)
    S1, S2 = W1 * math.sqrt(qf1 + EPS), W2 * math.sqrt(qf2 + EPS)
    C = S1 / (S1 + S2 + EPS)
    G = (S1 - S2) / (S1 + EPS)
    qbar = (0.6 * 0.6 + 0.2 * 0.5 + 0.16 * 0.8 + 0.02 * 0.5) / (O + EPS)
    qrel = C * qbar
    U = (C - 0.45) / 0.55 * (G - 0.15) / 0.85 * (0.55 - qrel)
    qrel2 = math.sqrt(0.5 * qf2)
    B = W2 * (1 - qrel2) / (O + EPS)
    F = W2 / (O + EPS)
    mean = sum(wi * hi for wi, hi in zip(w, TWO_H)) / (O + EPS)
    sigma = math.sqrt(sum(wi * (hi - mean) ** 2 for wi, hi in zip(w, TWO_H)) / (O + EPS))

    got = lambda t: t[1].item()  # noqa: E731
    np.testing.assert_allclose(s.by_layer("W")[1].numpy(), [W1, W2], atol=1e-6)
    np.testing.assert_allclose(s.by_layer("h_bar")[1].numpy(), [h1, h2], atol=1e-6)
    np.testing.assert_allclose(s.by_layer("q_foot")[1].numpy(), [qf1, qf2], atol=1e-6)
    np.testing.assert_allclose(s.by_layer("S")[1].numpy(), [S1, S2], atol=1e-6)
    assert got(s.m) == 0
    assert got(s.H_dom) == pytest.approx(h1, abs=1e-6)
    assert got(s.C_dom) == pytest.approx(C, abs=1e-6)
    assert got(s.G_dom) == pytest.approx(G, abs=1e-6)
    assert got(s.q_rel) == pytest.approx(qrel, abs=1e-6)
    assert U > 0.01 and got(s.U_dom) == pytest.approx(U, abs=1e-6)
    assert s.by_layer("M_far")[1].tolist() == [0.0, 1.0]
    assert got(s.B_sec) == pytest.approx(B, abs=1e-6)
    assert got(s.F_far) == pytest.approx(F, abs=1e-6)
    assert got(s.sigma_h) == pytest.approx(sigma, abs=1e-6)
    # Two valid pixels: linear-interpolation quantiles between sigma_0 < sigma_1.
    s0 = s.sigma_h[0].item()
    q = lambda p: s0 + p * (sigma - s0)  # noqa: E731
    rho_sigma = min(1.0, (sigma - q(0.75)) / (q(0.95) - q(0.75)))
    rho_tail = min(1.0, (sigma - q(0.90)) / (q(0.99) - q(0.90)))
    assert rho_sigma == 1.0 and rho_tail == 1.0
    assert got(s.rho_sigma) == pytest.approx(rho_sigma, abs=1e-6)
    assert got(s.R_hlc) == pytest.approx((rho_sigma + U) * O * (1 + 3 * rho_tail), abs=1e-6)
    losses = hlc_losses(s, cfg)
    R1 = (rho_sigma + U) * O * 4
    assert losses.dom.item() == pytest.approx(R1 * U * rho_sigma / (R1 + EPS), abs=1e-6)
    assert losses.sec.item() == pytest.approx(R1 * B / (R1 + EPS), abs=1e-6)
    assert losses.far.item() == pytest.approx(R1 * F / (R1 + EPS), abs=1e-6)
    assert losses.total.item() == pytest.approx(0.75 * losses.dom.item() + 1.25 * losses.sec.item()
                                                + 0.35 * losses.far.item(), abs=1e-12)


@pytest.mark.parametrize("reading", ["mean", "sum"])
def test_q_foot_readings_of_a_two_layer_pixel(backend, reading):
    """Q_foot,k (eqs. 4, 10) as the omega-weighted mean of alpha over layer k or as the plain
    sum of omega alpha, on pixel 1 of two_pixel_view (layers 30 / 29.6 m and 25 / 24.8 m)."""
    alpha, omega, h, count = two_pixel_view()
    cfg = HLCConfig(q_foot=reading)
    s = layer_statistics(alpha, omega, h, count, GSD, cfg, backend=backend)
    # layer 1: omega 0.6, 0.2 (W 0.8), alpha 0.6, 0.5: sum omega alpha = 0.36 + 0.10 = 0.46
    # layer 2: omega 0.16, 0.02 (W 0.18), alpha 0.8, 0.5: sum omega alpha = 0.128 + 0.01 = 0.138
    qf1, qf2 = {"mean": (0.46 / 0.8, 0.138 / 0.18), "sum": (0.46, 0.138)}[reading]
    assert (qf1, qf2) == pytest.approx({"mean": (0.575, 0.766667), "sum": (0.46, 0.138)}[reading],
                                       abs=1e-6)
    np.testing.assert_allclose(s.by_layer("q_foot")[1].numpy(), [qf1, qf2], atol=1e-6)
    S1, S2 = 0.8 * math.sqrt(qf1), 0.18 * math.sqrt(qf2)  # S_k = W_k sqrt(Q_foot,k + eps)
    np.testing.assert_allclose(s.by_layer("S")[1].numpy(), [S1, S2], atol=1e-6)
    assert s.C_dom[1].item() == pytest.approx(S1 / (S1 + S2), abs=1e-6)
    assert s.G_dom[1].item() == pytest.approx((S1 - S2) / S1, abs=1e-6)
    # eq. 6's Q_bar_foot is written out in the paper: the same under both readings
    assert s.q_foot_bar[1].item() == pytest.approx((0.46 + 0.138) / 0.98, abs=1e-6)
    # eq. 10 on the far layer 2: Q_rel,2 = sqrt(0.5 Q_foot,2), B_sec = W_2 (1 - Q_rel,2) / O
    np.testing.assert_allclose(s.by_layer("q_rel_k")[1].numpy()[1], math.sqrt(0.5 * qf2), atol=1e-6)
    assert s.B_sec[1].item() == pytest.approx(0.18 * (1 - math.sqrt(0.5 * qf2)) / 0.98, abs=1e-6)
    # the clean single-layer pixel 0 (alpha 0.9 each, omega 0.9, 0.09, 0.009)
    W0 = 0.9 + 0.09 + 0.009
    q0 = {"mean": 0.9, "sum": 0.9 * W0}[reading]
    assert s.by_layer("q_foot")[0, 0].item() == pytest.approx(q0, abs=1e-6)


def test_q_foot_reading_is_validated():
    with pytest.raises(ValueError, match=r"^HLCConfig.q_foot='median': expected one of \('mean', 'sum'\)$"):
        HLCConfig(q_foot="median")


def test_padding_is_ignored_and_count_equals_mask(backend):
    alpha, omega, h, count = two_pixel_view()
    cfg = HLCConfig()
    a = layer_statistics(alpha, omega, h, count, GSD, cfg, backend=backend)
    b = layer_statistics(alpha, omega, h, entry_mask(count, 4), GSD, cfg, backend=backend)
    assert a.layer_id[0].tolist() == [0, 0, 0, -1]
    assert a.opacity[0].item() == pytest.approx(0.9 + 0.09 + 0.009, abs=1e-12)
    for f in ("sigma_h", "W", "S", "C_dom", "U_dom", "R_hlc", "B_sec", "F_far", "layers_through"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f))


def test_layer_boundary_exactly_at_tau_h_joins_the_layer():
    # tau_h = 1.0 exactly; 9.0 is exactly tau_h below 10.0 and joins; 8.5 lies 1.5 below and opens one.
    h = torch.tensor([[10.0, 9.0], [10.0, 8.5]], dtype=D)
    w = torch.tensor([[0.5, 0.25], [0.5, 0.25]], dtype=D)
    ids, n = assign_layers(h, w, torch.ones_like(h, dtype=torch.bool), tau_h=1.0)
    assert ids.tolist() == [[0, 0], [0, 1]]
    ids, n = assign_layers(h, w, torch.tensor([[True, False], [True, True]]), tau_h=1.0)
    assert ids.tolist() == [[0, -1], [0, 1]] and n.tolist() == [1, 2]
    assert n.tolist() == [1, 2]
    assert HLCConfig().tau_h(GSD) == 1.0


def test_running_mean_versus_previous_grouping():
    # Weighted running mean after 10.0 (w 0.5) and 9.2 (w 0.5) is 9.6; 8.4 is 1.2 below it (new
    # layer) but only 0.8 below the previous contributor (same layer under "previous").
    h = torch.tensor([[10.0, 9.2, 8.4]], dtype=D)
    w = torch.tensor([[0.5, 0.5, 0.1]], dtype=D)
    m = torch.ones_like(h, dtype=torch.bool)
    assert assign_layers(h, w, m, 1.0, "running_mean")[0].tolist() == [[0, 0, 1]]
    assert assign_layers(h, w, m, 1.0, "previous")[0].tolist() == [[0, 0, 0]]


def test_tau_h_is_gsd_aware_and_clipped():
    cfg = HLCConfig()
    assert cfg.tau_h(0.1) == 0.5 and cfg.tau_h(0.3) == pytest.approx(0.6) and cfg.tau_h(1.0) == 1.5


def _reference_pixel(a, w, h, tau):
    """Plain-Python per-pixel reading of eqs. 4-6, 9, 10, 12 (running-mean grouping)."""
    layers = []
    for ai, wi, hi in zip(a, w, h):
        if layers:
            L = layers[-1]
            mu = sum(x[1] * x[2] for x in L) / sum(x[1] for x in L) if sum(x[1] for x in L) > 0 else L[0][2]
        if not layers or abs(hi - mu) > tau:
            layers.append([])
        layers[-1].append((ai, wi, hi))
    O = sum(w)
    Ws = [sum(x[1] for x in L) for L in layers]
    hb = [sum(x[1] * x[2] for x in L) / (Wk + EPS) for L, Wk in zip(layers, Ws)]
    qf = [sum(x[1] * x[0] for x in L) / (Wk + EPS) for L, Wk in zip(layers, Ws)]
    S = [Wk * math.sqrt(q + EPS) for Wk, q in zip(Ws, qf)]
    m = int(np.argmax(S))
    S2 = sorted(S)[-2] if len(S) > 1 else 0.0
    C, G = S[m] / (sum(S) + EPS), (S[m] - S2) / (S[m] + EPS)
    qbar = sum(x * y for x, y in zip(a, w)) / (O + EPS)
    U = max(C - 0.45, 0) / 0.55 * max(G - 0.15, 0) / 0.85 * max(0.55 - C * qbar, 0)
    far = [k != m and abs(hb[k] - hb[m]) > tau for k in range(len(S))]
    B = sum(Ws[k] * (1 - math.sqrt(0.5 * qf[k])) for k in range(len(S)) if far[k]) / (O + EPS)
    F = sum(Ws[k] for k in range(len(S)) if far[k]) / (O + EPS)
    return dict(n=len(S), H=hb[m], C=C, G=G, U=U, B=B, F=F)


def random_view(P=60, K=12, seed=0):
    """P pixels of up to K contributors, altitudes descending front to back with 1-6 m jumps."""
    g = torch.Generator().manual_seed(seed)
    counts = torch.randint(1, K + 1, (P,), generator=g)
    alpha = torch.rand(P, K, generator=g, dtype=D) * 0.9 + 0.05
    alpha = torch.where(torch.arange(K) < counts[:, None], alpha, torch.zeros_like(alpha))
    T = torch.cumprod(torch.cat([torch.ones(P, 1, dtype=D), 1 - alpha[:, :-1]], 1), 1)
    steps = torch.rand(P, K, generator=g, dtype=D) * 0.6
    jumps = (torch.rand(P, K, generator=g) < 0.25).to(D) * (1 + 5 * torch.rand(P, K, generator=g, dtype=D))
    h = 40.0 - torch.cumsum(steps + jumps, 1)
    return alpha, alpha * T, h, counts


def test_vectorised_statistics_match_per_pixel_reference(backend):
    alpha, omega, h, counts = random_view()
    P = h.shape[0]
    s = layer_statistics(alpha, omega, h, counts, GSD, HLCConfig(), backend=backend)
    for p in range(P):
        n = int(counts[p])
        ref = _reference_pixel(alpha[p, :n].tolist(), omega[p, :n].tolist(), h[p, :n].tolist(), 1.0)
        assert s.n_layers[p].item() == ref["n"], p
        for key, field in (("H", "H_dom"), ("C", "C_dom"), ("G", "G_dom"), ("U", "U_dom"),
                           ("B", "B_sec"), ("F", "F_far")):
            assert getattr(s, field)[p].item() == pytest.approx(ref[key], abs=1e-9), (p, key)
    assert (s.n_layers > 1).sum() > P // 3  # the data exercises multi-layer pixels


def test_quantiles_use_only_valid_pixels(backend):
    # Six one-contributor-pair pixels with known sigma_h; the last has O < 0.5 and is excluded.
    sig = [0.0, 0.5, 1.0, 2.0, 4.0, 8.0]
    h = torch.tensor([[10.0 + s, 10.0 - s] for s in sig], dtype=D)
    omega = torch.tensor([[0.5, 0.5]] * 5 + [[0.2, 0.2]], dtype=D)
    alpha = omega.clone()
    s = layer_statistics(alpha, omega, h, torch.full((6,), 2), GSD, HLCConfig(), backend=backend)
    assert s.valid.tolist() == [1.0] * 5 + [0.0]
    np.testing.assert_allclose(s.sigma_h.detach().numpy(), np.array(sig) * 1.0 / (1 + EPS) ** 0.5, rtol=1e-7)
    vals = s.sigma_h.detach().numpy()[:5]
    q = np.quantile(vals, [0.75, 0.95, 0.90, 0.99])
    np.testing.assert_allclose(s.quantiles.numpy(), q, rtol=1e-12)
    exp_sigma = np.clip((s.sigma_h.detach().numpy() - q[0]) / (q[1] - q[0]), 0, 1)
    exp_tail = np.clip((s.sigma_h.detach().numpy() - q[2]) / (q[3] - q[2]), 0, 1)
    np.testing.assert_allclose(s.rho_sigma.detach().numpy(), exp_sigma, rtol=1e-12)
    np.testing.assert_allclose(s.rho_tail.numpy(), exp_tail, rtol=1e-12)
    # The excluded pixel carries no loss weight.
    assert hlc_losses(s, HLCConfig()).weight[5].item() == 0.0


def test_flat_dispersion_uses_the_quantile_floor_and_no_valid_pixel_gives_zero_losses(backend):
    h = torch.tensor([[10.0, 9.9]] * 3, dtype=D)
    omega = torch.tensor([[0.5, 0.5]] * 3, dtype=D)
    s = layer_statistics(omega, omega, h, torch.full((3,), 2), GSD, HLCConfig(), backend=backend)
    assert torch.all(s.rho_sigma == 0)
    s = layer_statistics(omega * 0.1, omega * 0.1, h, torch.full((3,), 2), GSD, HLCConfig(), backend=backend)
    assert not s.valid.any()
    losses = hlc_losses(s, HLCConfig())
    assert losses.total.item() == 0.0
    # A view without any contributor.
    s = layer_statistics(omega, omega, h, torch.zeros(3, dtype=torch.int64), GSD, HLCConfig(), backend=backend)
    assert s.n_layers.tolist() == [0, 0, 0] and s.layer_id.tolist() == [[-1]] * 3
    assert torch.all(s.C_dom == 0) and torch.all(s.R_hlc == 0) and torch.all(s.F_far == 0)


def _leaves():
    alpha, omega, h, count = random_view(P=40, K=8, seed=1)
    return alpha.requires_grad_(True), omega.requires_grad_(True), h.requires_grad_(True), count


def test_gradients_reach_only_the_intended_inputs(backend):
    cfg = HLCConfig()
    alpha, omega, h, count = _leaves()
    s = layer_statistics(alpha, omega, h, count, GSD, cfg, backend=backend)
    for name in ("rho_tail", "W", "h_bar", "q_foot", "S", "dominant_entry", "H_dom", "C_dom", "G_dom",
                 "q_foot_bar", "q_rel", "U_dom", "R_hlc", "M_far", "q_rel_k", "quantiles", "valid"):
        assert not getattr(s, name).requires_grad, name
    for name in ("sigma_h", "rho_sigma", "opacity", "B_sec", "F_far"):
        assert getattr(s, name).requires_grad, name
    losses = hlc_losses(s, cfg)
    assert not losses.weight.requires_grad
    # L_sec and L_far: only through W_k and O(u), i.e. omega; alpha and h get nothing.
    for term in (losses.sec, losses.far):
        ga, gw, gh = torch.autograd.grad(term, (alpha, omega, h), allow_unused=True, retain_graph=True)
        # (the native op returns an exact zero gradient for h where PyTorch returns none)
        assert ga is None and (gh is None or not gh.any())
        assert gw.abs().sum() > 0
    # L_dom: only through sigma_h, i.e. omega and h; alpha (footprint) gets nothing.
    ga, gw, gh = torch.autograd.grad(losses.dom, (alpha, omega, h), allow_unused=True, retain_graph=True)
    assert ga is None and gw.abs().sum() > 0 and gh.abs().sum() > 0

    # The gradients of L_sec and L_far equal those of eqs. 10-13 written with differentiable layer
    # sums W_k and O(u), every detached weight (R, M_far, Q_rel,k) a constant.
    R = losses.weight.detach()
    far, qk = s.by_layer("M_far"), s.by_layer("q_rel_k")
    L = far.shape[-1]
    ids = s.layer_id
    k_end = ids.shape[-1]
    w = torch.where(entry_mask(count, 8), omega, 0 * omega)[:, :k_end]
    Wk = torch.zeros(40, L + 1, dtype=D).scatter_add(1, torch.where(ids < 0, L, ids), w)[:, :L]
    O = w.sum(1)
    torch.testing.assert_close(Wk.detach(), s.by_layer("W"))
    B = (Wk * far * (1 - qk)).sum(1) / (O + EPS)
    F = (Wk * far).sum(1) / (O + EPS)
    for term, value in ((losses.sec, B), (losses.far, F)):
        expected = torch.autograd.grad((R * value).sum() / (R.sum() + EPS), omega, retain_graph=True)[0]
        torch.testing.assert_close(torch.autograd.grad(term, omega, retain_graph=True)[0], expected)


def test_each_ablation_flag_changes_exactly_its_terms(backend):
    alpha, omega, h, count = _leaves()
    base_cfg = HLCConfig()
    variants = {
        "no_rm": dataclasses.replace(base_cfg, use_risk_map=False),
        "no_drc": dataclasses.replace(base_cfg, lambda_dom=0.0),
        "no_sls": dataclasses.replace(base_cfg, lambda_sec=0.0, lambda_far=0.0),
    }
    base_s = layer_statistics(alpha, omega, h, count, GSD, base_cfg, backend=backend)
    base = hlc_losses(base_s, base_cfg)
    assert min(base.dom.item(), base.sec.item(), base.far.item()) > 0
    for name, cfg in variants.items():
        s = layer_statistics(alpha, omega, h, count, GSD, cfg, backend=backend)
        for f in ("sigma_h", "rho_sigma", "U_dom", "R_hlc", "B_sec", "F_far", "C_dom", "G_dom"):
            torch.testing.assert_close(getattr(s, f), getattr(base_s, f))
        got = hlc_losses(s, cfg)
        if name == "no_rm":
            torch.testing.assert_close(got.weight, s.valid * s.opacity.detach())
            for term in ("dom", "sec", "far"):
                assert abs(getattr(got, term).item() - getattr(base, term).item()) > 1e-4, term
        else:
            for term in ("dom", "sec", "far"):
                torch.testing.assert_close(getattr(got, term), getattr(base, term))
        if name == "no_drc":
            assert got.total.item() == pytest.approx(base.total.item() - 0.75 * base.dom.item(), abs=1e-12)
        if name == "no_sls":
            assert got.total.item() == pytest.approx(0.75 * base.dom.item(), abs=1e-12)


def test_float32_agrees_with_float64(backend):
    alpha, omega, h, count = _leaves()
    a = layer_statistics(alpha.detach(), omega.detach(), h.detach(), count, GSD, HLCConfig(), backend=backend)
    b = layer_statistics(alpha.detach().float(), omega.detach().float(), h.detach().float(), count, GSD, HLCConfig(), backend=backend)
    for f in ("sigma_h", "C_dom", "G_dom", "U_dom", "R_hlc", "B_sec", "F_far", "H_dom"):
        np.testing.assert_allclose(getattr(b, f).numpy(), getattr(a, f).numpy(), atol=2e-5, err_msg=f)


def test_bad_inputs_raise_one_line_errors(backend):
    alpha, omega, h, count = two_pixel_view()
    with pytest.raises(ValueError, match="shapes differ"):
        layer_statistics(alpha[:, :3], omega, h, count, GSD, HLCConfig(), backend=backend)
    with pytest.raises(ValueError, match="integer"):
        layer_statistics(alpha, omega, h, count.to(D), GSD, HLCConfig(), backend=backend)
    with pytest.raises(ValueError, match="prefix"):
        layer_statistics(alpha, omega, h, torch.tensor([[True, False, True, False]] * 2), GSD, HLCConfig(), backend=backend)
    with pytest.raises(ValueError, match=r"\[0, 4\]"):
        layer_statistics(alpha, omega, h, torch.tensor([3, 5]), GSD, HLCConfig(), backend=backend)
    with pytest.raises(ValueError, match="GSD"):
        layer_statistics(alpha, omega, h, count, 0.0, HLCConfig(), backend=backend)
    with pytest.raises(ValueError, match="pixel_mask"):
        layer_statistics(alpha, omega, h, count, GSD, HLCConfig(), pixel_mask=torch.ones(3, dtype=torch.bool), backend=backend)
    with pytest.raises(ValueError, match="tau_c"):
        HLCConfig(tau_c=1.0)
    with pytest.raises(ValueError, match="layer_grouping"):
        HLCConfig(layer_grouping="anchor")
