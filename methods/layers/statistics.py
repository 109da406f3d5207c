"""Height-layer statistics of one rendered view (HLC-GS paper section 3, eqs. 2-7, 9, 10, 12) from
its per-pixel contributor lists: :func:`layer_statistics` (everything, as a
:class:`~methods.layers.layer_stats.LayerStats`) and :func:`height_dispersion` (sigma_h alone).

Inputs are the rasterizer's per-pixel contributor tensors of one rendered view, shape [..., K] in
front-to-back compositing order (``contributor_weights`` output): pixel opacity ``alpha``,
compositing weight ``omega`` (= alpha * T) and the Gaussian centre altitude ``h`` (metres), plus
the valid entries (:mod:`methods.layers.contributors`). The leading dimensions are the pixels of
ONE view: the quantiles of eq. 3 are taken over all of them.

Two implementations of the walk over the lists (candidate layers and everything computed from
them, eqs. 2, 4, 5, 9, 10, 12): :mod:`methods.layers.walk_torch` (the reference, and the path
for GPU tensors) and csrc/layers_cpu.cpp through :mod:`methods.layers.backend` (CPU tensors, one
fused pass per view, forward and backward); :func:`~methods.layers.backend.resolve_backend`
picks one, the tests run both. The per-pixel formulas of eqs. 3, 6 and 7 are
:mod:`methods.layers.risk_map`'s.

The readings where the paper is silent (docs/paper-readings.md; each threshold and choice is a
field of :class:`~methods.layers.config.HLCConfig`), in short: O(u) sums the listed
contributors; Omega = {O(u) >= valid_opacity}; a contributor joins the current layer when it
lies within tau_h of the layer's running omega-weighted mean; Q_foot,k is the omega-weighted mean
of alpha over layer k (``q_foot = "sum"``: the unnormalised sum); argmax ties go to the front-most layer; only sigma_h (so rho_sigma), B_sec
and F_far carry gradients; eq. 2 is evaluated in centred form.
"""
from __future__ import annotations

import torch
from torch import Tensor

from .backend import native_rows, resolve_backend, walk_native
from .config import HLCConfig
from .contributors import check_contributors, contributor_count, entry_mask
from .layer_stats import LayerStats
from .risk_map import (dispersion_responses, dominant_reliability, risk_map, valid_pixels,
                       weighted_dispersion)
from .walk_torch import check_grouping, walk_torch


def height_dispersion(omega: Tensor, h: Tensor, valid: Tensor, eps: float,
                      backend: str = "auto") -> tuple[Tensor, Tensor]:
    """sigma_h(u) of eq. 2 (centred form, :func:`~methods.layers.risk_map.weighted_dispersion`)
    and O(u), both differentiable, from [..., K] contributors and their valid entries (count
    [...] or bool prefix mask); ``backend`` as for :func:`layer_statistics`."""
    K = h.shape[-1]
    count = contributor_count(valid, K)
    if resolve_backend(backend, omega) == "cpu":
        # layers=False: only O(u) and sigma_h are computed, so tau_h and alpha are placeholders
        cfg = HLCConfig(eps=eps)
        w = native_rows(omega)
        pixel, _ = walk_native(w, native_rows(h), w.detach(), count.reshape(-1), cfg.tau_h_min,
                               cfg, layers=False)
        return pixel.sigma_h.reshape(count.shape), pixel.opacity.reshape(count.shape)
    mf = entry_mask(count, K).to(omega.dtype)
    sigma, O, _ = weighted_dispersion(omega * mf, h * mf, eps, -1)
    return sigma, O


def layer_statistics(alpha: Tensor, omega: Tensor, h: Tensor, valid: Tensor, gsd: float,
                     cfg: HLCConfig, pixel_mask: Tensor | None = None, per_entry: bool = True,
                     backend: str = "auto") -> LayerStats:
    """All per-pixel statistics of eqs. 2-7, 9, 10 and 12 for one rendered view.

    ``alpha``, ``omega``, ``h``: [..., K] front to back; ``valid``: count [...] or bool prefix
    mask [..., K]; ``gsd``: metres per pixel (sets tau_h); ``pixel_mask``: optional bool [...]
    restricting Omega; ``per_entry=False`` leaves the per-entry fields None (training and export
    need only the per-pixel ones); ``backend``: see
    :func:`~methods.layers.backend.resolve_backend`. Entries past every
    pixel's last contributor cost nothing.
    """
    check_contributors(alpha, omega, h)
    check_grouping(cfg.layer_grouping)
    K = h.shape[-1]
    lead = h.shape[:-1]
    eps = cfg.eps
    tau_h = cfg.tau_h(gsd)
    count = contributor_count(valid, K).reshape(-1)
    # At least one (possibly all-padding) entry row, so that a view without contributors works.
    k_end = max(int(count.max()) if count.numel() else 0, 1)
    if resolve_backend(backend, omega) == "cpu":
        pixel, entries = walk_native(native_rows(omega), native_rows(h), native_rows(alpha),
                                     count, tau_h, cfg, per_entry=per_entry)
        entries = entries and {name: x[:k_end] for name, x in entries.items()}
    else:
        pixel, entries = walk_torch(alpha, omega, h, count, k_end, tau_h, cfg)

    pix_valid = valid_pixels(pixel.opacity, cfg, None if pixel_mask is None else pixel_mask.reshape(-1))
    rho_sigma, rho_tail, quant = dispersion_responses(pixel.sigma_h, pix_valid, cfg)
    with torch.no_grad():
        q_rel, U_dom = dominant_reliability(pixel.C_dom, pixel.G_dom, pixel.q_foot_bar, cfg)
        R_hlc = risk_map(rho_sigma, U_dom, pixel.opacity, rho_tail, cfg)

    def px(x: Tensor) -> Tensor:
        return x.reshape(lead)

    fields = {name: px(x) for name, x in pixel.as_dict().items()}
    fields["n_layers"] = fields["n_layers"].to(torch.int64)
    fields["m"] = fields["m"].to(torch.int64)
    if per_entry:
        fields.update({name: x.t().reshape(*lead, x.shape[0]) for name, x in entries.items()})
    return LayerStats(tau_h=tau_h, valid=px(pix_valid), rho_sigma=px(rho_sigma), rho_tail=px(rho_tail),
                      quantiles=quant, q_rel=px(q_rel), U_dom=px(U_dom), R_hlc=px(R_hlc), **fields)
