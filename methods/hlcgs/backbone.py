"""The EOGS backbone with height-layer statistics: shared by HLC-GS, its ablations, the
height-dispersion baseline and the post-hoc replacement (paper section 3 and its analyses).

* :class:`HLCGSConfig` -- :class:`EOGSConfig` plus an :class:`HLCConfig` under ``hlc``;
* :func:`contributor_statistics` -- :class:`LayerStats` of one render from its contributor ids;
* :func:`layer_rasters` -- the per-pixel DSM-level diagnostics H_dom, C_dom, G_dom, R_HLC;
* :class:`LayerBackbone` -- an (unregistered) EOGS subclass that lists the nadir view's
  contributors at export and adds those rasters, splatted onto the DSM grid exactly like the
  elevation, to the exported diagnostics (DESIGN.md: statistics "rendered in the nadir DSM view
  and rasterised onto the DSM grid like the elevation").
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch

from methods.eogs.config import EOGSConfig, apply_preset
from methods.eogs.method import EOGSMethod, image_gsd
from methods.eogs.rasterizer import contributor_weights

from .config import HLCConfig
from .layers import LayerStats, layer_statistics
from .schedule import hlc_active

LAYER_DIAGNOSTICS = ("H_dom", "C_dom", "G_dom", "R_HLC")


@dataclass
class HLCGSConfig(EOGSConfig):
    hlc: HLCConfig = field(default_factory=HLCConfig)


def contributor_statistics(result, projection, opacities: torch.Tensor, gsd: float,
                           cfg: HLCConfig) -> LayerStats:
    """Layer statistics of a render made with ``num_contributors > 0`` (``result`` a
    RasterResult, ``projection`` its Projection, ``opacities`` [N] the activated opacities)."""
    if result.contributors is None or result.num_contributors is None:
        raise ValueError("contributor_statistics: the render has no contributor lists "
                         "(rasterize with num_contributors > 0)")
    alpha, _, omega, h = contributor_weights(result.contributors, projection.means2d,
                                             projection.conics, opacities, projection.altitude)
    return layer_statistics(alpha, omega, h, result.num_contributors.to(torch.int64), gsd, cfg)


@torch.no_grad()
def layer_rasters(stats: LayerStats) -> dict[str, torch.Tensor]:
    """H_dom (metres), C_dom, G_dom and R_HLC per pixel; NaN where a pixel has no contributor."""
    nan = torch.tensor(float("nan"), dtype=stats.H_dom.dtype, device=stats.H_dom.device)
    has = stats.n_layers > 0
    return {name: torch.where(has, getattr(stats, attr).detach(), nan)
            for name, attr in zip(LAYER_DIAGNOSTICS, ("H_dom", "C_dom", "G_dom", "R_hlc"))}


class LayerBackbone(EOGSMethod):
    """EOGS that exports the nadir view's height-layer diagnostics (not registered itself).
    Subclasses with ``trains_with_layers`` get the training view's contributor lists from
    ``hlc.t_start`` on (the HLC schedule)."""

    config_class = HLCGSConfig
    trains_with_layers: ClassVar[bool] = False

    @classmethod
    def default_config(cls, preset: str = "cpu") -> HLCGSConfig:
        """EOGS's preset, with T_start and the warm-up scaled like the rest of the schedule."""
        cfg = apply_preset(cls.config_class(), preset)
        return dataclasses.replace(cfg, hlc=cfg.hlc.scaled_schedule(cfg.schedule.iterations))

    def setup(self, scene, config, seed: int) -> None:
        if not isinstance(config, HLCGSConfig):
            raise TypeError(f"{self.name}: config must be an HLCGSConfig, got {type(config).__name__}")
        super().setup(scene, config, seed)

    def contributors_needed(self, step: int) -> int:
        hc = self.config.hlc
        return hc.contributors if self.trains_with_layers and hlc_active(step, hc) else 0

    def export_contributors_needed(self) -> int:
        return self.config.hlc.contributors

    def nadir_statistics(self, nadir: dict) -> LayerStats:
        """Layer statistics of the export's nadir render (``nadir`` as in export_diagnostics)."""
        gsd = image_gsd(nadir["camera"], self.scene.frame.scale)
        return contributor_statistics(nadir["result"], nadir["projection"], nadir["opacities"],
                                      gsd, self.config.hlc)

    def layer_diagnostics(self, nadir: dict, stats: LayerStats) -> dict[str, np.ndarray]:
        """Grid rasters from the nadir statistics; subclasses extend the dict."""
        view = nadir["view"]
        return {name: view.splat_to_grid(r) for name, r in layer_rasters(stats).items()}

    def export_diagnostics(self, nadir: dict) -> dict[str, np.ndarray]:
        out = super().export_diagnostics(nadir)
        out.update(self.layer_diagnostics(nadir, self.nadir_statistics(nadir)))
        return out
