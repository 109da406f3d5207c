"""Surfels: 2-D Gaussian splatting (2DGS) on the affine camera (docs/surfels.md)."""
