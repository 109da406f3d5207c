"""DSM-level height-layer diagnostics of any Gaussian model's render: the layer statistics of the
nadir DSM view, rasterised onto the DSM grid like the elevation (docs/paper-readings.md,
"Training view and DSM view").

Imports only the rasterizer front-end and the layer statistics, so any EOGS-based method
(``eogs`` itself included) can export them: render the nadir view with
``num_contributors = HLCConfig().contributors``, then::

    stats = contributor_statistics(nadir.result, nadir.projection, nadir.opacities,
                                   gsd, HLCConfig())
    diagnostics.update(splat_layer_rasters(nadir.view, stats))
"""
from __future__ import annotations

import numpy as np
import torch

from methods.eogs.rasterizer import listed_contributors
from methods.names import LAYER_DIAGNOSTICS

from .config import HLCConfig
from .layer_stats import LayerStats
from .statistics import layer_statistics


def contributor_statistics(result, projection, opacities: torch.Tensor, gsd: float,
                           cfg: HLCConfig, image_order: bool = True) -> LayerStats:
    """Per-pixel layer statistics (no per-entry fields) of a render made with
    ``num_contributors > 0`` (``result`` a RasterResult, ``projection`` its Projection,
    ``opacities`` [N] the activated opacities), [H, W]; with ``image_order=False`` in the order
    the render listed them (the native CPU render's tile order, padding lanes invalid), which is
    all that sums and quantiles over the valid pixels (the losses) need."""
    if result.num_contributors is None:
        raise ValueError("contributor_statistics: the render has no contributor lists "
                         "(rasterize with num_contributors > 0)")
    c = listed_contributors(result, projection.means2d, projection.conics, opacities,
                            projection.altitude)
    stats = layer_statistics(c.alpha, c.omega, c.h, c.count, gsd, cfg, per_entry=False)
    return stats.map_pixels(c.to_image) if image_order else stats


@torch.no_grad()
def layer_rasters(stats: LayerStats) -> dict[str, torch.Tensor]:
    """H_dom (metres), C_dom, G_dom and R_HLC per pixel; NaN where a pixel has no contributor."""
    nan = torch.tensor(float("nan"), dtype=stats.H_dom.dtype, device=stats.H_dom.device)
    has = stats.n_layers > 0
    return {name: torch.where(has, getattr(stats, attr).detach(), nan)
            for name, attr in zip(LAYER_DIAGNOSTICS, ("H_dom", "C_dom", "G_dom", "R_hlc"))}


def splat_layer_rasters(view, stats: LayerStats) -> dict[str, np.ndarray]:
    """:func:`layer_rasters` on the DSM grid through a ``NadirView``'s ``splat_to_grid``."""
    return {name: view.splat_to_grid(r) for name, r in layer_rasters(stats).items()}
