"""``dispersion-reg``: EOGS + eta(t) x (O-weighted mean of sigma_h), the same backbone, eta(t)
schedule (T_start, warm-up, eta_max of ``hlc``) and contributor lists as HLC-GS."""
from __future__ import annotations

import torch

from methods.eogs.hooks import MainRender
from methods.eogs.rasterizer import listed_contributors
from methods.layers.backbone import LayerBackbone
from methods.layers.schedule import eta, hlc_active

from .loss import dispersion_loss


class DispersionRegMethod(LayerBackbone):
    name = "dispersion-reg"
    trains_with_layers = True

    def extra_losses(self, step: int, main: MainRender) -> dict[str, torch.Tensor]:
        hc = self.config.hlc
        if not hlc_active(step, hc):
            return {}
        res, proj = main.result, main.projection
        c = listed_contributors(res, proj.means2d, proj.conics, main.opacities, proj.altitude)
        loss = dispersion_loss(c.omega, c.h, c.count, hc)  # (pixel order does not matter)
        return {"dispersion": eta(step, hc) * loss}
