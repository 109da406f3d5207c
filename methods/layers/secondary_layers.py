"""The secondary layers' statistics (paper section 3.4, eqs. 9, 10 and 12): which layers lie far
from the dominant one, how reliable they are, and their share of the pixel's opacity; the
losses that suppress them are :mod:`methods.hlcgs.secondary_suppression`'s.

Per-layer values live at the entry that closes the layer (``closes`` 1), in preallocated rows
(``out``), as in :mod:`methods.layers.dominant_layer`. B_sec and F_far are evaluated per entry,
sum_i omega_i c_(layer of i) / (O + eps), with each layer's detached coefficient c_k spread over
its entries by the walk: the same value and gradient as sum_k W_k c_k / (O + eps).
"""
from __future__ import annotations

import torch
from torch import Tensor


def far_indicator(h_bar: Tensor, H_dom: Tensor, tau_h: float, closes: Tensor, out: Tensor,
                  scratch: Tensor) -> Tensor:
    """M_far,k = 1(|h_bar_k - H_dom| > tau_h) of eq. 9 (0 away from layer ends). The dominant
    layer has |h_bar_m - H_dom| = 0, so it is never far (the k != m of eq. 9)."""
    return torch.gt(torch.sub(h_bar, H_dom, out=scratch).abs_(), tau_h, out=out).mul_(closes)


def secondary_reliability(q_foot: Tensor, scale: float, closes: Tensor, out: Tensor) -> Tensor:
    """Q_rel,k = sqrt(0.5 Q_foot,k) of eq. 10 (the 0.5 is ``scale``; 0 away from layer ends)."""
    # sqrt(0) ran 20x slower than sqrt(x > 0) on this CPU: clamp, then zero off the ends.
    return torch.mul(q_foot, scale, out=out).clamp_min_(1e-30).sqrt_().mul_(closes)


def secondary_coefficient(q_rel_k: Tensor, far: Tensor, out: Tensor) -> Tensor:
    """M_far,k (1 - Q_rel,k), layer k's weight in eq. 10's sum."""
    return torch.neg(q_rel_k, out=out).add_(1.0).mul_(far)


def bad_secondary(w: Tensor, coefficient: Tensor, opacity: Tensor, eps: float) -> Tensor:
    """B_sec(u) of eq. 10 from entry rows [K, P]: sum_i omega_i M_far (1 - Q_rel) / (O + eps)."""
    return (w * coefficient).sum(0) / (opacity + eps)


def far_layer_ratio(w: Tensor, far: Tensor, opacity: Tensor, eps: float) -> Tensor:
    """F_far(u) of eq. 12 from entry rows [K, P]: sum_i omega_i M_far / (O + eps)."""
    return (w * far).sum(0) / (opacity + eps)
