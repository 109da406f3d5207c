"""Post-hoc dominant-height replacement on a converged EOGS model (HLC-GS paper, "Role of
Training-time Height-Layer Optimization")."""
