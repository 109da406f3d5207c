"""The per-pixel result of the layer walk, :class:`PixelWalk`: what both walks (the native one,
:func:`methods.layers.backend.walk_native`, and :func:`methods.layers.walk_torch.walk_torch`)
hand to :func:`methods.layers.statistics.layer_statistics`, each field [P] over the view's
pixels."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from torch import Tensor


@dataclass(frozen=True)
class PixelWalk:
    """Per-pixel fields of one view's walk; ``opacity``, ``sigma_h``, ``B_sec`` and ``F_far``
    keep their graph to omega and h, the others are detached."""

    opacity: Tensor  # O(u), accumulated opacity of the listed contributors
    sigma_h: Tensor  # eq. 2
    B_sec: Tensor  # eq. 9
    F_far: Tensor  # eq. 10
    H_dom: Tensor  # dominant-layer height h_bar_m
    C_dom: Tensor  # eq. 5
    G_dom: Tensor  # eq. 5
    q_foot_bar: Tensor  # eq. 6
    n_layers: Tensor  # candidate layers
    m: Tensor  # the dominant layer's index
    dominant_entry: Tensor  # the entry that closes the dominant layer

    def as_dict(self) -> dict[str, Tensor]:
        """Field name -> tensor, in the order above."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
