"""Secondary-layer suppression (SLS, paper section 3.4): the losses L_sec (eq. 11) and L_far
(eq. 13). The statistics they read (eqs. 9, 10, 12: M_far,k, Q_rel,k, B_sec, F_far) are the
layer library's (:mod:`methods.layers.secondary_layers`)."""
from __future__ import annotations

from torch import Tensor

from methods.layers.layer_stats import LayerStats

from .risk_weighting import risk_weighted_mean


def secondary_loss(stats: LayerStats, weight: Tensor, eps: float) -> Tensor:
    """L_sec = sum_Omega R_HLC B_sec / (sum_Omega R_HLC + eps) (eq. 11)."""
    return risk_weighted_mean(weight, stats.B_sec, eps=eps)


def far_layer_loss(stats: LayerStats, weight: Tensor, eps: float) -> Tensor:
    """L_far = sum_Omega R_HLC F_far / (sum_Omega R_HLC + eps) (eq. 13)."""
    return risk_weighted_mean(weight, stats.F_far, eps=eps)
