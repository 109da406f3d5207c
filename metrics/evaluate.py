"""Scoring a predicted DSM against an AOI's ground truth (docs/eogs.md 6.2, paper 4.2).

:func:`evaluate` puts the prediction on the truth grid, masks, registers and clips it following
a :mod:`metrics.protocols` recipe, and computes the metrics over the evaluated cells.
:func:`evaluate_common` scores several DSMs of one AOI over the intersection of their evaluated
cells (the paper's "strict common mask").

Cells: *evaluable* = truth cells that have a reference height (a NaN / nodata truth cell is a
hole of the reference, never scored; ``reference_share`` in the metrics is the share of the truth
grid that has a value, with a warning below :data:`REFERENCE_SHARE_WARN`) and are not excluded
by the water mask (always, for protocols without ``excluded_classes``; for a protocol with them,
those classes of the truth's class raster instead), the forest mask
(``use_forest_mask``, the protocol's ``forest_mask`` when None), the visibility mask
(``use_vis_mask``) and ``extra_mask`` (True = exclude). ``completeness`` = share of evaluable
cells that the prediction *covers*: its cropped value is finite (before registration) and, when
a ``coverage`` raster is given, that raster is > 0 there (a method that fills empty space with
a background altitude, as EOGS does, covers a cell only where its model does; the harness passes
``opacity >= 0.05``, see :data:`COVERAGE_OPACITY`); ``n_holes`` = evaluable cells not covered.
The metrics use the cells where the registered prediction is finite (and, for ``mask_stage``
``"truth_grid"`` or ``"metrics"``, evaluable). A protocol with ``residual_cap`` clips the
signed errors to ``+-cap`` (``n_capped`` counts the cells it changed); one with
``building_class`` adds ``mae_buildings`` (MAE over the evaluated cells of that class) and
``n_eval_buildings``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from os import PathLike

import numpy as np

from metrics.errors import EvaluationError
from metrics.grid import to_truth_grid
from metrics.protocols import Protocol, get_protocol
from metrics.raster_io import Raster, read_raster
from metrics.registration import register
from metrics.scores import DEFAULT_PAG, check_thresholds, error_metrics
from metrics.truth import WATER_CLASS, Truth, TruthError, reference_cells

LOW_COMPLETENESS = 0.5
# A reference with more holes than this (s2p's stereo DSM of its Pleiades triplet has 17.7 %,
# lidar DSMs well under 5 %) is scored on the cells that have a value, with a warning that the
# metrics describe only that part of the grid.
REFERENCE_SHARE_WARN = 0.9
# A Gaussian model covers a DSM cell where the accumulated opacity O of its nadir render reaches
# this. EOGS exports sum_i w_i a_i + (1 - O) min_alt, so below it more than 95 % of the exported
# altitude is the background the renderer composites in, i.e. there is (next to) no Gaussian.
# Measured on SYN_SUBURB (tiny data): O is 0.14-0.24 over the whole grid at initialisation (the
# cloud fills the scene box) and after 4 iterations, median 0.19 after 40, 0.84-0.99 after 600
# (`cpu` preset), and 0 where no Gaussian is (e.g. a grid outside the scene box). The paper's
# valid set (O >= 0.5, hlc's valid_opacity) would call every tiny run almost wholly uncovered.
COVERAGE_OPACITY = 0.05


@dataclass
class Evaluation:
    """One DSM's evaluation on the truth grid. Arrays have the truth's shape."""

    metrics: dict[str, float]
    registered: np.ndarray  # float32, registered + clipped prediction, NaN = hole (and, with
    #                         mask_stage "prediction", the masked cells, moved by the shift)
    error: np.ndarray  # float32, registered - truth, NaN outside the evaluated cells
    valid: np.ndarray  # bool, the cells that entered the metrics
    shift: dict  # dx, dy (px; int for integer protocols), dz (m), ncc (None = undefined);
    #              registered(j, i) = pred(j + dy, i + dx) + dz
    protocol: dict  # {"id", "version"}
    warnings: list[str] = field(default_factory=list)
    aoi: str = ""
    masks: dict = field(default_factory=dict)  # which masks were applied, and cell counts
    buildings: np.ndarray | None = None  # bool, the protocol's building cells (None: no
    #                                      building MAE)

    def to_dict(self) -> dict:
        """JSON-able summary (no arrays)."""
        return {"aoi": self.aoi, "protocol": dict(self.protocol),
                "metrics": {k: _plain(v) for k, v in self.metrics.items()},
                "shift": {k: _plain(v) for k, v in self.shift.items()},
                "masks": {k: _plain(v) for k, v in self.masks.items()},
                "warnings": list(self.warnings), "shape": list(self.valid.shape)}


def _plain(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _check_truth(truth: Truth, proto: Protocol) -> tuple[np.ndarray, np.ndarray]:
    """The truth DSM as float32 and its reference cells (True = the truth has a height there;
    NaN cells are the reference's holes). Refuses infinite heights, a truth with fewer reference
    cells than the protocol evaluates at least, and masks of another shape."""
    dsm = np.asarray(truth.dsm)
    name = f"truth {truth.aoi!r}"
    if dsm.ndim != 2 or dsm.size == 0:
        raise EvaluationError(f"{name}: expected a non-empty 2-D DSM, got shape {dsm.shape}")
    try:
        reference = reference_cells(dsm, proto.min_evaluated_cells, name)
    except TruthError as exc:
        raise EvaluationError(str(exc)) from None
    names = ["water", "forest", "visibility"]
    if proto.excluded_classes or proto.building_class is not None:
        names.append("cls")
    for mname in names:
        m = getattr(truth, mname)
        if m is not None and np.shape(m) != dsm.shape:
            raise EvaluationError(f"{name}: {mname} mask shape {np.shape(m)} differs from the "
                                  f"DSM's {dsm.shape}")
    return dsm.astype(np.float32, copy=False), reference


def _class_exclusion(truth: Truth, proto: Protocol, warnings: list[str]) -> tuple[np.ndarray,
                                                                                   dict]:
    """The cells a protocol always excludes (True) and their counts: the truth's water mask, or,
    for a protocol with ``excluded_classes``, those classes of the truth's class raster."""
    shape = truth.dsm.shape
    if proto.excluded_classes is None:
        water = np.asarray(truth.water, dtype=bool)
        return water, {"water": int(water.sum())}
    codes = tuple(int(c) for c in proto.excluded_classes)
    none = np.zeros(shape, bool)
    if not codes:
        return none, {"water": 0, "excluded_classes": {}}
    if truth.cls is None:
        warnings.append(f"truth {truth.aoi!r}: no class raster, so classes "
                        f"{', '.join(map(str, codes))} were not excluded")
        return none, {"water": 0, "excluded_classes": None}
    cls = np.asarray(truth.cls)
    counts = {str(c): int(np.count_nonzero(cls == c)) for c in codes}
    return np.isin(cls, codes), {"water": counts.get(str(WATER_CLASS), 0),
                                 "excluded_classes": counts}


def _building_cells(truth: Truth, proto: Protocol, warnings: list[str]) -> np.ndarray | None:
    """The truth's cells of the protocol's building class; None when it defines none or the
    truth has no class raster (with a warning then)."""
    if proto.building_class is None:
        return None
    if truth.cls is None:
        warnings.append(f"truth {truth.aoi!r}: no class raster, so no building MAE (class "
                        f"{proto.building_class})")
        return None
    return np.asarray(truth.cls) == proto.building_class


def _building_metrics(error: np.ndarray, valid: np.ndarray, buildings: np.ndarray | None,
                      warnings: list[str], what: str) -> dict:
    """``n_eval_buildings`` and ``mae_buildings`` (mean |error| over the evaluated building
    cells; left out, with a warning, when there is none); empty without building cells."""
    if buildings is None:
        return {}
    cells = valid & buildings
    n = int(np.count_nonzero(cells))
    out = {"n_eval_buildings": n}
    if n:
        out["mae_buildings"] = float(np.abs(error[cells].astype(np.float64)).mean())
    else:
        warnings.append(f"{what}: no evaluated building cell, so no building MAE")
    return out


def _excluded(truth: Truth, reference: np.ndarray, proto: Protocol, use_forest_mask: bool,
              use_vis_mask: bool, extra_mask, warnings: list[str]) -> tuple[np.ndarray, dict]:
    shape = truth.dsm.shape
    by_class, info = _class_exclusion(truth, proto, warnings)
    excl = by_class | ~reference
    info.update({"reference_holes": int(np.count_nonzero(~reference)),
                 "forest": None, "visibility": None, "extra": None,
                 "forest_source": truth.forest_source})
    if use_forest_mask:
        if truth.forest_source == "none":
            warnings.append(f"truth {truth.aoi!r}: no class raster or tree mask, so no forest "
                            "mask was applied")
        forest = np.asarray(truth.forest, dtype=bool)
        info["forest"] = int(forest.sum())
        excl |= forest
    if use_vis_mask:
        if truth.visibility is None:
            warnings.append(f"truth {truth.aoi!r}: visibility mask requested but not available")
        else:
            vis = np.asarray(truth.visibility, dtype=bool)
            info["visibility"] = int(vis.sum())
            excl |= vis
    if extra_mask is not None:
        extra = np.asarray(extra_mask)
        if extra.shape != shape:
            raise EvaluationError(f"extra_mask shape {extra.shape} differs from the truth's "
                                  f"{shape}")
        if extra.dtype != bool:
            raise EvaluationError(f"extra_mask must be boolean (True = exclude), got "
                                  f"{extra.dtype}")
        info["extra"] = int(extra.sum())
        excl |= extra
    return excl, info


def _as_raster(pred) -> Raster:
    if isinstance(pred, Raster):
        return pred
    if isinstance(pred, (str, PathLike)):
        return read_raster(pred)
    raise EvaluationError(f"prediction must be a metrics.raster_io.Raster or a GeoTIFF path, "
                          f"got {type(pred).__name__}")


def evaluate(pred, truth: Truth, protocol: str | Protocol = "eogs", *,
             use_forest_mask: bool | None = None, use_vis_mask: bool = False,
             pag_thresholds=DEFAULT_PAG, extra_mask: np.ndarray | None = None,
             coverage=None) -> Evaluation:
    """Evaluate ``pred`` (Raster or GeoTIFF path) against ``truth`` under ``protocol``.

    ``use_forest_mask=None`` applies the protocol's default (``Protocol.forest_mask``: on for
    ``eogs`` and ``subpixel``, off for the ``satsplat`` protocols).

    Raises :class:`~metrics.errors.EvaluationError` (a ValueError) on unusable input: no or a
    different CRS, no overlap with the truth grid, infinite truth heights, masks of another
    shape, no finite prediction over the evaluable cells, fewer truth cells with a height or
    fewer evaluated cells than the protocol's ``min_evaluated_cells``.
    """
    proto = get_protocol(protocol)
    if proto.residual_cap is not None and not proto.residual_cap > 0:
        raise EvaluationError(f"protocol {proto.id!r}: residual_cap must be > 0, got "
                              f"{proto.residual_cap!r}")
    if use_forest_mask is None:
        use_forest_mask = proto.forest_mask
    taus = check_thresholds(pag_thresholds)
    gt, reference = _check_truth(truth, proto)
    raster = _as_raster(pred)
    name = raster.path or "prediction"
    warnings: list[str] = []
    crop, w = to_truth_grid(raster, truth.transform, gt.shape, truth.crs, name)
    warnings += w
    if gt.shape[0] != gt.shape[1]:
        warnings.append(f"truth grid {gt.shape[0]}x{gt.shape[1]} is not square: the full "
                        "georeferenced grid is used (EOGS's eval_dsm.py assumes a square tile)")

    reference_share = float(reference.mean())
    if reference_share < REFERENCE_SHARE_WARN:
        warnings.append(f"truth {truth.aoi!r}: {100 * (1 - reference_share):.1f} % of the truth "
                        "grid has no reference height; the metrics describe the other "
                        f"{100 * reference_share:.1f} %")
    excl, mask_info = _excluded(truth, reference, proto, use_forest_mask, use_vis_mask,
                                extra_mask, warnings)
    evaluable = ~excl
    n_evaluable = int(evaluable.sum())
    if n_evaluable == 0:
        raise EvaluationError(f"truth {truth.aoi!r}: every cell is masked out")
    finite = evaluable & np.isfinite(crop)
    if not finite.any():
        raise EvaluationError(f"{name}: no finite prediction on the {n_evaluable} evaluable "
                              "truth cells (all-NaN or fully masked prediction)")
    covered, cov_source = finite, None
    if coverage is not None:
        cov = _as_raster(coverage)
        cov_source = cov.path or "array"
        cov_crop, w = to_truth_grid(cov, truth.transform, gt.shape, truth.crs,
                                    cov.path or "coverage")
        warnings += [x for x in w if "lie outside" not in x]  # outside = not covered
        with np.errstate(invalid="ignore"):
            covered = finite & (cov_crop > 0)
    n_covered = int(covered.sum())
    completeness = n_covered / n_evaluable
    if completeness < LOW_COMPLETENESS:
        warnings.append(f"{name}: prediction covers only {n_covered} of {n_evaluable} "
                        f"evaluable cells ({100 * completeness:.1f} %)")

    if proto.mask_stage == "prediction":  # EOGS: masks set the prediction to NaN
        ref, mov = gt, np.where(excl, np.nan, crop)
    elif proto.mask_stage == "truth_grid":
        ref, mov = np.where(excl, np.nan, gt.astype(np.float64)), crop
    elif proto.mask_stage == "metrics":  # registration on every reference cell (holes are NaN)
        ref, mov = gt.astype(np.float64), crop
    else:
        raise EvaluationError(f"protocol {proto.id!r}: unknown mask_stage {proto.mask_stage!r}")
    reg = register(ref, mov, radius=proto.search_radius, min_side=proto.min_side,
                   downsample=proto.downsample, subpixel=proto.subpixel,
                   vertical=proto.vertical)
    warnings += reg.warnings

    # EOGS stores the registered DSM in the prediction's float32 and clips it in float32
    registered = reg.apply(mov).astype(np.float32)
    registered, clipped = _clip_to_truth_range(registered, gt[reference], proto.clip_margin)
    error = registered - gt
    valid = np.isfinite(error)
    if proto.mask_stage in ("truth_grid", "metrics"):
        valid &= evaluable
    n_eval = int(valid.sum())
    if n_eval == 0:
        raise EvaluationError(f"{name}: no cell is valid in both the registered prediction and "
                              "the truth")
    if n_eval < proto.min_evaluated_cells:
        raise EvaluationError(f"{name}: only {n_eval} cells are valid in both the registered "
                              f"prediction and the truth (protocol {proto.id!r} evaluates at "
                              f"least {proto.min_evaluated_cells})")
    error = np.where(valid, error, np.float32(np.nan)).astype(np.float32)
    error, n_capped = _cap_residuals(error, proto.residual_cap)
    buildings = _building_cells(truth, proto, warnings)

    metrics = error_metrics(error[valid], taus, what=name)
    metrics.update(completeness=float(completeness), n_holes=int(n_evaluable - n_covered),
                   n_evaluable=n_evaluable, n_cells=int(gt.size),
                   reference_share=reference_share,
                   n_clipped=int(np.count_nonzero(clipped & valid)))
    if n_capped is not None:
        metrics["n_capped"] = n_capped
    metrics.update(_building_metrics(error, valid, buildings, warnings, name))
    if proto.subpixel:
        shift = {"dx": float(reg.dx), "dy": float(reg.dy)}
    else:
        shift = {"dx": int(reg.dx), "dy": int(reg.dy)}
    shift.update(dz=float(reg.dz), ncc=reg.ncc)
    mask_info.update(use_forest_mask=bool(use_forest_mask), use_vis_mask=bool(use_vis_mask),
                     stage=proto.mask_stage, common=None,
                     coverage=cov_source)
    return Evaluation(metrics=metrics, registered=registered, error=error, valid=valid,
                      shift=shift, protocol=proto.as_dict(), warnings=warnings, aoi=truth.aoi,
                      masks=mask_info, buildings=buildings)


def _clip_to_truth_range(registered: np.ndarray, heights: np.ndarray,
                         margin: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``registered`` clipped (in float32, as EOGS) to ``[min(heights) - margin,
    max(heights) + margin]`` and the cells it changed; unchanged when ``margin`` is None."""
    if margin is None:
        return registered, np.zeros(registered.shape, bool)
    lo = np.float32(heights.min()) - np.float32(margin)
    hi = np.float32(heights.max()) + np.float32(margin)
    clipped = (registered < lo) | (registered > hi)
    return np.clip(registered, lo, hi), clipped


def _cap_residuals(error: np.ndarray, cap: float | None) -> tuple[np.ndarray, int | None]:
    """Signed errors clipped to ``[-cap, cap]`` (a capped cell still counts, at ``cap``) and the
    number of cells changed; ``error`` itself and None when ``cap`` is None. NaN stays NaN."""
    if cap is None:
        return error, None
    c = np.float32(cap)
    with np.errstate(invalid="ignore"):
        n = int(np.count_nonzero(np.abs(error) > c))
    return np.clip(error, -c, c).astype(np.float32), n


def restrict(ev: Evaluation, cells: np.ndarray, pag_thresholds=DEFAULT_PAG,
             label: str = "restricted") -> Evaluation:
    """``ev`` re-scored over ``ev.valid & cells``; coverage counts (completeness, holes) kept."""
    cells = np.asarray(cells, dtype=bool)
    if cells.shape != ev.valid.shape:
        raise EvaluationError(f"{label}: mask shape {cells.shape} differs from {ev.valid.shape}")
    valid = ev.valid & cells
    if not valid.any():
        raise EvaluationError(f"{label}: no evaluated cell left")
    error = np.where(valid, ev.error, np.float32(np.nan)).astype(np.float32)
    metrics = dict(ev.metrics)
    metrics.update(error_metrics(error[valid], pag_thresholds, what=label))
    warnings = list(ev.warnings)
    if ev.buildings is not None:
        metrics.pop("mae_buildings", None)
        metrics.update(_building_metrics(error, valid, ev.buildings, warnings, label))
    return dataclasses.replace(ev, metrics=metrics, error=error, valid=valid,
                               warnings=warnings, masks=dict(ev.masks))


def evaluate_common(preds: dict, truth: Truth, protocol: str | Protocol = "eogs",
                    **kw) -> dict[str, Evaluation]:
    """Evaluate every DSM in ``preds`` (name -> Raster or path) over the strict common mask.

    Each DSM is evaluated alone (same keywords as :func:`evaluate`); then all are re-scored over
    the intersection of their evaluated cells (paper section 5, "strict common-mask protocol").
    """
    if not preds:
        raise EvaluationError("evaluate_common: no prediction given")
    evals = {k: evaluate(p, truth, protocol, **kw) for k, p in preds.items()}
    common = np.logical_and.reduce([e.valid for e in evals.values()])
    n_common = int(common.sum())
    if n_common == 0:
        raise EvaluationError(f"evaluate_common: the {len(evals)} DSMs share no evaluated cell")
    taus = kw.get("pag_thresholds", DEFAULT_PAG)
    names = sorted(evals)
    out = {}
    for k, ev in evals.items():
        r = restrict(ev, common, taus, label=f"common mask ({k})")
        r.masks["common"] = names
        r.metrics["n_own"] = int(ev.valid.sum())
        r.warnings.append(f"strict common mask: {n_common} cells shared by {len(evals)} DSMs "
                          f"({int(ev.valid.sum())} evaluated alone)")
        out[k] = r
    return out


__all__ = ["Evaluation", "evaluate", "evaluate_common", "restrict", "EvaluationError"]
