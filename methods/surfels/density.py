"""2DGS's adaptive density control (= 3DGS's; hbb1/2d-gaussian-splatting scene/gaussian_model.py
``densify_and_prune``, train.py), on a :class:`methods.eogs.model.GaussianModel` whose
``log_scales`` are the two tangent scales:

* statistics: per surfel, the running sum of the norm of the view-space gradient of its centre
  (here the gradient w.r.t. the view coordinates (u, v), 2DGS's ``viewspace_points``), the number
  of views it was visible in, and its largest screen radius;
* every ``densify_interval`` steps in (``densify_from``, ``densify_until``): surfels whose mean
  gradient is at least ``grad_threshold`` are **cloned** when their largest scale is at most
  ``percent_dense`` x extent, else **split** into ``split_count`` surfels drawn from the disk's
  Gaussian (N(0, diag(s_u, s_v, 0)) rotated onto it) with scales / (0.8 split_count); then
  surfels of opacity below ``opacity_cull`` are pruned, and after the first opacity reset also
  those wider than ``max_world_fraction`` x extent (and ``max_screen_px`` on screen when > 0:
  off by default, as in effect in 2DGS's code, config.DensifyConfig);
* every ``opacity_reset_interval`` steps before ``densify_until``: opacity = min(opacity, 0.01).

New rows start with zero Adam moments (:meth:`GaussianModel.append`, 3DGS's
``densification_postfix``).
"""
from __future__ import annotations

import math

import torch

from methods.eogs.model import GaussianModel

from methods.eogs.rasterizer import quat_to_rotmat


class DensityStats:
    """Gradient and radius statistics since the last densification."""

    def __init__(self, n: int, device):
        self.grad = torch.zeros(n, device=device)
        self.count = torch.zeros(n, device=device)
        self.max_radius = torch.zeros(n, device=device)

    @torch.no_grad()
    def add(self, grad_uv: torch.Tensor, radius: torch.Tensor, visible: torch.Tensor) -> None:
        """One view: ``grad_uv`` [N, 2] gradient w.r.t. the centre's (u, v), ``radius`` [N] px."""
        self.grad[visible] += grad_uv[visible].norm(dim=1)
        self.count[visible] += 1
        self.max_radius[visible] = torch.maximum(self.max_radius[visible], radius[visible])

    def keep(self, mask: torch.Tensor) -> None:
        self.grad, self.count, self.max_radius = (t[mask] for t in (self.grad, self.count,
                                                                   self.max_radius))

    def extend(self, n: int) -> None:
        z = torch.zeros(n, device=self.grad.device)
        self.grad, self.count, self.max_radius = (torch.cat([t, z]) for t in (
            self.grad, self.count, self.max_radius))

    def state_dict(self) -> dict:
        return {"grad": self.grad.cpu(), "count": self.count.cpu(),
                "max_radius": self.max_radius.cpu()}

    def load_state_dict(self, state: dict) -> None:
        dev = self.grad.device
        self.grad, self.count, self.max_radius = (state[k].to(dev) for k in (
            "grad", "count", "max_radius"))


@torch.no_grad()
def reset_opacity(model: GaussianModel, ceiling: float) -> None:
    """opacity = min(opacity, ``ceiling``), its Adam moments zeroed (:meth:`GaussianModel.replace`,
    3DGS's ``replace_tensor_to_optimizer``)."""
    p = model.params["opacity_logit"]
    model.replace("opacity_logit",
                  torch.minimum(p, torch.full_like(p, math.log(ceiling / (1.0 - ceiling)))))


@torch.no_grad()
def densify_and_prune(model: GaussianModel, stats: DensityStats, cfg, extent: float,
                      prune_big: bool, generator: torch.Generator) -> dict[str, int]:
    """2DGS's ``densify_and_prune`` (module docstring); returns the counts of each operation."""
    grads = torch.nan_to_num(stats.grad / stats.count, nan=0.0)
    scales = torch.exp(model.log_scales)
    big = scales.max(dim=1).values > cfg.percent_dense * extent
    hot = grads >= cfg.grad_threshold
    clone, split = hot & ~big, hot & big
    n0 = len(model)
    params = {k: v.detach() for k, v in model.params.items()}
    new = {k: v[clone] for k, v in params.items()}
    k = int(cfg.split_count)
    ns = int(split.sum())
    if ns:
        s = scales[split].repeat(k, 1)
        std = torch.cat([s, torch.zeros_like(s[:, :1])], 1)
        sample = torch.randn(std.shape, generator=generator).to(std) * std
        R = quat_to_rotmat(params["quats"][split]).repeat(k, 1, 1)
        xyz = (R @ sample[..., None])[..., 0] + params["means"][split].repeat(k, 1)
        extra = {"means": xyz,
                 "log_scales": torch.log(s / (0.8 * k)),
                 "quats": params["quats"][split].repeat(k, 1),
                 "f_dc": params["f_dc"][split].repeat(k, 1),
                 "opacity_logit": params["opacity_logit"][split].repeat(k)}
        new = {name: torch.cat([new[name], extra[name]]) for name in new}
    n_new = int(new["means"].shape[0])
    model.append(new)
    stats.extend(n_new)
    prune = torch.cat([split, torch.zeros(n_new, dtype=torch.bool, device=split.device)])
    prune |= model.opacities() < cfg.opacity_cull
    if prune_big:
        if cfg.max_screen_px > 0:
            prune |= stats.max_radius > cfg.max_screen_px
        prune |= torch.exp(model.log_scales).max(dim=1).values > cfg.max_world_fraction * extent
    keep = ~prune
    model.prune(keep)
    stats.keep(keep)
    # 3DGS/2DGS reset the statistics after each densification
    stats.grad.zero_(), stats.count.zero_(), stats.max_radius.zero_()
    return {"cloned": int(clone.sum()), "split": ns, "pruned": int(prune[:n0].sum())
            + int(prune[n0:].sum()), "surfels": len(model)}
