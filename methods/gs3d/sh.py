"""Real spherical harmonics up to degree 3, the view-dependent colour of 3DGS (its
``utils/sh_utils.py`` basis, signs and constants), for an affine camera.

An affine camera looks along one direction for every pixel, so the 16 basis values are computed
once per view (:func:`sh_basis`) and a Gaussian's colour is a dot product with its coefficients
(:func:`sh_colours`).
"""
from __future__ import annotations

import torch

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
      0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def num_coefficients(degree: int) -> int:
    return (degree + 1) ** 2


def view_direction(A: torch.Tensor) -> torch.Tensor:
    """Unit world direction [3] of the rays of the affine camera ``(u, v, a) = A x + b``: the
    direction along which ``u`` and ``v`` stay constant, pointing down (from the sensor to the
    ground, 3DGS's ``means - camera centre``)."""
    d = torch.linalg.cross(A[0], A[1])
    d = d / d.norm()
    return -d if float(d[2]) > 0 else d


def sh_basis(direction: torch.Tensor, degree: int) -> torch.Tensor:
    """The ``(degree + 1)^2`` real SH basis values [K] at the unit ``direction`` (x, y, z)."""
    x, y, z = direction.unbind(-1)
    out = [torch.full_like(x, C0)]
    if degree > 0:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree > 1:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [C2[0] * xy, C2[1] * yz, C2[2] * (2 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
    if degree > 2:
        out += [C3[0] * y * (3 * xx - yy), C3[1] * xy * z, C3[2] * y * (4 * zz - xx - yy),
                C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
                C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return torch.stack(out, -1)


def sh_colours(f_dc: torch.Tensor, f_rest: torch.Tensor, direction: torch.Tensor,
               degree: int) -> torch.Tensor:
    """RGB [N, 3] of Gaussians with DC coefficients ``f_dc`` [N, 3] and higher bands ``f_rest``
    [N, 15, 3] seen along ``direction``, using bands up to ``degree``: 3DGS's
    ``clamp_min(eval_sh + 0.5, 0)``."""
    basis = sh_basis(direction.to(f_dc), degree)
    value = basis[0] * f_dc
    if degree > 0:
        value = value + torch.einsum("k,nkc->nc", basis[1:], f_rest[:, :basis.shape[0] - 1])
    return (value + 0.5).clamp_min(0.0)
