"""The payloads of the backbone's hooks (:class:`methods.eogs.method.EOGSMethod`): what a method
built on EOGS receives from the main render of a training step (:meth:`extra_losses`) and from
the nadir render of the DSM export (:meth:`export_diagnostics`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch


@dataclass(frozen=True)
class MainRender:
    """The main render of training step ``step``.

    ``result`` is the RasterResult with ``num_contributors=contributors_needed(step)`` (read
    its lists through :func:`methods.eogs.rasterizer.listed_contributors`: the native CPU render
    keeps the listed weights and no ids); ``altitude`` is the altitude the shadow and consistency
    terms use; the altitude features are ``a - pivot``."""

    result: Any  # methods.eogs.rasterizer.RasterResult
    projection: Any  # methods.eogs.rasterizer.Projection
    opacities: torch.Tensor  # [N]
    view: int  # training-view index
    camera: Any  # methods.eogs.cameras.Camera
    gsd: float  # metres per pixel of that view
    altitude: torch.Tensor  # [H, W]
    opacity: torch.Tensor  # [H, W] accumulated opacity
    pivot: float  # metres
    step: int


@dataclass(frozen=True)
class NadirRender:
    """The nadir render of the DSM export: ``result`` with ``export_contributors_needed()``
    contributors, ``altitude`` the elevation before splatting, ``view`` the
    :class:`methods.eogs.export.NadirView` whose ``splat_to_grid(values)`` puts any nadir-view
    raster onto the DSM grid."""

    result: Any  # methods.eogs.rasterizer.RasterResult
    projection: Any  # methods.eogs.rasterizer.Projection
    opacities: torch.Tensor  # [N]
    camera: Any  # methods.eogs.cameras.Camera
    altitude: torch.Tensor  # [H, W]
    opacity: torch.Tensor  # [H, W]
    sigma_h: torch.Tensor  # [H, W] opacity-weighted altitude spread
    pivot: float
    view: Any  # methods.eogs.export.NadirView
