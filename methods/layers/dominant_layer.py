"""The candidate layers' statistics and the dominant layer (paper section 3.2, eqs. 4-5), as
the PyTorch walk (:mod:`methods.layers.walk_torch`) evaluates them on entry rows [K, P], one
chunk of pixels at a time.

Per-layer values are written at the entry that closes the layer (its back-most contributor;
``closes`` is 1 there and 0 elsewhere), into preallocated rows (``out`` arguments): the walk
keeps everything in place because whole-tensor arithmetic ran several times slower on CPU.
"""
from __future__ import annotations

import torch
from torch import Tensor


def close_layer(sum_w: Tensor, sum_wh: Tensor, sum_wfoot: Tensor, closes: Tensor, eps: float,
                W: Tensor, h_bar: Tensor, q_foot: Tensor, S: Tensor, inv: Tensor,
                q_foot_mean: bool = True) -> None:
    """Eq. 4 of the layer ending at this entry, from its running sums of omega, omega h and
    omega Q_foot,i: W_k = sum omega, h_bar_k = sum omega h / (W_k + eps), Q_foot,k and
    S_k = W_k sqrt(Q_foot,k + eps); written into ``W``, ``h_bar``, ``q_foot``, ``S`` (``inv`` is
    scratch). Q_foot,k is the omega-weighted mean footprint sum omega Q_foot,i / (W_k + eps)
    (``q_foot_mean``, the default reading), else the unnormalised sum omega Q_foot,i
    (``HLCConfig.q_foot``, docs/paper-readings.md)."""
    torch.mul(sum_w, closes, out=W)
    torch.add(W, eps, out=inv).reciprocal_()
    torch.mul(sum_wh, closes, out=h_bar).mul_(inv)
    torch.mul(sum_wfoot, closes, out=q_foot)
    if q_foot_mean:
        q_foot.mul_(inv)
    torch.add(q_foot, eps, out=S).sqrt_().mul_(W)


def track_dominant(S: Tensor, h_bar: Tensor, entry: int, best: Tensor, second: Tensor,
                   sum_S: Tensor, H_dom: Tensor, dominant_entry: Tensor, better: Tensor,
                   scratch: Tensor) -> None:
    """The running m(u) = argmax_k S_k (eq. 4's dominant layer) as layers close front to back:
    a strictly larger score replaces the best (ties stay with the front-most layer), H_dom =
    h_bar_m follows it, and the second-best score S_(2) and sum_k S_k of eq. 5 accumulate."""
    torch.gt(S, best, out=better)
    H_dom.lerp_(h_bar, better)
    dominant_entry.add_(better * (entry - dominant_entry))
    torch.maximum(second, torch.minimum(S, best, out=scratch), out=second)
    torch.maximum(best, S, out=best)
    sum_S.add_(S)


def dominant_confidence(best: Tensor, sum_S: Tensor, eps: float) -> Tensor:
    """C_dom(u) = S_m / (sum_k S_k + eps) (eq. 5)."""
    return best / (sum_S + eps)


def dominant_gap(best: Tensor, second: Tensor, eps: float) -> Tensor:
    """G_dom(u) = (S_m - S_(2)) / (S_m + eps) (eq. 5)."""
    return (best - second) / (best + eps)
