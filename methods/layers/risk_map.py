"""The risk map module (RM) of HLC-GS (paper section 3.2): height dispersion (eq. 2), its
normalised responses over the valid pixels (eq. 3), the dominant layer's reliability (eq. 6) and
the risk map R_HLC (eq. 7), each as a function of per-pixel tensors.

Shared by every method that exports the layer diagnostics (R_HLC) and by the HLC-GS losses that
the risk map weights (:mod:`methods.hlcgs.risk_weighting`). The layer statistics eq. 6 reads
(C_dom, G_dom) are :mod:`methods.layers.dominant_layer`'s.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .config import HLCConfig


def weighted_dispersion(w: Tensor, hz: Tensor, eps: float, dim: int) -> tuple[Tensor, Tensor, Tensor]:
    """(sigma_h, O, w * h) of eq. 2 from masked weights and altitudes, reducing over ``dim``.

    Centred form, sum w (h - mu)^2 / (sum w + eps) with mu = sum w h / (sum w + eps): the literal
    E[h^2] - E[h]^2 cancels catastrophically in float32 at altitudes of tens of metres
    (docs/paper-readings.md)."""
    O = w.sum(dim)
    wh = w * hz
    mu = wh.sum(dim) / (O + eps)
    dev = hz - mu.unsqueeze(dim)
    var = (w * dev * dev).sum(dim) / (O + eps)
    # sqrt has an infinite slope at 0 (clean pixels): give those pixels sigma 0 and no gradient.
    sigma = torch.sqrt(var.clamp_min(1e-12)) * torch.gt(var.detach(), 1e-12).to(var.dtype)
    return sigma, O, wh


def valid_pixels(opacity: Tensor, cfg: HLCConfig, pixel_mask: Tensor | None = None) -> Tensor:
    """The valid pixel set Omega as a float 0/1 tensor: O(u) >= cfg.valid_opacity, within
    ``pixel_mask`` if given (the pixels of eq. 3's quantiles and of the sums of eqs. 8, 11, 13)."""
    valid = torch.ge(opacity.detach(), cfg.valid_opacity).to(opacity.dtype)
    if pixel_mask is not None:
        if pixel_mask.shape != opacity.shape:
            raise ValueError(f"pixel_mask shape {tuple(pixel_mask.shape)} != pixel shape {tuple(opacity.shape)}")
        valid = valid * pixel_mask.to(opacity.dtype)
    return valid


def valid_quantiles(values: Tensor, valid: Tensor, qs: list[float]) -> Tensor | None:
    """Linear-interpolation quantiles of ``values`` over ``valid > 0``; None without valid values.
    On CPU through numpy: torch's CPU sort was 30x slower than numpy's selection here."""
    if values.device.type == "cpu":
        v = values.detach().numpy()[valid.detach().numpy() > 0]
        if v.size == 0:
            return None
        return torch.from_numpy(np.quantile(v.astype(np.float64), qs)).to(values.dtype)
    v = values.detach()[valid > 0]
    if v.numel() == 0:
        return None
    return torch.quantile(v, torch.tensor(qs, dtype=v.dtype, device=v.device))


def dispersion_responses(sigma_h: Tensor, valid: Tensor, cfg: HLCConfig) -> tuple[Tensor, Tensor, Tensor]:
    """rho_sigma (differentiable through sigma_h) and rho_tail (detached) of eq. 3, and the four
    quantiles of sigma_h over the valid pixels. Without valid pixels both responses are zero."""
    q = valid_quantiles(sigma_h, valid, [cfg.q_sigma_lo, cfg.q_sigma_hi, cfg.q_tail_lo, cfg.q_tail_hi])
    if q is None:
        return sigma_h * 0.0, torch.zeros_like(sigma_h.detach()), sigma_h.new_zeros(4).detach()
    lo, hi, tlo, thi = (float(x) for x in q)
    rho_sigma = torch.clamp((sigma_h - lo) / max(hi - lo, cfg.quantile_floor), 0.0, 1.0)
    rho_tail = torch.clamp((sigma_h.detach() - tlo) / max(thi - tlo, cfg.quantile_floor), 0.0, 1.0)
    return rho_sigma, rho_tail, q


def mean_footprint(w_footprint: Tensor, opacity: Tensor, eps: float) -> Tensor:
    """Q_bar_foot(u) of eq. 6: sum_i omega_i Q_foot,i / (O(u) + eps), reducing entry rows [K, P]
    (``w_footprint`` = omega times each contributor's footprint support)."""
    return w_footprint.sum(0) / (opacity + eps)


def soft_activation(x: Tensor, tau: float) -> Tensor:
    """phi(x; tau) = [x - tau]_+ / (1 - tau) (eq. 6)."""
    return torch.clamp(x - tau, min=0.0) / (1.0 - tau)


def dominant_reliability(C_dom: Tensor, G_dom: Tensor, q_foot_bar: Tensor,
                         cfg: HLCConfig) -> tuple[Tensor, Tensor]:
    """(Q_rel, U_dom) of eq. 6: Q_rel = C_dom Q_bar_foot and
    U_dom = phi(C_dom; tau_c) phi(G_dom; tau_g) [tau_u - Q_rel]_+."""
    q_rel = C_dom * q_foot_bar
    U_dom = soft_activation(C_dom, cfg.tau_c) * soft_activation(G_dom, cfg.tau_g) * torch.clamp(cfg.tau_u - q_rel, min=0.0)
    return q_rel, U_dom


def risk_map(rho_sigma: Tensor, U_dom: Tensor, opacity: Tensor, rho_tail: Tensor,
             cfg: HLCConfig) -> Tensor:
    """R_HLC(u) = (rho_sigma + U_dom) O(u) (1 + 3 rho_tail) of eq. 7 (the 3 is
    ``cfg.tail_gain``); detached, a weight."""
    return (rho_sigma.detach() + U_dom) * opacity.detach() * (1.0 + cfg.tail_gain * rho_tail)
