"""The EOGS backbone with height-layer statistics: shared by HLC-GS, its ablations, the
height-dispersion baseline and the post-hoc replacement (paper section 3 and its analyses).

* :class:`HLCGSConfig` -- :class:`EOGSConfig` plus an :class:`HLCConfig` under ``hlc``;
* :class:`LayerBackbone` -- an (unregistered) EOGS subclass that lists the nadir view's
  contributors at export and adds the layer diagnostics of :mod:`methods.layers.diagnostics`,
  splatted onto the DSM grid exactly like the elevation, to the exported diagnostics.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from methods.eogs.config import EOGSConfig, apply_preset
from methods.eogs.hooks import NadirRender
from methods.eogs.method import EOGSMethod, image_gsd

from .config import HLCConfig
from .diagnostics import contributor_statistics, splat_layer_rasters
from .layer_stats import LayerStats
from .schedule import hlc_active


@dataclass
class HLCGSConfig(EOGSConfig):
    hlc: HLCConfig = field(default_factory=HLCConfig)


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

    def nadir_statistics(self, nadir: NadirRender) -> LayerStats:
        """Layer statistics of the export's nadir render (``nadir`` as in export_diagnostics)."""
        gsd = image_gsd(nadir.camera, self.scene.frame.scale)
        return contributor_statistics(nadir.result, nadir.projection, nadir.opacities,
                                      gsd, self.config.hlc)

    def layer_diagnostics(self, nadir: NadirRender, stats: LayerStats) -> dict[str, np.ndarray]:
        """Grid rasters from the nadir statistics; subclasses extend the dict."""
        return splat_layer_rasters(nadir.view, stats)

    def export_diagnostics(self, nadir: NadirRender) -> dict[str, np.ndarray]:
        out = super().export_diagnostics(nadir)
        out.update(self.layer_diagnostics(nadir, self.nadir_statistics(nadir)))
        return out
