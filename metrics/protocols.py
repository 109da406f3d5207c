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

Every protocol leaves out the reference's own holes (NaN / nodata cells of the truth DSM: lidar
gaps, a stereo DSM's unmatched cells) and refuses an evaluation that ends with fewer than
``min_evaluated_cells`` cells (a 1 x 1 truth would otherwise score a perfect MAE from one cell);
``eogs`` and ``subpixel`` also always leave out water.

``subpixel`` is for users who want a finer registration. It differs from ``eogs`` in:

* masks are applied on the truth grid (to the truth before registration, and to the error after
  it), so the evaluated cells never move with the shift;
* the multi-scale search uses the aligned 2x2 NaN-aware mean (no quirk);
* the integer NCC peak is refined to a sub-pixel shift by maximising the NCC of the truth against
  the bilinearly resampled prediction (Powell, bounded to ``+-1`` px, started at a per-axis
  parabola through the integer NCCs); the prediction is resampled bilinearly (a cell is NaN when
  any of the four source cells with non-zero weight is NaN);
* the vertical offset is the **median** of ``gt - pred shifted`` (robust to outliers).

``satsplat`` and ``satsplat-published`` follow the evaluation of SatSplat (the public repository
GDAOSU/SatSplat, PERS 2026), so that the suite's numbers can sit beside SatSplat's tables
(docs/evaluation.md, section ``satsplat``). What SatSplat's evaluation code does:

* the truth's holes are left out (only cells finite in both rasters count), nothing else is
  masked: no water, no tree, no visibility mask, neither in the registration nor in the metrics;
* integer horizontal shift by normalised correlation over the cells finite in both rasters,
  ``+-5`` px around the doubled coarser estimate, recursing on aligned NaN-aware 2 x 2 means
  while ``min(H, W) > 100`` (the suite's ``aligned`` downsample and the same recursion);
* vertical offset = **median** of ``gt - pred shifted`` over the overlap of finite cells;
* no clip to the truth's range; MAE over every cell where the registered prediction and the
  truth are finite, and the MAE over the truth's building cells (ASPRS class 6).

``satsplat`` is exactly that. ``satsplat-published`` adds what SatSplat's README says its
published tables use and its evaluation code does not do: the cells of classes 9 (water) and 17
(bridge / elevated road) are left out of the metrics, and absolute residuals are capped at 10 m.
Choices made where the README is silent or ambiguous:

* *where the classes are excluded*: from the metrics only (``mask_stage="metrics"``); the
  registration, NCC search and median, sees every reference cell, as SatSplat's code registers
  on the whole grid and the README names the exclusion for the MAE only;
* *cap = clip, not drop*: a residual beyond +-10 m counts as +-10 m (``residual_cap``); the README
  says "caps", which keeps the cell; the cap is applied to the signed error after the median
  shift, so it cannot move the shift, and every metric (RMSE, bias, the building MAE) is of the
  capped errors;
* *buildings*: class 6 of the same class raster, among the cells the MAE uses (after the
  exclusion and with the cap), as SatSplat's dataset notes say "class 6 marks buildings".

Differences from SatSplat's code that remain: on an exact tie of NCC scores SatSplat keeps the
coarser level's doubled estimate, the suite takes the first maximum in scan order (only a tie
can tell them apart); the suite refuses an evaluation with fewer than ``min_evaluated_cells``
cells and infinite truth heights; the class raster is the suite's truth reader's
(``NAME_CLS_v2.tif`` wins over ``NAME_CLS.tif``; SatSplat reads ``*CLS.tif``).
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
    # "prediction" (before registration, as EOGS), "truth_grid" (truth before registration and
    # error after it) or "metrics" (the error only: registration sees every reference cell)
    mask_stage: str
    search_radius: int = 5  # px, per level
    min_side: int = 100  # recurse while min(H, W) > min_side
    clip_margin: float | None = 10.0  # metres beyond the truth's range; None = no clip
    min_evaluated_cells: int = MIN_EVALUATED_CELLS  # fewer evaluated cells: refused
    # None: the truth's water mask is excluded (always); a tuple: these classes of the truth's
    # class raster are excluded instead (empty: no class is)
    excluded_classes: tuple[int, ...] | None = None
    forest_mask: bool = True  # the tree mask when the caller does not say (use_forest_mask=None)
    residual_cap: float | None = None  # metres: signed errors clipped to +-cap; None = no cap
    building_class: int | None = None  # class code: adds mae_buildings, n_eval_buildings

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
    "satsplat": Protocol(
        id="satsplat", version="1",
        description="SatSplat's evaluation code: no masks, multi-scale integer NCC shift "
                    "(aligned downsample), median vertical shift, no clip, MAE over all cells "
                    "and over buildings (class 6)",
        downsample="aligned", subpixel=False, vertical="median", mask_stage="metrics",
        clip_margin=None, excluded_classes=(), forest_mask=False, building_class=6),
    "satsplat-published": Protocol(
        id="satsplat-published", version="1",
        description="SatSplat's published tables (README): as satsplat, classes 9 (water) and "
                    "17 (bridge) left out of the metrics, residuals capped at +-10 m",
        downsample="aligned", subpixel=False, vertical="median", mask_stage="metrics",
        clip_margin=None, excluded_classes=(9, 17), forest_mask=False, residual_cap=10.0,
        building_class=6),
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
