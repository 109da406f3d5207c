"""The :class:`LayerStats` container: every per-pixel (and, on request, per-entry) height-layer
statistic of one rendered view, as :func:`methods.layers.statistics.layer_statistics` returns it."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor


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
    m: Tensor  # int64, dominant layer index m(u) = argmax_k S_k (after eq. 4; 0 where no layer)
    dominant_entry: Tensor  # float index of the entry closing the dominant layer
    H_dom: Tensor  # h_bar_m(u) (after eq. 4; 0 where no layer)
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
