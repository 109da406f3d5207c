"""3DGS's adaptive density control (Kerbl et al. 2023, section 5.2; its ``GaussianModel``'s
``add_densification_stats``, ``densify_and_clone``, ``densify_and_split``, ``densify_and_prune``
and ``reset_opacity``), on :class:`methods.eogs.model.GaussianModel`, for the methods that grow
their model: ``3dgs`` (3-D Gaussians) and ``2dgs`` (surfels, whose ``log_scales`` are their two
tangent scales; 2DGS's density control is 3DGS's, a split sampling the disk).

Between two densification events every step adds, for each Gaussian visible in its view, the
norm of the loss gradient with respect to its projected mean in normalised device coordinates
(:func:`ndc_gradient` converts the pixel gradient of the 3-D rasterizer) and counts the view;
the largest projected radius is kept too. At an event, Gaussians whose mean
gradient reaches the threshold are cloned (at most ``percent_dense`` x extent large) or split in
``N`` (larger: ``N`` samples of the Gaussian, scales / (0.8 N)); then those below
``min_opacity`` are pruned, and once an opacity reset has passed also those larger than
``max_world_share`` x extent in the world (and, when ``max_screen_px`` > 0, than that many
pixels in a view). The statistics restart after each event.

The screen-size prune is off by default because it is off in effect in 3DGS's code: its
densification resets the largest radii to zero before ``densify_and_prune`` reads them, so
``max_radii2D > 20`` never holds there. ``density.max_screen_px=20`` turns on what its paper
describes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from methods.eogs.model import GaussianModel
from methods.eogs.rasterizer import quat_to_rotmat


@dataclass
class DensityConfig:
    """Adaptive density control (3DGS section 5.2, ``densify_and_prune``)."""

    grad_threshold: float = 2e-4  # densify_grad_threshold: mean |d loss / d NDC mean|
    percent_dense: float = 0.01  # clone at or below this share of the extent, split above
    split_count: int = 2  # N of densify_and_split
    split_shrink: float = 0.8  # new scale = scale / (0.8 N)
    min_opacity: float = 0.005  # prune below (3DGS 0.005, 2DGS 0.05)
    # prune larger than this (px) once an opacity reset has passed; 0 = off, which is what the
    # codes of 3DGS and 2DGS do in effect (module docstring), their papers say 20
    max_screen_px: float = 0.0
    max_world_share: float = 0.1  # ... and larger than this share of the extent in the world
    reset_opacity: float = 0.01  # opacity reset: min(opacity, this)
    # budget: densification adds no Gaussian beyond this count (0 = no cap, 3DGS's rule); the
    # candidates with the largest gradients go first
    max_gaussians: int = 0

    def validate(self) -> None:
        if self.split_count < 2:
            raise ValueError(f"split_count must be >= 2, got {self.split_count}")


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def ndc_gradient(means2d_grad: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """The gradient [N, 2] with respect to a projected mean in normalised device coordinates
    from the one with respect to its pixel coordinates: ``d/d ndc = d/d px * (W/2, H/2)``."""
    return means2d_grad * torch.tensor([0.5 * width, 0.5 * height], device=means2d_grad.device,
                                       dtype=means2d_grad.dtype)


class DensityControl:
    """The statistics between densification events and the event itself."""

    def __init__(self, n: int, device):
        self.device = device
        self.restart(n)

    def restart(self, n: int) -> None:
        self.grad_sum = torch.zeros(n, device=self.device)
        self.views = torch.zeros(n, device=self.device)
        self.max_radii = torch.zeros(n, device=self.device)

    @torch.no_grad()
    def add_stats(self, grad_ndc: torch.Tensor, radii: torch.Tensor,
                  visible: torch.Tensor | None = None) -> None:
        """One view's contribution: ``grad_ndc`` [N, 2] (:func:`ndc_gradient`), ``radii`` [N]
        px; ``visible`` [N] bool (default: radius > 0)."""
        vis = radii > 0 if visible is None else visible
        self.grad_sum[vis] += grad_ndc[vis].norm(dim=-1)
        self.views[vis] += 1.0
        self.max_radii[vis] = torch.maximum(self.max_radii[vis], radii[vis].to(self.max_radii))

    def state_dict(self) -> dict:
        return {"grad_sum": self.grad_sum.cpu().clone(), "views": self.views.cpu().clone(),
                "max_radii": self.max_radii.cpu().clone()}

    def load_state_dict(self, state: dict) -> None:
        for key in ("grad_sum", "views", "max_radii"):
            setattr(self, key, state[key].to(self.device).clone())

    def mean_grads(self) -> torch.Tensor:
        return torch.where(self.views > 0, self.grad_sum / self.views.clamp(min=1.0),
                           torch.zeros_like(self.grad_sum))

    @torch.no_grad()
    def densify_and_prune(self, model: GaussianModel, cfg, extent: float, prune_large: bool,
                          generator: torch.Generator) -> dict[str, int]:
        """One densification event (``cfg``: a :class:`DensityConfig`); returns the counts of
        cloned, split and pruned Gaussians and the count after the event."""
        grads = self.mean_grads()
        small = torch.exp(model.log_scales).max(dim=1).values <= cfg.percent_dense * extent
        chosen = grads >= cfg.grad_threshold
        if cfg.max_gaussians > 0:
            chosen = _within_budget(chosen, grads, ~small, cfg.split_count,
                                    cfg.max_gaussians - len(model))
        clone, split = chosen & small, chosen & ~small
        n0 = len(model)
        if bool(clone.any()):
            model.append({k: p.detach()[clone] for k, p in model.params.items()})
        n_split = int(split.sum())
        if n_split:  # (the clones just added are not split: 3DGS pads their gradient with 0)
            padded = torch.cat([split, torch.zeros(len(model) - n0, dtype=torch.bool,
                                                   device=self.device)])
            model.append(_split_rows(model, padded, cfg.split_count, cfg.split_shrink,
                                     generator))
        # the originals of the split Gaussians go; the new rows are kept (3DGS's prune_filter)
        keep = torch.ones(len(model), dtype=torch.bool, device=self.device)
        keep[:n0] = ~split
        drop = torch.sigmoid(model.opacity_logit) < cfg.min_opacity
        if prune_large and cfg.max_screen_px > 0:
            radii = torch.cat([self.max_radii, self.max_radii[clone],
                               torch.zeros(len(model) - n0 - int(clone.sum()),
                                           device=self.device)])
            drop |= radii > cfg.max_screen_px
        if prune_large:
            drop |= torch.exp(model.log_scales).max(dim=1).values > cfg.max_world_share * extent
        pruned = int((keep & drop).sum())
        keep &= ~drop
        model.prune(keep)
        self.restart(len(model))
        return {"cloned": int(clone.sum()), "split": n_split, "pruned": pruned,
                "count": len(model)}

    @torch.no_grad()
    def reset_opacity(self, model: GaussianModel, value: float) -> None:
        """Every opacity becomes ``min(opacity, value)``, its Adam moments zero."""
        model.reset_opacity(value)


def _split_rows(model: GaussianModel, split: torch.Tensor, n: int, shrink: float,
                generator: torch.Generator) -> dict[str, torch.Tensor]:
    """``n`` new Gaussians per chosen one: means drawn from the Gaussian itself (a surfel's, two
    tangent scales, from its disk: no spread along its normal), scales divided by
    ``shrink * n``, every other parameter copied."""
    p = {k: t.detach()[split] for k, t in model.params.items()}
    scales = torch.exp(p["log_scales"]).repeat(n, 1)
    stds = scales if scales.shape[1] == 3 else torch.cat(
        [scales, torch.zeros_like(scales[:, :1])], 1)
    noise = torch.randn(stds.shape, generator=generator).to(stds) * stds
    rots = quat_to_rotmat(p["quats"]).repeat(n, 1, 1)
    rows = {k: t.repeat(n, *([1] * (t.dim() - 1))) for k, t in p.items()}
    rows["means"] = torch.bmm(rots, noise[..., None])[..., 0] + rows["means"]
    rows["log_scales"] = torch.log(scales / (shrink * n))
    return rows


def _within_budget(chosen: torch.Tensor, grads: torch.Tensor, splits: torch.Tensor,
                   split_count: int, room: int) -> torch.Tensor:
    """``chosen`` reduced to the largest-gradient candidates whose new Gaussians fit in
    ``room`` (a clone adds one, a split ``split_count - 1``)."""
    if room <= 0:
        return torch.zeros_like(chosen)
    idx = torch.nonzero(chosen)[:, 0]
    order = idx[torch.argsort(grads[idx], descending=True, stable=True)]
    cost = torch.where(splits[order], split_count - 1, 1)
    fits = torch.cumsum(cost, 0) <= room
    out = torch.zeros_like(chosen)
    out[order[fits]] = True
    return out
