"""The HLC-specific part of a run's evaluation: a method that exports the dominant-layer height
``H_dom`` (the layer methods, methods/layers/diagnostics.py) has that raster scored as a DSM of
its own, with the DSM's protocol, for the confidence-bin analysis (docs/evaluation.md)."""
from __future__ import annotations

from pathlib import Path

from methods.names import H_DOM, diagnostic_error_file, diagnostic_file


def evaluate_dominant_height(folder: Path, truth, protocol: str,
                             diagnostics: list[str]) -> dict | None:
    """The record's ``dominant`` entry: the metrics and shift of ``diag_H_dom.tif`` scored like
    the DSM (its error map written as ``error_H_dom.tif``), ``{"error": ...}`` when it cannot be
    scored (e.g. all NaN: the DSM's metrics stand), None when the run exports no H_dom."""
    if H_DOM not in diagnostics:
        return None
    from metrics import evaluate
    from metrics.raster_io import write_raster

    try:
        evd = evaluate(folder / diagnostic_file(H_DOM), truth, protocol, use_forest_mask=True)
    except ValueError as exc:
        return {"error": str(exc)}
    write_raster(folder / diagnostic_error_file(H_DOM), evd.error, truth.transform, truth.crs,
                 description=f"registered {H_DOM} - truth", units="metre")
    return {"metrics": evd.metrics, "shift": evd.to_dict()["shift"]}
