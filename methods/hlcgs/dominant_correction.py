"""Dominant-layer reliability correction (DRC, paper section 3.3): the loss L_dom of eq. 8.
The dominant layer's statistics it reads (eqs. 4-6: S_k, m(u), C_dom, G_dom, U_dom) are the
layer library's (:mod:`methods.layers.dominant_layer`, :mod:`methods.layers.risk_map`)."""
from __future__ import annotations

from torch import Tensor

from methods.layers.layer_stats import LayerStats

from .risk_weighting import risk_weighted_mean


def dominant_correction_loss(stats: LayerStats, weight: Tensor, eps: float) -> Tensor:
    """L_dom = sum_Omega R_HLC U_dom rho_sigma / (sum_Omega R_HLC + eps) (eq. 8); differentiable
    through rho_sigma (so sigma_h) only."""
    return risk_weighted_mean(weight, stats.U_dom, stats.rho_sigma, eps=eps)
