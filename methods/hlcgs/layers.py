"""Height-layer statistics of HLC-GS (paper section 3.2-3.4, eqs. 2-13) on per-pixel contributors.

Inputs are the rasterizer's per-pixel contributor tensors of one rendered view, shape [..., K] in
front-to-back compositing order (``contributor_weights`` output): pixel opacity ``alpha``,
compositing weight ``omega`` (= alpha * T) and the Gaussian centre altitude ``h`` (metres), plus
the valid entries (a count [...]: the first ``count`` entries are valid, or the equivalent bool
prefix mask [..., K]). Padding entries are ignored (multiplied by 0: they must be finite). The
leading dimensions are the pixels of ONE view: the quantiles of eq. 3 are taken over all of them.

Readings where the paper is silent (DESIGN.md; each a field of :class:`HLCConfig`):

* O(u) = sum of omega over the listed contributors, so W_k / O(u) <= 1 (eqs. 7, 10, 12).
* Valid pixels Omega: O(u) >= ``valid_opacity`` (and inside ``pixel_mask`` when given). They
  define the quantiles of eq. 3 and the sums over u in eqs. 8, 11 and 13.
* Layer grouping walks the contributors front to back; one joins the current layer when
  |h_i - layer's running omega-weighted mean| <= tau_h (a contributor exactly at tau_h JOINS the
  layer), else it opens a new layer. Consistently, eq. 9's strict ``> tau_h`` does not mark a
  layer exactly tau_h from the dominant one as far.
* Q_foot,k = omega-weighted mean of alpha_i(u) over layer k.
* argmax ties (eq. 5) go to the front-most layer.
* Detached (no gradient): layer membership, h_bar_k, Q_foot, S_k, m(u), H_dom, C_dom, G_dom,
  Q_rel, U_dom, R_HLC, rho_tail, the quantiles, M_far and Q_rel,k. Differentiable: sigma_h (hence
  rho_sigma, so L_dom), and B_sec, F_far through W_k and O(u) (so L_sec and L_far). B_sec is
  evaluated as sum_i omega_i c_(layer of i) / (O + eps) with the detached layer coefficient
  c_k = M_far,k (1 - Q_rel,k): the same value and gradient as sum_k W_k c_k / (O + eps).
* eq. 2 is evaluated in centred form, sum omega (h - mu)^2 / (sum omega + eps): the literal
  E[h^2] - E[h]^2 cancels catastrophically in float32 at altitudes of tens of metres and carries an
  eps * mu^2 term that makes a single-altitude pixel's sigma_h depend on its altitude; both forms
  agree as eps -> 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .config import HLCConfig



@dataclass
class LayerStats:
    """Per-pixel statistics of one view. Tensors have the view's leading shape [...] unless marked
    [..., K']: per contributor entry (K' <= K, up to the last entry valid in some pixel). Per-layer
    quantities are stored at the entry that CLOSES the layer (its back-most contributor; marked by
    ``layer_end``) and are zero at other entries; :meth:`by_layer` lists them in layer order."""

    tau_h: float
    valid: Tensor  # float 0/1, the pixel set Omega
    opacity: Tensor  # O(u), differentiable
    sigma_h: Tensor  # eq. 2, differentiable
    rho_sigma: Tensor  # eq. 3, differentiable through sigma_h
    rho_tail: Tensor  # eq. 3
    quantiles: Tensor  # (4,) Q at q_sigma_lo, q_sigma_hi, q_tail_lo, q_tail_hi (zeros: no valid pixel)
    layers_through: Tensor  # [..., K'] float: layers opened up to and including each entry
    layer_end: Tensor  # [..., K'] float 0/1
    W: Tensor  # [..., K'] eq. 4 at layer ends
    h_bar: Tensor  # [..., K'] eq. 4
    q_foot: Tensor  # [..., K'] Q_foot,k
    S: Tensor  # [..., K'] eq. 4
    dominant: Tensor  # [..., K'] float one-hot at the dominant layer's end (eq. 5)
    H_dom: Tensor  # eq. 5 (0 where no layer)
    C_dom: Tensor  # eq. 5
    G_dom: Tensor  # eq. 5
    q_foot_bar: Tensor  # eq. 6
    q_rel: Tensor  # eq. 6
    U_dom: Tensor  # eq. 6
    R_hlc: Tensor  # eq. 7 (always the risk map, also when the loss uses O(u) instead)
    M_far: Tensor  # [..., K'] float 0/1 eq. 9
    q_rel_k: Tensor  # [..., K'] eq. 10's Q_rel,k
    B_sec: Tensor  # eq. 10, differentiable
    F_far: Tensor  # eq. 12, differentiable

    @property
    def n_layers(self) -> Tensor:
        """Number of candidate layers per pixel (int64)."""
        if self.layers_through.shape[-1] == 0:
            return torch.zeros(self.layers_through.shape[:-1], dtype=torch.int64)
        return self.layers_through[..., -1].to(torch.int64)

    @property
    def layer_id(self) -> Tensor:
        """[..., K'] int64 layer index of each entry (0 = front-most layer), -1 at padding."""
        ids = self.layers_through.to(torch.int64) - 1
        entry = torch.arange(ids.shape[-1], device=ids.device)
        last = self._last_valid_entry()
        return ids.masked_fill(entry > last.unsqueeze(-1), -1)

    def _last_valid_entry(self) -> Tensor:
        entry = torch.arange(self.layer_end.shape[-1], device=self.layer_end.device, dtype=self.layer_end.dtype)
        return (self.layer_end * (entry + 1)).amax(-1).to(torch.int64) - 1

    @property
    def m(self) -> Tensor:
        """Dominant layer index m(u) (int64; 0 where no layer)."""
        return ((self.layers_through - 1) * self.dominant).sum(-1).clamp_min(0).to(torch.int64)

    def by_layer(self, name: str) -> Tensor:
        """A per-layer field as [..., L] in layer order (L = most layers of any pixel; zeros pad)."""
        x = getattr(self, name).detach()
        L = max(int(self.n_layers.max()), 1) if self.n_layers.numel() else 1
        slot = (self.layers_through.to(torch.int64) - 1).clamp_min(0)
        slot = torch.where(self.layer_end > 0, slot, torch.full_like(slot, L))
        out = torch.zeros(*x.shape[:-1], L + 1, dtype=x.dtype, device=x.device)
        return out.scatter_add(-1, slot, x * self.layer_end.to(x.dtype))[..., :L]


@dataclass
class HLCLosses:
    """Eqs. 8, 11, 13 and 14. ``weight`` is the per-pixel weight used in their sums (R_HLC on
    Omega, or O(u) on Omega without the risk map)."""

    dom: Tensor
    sec: Tensor
    far: Tensor
    total: Tensor
    weight: Tensor


def contributor_count(valid: Tensor, K: int) -> Tensor:
    """Valid entries per pixel (int64 [...]) from a count [...] or a bool prefix mask [..., K]."""
    if valid.dtype == torch.bool:
        if valid.shape[-1] != K:
            raise ValueError(f"entry mask has {valid.shape[-1]} entries per pixel, contributors have {K}")
        count = valid.sum(-1)
        if not torch.equal(valid, entry_mask(count, K)):
            raise ValueError("valid-entry mask must be a prefix of each pixel's front-to-back list")
        return count
    if valid.is_floating_point() or valid.is_complex():
        raise ValueError(f"contributor count must be an integer tensor, got {valid.dtype}")
    if valid.numel() and (int(valid.min()) < 0 or int(valid.max()) > K):
        raise ValueError(f"contributor count must lie in [0, {K}], got [{int(valid.min())}, {int(valid.max())}]")
    return valid.to(torch.int64)


def entry_mask(count: Tensor, K: int) -> Tensor:
    """Bool [..., K] mask of the first ``count`` entries of each pixel."""
    return torch.arange(K, device=count.device) < count.unsqueeze(-1)


def _check_inputs(alpha: Tensor, omega: Tensor, h: Tensor) -> None:
    if not (alpha.shape == omega.shape == h.shape):
        raise ValueError(f"alpha, omega, h shapes differ: {tuple(alpha.shape)}, {tuple(omega.shape)}, {tuple(h.shape)}")
    if alpha.dim() < 2:
        raise ValueError(f"contributor tensors need shape [..., K] with pixel dimensions, got {tuple(alpha.shape)}")


def _dispersion(w: Tensor, hz: Tensor, eps: float, dim: int) -> tuple[Tensor, Tensor, Tensor]:
    """(sigma_h, O, w * h) from masked weights and altitudes, reducing over ``dim`` (eq. 2)."""
    O = w.sum(dim)
    wh = w * hz
    mu = wh.sum(dim) / (O + eps)
    dev = hz - mu.unsqueeze(dim)
    var = (w * dev * dev).sum(dim) / (O + eps)
    # sqrt has an infinite slope at 0 (clean pixels): give those pixels sigma 0 and no gradient.
    sigma = torch.sqrt(var.clamp_min(1e-12)) * torch.gt(var.detach(), 1e-12).to(var.dtype)
    return sigma, O, wh


def height_dispersion(omega: Tensor, h: Tensor, valid: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """sigma_h(u) of eq. 2 (centred form, see module docstring) and O(u), both differentiable,
    from [..., K] contributors and their valid entries (count [...] or bool prefix mask)."""
    mf = entry_mask(contributor_count(valid, h.shape[-1]), h.shape[-1]).to(omega.dtype)
    sigma, O, _ = _dispersion(omega * mf, h * mf, eps, -1)
    return sigma, O


def valid_pixels(opacity: Tensor, cfg: HLCConfig, pixel_mask: Tensor | None = None) -> Tensor:
    """The valid pixel set Omega as a float 0/1 tensor: O(u) >= cfg.valid_opacity, within
    ``pixel_mask`` if given."""
    valid = torch.ge(opacity.detach(), cfg.valid_opacity).to(opacity.dtype)
    if pixel_mask is not None:
        if pixel_mask.shape != opacity.shape:
            raise ValueError(f"pixel_mask shape {tuple(pixel_mask.shape)} != pixel shape {tuple(opacity.shape)}")
        valid = valid * pixel_mask.to(opacity.dtype)
    return valid


def _valid_quantiles(values: Tensor, valid: Tensor, qs: list[float]) -> Tensor | None:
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
    q = _valid_quantiles(sigma_h, valid, [cfg.q_sigma_lo, cfg.q_sigma_hi, cfg.q_tail_lo, cfg.q_tail_hi])
    if q is None:
        return sigma_h * 0.0, torch.zeros_like(sigma_h.detach()), sigma_h.new_zeros(4).detach()
    lo, hi, tlo, thi = (float(x) for x in q)
    rho_sigma = torch.clamp((sigma_h - lo) / max(hi - lo, cfg.quantile_floor), 0.0, 1.0)
    rho_tail = torch.clamp((sigma_h.detach() - tlo) / max(thi - tlo, cfg.quantile_floor), 0.0, 1.0)
    return rho_sigma, rho_tail, q


def _rows(x: Tensor, k_end: int) -> Tensor:
    """[..., K] -> contiguous [k_end, P] (entry-major: each loop step reads one contiguous row)."""
    return x.reshape(-1, x.shape[-1])[:, :k_end].t().contiguous()


@torch.no_grad()
def _walk(h: Tensor, w: Tensor, wfoot: Tensor, mf: Tensor, tau_h: float, grouping: str):
    """Group entry-major rows [K, P] into candidate layers, front to back (sec. 3.2).

    Float arithmetic only (no bool tensors, no where: on CPU those ran 20-30x slower than float
    ops here). Returns ``new`` (1 where an entry opens a layer), ``through`` (layers opened up to
    each entry) and the running per-layer sums of omega, omega*h and omega*footprint through
    each entry (at a layer's last entry: that layer's sums)."""
    K, P = h.shape
    new, through, rw, rwh, rwf = (torch.empty_like(h) for _ in range(5))
    wh = w * h
    # ref starts far away, so that a pixel's first entry always opens layer 0.
    ref = torch.full((P,), 1e30, dtype=h.dtype, device=h.device)
    zero = torch.zeros(P, dtype=h.dtype, device=h.device)
    prev_w, prev_wh, prev_wf, prev_n = zero, zero, zero, zero
    d = torch.empty_like(ref)
    keep = torch.empty_like(ref)
    for k in range(K):
        nk = new[k]
        torch.gt(torch.sub(h[k], ref, out=d).abs_(), tau_h, out=nk)
        nk.mul_(mf[k])  # padding never opens a layer
        torch.neg(nk, out=keep).add_(1.0)
        torch.addcmul(w[k], prev_w, keep, out=rw[k])
        torch.addcmul(wh[k], prev_wh, keep, out=rwh[k])
        torch.addcmul(wfoot[k], prev_wf, keep, out=rwf[k])
        torch.add(prev_n, nk, out=through[k])
        prev_w, prev_wh, prev_wf, prev_n = rw[k], rwh[k], rwf[k], through[k]
        if grouping == "running_mean":
            # The layer's running weighted mean; the 1e-30 terms make a zero-weight opener's
            # mean its own altitude. Padding (w = 0, h = 0) leaves it unchanged.
            ref = torch.add(rwh[k], h[k], alpha=1e-30).div_(rw[k] + 1e-30)
        else:
            ref = torch.lerp(ref, h[k], mf[k])
    return new, through, rw, rwh, rwf


def _check_grouping(grouping: str) -> None:
    if grouping not in ("running_mean", "previous"):
        raise ValueError(f"unknown layer grouping {grouping!r}")


def assign_layers(h: Tensor, omega: Tensor, valid: Tensor, tau_h: float,
                  grouping: str = "running_mean") -> tuple[Tensor, Tensor]:
    """Candidate layers C_k(u) (sec. 3.2) of [..., K] contributors walked front to back:
    (layer_id [..., K] int64, -1 at padding; n_layers [...]). Discrete and detached."""
    _check_grouping(grouping)
    K = h.shape[-1]
    count = contributor_count(valid, K)
    mf = _rows(entry_mask(count, K), K).to(h.dtype)
    hz, wz = _rows(h.detach(), K) * mf, _rows(omega.detach(), K) * mf
    _, through, _, _, _ = _walk(hz, wz, wz, mf, tau_h, grouping)
    ids = (through.t().reshape(h.shape) - 1).to(torch.int64)
    return ids.masked_fill(~entry_mask(count, K), -1), through[-1].reshape(h.shape[:-1]).to(torch.int64)


def _phi(x: Tensor, tau: float) -> Tensor:
    """phi(x; tau) = [x - tau]_+ / (1 - tau) (eq. 6)."""
    return torch.clamp(x - tau, min=0.0) / (1.0 - tau)


@torch.no_grad()
def _first_of(is_max: Tensor) -> Tensor:
    """One-hot of the first row where ``is_max`` [K, P] (float 0/1) is 1 (front-most tie)."""
    out = torch.empty_like(is_max)
    found = torch.zeros_like(is_max[0])
    for k in range(is_max.shape[0]):
        torch.mul(is_max[k], 1.0 - found, out=out[k])
        found.add_(out[k])
    return out


@torch.no_grad()
def _fill_back(values: Tensor, end: Tensor) -> Tensor:
    """Spread per-layer values held at layer ends [K, P] onto every entry of the layer."""
    out = torch.empty_like(values)
    nxt = torch.zeros_like(values[0])
    for k in range(values.shape[0] - 1, -1, -1):
        nxt = torch.lerp(nxt, values[k], end[k], out=out[k])
    return out


def layer_statistics(alpha: Tensor, omega: Tensor, h: Tensor, valid: Tensor, gsd: float,
                     cfg: HLCConfig, pixel_mask: Tensor | None = None) -> LayerStats:
    """All per-pixel statistics of eqs. 2-7 and 9-12 for one rendered view.

    ``alpha``, ``omega``, ``h``: [..., K] front to back; ``valid``: count [...] or bool prefix
    mask [..., K]; ``gsd``: metres per pixel (sets tau_h); ``pixel_mask``: optional bool [...]
    restricting Omega. Internally entry-major [K, P] rows, so that the loops over entries read
    contiguous memory; entries past every pixel's last contributor cost nothing.
    """
    _check_inputs(alpha, omega, h)
    _check_grouping(cfg.layer_grouping)
    K = h.shape[-1]
    lead = h.shape[:-1]
    eps = cfg.eps
    tau_h = cfg.tau_h(gsd)
    count = contributor_count(valid, K).reshape(-1)
    k_end = int(count.max()) if count.numel() else 0
    dt = omega.dtype
    entry = torch.arange(k_end, device=h.device, dtype=dt).unsqueeze(1)
    mf = torch.empty(k_end, count.numel(), dtype=dt, device=h.device)
    torch.lt(entry, count.to(dt).unsqueeze(0), out=mf)  # 1 at valid entries
    w = _rows(omega, k_end) * mf  # differentiable
    hz = _rows(h, k_end) * mf  # differentiable

    sigma_h, O, wh = _dispersion(w, hz, eps, 0)
    pix_valid = valid_pixels(O, cfg, None if pixel_mask is None else pixel_mask.reshape(-1))
    rho_sigma, rho_tail, quant = dispersion_responses(sigma_h, pix_valid, cfg)

    with torch.no_grad():
        wd, hd, Od = w.detach(), hz.detach(), O.detach()
        wfoot = wd * _rows(alpha.detach(), k_end) * mf if cfg.footprint == "alpha" else wd
        new, through, rw, rwh, rwf = _walk(hd, wd, wfoot, mf, tau_h, cfg.layer_grouping)
        # A layer ends at entry k when entry k + 1 opens a new one or is padding.
        end = torch.empty_like(mf)
        if k_end:
            torch.maximum(new[1:], mf[:-1] - mf[1:], out=end[:-1])
            end[-1] = mf[-1]
        Wl = rw * end
        inv = 1.0 / (Wl + eps)
        h_bar = rwh * end * inv
        q_foot = rwf * end * inv
        S = Wl * torch.sqrt(q_foot + eps)  # zero away from layer ends

        S_m = S.amax(0) if k_end else torch.zeros_like(Od)
        # Pixels without layers have S = 0 everywhere: their (meaningless) winner is entry 0.
        dominant = _first_of(torch.ge(S, S_m).to(dt))
        S_2 = (S * (1.0 - dominant)).amax(0) if k_end else torch.zeros_like(Od)
        C_dom = S_m / (S.sum(0) + eps)
        G_dom = (S_m - S_2) / (S_m + eps)
        H_dom = (dominant * h_bar).sum(0)

        q_foot_bar = wfoot.sum(0) / (Od + eps)
        q_rel = C_dom * q_foot_bar
        U_dom = _phi(C_dom, cfg.tau_c) * _phi(G_dom, cfg.tau_g) * torch.clamp(cfg.tau_u - q_rel, min=0.0)
        R_hlc = (rho_sigma.detach() + U_dom) * Od * (1.0 + cfg.tail_gain * rho_tail)

        M_far = end * (1.0 - dominant) * torch.gt((h_bar - H_dom).abs_(), tau_h).to(dt)
        q_rel_k = torch.sqrt(cfg.sec_rel_scale * q_foot)
        coef_far = _fill_back(M_far, end)
        coef_sec = _fill_back(M_far * (1.0 - q_rel_k), end)

    B_sec = (w * coef_sec).sum(0) / (O + eps)
    F_far = (w * coef_far).sum(0) / (O + eps)

    def px(x: Tensor) -> Tensor:
        return x.reshape(lead)

    def per_entry(x: Tensor) -> Tensor:
        return x.t().reshape(*lead, x.shape[0])

    return LayerStats(tau_h=tau_h, valid=px(pix_valid), opacity=px(O), sigma_h=px(sigma_h),
                      rho_sigma=px(rho_sigma), rho_tail=px(rho_tail), quantiles=quant,
                      layers_through=per_entry(through), layer_end=per_entry(end), W=per_entry(Wl),
                      h_bar=per_entry(h_bar), q_foot=per_entry(q_foot), S=per_entry(S),
                      dominant=per_entry(dominant), H_dom=px(H_dom), C_dom=px(C_dom), G_dom=px(G_dom),
                      q_foot_bar=px(q_foot_bar), q_rel=px(q_rel), U_dom=px(U_dom), R_hlc=px(R_hlc),
                      M_far=per_entry(M_far), q_rel_k=per_entry(q_rel_k), B_sec=px(B_sec), F_far=px(F_far))


def hlc_losses(stats: LayerStats, cfg: HLCConfig) -> HLCLosses:
    """L_dom (eq. 8), L_sec (eq. 11), L_far (eq. 13) and L_HLC (eq. 14) from :func:`layer_statistics`.

    Sums run over Omega; the weight is R_HLC, or O(u) with ``use_risk_map=False`` (w/o RM)."""
    base = stats.R_hlc if cfg.use_risk_map else stats.opacity.detach()
    weight = stats.valid * base
    den = weight.sum() + cfg.eps
    dom = (weight * stats.U_dom * stats.rho_sigma).sum() / den
    sec = (weight * stats.B_sec).sum() / den
    far = (weight * stats.F_far).sum() / den
    total = cfg.lambda_dom * dom + cfg.lambda_sec * sec + cfg.lambda_far * far
    return HLCLosses(dom=dom, sec=sec, far=far, total=total, weight=weight)
