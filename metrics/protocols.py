"""Evaluation protocols: a named, versioned recipe for registering a DSM and choosing the cells.

Every :class:`~metrics.evaluate.Evaluation` records ``{"id", "version"}`` of the protocol that
produced it; bump ``version`` whenever a change could move a number.

``eogs`` (default) reproduces EOGS's ``scripts/eval/eval_dsm.py`` + ``dsmr.py`` (docs/eogs.md
section 6.2):

1. the prediction is cropped to the truth grid;
2. the masks (water, and optionally tree / visibility / a caller's extra mask) are applied to the
   **prediction** (set to NaN) before registration, so the masked cells move with the shift;
3. integer horizontal shift by exhaustive NCC search, ``+-5`` px around the doubled coarser
   estimate, recursing on 2x downsampled copies while ``min(H, W) > 100``; the downsample keeps
   EOGS's quirk (coarse cell ``(J, I)`` = NaN-aware mean of the fine 2x2 block starting at
   ``(2J+1, 2I+1)``);
4. vertical shift ``dz = mean(gt) - mean(pred shifted)`` over the overlap of finite cells;
5. clip to ``[min(gt) - 10, max(gt) + 10]``;
6. the metrics use every cell where the registered prediction is finite.

Both protocols leave out the reference's own holes (NaN / nodata cells of the truth DSM: lidar
gaps, a stereo DSM's unmatched cells), as they leave out water, and refuse an evaluation that
ends with fewer than ``min_evaluated_cells`` cells (a 1 x 1 truth would otherwise score a
perfect MAE from one cell).

``subpixel`` is for users who want a finer registration. It differs from ``eogs`` in:

* masks are applied on the truth grid (to the truth before registration, and to the error after
  it), so the evaluated cells never move with the shift;
* the multi-scale search uses the aligned 2x2 NaN-aware mean (no quirk);
* the integer NCC peak is refined to a sub-pixel shift by maximising the NCC of the truth against
  the bilinearly resampled prediction (Powell, bounded to ``+-1`` px, started at a per-axis
  parabola through the integer NCCs); the prediction is resampled bilinearly (a cell is NaN when
  any of the four source cells with non-zero weight is NaN);
* the vertical offset is the **median** of ``gt - pred shifted`` (robust to outliers).
"""
from __future__ import annotations

from dataclasses import dataclass

from metrics.errors import EvaluationError

# An evaluation over fewer cells than this is refused: its MAE / PAG would describe a handful of
# cells, not a DSM (a 10 x 10 patch at the DSMs' usual 0.5 m is 5 m x 5 m).
MIN_EVALUATED_CELLS = 100


@dataclass(frozen=True)
class Protocol:
    """One evaluation recipe; see the module docstring for what each field means."""

    id: str
    version: str
    description: str
    downsample: str  # "eogs_quirk" or "aligned"
    subpixel: bool  # parabolic NCC peak refinement + bilinear resampling
    vertical: str  # "mean" or "median"
    mask_stage: str  # "prediction" (before registration, as EOGS) or "truth_grid"
    search_radius: int = 5  # px, per level
    min_side: int = 100  # recurse while min(H, W) > min_side
    clip_margin: float = 10.0  # metres beyond the truth's range
    min_evaluated_cells: int = MIN_EVALUATED_CELLS  # fewer evaluated cells: refused

    def as_dict(self) -> dict:
        return {"id": self.id, "version": self.version}


PROTOCOLS: dict[str, Protocol] = {
    "eogs": Protocol(
        id="eogs", version="1",
        description="EOGS eval_dsm.py: masks on the prediction, multi-scale integer NCC shift "
                    "(quirky 2x downsample), mean vertical shift, clip to gt range +-10 m",
        downsample="eogs_quirk", subpixel=False, vertical="mean", mask_stage="prediction"),
    "subpixel": Protocol(
        id="subpixel", version="1",
        description="masks on the truth grid, multi-scale NCC (aligned downsample) refined to "
                    "sub-pixel by maximising the NCC of the bilinearly resampled prediction, "
                    "median vertical offset, clip to gt range +-10 m",
        downsample="aligned", subpixel=True, vertical="median", mask_stage="truth_grid"),
}


def get_protocol(protocol: str | Protocol) -> Protocol:
    """The :class:`Protocol` named ``protocol`` (or ``protocol`` itself)."""
    if isinstance(protocol, Protocol):
        return protocol
    try:
        return PROTOCOLS[protocol]
    except (KeyError, TypeError):
        raise EvaluationError(f"unknown protocol {protocol!r} (known: {', '.join(PROTOCOLS)})")


__all__ = ["Protocol", "PROTOCOLS", "get_protocol", "MIN_EVALUATED_CELLS"]
