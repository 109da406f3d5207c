"""Height-layer statistics of HLC-GS (paper section 3.2-3.4, eqs. 2-13) on per-pixel contributors.

Inputs are the rasterizer's per-pixel contributor tensors of one rendered view, shape [..., K] in
front-to-back compositing order (``contributor_weights`` output): pixel opacity ``alpha``,
compositing weight ``omega`` (= alpha * T) and the Gaussian centre altitude ``h`` (metres), plus
the valid entries (a count [...]: the first ``count`` entries are valid, or the equivalent bool
prefix mask [..., K]). Padding entries are ignored (multiplied by 0: they must be finite). The
leading dimensions are the pixels of ONE view: the quantiles of eq. 3 are taken over all of them.

Two implementations of the walk (candidate layers and everything computed from them, eqs. 2, 4,
5, 9, 10, 12): :class:`_Walk` here in PyTorch (the reference, and the path for GPU tensors) and
``csrc/layers_cpu.cpp`` through :mod:`methods.native.layer_ops` (CPU tensors, one fused pass
per view, forward and backward); :func:`resolve_backend` picks one, the tests run both.

Readings where the paper is silent (DESIGN.md; the thresholds and choices are fields of
:class:`HLCConfig`):

* O(u) = sum of omega over the listed contributors (the rasterizer keeps each pixel's first K),
  so that sum_k W_k = O(u) and B_sec, F_far <= 1 (eqs. 7, 10, 12). When K truncates a pixel's
  list, the statistics describe its front K contributors.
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
  As written in eq. 3, rho_sigma is clipped to [0, 1], so L_dom has a gradient only at pixels
  whose sigma_h lies between Q_0.75 and Q_0.95.
* eq. 2 is evaluated in centred form, sum omega (h - mu)^2 / (sum omega + eps): the literal
  E[h^2] - E[h]^2 cancels catastrophically in float32 at altitudes of tens of metres and carries an
  eps * mu^2 term that makes a single-altitude pixel's sigma_h depend on its altitude; both forms
  agree as eps -> 0.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from methods.native import build, layer_ops

from .config import HLCConfig



@dataclass
class LayerStats:
    """Per-pixel statistics of one view. Tensors have the view's leading shape [...] unless marked
    [..., K']: per contributor entry (K' <= K, up to the last entry valid in some pixel). Per-layer
    quantities are stored at the entry that CLOSES the layer (its back-most contributor; marked by
    ``layer_end``) and are zero at other entries; :meth:`by_layer` lists them in layer order.
    The per-entry fields are None when :func:`layer_statistics` ran with ``per_entry=False``."""

    tau_h: float
    valid: Tensor  # float 0/1, the pixel set Omega
    opacity: Tensor  # O(u), differentiable
    sigma_h: Tensor  # eq. 2, differentiable
    rho_sigma: Tensor  # eq. 3, differentiable through sigma_h
    rho_tail: Tensor  # eq. 3
    quantiles: Tensor  # (4,) Q at q_sigma_lo, q_sigma_hi, q_tail_lo, q_tail_hi (zeros: no valid pixel)
    n_layers: Tensor  # int64, candidate layers per pixel
    m: Tensor  # int64, dominant layer index m(u) (eq. 5; 0 where no layer)
    dominant_entry: Tensor  # float index of the entry closing the dominant layer
    H_dom: Tensor  # eq. 5 (0 where no layer)
    C_dom: Tensor  # eq. 5
    G_dom: Tensor  # eq. 5
    q_foot_bar: Tensor  # eq. 6
    q_rel: Tensor  # eq. 6
    U_dom: Tensor  # eq. 6
    R_hlc: Tensor  # eq. 7 (always the risk map, also when the loss uses O(u) instead)
    B_sec: Tensor  # eq. 10, differentiable
    F_far: Tensor  # eq. 12, differentiable
    layers_through: Tensor | None = None  # [..., K'] float: layers opened up to and including each entry
    layer_end: Tensor | None = None  # [..., K'] float 0/1
    W: Tensor | None = None  # [..., K'] eq. 4 at layer ends (detached: B_sec, F_far differentiate via omega)
    h_bar: Tensor | None = None  # [..., K'] eq. 4
    q_foot: Tensor | None = None  # [..., K'] Q_foot,k
    S: Tensor | None = None  # [..., K'] eq. 4
    M_far: Tensor | None = None  # [..., K'] float 0/1 eq. 9
    q_rel_k: Tensor | None = None  # [..., K'] eq. 10's Q_rel,k

    def map_pixels(self, fn) -> "LayerStats":
        """The same statistics with ``fn`` applied to every per-pixel field (e.g. a reordering of
        the pixels); only without the per-entry fields."""
        self._no_entries("map_pixels")
        skip = ("tau_h", "quantiles")
        return dataclasses.replace(self, **{f.name: fn(getattr(self, f.name)) for f in dataclasses.fields(self)
                                            if f.name not in skip and getattr(self, f.name) is not None})

    def _no_entries(self, what: str) -> None:
        if self.layer_end is not None:
            raise ValueError(f"LayerStats.{what} needs layer_statistics(..., per_entry=False)")

    def _entries(self, what: str) -> None:
        if self.layer_end is None:
            raise ValueError(f"LayerStats.{what} needs the per-entry fields (layer_statistics(..., per_entry=True))")

    @property
    def layer_id(self) -> Tensor:
        """[..., K'] int64 layer index of each entry (0 = front-most layer), -1 at padding."""
        self._entries("layer_id")
        ids = self.layers_through.to(torch.int64) - 1
        entry = torch.arange(ids.shape[-1], device=ids.device)
        last = self._last_valid_entry()
        return ids.masked_fill(entry > last.unsqueeze(-1), -1)

    def _last_valid_entry(self) -> Tensor:
        entry = torch.arange(self.layer_end.shape[-1], device=self.layer_end.device, dtype=self.layer_end.dtype)
        return (self.layer_end * (entry + 1)).amax(-1).to(torch.int64) - 1

    def by_layer(self, name: str) -> Tensor:
        """A per-layer field as [..., L] in layer order (L = most layers of any pixel; zeros pad)."""
        self._entries(f"by_layer({name!r})")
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


def height_dispersion(omega: Tensor, h: Tensor, valid: Tensor, eps: float,
                      backend: str = "auto") -> tuple[Tensor, Tensor]:
    """sigma_h(u) of eq. 2 (centred form, see module docstring) and O(u), both differentiable,
    from [..., K] contributors and their valid entries (count [...] or bool prefix mask);
    ``backend`` as for :func:`layer_statistics`."""
    K = h.shape[-1]
    count = contributor_count(valid, K)
    if resolve_backend(backend, omega) == "cpu":
        # layers=False: only O(u) and sigma_h are computed, so tau_h and alpha are placeholders
        cfg = HLCConfig(eps=eps)
        w = _native_rows(omega)
        pixel, _ = _walk_native(w, _native_rows(h), w.detach(), count.reshape(-1),
                                cfg.tau_h_min, cfg, layers=False)
        return pixel["sigma_h"].reshape(count.shape), pixel["opacity"].reshape(count.shape)
    mf = entry_mask(count, K).to(omega.dtype)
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


def _native_rows(x: Tensor) -> Tensor:
    """[..., K] -> the native walk's input, without a copy where the storage allows: the blocks
    [tiles, K, 256] of which x is a [tiles, 256, K] view (the native render's lists, see
    ``rasterizer.ListedContributors``), else [K, P] rows (free for entry-major storage)."""
    if x.dim() == 3 and x.shape[1] == layer_ops.BLOCK_LANES and x.transpose(1, 2).is_contiguous():
        return x.transpose(1, 2)
    return _rows(x, x.shape[-1])


def _check_grouping(grouping: str) -> None:
    if grouping not in ("running_mean", "previous"):
        raise ValueError(f"unknown layer grouping {grouping!r}")


# Pixels per pass of the row loops: below ATen's parallel grain (32768 elements), so that every
# row op runs inline on one thread. With two threads on two shared cores, each parallel row op
# waited milliseconds for the second thread here (layer statistics 0.1 s -> 0.4-13 s).
_CHUNK = 16384


class _Walk:
    """Candidate layers (sec. 3.2) and their statistics (eqs. 4, 5, 9, 10, 12) from entry-major
    rows [K, P], in two passes over the entries, chunk of pixels by chunk; detached.

    Row-by-row float arithmetic only: each step works on one chunk's contiguous values, which
    stay in cache, where the same maths on whole [K, P] tensors, bool masks or ``where`` ran
    several times slower on CPU here. Per-layer values are stored at the entry that closes the
    layer.

    Forward (front to back): entry k opens a layer when it is valid and lies more than tau_h from
    the current layer's reference altitude (its running omega-weighted mean, or the previous
    entry's altitude); entry k - 1 closes a layer when entry k opens one or is padding (the valid
    entries are a prefix). On closing: W_k, h_bar_k, Q_foot,k, S_k, and the running best and
    second-best scores (a strictly larger score replaces the best: ties stay with the front-most
    layer), H_dom and the dominant entry. Backward: M_far,k, Q_rel,k and the per-entry layer
    coefficients that spread M_far,k and M_far,k (1 - Q_rel,k) over the layer's entries.
    """

    def __init__(self, h: Tensor, w: Tensor, wh: Tensor, wfoot: Tensor, mf: Tensor, tau_h: float,
                 grouping: str, eps: float, sec_rel_scale: float = 0.5, statistics: bool = True):
        K, P = h.shape
        self.through, self.end = torch.empty_like(h), torch.empty_like(h)
        self.statistics = statistics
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
        e, inv, tmp = self.end[j, c], self._inv, self._tmp
        Wj, hj, qj, Sj = self.W[j, c], self.h_bar[j, c], self.q_foot[j, c], self.S[j, c]
        best, second, dom = self.best[c], self.second[c], self.dom_entry[c]
        torch.mul(sw, e, out=Wj)
        torch.add(Wj, eps, out=inv).reciprocal_()
        torch.mul(swh, e, out=hj).mul_(inv)
        torch.mul(swf, e, out=qj).mul_(inv)
        torch.add(qj, eps, out=Sj).sqrt_().mul_(Wj)
        better = torch.gt(Sj, best, out=tmp)
        self.H_dom[c].lerp_(hj, better)
        dom.add_(better * (j - dom))
        torch.maximum(second, torch.minimum(Sj, best, out=inv), out=second)
        torch.maximum(best, Sj, out=best)
        self.sum_S[c].add_(Sj)

    def _far(self, c: slice, tau_h: float, sec_rel_scale: float) -> None:
        K = self.end.shape[0]
        H_dom = self.H_dom[c]
        nxt_far = torch.zeros_like(H_dom)
        nxt_sec = torch.zeros_like(H_dom)
        d = self._tmp
        for k in range(K - 1, -1, -1):
            e, far, q = self.end[k, c], self.M_far[k, c], self.q_rel_k[k, c]
            # The dominant layer has |h_bar - H_dom| = 0 <= tau_h: never far (k != m in eq. 9).
            torch.gt(torch.sub(self.h_bar[k, c], H_dom, out=d).abs_(), tau_h, out=far).mul_(e)
            # sqrt(0) ran 20x slower than sqrt(x > 0) on this CPU: clamp, then zero off the ends.
            torch.mul(self.q_foot[k, c], sec_rel_scale, out=q).clamp_min_(1e-30).sqrt_().mul_(e)
            nxt_far = torch.lerp(nxt_far, far, e, out=self.coef_far[k, c])
            torch.neg(q, out=d).add_(1.0).mul_(far)
            nxt_sec = torch.lerp(nxt_sec, d, e, out=self.coef_sec[k, c])


def assign_layers(h: Tensor, omega: Tensor, valid: Tensor, tau_h: float,
                  grouping: str = "running_mean") -> tuple[Tensor, Tensor]:
    """Candidate layers C_k(u) (sec. 3.2) of [..., K] contributors walked front to back:
    (layer_id [..., K] int64, -1 at padding; n_layers [...]). Discrete and detached."""
    _check_grouping(grouping)
    K = h.shape[-1]
    count = contributor_count(valid, K)
    mf = _rows(entry_mask(count, K), K).to(h.dtype)
    with torch.no_grad():
        hz, wz = _rows(h.detach(), K) * mf, _rows(omega.detach(), K) * mf
        walk = _Walk(hz, wz, wz * hz, wz, mf, tau_h, grouping, 1e-8, statistics=False)
    ids = (walk.through.t().reshape(h.shape) - 1).to(torch.int64)
    return ids.masked_fill(~entry_mask(count, K), -1), walk.through[-1].reshape(h.shape[:-1]).to(torch.int64)


def _phi(x: Tensor, tau: float) -> Tensor:
    """phi(x; tau) = [x - tau]_+ / (1 - tau) (eq. 6)."""
    return torch.clamp(x - tau, min=0.0) / (1.0 - tau)


BACKENDS = ("auto", "torch", "cpu")
_warned: set[str] = set()


def resolve_backend(backend: str, x: Tensor) -> str:
    """"cpu" (the native walk, csrc/layers_cpu.cpp) or "torch" for contributor tensor ``x``:
    "auto" takes the native one for float32/float64 CPU tensors when the extension builds (with a
    one-time warning when it does not), "torch" and "cpu" force one."""
    if backend not in BACKENDS:
        raise ValueError(f"layer_statistics: backend must be one of {BACKENDS}, got {backend!r}")
    native_ok = x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
    if backend == "cpu" and not native_ok:
        raise ValueError(f"layer_statistics: backend 'cpu' needs float32/float64 CPU tensors, got {x.dtype} on {x.device}")
    if backend == "torch" or not native_ok:
        return "torch"
    if backend == "cpu" or build.cpu_available():
        return "cpu"
    if "cpu" not in _warned:
        _warned.add("cpu")
        warnings.warn("layer_statistics: native CPU backend unavailable "
                      f"({build.build_error('cpu')}); using PyTorch", RuntimeWarning, stacklevel=3)
    return "torch"


def _walk_native(omega: Tensor, h: Tensor, alpha: Tensor, count: Tensor, tau_h: float,
                 cfg: HLCConfig, layers: bool = True, per_entry: bool = False):
    """The native walk (:func:`methods.native.layer_ops.walk_rows`) with ``cfg``'s readings."""
    return layer_ops.walk_rows(omega, h, alpha, count, tau_h, cfg.layer_grouping == "running_mean",
                               cfg.footprint == "alpha", cfg.eps, cfg.sec_rel_scale, layers,
                               per_entry)


def _walk_torch(alpha: Tensor, omega: Tensor, h: Tensor, count: Tensor, k_end: int, tau_h: float,
                cfg: HLCConfig) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    """The PyTorch reference of :func:`_walk_native`: per-pixel fields [P] and
    per-entry rows [k_end, P] from [..., K] contributors (see :class:`_Walk`)."""
    eps, dt = cfg.eps, omega.dtype
    entry = torch.arange(k_end, device=h.device, dtype=dt).unsqueeze(1)
    mf = torch.empty(k_end, count.numel(), dtype=dt, device=h.device)
    torch.lt(entry, count.to(dt).unsqueeze(0), out=mf)  # 1 at valid entries
    w = _rows(omega, k_end) * mf  # differentiable
    hz = _rows(h, k_end) * mf  # differentiable
    sigma_h, O, wh = _dispersion(w, hz, eps, 0)
    with torch.no_grad():
        wd, Od = w.detach(), O.detach()
        wfoot = wd * _rows(alpha.detach(), k_end) * mf if cfg.footprint == "alpha" else wd
        walk = _Walk(hz.detach(), wd, wh.detach(), wfoot, mf, tau_h, cfg.layer_grouping, eps,
                     cfg.sec_rel_scale)
        at_dom = walk.through.gather(0, walk.dom_entry.to(torch.int64).unsqueeze(0)).squeeze(0)
        pixel = {"H_dom": walk.H_dom, "C_dom": walk.best / (walk.sum_S + eps),
                 "G_dom": (walk.best - walk.second) / (walk.best + eps),
                 "q_foot_bar": wfoot.sum(0) / (Od + eps), "n_layers": walk.through[-1],
                 "m": (at_dom - 1).clamp_min(0), "dominant_entry": walk.dom_entry}
    pixel.update(opacity=O, sigma_h=sigma_h, B_sec=(w * walk.coef_sec).sum(0) / (O + eps),
                 F_far=(w * walk.coef_far).sum(0) / (O + eps))
    entries = {"layers_through": walk.through, "layer_end": walk.end, "W": walk.W, "h_bar": walk.h_bar,
               "q_foot": walk.q_foot, "S": walk.S, "M_far": walk.M_far, "q_rel_k": walk.q_rel_k}
    return pixel, entries


def layer_statistics(alpha: Tensor, omega: Tensor, h: Tensor, valid: Tensor, gsd: float,
                     cfg: HLCConfig, pixel_mask: Tensor | None = None, per_entry: bool = True,
                     backend: str = "auto") -> LayerStats:
    """All per-pixel statistics of eqs. 2-7 and 9-12 for one rendered view.

    ``alpha``, ``omega``, ``h``: [..., K] front to back; ``valid``: count [...] or bool prefix
    mask [..., K]; ``gsd``: metres per pixel (sets tau_h); ``pixel_mask``: optional bool [...]
    restricting Omega; ``per_entry=False`` leaves the per-entry fields None (training and export
    need only the per-pixel ones); ``backend``: see :func:`resolve_backend`. Entries past every
    pixel's last contributor cost nothing.
    """
    _check_inputs(alpha, omega, h)
    _check_grouping(cfg.layer_grouping)
    K = h.shape[-1]
    lead = h.shape[:-1]
    eps = cfg.eps
    tau_h = cfg.tau_h(gsd)
    count = contributor_count(valid, K).reshape(-1)
    # At least one (possibly all-padding) entry row, so that a view without contributors works.
    k_end = max(int(count.max()) if count.numel() else 0, 1)
    if resolve_backend(backend, omega) == "cpu":
        pixel, entries = _walk_native(_native_rows(omega), _native_rows(h), _native_rows(alpha),
                                      count, tau_h, cfg, per_entry=per_entry)
        entries = entries and {name: x[:k_end] for name, x in entries.items()}
    else:
        pixel, entries = _walk_torch(alpha, omega, h, count, k_end, tau_h, cfg)

    pix_valid = valid_pixels(pixel["opacity"], cfg, None if pixel_mask is None else pixel_mask.reshape(-1))
    rho_sigma, rho_tail, quant = dispersion_responses(pixel["sigma_h"], pix_valid, cfg)
    with torch.no_grad():
        C_dom = pixel["C_dom"]
        q_rel = C_dom * pixel["q_foot_bar"]
        U_dom = _phi(C_dom, cfg.tau_c) * _phi(pixel["G_dom"], cfg.tau_g) * torch.clamp(cfg.tau_u - q_rel, min=0.0)
        R_hlc = (rho_sigma.detach() + U_dom) * pixel["opacity"].detach() * (1.0 + cfg.tail_gain * rho_tail)

    def px(x: Tensor) -> Tensor:
        return x.reshape(lead)

    fields = {name: px(x) for name, x in pixel.items()}
    fields["n_layers"] = fields["n_layers"].to(torch.int64)
    fields["m"] = fields["m"].to(torch.int64)
    if per_entry:
        fields.update({name: x.t().reshape(*lead, x.shape[0]) for name, x in entries.items()})
    return LayerStats(tau_h=tau_h, valid=px(pix_valid), rho_sigma=px(rho_sigma), rho_tail=px(rho_tail),
                      quantiles=quant, q_rel=px(q_rel), U_dom=px(U_dom), R_hlc=px(R_hlc), **fields)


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
