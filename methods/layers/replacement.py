"""Post-hoc dominant-height replacement (HLC-GS paper, "Role of Training-time Height-Layer
Optimization"; docs/paper-readings.md, "Baselines"), in one place for every model it is applied
to: per nadir pixel, H_dom where C_dom >= tau_c and G_dom >= tau_g (and the pixel has a layer),
else the model's own alpha-weighted altitude. :func:`dominant_readout` is the rule,
:class:`DominantReplacement` the mixin that makes a layer method export its DSM so (training
unchanged): ``eogs-replacement`` (methods/replacement) on EOGS, ``hlcgs-replacement``
(methods/hlcgs/method.py) on HLC-GS. The thresholds are the config's ``hlc.tau_c`` /
``hlc.tau_g`` (the paper's "prescribed confidence and layer-separation criteria"). Extra
diagnostic ``replaced``: per cell, the share of splatted nadir pixels that took H_dom."""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from methods.base import DSMResult
from methods.eogs.hooks import NadirRender
from methods.names import REPLACED

from .layer_stats import LayerStats

_ELEVATION = "_replaced_elevation"  # handed from layer_diagnostics to export_dsm, never exported


def dominant_readout(altitude: Tensor, H_dom: Tensor, C_dom: Tensor, G_dom: Tensor,
                     n_layers: Tensor, tau_c: float, tau_g: float) -> tuple[Tensor, Tensor]:
    """(elevation [H, W], replaced [H, W] bool) from the nadir view's statistics."""
    for name, t in (("H_dom", H_dom), ("C_dom", C_dom), ("G_dom", G_dom), ("n_layers", n_layers)):
        if t.shape != altitude.shape:
            raise ValueError(f"dominant_readout: {name} shape {tuple(t.shape)} != altitude shape "
                             f"{tuple(altitude.shape)}")
    replaced = (C_dom >= tau_c) & (G_dom >= tau_g) & (n_layers > 0)
    return torch.where(replaced, H_dom.to(altitude.dtype), altitude), replaced


class DominantReplacement:
    """Mixin, listed before a :class:`methods.layers.backbone.LayerBackbone` subclass
    (``class V(DominantReplacement, HLCGSMethod)``): the exported DSM is
    :func:`dominant_readout` of the nadir render, the diagnostics gain ``replaced``."""

    def layer_diagnostics(self, nadir: NadirRender, stats: LayerStats) -> dict[str, np.ndarray]:
        out = super().layer_diagnostics(nadir, stats)
        hc, view = self.config.hlc, nadir.view
        # The nadir camera is vertical: a pixel's (E, N) does not depend on its altitude and its
        # back-projected h is the altitude, so splatting the new altitude at the same points is
        # the export of the new readout.
        alt, replaced = dominant_readout(nadir.altitude, stats.H_dom, stats.C_dom, stats.G_dom,
                                         stats.n_layers, hc.tau_c, hc.tau_g)
        out[REPLACED] = view.splat_to_grid(replaced.float())
        out[_ELEVATION] = view.splat_to_grid(alt)
        return out

    def export_dsm(self, grid) -> DSMResult:
        res = super().export_dsm(grid)
        res.elevation = res.diagnostics.pop(_ELEVATION)
        return res
