"""Shadow mapping from the sun view (docs/eogs.md 3.5).

The sun view's altitude map, read at a main pixel through the main-to-sun view map, is the
altitude ``Alt_sun`` of the first surface the sun ray through that pixel's point meets.
``Delta = Alt - Alt_sun`` is about 0 when the pixel is lit and negative when something higher
sits on its sun ray; the shadow factor is ``exp(k min(Delta, 0))``.
"""
from __future__ import annotations

import torch

from methods.eogs.cameras import resample_from_view


def shadow_factor(altitude: torch.Tensor, sun_altitude: torch.Tensor,
                  sharpness: float) -> torch.Tensor:
    """``exp(k min(Alt - Alt_sun, 0))`` (spec 3.5; k = 0.4 per metre in EOGS)."""
    return torch.exp(sharpness * torch.clamp(altitude - sun_altitude, max=0.0))


def sun_altitude(sun_altitude_map: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                 altitude: torch.Tensor, L: torch.Tensor, t: torch.Tensor,
                 out_of_view: float = -100.0, eogs_linspace: bool = False) -> torch.Tensor:
    """``Alt_sun`` [H, W] at every main pixel: the sun view's altitude map [H', W'] resampled
    through the main-to-sun map ``(L, t)``; ``out_of_view`` where the point leaves the sun view
    (spec 3.4)."""
    sampled, inside = resample_from_view(sun_altitude_map[..., None], u, v, altitude, L, t,
                                         eogs_linspace)
    return torch.where(inside, sampled[..., 0], torch.full_like(sampled[..., 0], out_of_view))
