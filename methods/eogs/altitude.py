"""Per-pixel altitude and altitude dispersion from rendered altitude moments.

Renders carry altitudes relative to a pivot ``a0`` (better float32 precision than metres above
the datum): channel ``m1 = sum_i w_i (a_i - a0)`` and optionally ``m2 = sum_i w_i (a_i - a0)^2``,
rendered with a zero background, plus the accumulated opacity ``O = sum_i w_i``.

* EOGS's altitude (docs/eogs.md 3.3): composited with the background altitude ``bg``
  (``min_alt``), not divided by ``O``: ``Alt = sum_i w_i a_i + (1 - O) bg``.
* Normalised altitude (HLC-GS paper eq. 1; a named fix, docs/design.md):
  ``(sum_i w_i a_i + eps bg) / (O + eps)``, i.e. eq. 1 with the background as an ``eps``-weight
  prior so that empty pixels read ``bg`` rather than 0.
* Dispersion ``sigma_h`` (HLC-GS paper eq. 2): the ``w``-weighted standard deviation of ``a_i``.
"""
from __future__ import annotations

import torch


def composite_altitude(m1: torch.Tensor, opacity: torch.Tensor, background: float, pivot: float,
                       normalised: bool, eps: float = 1e-6) -> torch.Tensor:
    """Altitude in metres [H, W] from ``m1`` and ``opacity`` [H, W] (see the module docstring)."""
    bg = background - pivot
    if normalised:
        return (m1 + eps * bg) / (opacity + eps) + pivot
    return m1 + (1.0 - opacity) * bg + pivot


def altitude_variance(m1: torch.Tensor, m2: torch.Tensor, opacity: torch.Tensor,
                      eps: float = 1e-6) -> torch.Tensor:
    """Weighted altitude variance [H, W] in m^2 (HLC-GS eq. 2 squared), clamped at 0."""
    mean = m1 / (opacity + eps)
    return (m2 / (opacity + eps) - mean * mean).clamp_min(0.0)


def sigma_h(m1: torch.Tensor, m2: torch.Tensor, opacity: torch.Tensor,
            eps: float = 1e-6) -> torch.Tensor:
    """Weighted altitude standard deviation [H, W] in metres (HLC-GS eq. 2).

    For readouts: its derivative is infinite where the variance is 0, so differentiate
    :func:`altitude_variance` instead.
    """
    return altitude_variance(m1, m2, opacity, eps).sqrt()
