"""A run's evaluation, the one entry point that ``bench``'s harness and its accuracy curve call
(docs/evaluation.md): the DSM scored with the protocol's forest-mask default (the record's
metrics; the mask is on for ``eogs`` and ``subpixel``, off for the ``satsplat`` protocols, whose
published numbers keep trees), without it (the per-class breakdown and the relief slope, trees
included), and a second raster scored the same way when the method exports one (the dominant
height ``H_dom`` of the layer methods, for the confidence-bin analysis).

    ev = evaluate_run(dsm, truth, protocol, coverage=..., dominant=...)
    ev.record_fields()   # metrics, evaluation, protocol, class_breakdown, dominant
    ev.curve_scores()    # one point of the accuracy curve
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

from metrics.evaluate import Evaluation, evaluate
from metrics.truth import Truth

CURVE_METRICS = ("mae", "rmse", "median_ae", "pag_1", "pag_2.5", "pag_7.5")


@dataclass
class RunEvaluation:
    """The evaluations of one run's rasters against its truth."""

    dsm: object = field(repr=False)  # what was scored: a path or a Raster
    truth: Truth = field(repr=False)
    protocol: str
    coverage: object = None
    masked: Evaluation = None  # protocol's forest mask: the record's metrics and error map
    dominant: Evaluation | None = None  # the second raster (H_dom), scored like the DSM
    dominant_problem: str | None = None  # why it could not be scored (e.g. all NaN)

    @cached_property
    def unmasked(self) -> Evaluation:
        """Forest mask off (``masked`` itself when the truth has no forest or ``masked`` kept
        it); computed when first asked for (the class breakdown, the relief slope)."""
        if not self.truth.forest.any() or not self.masked.masks.get("use_forest_mask", True):
            return self.masked
        return evaluate(self.dsm, self.truth, self.protocol, use_forest_mask=False,
                        coverage=self.coverage)

    def class_rows(self) -> list[dict] | None:
        """Per-class cells, bias and MAE over every class, trees included; None without a class
        raster (the record's ``class_breakdown``)."""
        if self.truth.cls is None:
            return None
        from metrics.analyses import class_breakdown

        return class_breakdown(self.unmasked.error, self.truth.cls,
                               self.unmasked.valid).to_dict(orient="records")

    def dominant_entry(self, scored: bool) -> dict | None:
        """The record's ``dominant``: metrics and shift of the second raster, ``{"error": ...}``
        when it could not be scored, None when ``scored`` is False (the run exports none)."""
        if not scored:
            return None
        if self.dominant is None:
            return {"error": self.dominant_problem}
        return {"metrics": self.dominant.metrics, "shift": self.dominant.to_dict()["shift"]}

    def record_fields(self, dominant_scored: bool = False) -> dict:
        """The fields of a run record this evaluation fills."""
        return {"metrics": self.masked.metrics, "evaluation": self.masked.to_dict(),
                "protocol": self.masked.protocol,
                "dominant": self.dominant_entry(dominant_scored),
                "class_breakdown": self.class_rows()}

    def curve_scores(self) -> dict:
        """One point of the accuracy curve: the masked metrics of :data:`CURVE_METRICS`, the
        per-class bias and MAE (classes with cells) and the relief slope, both unmasked."""
        from metrics.analyses import relief_slope

        point = {k: self.masked.metrics[k] for k in CURVE_METRICS}
        rows = self.class_rows()
        if rows is not None:
            point["class_bias"] = {r["class"]: r["bias"] for r in rows if r["cells"]}
            point["class_mae"] = {r["class"]: r["mae"] for r in rows if r["cells"]}
        ev = self.unmasked
        point["relief_slope"] = relief_slope(ev.registered, self.truth.dsm, ev.valid,
                                             abs(self.truth.transform.a))["slope"]
        return point


def evaluate_run(dsm, truth: Truth, protocol: str, *, coverage=None,
                 dominant=None) -> RunEvaluation:
    """Evaluate a run's DSM (a path or :class:`~metrics.raster_io.Raster`) against ``truth``
    with ``protocol``: with the protocol's forest-mask default and without the mask,
    ``coverage`` (the covered cells' raster) counting completeness; ``dominant`` (a raster or
    None) scored like the DSM, a ValueError there kept as
    :attr:`RunEvaluation.dominant_problem` (the DSM's evaluation stands)."""
    out = RunEvaluation(dsm, truth, protocol, coverage,
                        evaluate(dsm, truth, protocol, use_forest_mask=None, coverage=coverage))
    if dominant is not None:
        try:
            out.dominant = evaluate(dominant, truth, protocol, use_forest_mask=None)
        except ValueError as exc:
            out.dominant_problem = str(exc)
    return out
