"""Error statistics of a set of cells: MAE, RMSE, median |e|, PAG (paper section 4.2).

``PAG_tau = 100 * |{u : |e(u)| <= tau}| / |Omega_eval|`` (paper eq. ``eq:pag``), in percent.
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from metrics.errors import EvaluationError

DEFAULT_PAG = (1.0, 2.5, 7.5)


def pag_key(tau: float) -> str:
    """Metric name of PAG at ``tau`` metres: ``pag_1``, ``pag_2.5``, ``pag_7.5``."""
    return f"pag_{float(tau):g}"


def check_thresholds(pag_thresholds: Iterable[float]) -> tuple[float, ...]:
    taus = tuple(float(t) for t in pag_thresholds)
    if not all(np.isfinite(t) and t >= 0 for t in taus):
        raise EvaluationError(f"PAG thresholds must be finite and >= 0, got {taus}")
    return taus


def error_metrics(errors: np.ndarray, pag_thresholds: Iterable[float] = DEFAULT_PAG,
                  what: str = "evaluation") -> dict[str, float]:
    """Statistics of the signed errors ``errors`` (1-D, all finite; at least one).

    Keys: ``mae``, ``rmse``, ``median_ae``, ``bias`` (mean signed error), ``pag_<tau>``
    (percent) and ``n_eval``. Computed in float64.
    """
    e = np.asarray(errors, dtype=np.float64).ravel()
    if e.size == 0:
        raise EvaluationError(f"{what}: no cell to evaluate")
    if not np.all(np.isfinite(e)):
        raise EvaluationError(f"{what}: {int(np.count_nonzero(~np.isfinite(e)))} non-finite "
                              "errors among the evaluated cells")
    a = np.abs(e)
    out = {"mae": float(a.mean()), "rmse": float(np.sqrt(np.mean(e * e))),
           "median_ae": float(np.median(a)), "bias": float(e.mean())}
    for tau in check_thresholds(pag_thresholds):
        out[pag_key(tau)] = float(100.0 * np.count_nonzero(a <= tau) / a.size)
    out["n_eval"] = int(a.size)
    return out


def metric_range(name: str) -> tuple[float, float]:
    """The values metric ``name`` can take: PAG in percent, completeness a share, errors and
    counts (``n_*``) non-negative; any other metric (bias, a third party's) unbounded. Run
    records (:mod:`bench.run_record`) and regression thresholds are checked against it."""
    if name.startswith("pag_"):
        return 0.0, 100.0
    if name == "completeness":
        return 0.0, 1.0
    if name in ("mae", "rmse", "median_ae", "mae_buildings") or name.startswith("n_"):
        return 0.0, math.inf
    return -math.inf, math.inf


def range_text(name: str) -> str:
    """``[0, 100]`` or ``>= 0``: the range of :func:`metric_range` in words."""
    lo, hi = metric_range(name)
    return f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"


__all__ = ["error_metrics", "pag_key", "check_thresholds", "DEFAULT_PAG", "metric_range",
           "range_text"]
