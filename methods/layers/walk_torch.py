"""The PyTorch walk over the contributor lists: candidate layers (paper section 3.2) and the
statistics computed from them (eqs. 2, 4-6, 9, 10, 12). The reference of the native walk
(csrc/layers_cpu.cpp, :mod:`methods.native.layer_ops`) and the path for GPU tensors; the tests
compare the two.
"""
from __future__ import annotations

import torch
from torch import Tensor

from .config import HLCConfig, LAYER_GROUPINGS
from .contributors import contributor_count, entry_mask, entry_rows
from .pixel_walk import PixelWalk
from .dominant_layer import close_layer, dominant_confidence, dominant_gap, track_dominant
from .risk_map import mean_footprint, weighted_dispersion
from .secondary_layers import (bad_secondary, far_indicator, far_layer_ratio,
                               secondary_coefficient, secondary_reliability)

# Pixels per pass of the row loops: below ATen's parallel grain (32768 elements), so that every
# row op runs inline on one thread. With two threads on two shared cores, each parallel row op
# waited milliseconds for the second thread here (layer statistics 0.1 s -> 0.4-13 s).
_CHUNK = 16384


def check_grouping(grouping: str) -> None:
    if grouping not in LAYER_GROUPINGS:
        raise ValueError(f"unknown layer grouping {grouping!r}")


class LayerWalk:
    """Candidate layers (sec. 3.2) and their statistics (eqs. 4, 5, 9, 10, 12) from entry-major
    rows [K, P], in two passes over the entries, chunk of pixels by chunk; detached.

    Row-by-row float arithmetic only: each step works on one chunk's contiguous values, which
    stay in cache, where the same maths on whole [K, P] tensors, bool masks or ``where`` ran
    several times slower on CPU here. Per-layer values are stored at the entry that closes the
    layer.

    Forward (front to back): entry k opens a layer when it is valid and lies more than tau_h from
    the current layer's reference altitude (its running omega-weighted mean, or the previous
    entry's altitude); entry k - 1 closes a layer when entry k opens one or is padding (the valid
    entries are a prefix). On closing: W_k, h_bar_k, Q_foot,k (``q_foot_mean``: the
    omega-weighted mean of the footprints, else their sum; ``HLCConfig.q_foot``), S_k, and the
    running best and second-best scores (a strictly larger score replaces the best: ties stay with the front-most
    layer), H_dom and the dominant entry. Backward: M_far,k, Q_rel,k and the per-entry layer
    coefficients that spread M_far,k and M_far,k (1 - Q_rel,k) over the layer's entries.
    """

    def __init__(self, h: Tensor, w: Tensor, wh: Tensor, wfoot: Tensor, mf: Tensor, tau_h: float,
                 grouping: str, eps: float, sec_rel_scale: float = 0.5, statistics: bool = True,
                 q_foot_mean: bool = True):
        K, P = h.shape
        self.through, self.end = torch.empty_like(h), torch.empty_like(h)
        self.statistics = statistics
        self.q_foot_mean = q_foot_mean
        if statistics:
            (self.W, self.h_bar, self.q_foot, self.S, self.M_far, self.q_rel_k, self.coef_far,
             self.coef_sec) = (torch.empty_like(h) for _ in range(8))
            self.best, self.second, self.sum_S, self.H_dom, self.dom_entry = (
                torch.zeros(P, dtype=h.dtype, device=h.device) for _ in range(5))
        for start in range(0, P, _CHUNK):
            c = slice(start, min(start + _CHUNK, P))
            self._forward(c, h[:, c], w[:, c], wh[:, c], wfoot[:, c], mf[:, c], tau_h, grouping, eps)
            if statistics:
                self._far(c, tau_h, sec_rel_scale)

    def _forward(self, c: slice, h: Tensor, w: Tensor, wh: Tensor, wfoot: Tensor, mf: Tensor,
                 tau_h: float, grouping: str, eps: float) -> None:
        K, P = h.shape
        row = lambda: torch.empty(P, dtype=h.dtype, device=h.device)  # noqa: E731
        self._inv, self._tmp = row(), row()
        ref = torch.full((P,), 1e30, dtype=h.dtype, device=h.device)  # entry 0 always opens
        zero = torch.zeros(P, dtype=h.dtype, device=h.device)
        prev_w, prev_wh, prev_wf, prev_n = zero, zero, zero, zero
        cur_w, cur_wh, cur_wf = row(), row(), row()
        d, keep, new = row(), row(), row()
        for k in range(K):
            torch.gt(torch.sub(h[k], ref, out=d).abs_(), tau_h, out=new)
            new.mul_(mf[k])  # padding never opens a layer
            if k:
                torch.maximum(new, torch.sub(mf[k - 1], mf[k], out=d), out=self.end[k - 1, c])
                if self.statistics:
                    self._close(k - 1, c, prev_w, prev_wh, prev_wf, eps)
            torch.neg(new, out=keep).add_(1.0)
            torch.addcmul(w[k], prev_w, keep, out=cur_w)
            torch.addcmul(wh[k], prev_wh, keep, out=cur_wh)
            torch.addcmul(wfoot[k], prev_wf, keep, out=cur_wf)
            torch.add(prev_n, new, out=self.through[k, c])
            prev_n = self.through[k, c]
            if grouping == "running_mean":
                # The 1e-30 terms make a zero-weight opener's mean its own altitude; padding
                # (w = 0, h = 0) leaves the mean unchanged.
                ref = torch.add(cur_wh, h[k], alpha=1e-30).div_(cur_w + 1e-30)
            else:
                ref = torch.lerp(ref, h[k], mf[k])
            if prev_w is zero:
                prev_w, prev_wh, prev_wf = row(), row(), row()
            prev_w, cur_w = cur_w, prev_w
            prev_wh, cur_wh = cur_wh, prev_wh
            prev_wf, cur_wf = cur_wf, prev_wf
        self.end[K - 1, c] = mf[K - 1]
        if self.statistics:
            self._close(K - 1, c, prev_w, prev_wh, prev_wf, eps)

    def _close(self, j: int, c: slice, sw: Tensor, swh: Tensor, swf: Tensor, eps: float) -> None:
        close_layer(sw, swh, swf, self.end[j, c], eps, self.W[j, c], self.h_bar[j, c],
                    self.q_foot[j, c], self.S[j, c], self._inv, self.q_foot_mean)
        track_dominant(self.S[j, c], self.h_bar[j, c], j, self.best[c], self.second[c],
                       self.sum_S[c], self.H_dom[c], self.dom_entry[c], self._tmp, self._inv)

    def _far(self, c: slice, tau_h: float, sec_rel_scale: float) -> None:
        K = self.end.shape[0]
        H_dom = self.H_dom[c]
        nxt_far = torch.zeros_like(H_dom)
        nxt_sec = torch.zeros_like(H_dom)
        d = self._tmp
        for k in range(K - 1, -1, -1):
            e, far, q = self.end[k, c], self.M_far[k, c], self.q_rel_k[k, c]
            far_indicator(self.h_bar[k, c], H_dom, tau_h, e, out=far, scratch=d)
            secondary_reliability(self.q_foot[k, c], sec_rel_scale, e, out=q)
            # each layer's coefficient spread over its entries (back to front: from its end)
            nxt_far = torch.lerp(nxt_far, far, e, out=self.coef_far[k, c])
            secondary_coefficient(q, far, out=d)
            nxt_sec = torch.lerp(nxt_sec, d, e, out=self.coef_sec[k, c])


def assign_layers(h: Tensor, omega: Tensor, valid: Tensor, tau_h: float,
                  grouping: str = "running_mean") -> tuple[Tensor, Tensor]:
    """Candidate layers C_k(u) (sec. 3.2) of [..., K] contributors walked front to back:
    (layer_id [..., K] int64, -1 at padding; n_layers [...]). Discrete and detached."""
    check_grouping(grouping)
    K = h.shape[-1]
    count = contributor_count(valid, K)
    mf = entry_rows(entry_mask(count, K), K).to(h.dtype)
    with torch.no_grad():
        hz, wz = entry_rows(h.detach(), K) * mf, entry_rows(omega.detach(), K) * mf
        walk = LayerWalk(hz, wz, wz * hz, wz, mf, tau_h, grouping, 1e-8, statistics=False)
    ids = (walk.through.t().reshape(h.shape) - 1).to(torch.int64)
    return ids.masked_fill(~entry_mask(count, K), -1), walk.through[-1].reshape(h.shape[:-1]).to(torch.int64)


def walk_torch(alpha: Tensor, omega: Tensor, h: Tensor, count: Tensor, k_end: int, tau_h: float,
               cfg: HLCConfig) -> tuple[PixelWalk, dict[str, Tensor]]:
    """The PyTorch twin of :func:`methods.native.layer_ops.walk_rows`: per-pixel fields [P] and
    per-entry rows [k_end, P] from [..., K] contributors (see :class:`LayerWalk`)."""
    eps, dt = cfg.eps, omega.dtype
    entry = torch.arange(k_end, device=h.device, dtype=dt).unsqueeze(1)
    mf = torch.empty(k_end, count.numel(), dtype=dt, device=h.device)
    torch.lt(entry, count.to(dt).unsqueeze(0), out=mf)  # 1 at valid entries
    w = entry_rows(omega, k_end) * mf  # differentiable
    hz = entry_rows(h, k_end) * mf  # differentiable
    sigma_h, O, wh = weighted_dispersion(w, hz, eps, 0)
    with torch.no_grad():
        wd, Od = w.detach(), O.detach()
        wfoot = wd * entry_rows(alpha.detach(), k_end) * mf if cfg.footprint == "alpha" else wd
        walk = LayerWalk(hz.detach(), wd, wh.detach(), wfoot, mf, tau_h, cfg.layer_grouping, eps,
                         cfg.sec_rel_scale, q_foot_mean=cfg.q_foot == "mean")
        at_dom = walk.through.gather(0, walk.dom_entry.to(torch.int64).unsqueeze(0)).squeeze(0)
        detached = dict(H_dom=walk.H_dom, C_dom=dominant_confidence(walk.best, walk.sum_S, eps),
                        G_dom=dominant_gap(walk.best, walk.second, eps),
                        q_foot_bar=mean_footprint(wfoot, Od, eps), n_layers=walk.through[-1],
                        m=(at_dom - 1).clamp_min(0), dominant_entry=walk.dom_entry)
    pixel = PixelWalk(opacity=O, sigma_h=sigma_h, B_sec=bad_secondary(w, walk.coef_sec, O, eps),
                      F_far=far_layer_ratio(w, walk.coef_far, O, eps), **detached)
    entries = {"layers_through": walk.through, "layer_end": walk.end, "W": walk.W, "h_bar": walk.h_bar,
               "q_foot": walk.q_foot, "S": walk.S, "M_far": walk.M_far, "q_rel_k": walk.q_rel_k}
    return pixel, entries
