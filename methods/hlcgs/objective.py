"""The HLC objective (paper section 3.5): L_HLC = lambda_dom L_dom + lambda_sec L_sec +
lambda_far L_far (eq. 14), added to EOGS's loss as eta(t) L_HLC (eq. 15; eta(t) is
:func:`methods.layers.schedule.eta`)."""
from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from methods.layers.config import HLCConfig
from methods.layers.layer_stats import LayerStats

from .dominant_correction import dominant_correction_loss
from .risk_weighting import loss_weight
from .secondary_suppression import far_layer_loss, secondary_loss

# The loss terms HLC-GS adds to EOGS's (the keys of :func:`weighted_terms`).
TERM_NAMES = ("hlc_dom", "hlc_sec", "hlc_far")


@dataclass
class HLCLosses:
    """Eqs. 8, 11, 13 and 14. ``weight`` is the per-pixel weight used in their sums (R_HLC on
    Omega, or O(u) on Omega without the risk map)."""

    dom: Tensor
    sec: Tensor
    far: Tensor
    total: Tensor
    weight: Tensor


def weighted_terms(dom: Tensor, sec: Tensor, far: Tensor, cfg: HLCConfig,
                   eta: float = 1.0) -> dict[str, Tensor]:
    """The terms of eta(t) L_HLC (eqs. 14, 15) by name: ``hlc_dom`` = eta lambda_dom L_dom,
    ``hlc_sec`` = eta lambda_sec L_sec, ``hlc_far`` = eta lambda_far L_far."""
    weights = term_weights(cfg, eta)
    return {name: weights[name] * x for name, x in zip(TERM_NAMES, (dom, sec, far))}


def term_weights(cfg: HLCConfig, eta: float = 1.0) -> dict[str, float]:
    """The factors of L_dom, L_sec, L_far in eta(t) L_HLC (eqs. 14, 15), by term name."""
    return {"hlc_dom": eta * cfg.lambda_dom, "hlc_sec": eta * cfg.lambda_sec,
            "hlc_far": eta * cfg.lambda_far}


def hlc_losses(stats: LayerStats, cfg: HLCConfig) -> HLCLosses:
    """L_dom (eq. 8), L_sec (eq. 11), L_far (eq. 13) and L_HLC (eq. 14) from the layer statistics.

    Sums run over Omega; the weight is R_HLC, or O(u) with ``use_risk_map=False`` (w/o RM)."""
    weight = loss_weight(stats, cfg)
    dom = dominant_correction_loss(stats, weight, cfg.eps)
    sec = secondary_loss(stats, weight, cfg.eps)
    far = far_layer_loss(stats, weight, cfg.eps)
    terms = weighted_terms(dom, sec, far, cfg)
    total = terms["hlc_dom"] + terms["hlc_sec"] + terms["hlc_far"]
    return HLCLosses(dom=dom, sec=sec, far=far, total=total, weight=weight)
