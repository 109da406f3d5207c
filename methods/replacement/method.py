"""``eogs-replacement``: a converged EOGS model (trained as ``eogs``, or loaded from a finished
``eogs`` run's checkpoint through the harness's ``checkpoint_source``) whose DSM takes the nadir
view's dominant-layer height H_dom where C_dom >= hlc.tau_c and G_dom >= hlc.tau_g, else EOGS's
own altitude readout. The thresholds are HLC-GS's (the paper's "prescribed confidence and
layer-separation criteria"). Extra diagnostic ``replaced``: per cell, the share of splatted nadir
pixels that took H_dom."""
from __future__ import annotations

import numpy as np

from methods.base import DSMResult
from methods.eogs.hooks import NadirRender
from methods.layers.backbone import LayerBackbone
from methods.layers.layer_stats import LayerStats
from methods.names import REPLACED

from .readout import dominant_readout

_ELEVATION = "_replaced_elevation"  # handed from layer_diagnostics to export_dsm, never exported


class EOGSReplacementMethod(LayerBackbone):
    name = "eogs-replacement"
    checkpoint_source = "eogs"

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
