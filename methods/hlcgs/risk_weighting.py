"""How the risk map weights HLC-GS's losses: each of eqs. 8, 11 and 13 is a mean over the valid
pixels Omega weighted by R_HLC(u), sum_Omega R_HLC(u) x(u) / (sum_Omega R_HLC(u) + eps). The
"w/o RM" ablation replaces R_HLC(u) by O(u) (docs/paper-readings.md, "Ablations")."""
from __future__ import annotations

from torch import Tensor

from methods.layers.config import HLCConfig
from methods.layers.layer_stats import LayerStats


def loss_weight(stats: LayerStats, cfg: HLCConfig) -> Tensor:
    """The per-pixel weight of eqs. 8, 11, 13: R_HLC(u) on Omega, or O(u) (detached) with
    ``use_risk_map=False``."""
    base = stats.R_hlc if cfg.use_risk_map else stats.opacity.detach()
    return stats.valid * base


def risk_weighted_mean(weight: Tensor, *factors: Tensor, eps: float) -> Tensor:
    """sum_u weight(u) prod(factors)(u) / (sum_u weight(u) + eps), the form of eqs. 8, 11, 13."""
    product = weight
    for f in factors:
        product = product * f
    return product.sum() / (weight.sum() + eps)
