"""Affine cameras as torch tensors, and EOGS's virtual views (docs/eogs.md sections 2.3, 2.4, 3.4).

A camera maps normalised world points to view coordinates, ``(u, v, a) = A x + b``. A *view map*
``(L, t)`` maps the view coordinates of a main camera to those of a virtual camera,
``(u', v', a') = L (u, v, a) + t``, so the virtual camera is ``(L A, L b + t)``.

* Sun view (spec 2.3): an oblique parallel projection along the sun ray in the image's own
  ``(u, v)`` frame, ``u' = (u - q_u (a - a0)) / f``, ``v' = (v - q_v (a - a0)) / f`` with
  ``q = A d``, ``d`` the sun direction scaled so that ``(A d)_3 = 1``, ``f`` the sun-view factor
  (image ``f W x f H``). Every point of one sun ray lands on the same ``(u', v')``.
* Random view (spec 2.4): the shear ``u' = u + delta_u (a - a0)``, ``v' = v + delta_v (a - a0)``
  with ``delta = eps clip(N(0, I), -1, 1)``.

EOGS pivots both at ``a0 = 0``; the default here pivots at the scene's mid altitude (docs/design.md:
with terrain at 30-50 m a pivot at 0 moves the views by tens of pixels).

Pixel convention (methods/scene.py): pixel ``k`` has its centre at ``u = (2k + 1) / W - 1``, which
is ``grid_sample``'s ``align_corners=False``. EOGS's ``linspace(-1, 1, W)`` grid with
``align_corners=True`` is available as an option (spec 3.4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class Camera:
    """An affine camera ``(u, v, a) = A x + b`` for a ``width x height`` image, as tensors."""

    A: torch.Tensor  # (3, 3)
    b: torch.Tensor  # (3,)
    width: int
    height: int

    @staticmethod
    def from_affine(cam, device=None, dtype=torch.float32) -> "Camera":
        """From a :class:`methods.scene.AffineCamera` (numpy)."""
        A = np.asarray(cam.A, dtype=np.float64)
        if A.shape != (3, 3) or np.asarray(cam.b).shape != (3,):
            raise ValueError(f"camera A must be 3x3 and b a 3-vector, got {A.shape}, "
                             f"{np.asarray(cam.b).shape}")
        return Camera(torch.as_tensor(A, dtype=dtype, device=device),
                      torch.as_tensor(np.asarray(cam.b, dtype=np.float64), dtype=dtype,
                                      device=device),
                      int(cam.width), int(cam.height))

    def mapped(self, L: torch.Tensor, t: torch.Tensor, width: int | None = None,
               height: int | None = None) -> "Camera":
        """The virtual camera ``(L A, L b + t)`` of the view map ``(L, t)``."""
        return Camera(L @ self.A, L @ self.b + t, width or self.width, height or self.height)


def sun_view_map(A: torch.Tensor, sun_dir: torch.Tensor, pivot: float,
                 factor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Main-to-sun view map ``(L, t)`` = ``S M_sun`` of spec 2.3, sheared about altitude ``pivot``.

    ``sun_dir`` is the unit up-pointing sun vector in world axes (E, N, Up). Raises if the sun is
    at or below the horizon.
    """
    q = A @ sun_dir
    if not float(q[2]) > 1e-9:
        raise ValueError(f"sun direction {sun_dir.tolist()} is not above the horizon")
    q = q / q[2]  # (A d)_3 = 1: a step t d climbs t metres
    one = torch.ones((), dtype=A.dtype, device=A.device)
    zero = torch.zeros((), dtype=A.dtype, device=A.device)
    m_sun = torch.stack([torch.stack([one, zero, -q[0]]),
                         torch.stack([zero, one, -q[1]]),
                         torch.stack([zero, zero, one])])
    s = torch.diag(torch.tensor([1.0 / factor, 1.0 / factor, 1.0], dtype=A.dtype, device=A.device))
    L = s @ m_sun
    t = s @ torch.stack([q[0] * pivot, q[1] * pivot, zero])
    return L, t


def shear_map(delta: torch.Tensor, pivot: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The random-view map ``M_r`` of spec 2.4 for shear ``delta`` (2,) about altitude ``pivot``."""
    L = torch.eye(3, dtype=delta.dtype, device=delta.device)
    L[0, 2] = delta[0]
    L[1, 2] = delta[1]
    t = torch.stack([-delta[0] * pivot, -delta[1] * pivot, torch.zeros_like(delta[0])])
    return L, t


def sample_shear(generator: torch.Generator, eps: float) -> torch.Tensor:
    """``delta = eps clip(N(0, I_2), -1, 1)`` (spec 2.4), drawn from ``generator`` (CPU)."""
    return eps * torch.randn(2, generator=generator, dtype=torch.float64).clamp(-1.0, 1.0)


def pixel_uv(width: int, height: int, eogs_linspace: bool = False, device=None,
             dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """View coordinates of pixel centres: ``u`` (W,) per column and ``v`` (H,) per row."""
    if eogs_linspace:
        return (torch.linspace(-1.0, 1.0, width, device=device, dtype=dtype),
                torch.linspace(-1.0, 1.0, height, device=device, dtype=dtype))
    return ((2.0 * torch.arange(width, device=device, dtype=dtype) + 1.0) / width - 1.0,
            (2.0 * torch.arange(height, device=device, dtype=dtype) + 1.0) / height - 1.0)


def map_pixels(u: torch.Tensor, v: torch.Tensor, altitude: torch.Tensor, L: torch.Tensor,
               t: torch.Tensor) -> torch.Tensor:
    """Virtual ``(u', v')`` [H, W, 2] of main pixels ``(u, v, altitude[H, W])`` under ``(L, t)``."""
    uu = u[None, :].expand_as(altitude)
    vv = v[:, None].expand_as(altitude)
    uva = torch.stack([uu, vv, altitude], dim=-1)
    return uva @ L[:2].T.to(uva.dtype) + t[:2].to(uva.dtype)


def resample(image: torch.Tensor, uv: torch.Tensor,
             eogs_linspace: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``image`` [H', W', C] at view coordinates ``uv`` [H, W, 2] (bilinear, zero padding).

    Returns the samples [H, W, C] and the inside mask [H, W] (``|u'|, |v'| < 1``). Gradients
    flow to the image and to the sampling positions (spec 3.4).
    """
    grid = uv[None].to(image.dtype)
    out = F.grid_sample(image.permute(2, 0, 1)[None], grid, mode="bilinear",
                        padding_mode="zeros", align_corners=eogs_linspace)
    with torch.no_grad():
        inside = (uv[..., 0].abs() < 1.0) & (uv[..., 1].abs() < 1.0)
    return out[0].permute(1, 2, 0), inside


def scene_box(cameras, min_alt: float, max_alt: float) -> tuple[np.ndarray, np.ndarray]:
    """Component-wise min and max of the normalised scene vertices (spec 2.1, ``min_world`` /
    ``max_world``): every camera's four corner pixels localised at ``min_alt`` and ``max_alt``.

    ``cameras`` are :class:`methods.scene.AffineCamera` (numpy).
    """
    if not max_alt > min_alt:
        raise ValueError(f"max_alt ({max_alt}) must exceed min_alt ({min_alt})")
    verts = []
    for cam in cameras:
        A = np.asarray(cam.A, dtype=np.float64)
        b = np.asarray(cam.b, dtype=np.float64)
        W, H = cam.width, cam.height
        for col in (0, W - 1):
            for row in (0, H - 1):
                for h in (min_alt, max_alt):
                    uva = np.array([2.0 * (col + 0.5) / W - 1.0, 2.0 * (row + 0.5) / H - 1.0, h])
                    verts.append(np.linalg.solve(A, uva - b))
    if not verts:
        raise ValueError("scene has no views: cannot bound it")
    verts = np.asarray(verts)
    return verts.min(axis=0), verts.max(axis=0)


def resample_from_view(maps: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                       altitude: torch.Tensor, L: torch.Tensor, t: torch.Tensor,
                       eogs_linspace: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Spec 3.4: the virtual view's rendered ``maps`` [H', W', C] read at every main pixel.

    Main pixel ``(u, v)`` with rendered ``altitude`` [H, W] goes through the view map ``(L, t)``;
    returns the samples [H, W, C] and the (detached) inside mask [H, W].
    """
    return resample(maps, map_pixels(u, v, altitude, L, t), eogs_linspace)
