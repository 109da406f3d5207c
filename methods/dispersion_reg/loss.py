"""The height-dispersion penalty of the same-backbone baseline (HLC-GS paper, "Comparison with
Height-Dispersion Regularization").

Reading (docs/paper-readings.md, "Baselines"): the O(u)-weighted mean of sigma_h (eq. 2) over
the valid pixels Omega of the training view (O(u) >= valid_opacity, the same set as HLC-GS's quantiles), with the weights O(u)
detached like HLC-GS's R_HLC, so the gradient flows through sigma_h only.
"""
from __future__ import annotations

from torch import Tensor

from methods.layers.config import HLCConfig
from methods.layers.risk_map import valid_pixels
from methods.layers.statistics import height_dispersion


def dispersion_loss(omega: Tensor, h: Tensor, valid: Tensor, cfg: HLCConfig) -> Tensor:
    """sum_Omega O(u) sigma_h(u) / (sum_Omega O(u) + eps) from [..., K] contributors."""
    sigma, O = height_dispersion(omega, h, valid, cfg.eps)
    weight = valid_pixels(O, cfg) * O.detach()
    return (weight * sigma).sum() / (weight.sum() + cfg.eps)
