"""``eogs-replacement``: a converged EOGS model (trained as ``eogs``, or loaded from a finished
``eogs`` run's checkpoint through the harness's ``checkpoint_source``) whose DSM takes the nadir
view's dominant-layer height H_dom where C_dom >= hlc.tau_c and G_dom >= hlc.tau_g, else EOGS's
own altitude readout (:class:`methods.layers.replacement.DominantReplacement`, shared with
``hlcgs-replacement``). Extra diagnostic ``replaced``: per cell, the share of splatted nadir
pixels that took H_dom."""
from __future__ import annotations

from methods.layers.backbone import LayerBackbone
from methods.layers.replacement import DominantReplacement


class EOGSReplacementMethod(DominantReplacement, LayerBackbone):
    name = "eogs-replacement"
    checkpoint_source = "eogs"
