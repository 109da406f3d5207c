"""Same-backbone height-dispersion regularisation baseline (HLC-GS paper, "Comparison with Height-Dispersion Regularization")."""
