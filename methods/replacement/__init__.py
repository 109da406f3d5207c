"""Post-hoc dominant-height replacement on a converged EOGS model (HLC-GS paper, "Role of
Training-time Height-Layer Optimization"); the readout and its mixin are the layer library's
(:mod:`methods.layers.replacement`)."""
