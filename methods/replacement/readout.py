"""Post-hoc dominant-height readout (HLC-GS paper, "Role of Training-time Height-Layer
Optimization"; docs/paper-readings.md, "Baselines"): per nadir pixel,
H_dom where C_dom >= tau_c and G_dom >= tau_g (and the pixel has a layer), else the model's own
alpha-weighted altitude."""
from __future__ import annotations

import torch
from torch import Tensor


def dominant_readout(altitude: Tensor, H_dom: Tensor, C_dom: Tensor, G_dom: Tensor,
                     n_layers: Tensor, tau_c: float, tau_g: float) -> tuple[Tensor, Tensor]:
    """(elevation [H, W], replaced [H, W] bool) from the nadir view's statistics."""
    for name, t in (("H_dom", H_dom), ("C_dom", C_dom), ("G_dom", G_dom), ("n_layers", n_layers)):
        if t.shape != altitude.shape:
            raise ValueError(f"dominant_readout: {name} shape {tuple(t.shape)} != altitude shape "
                             f"{tuple(altitude.shape)}")
    replaced = (C_dom >= tau_c) & (G_dom >= tau_g) & (n_layers > 0)
    return torch.where(replaced, H_dom.to(altitude.dtype), altitude), replaced
