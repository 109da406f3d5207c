"""The shape of a run record (docs/data.md, "Run records") as the reports and checks read it:
:func:`record_problems` lists what is missing or of the wrong type, so that a record edited by
hand or written by another tool is skipped with one line instead of breaking a report.

Only the fields that a reader relies on are checked: every record has ``status``, ``method``,
``aoi`` and ``seed``; the others, when present, have the types below (``None`` is allowed where a
run may lack the thing, e.g. ``metrics`` of an AOI without truth). Beyond types:

* ``method`` and ``aoi`` follow the path-name rule (:func:`methods.names.name_problem`): the
  reports put them in file names;
* every metric lies in the range it can take (:func:`metric_range`: MAE, RMSE, median |e| and
  counts >= 0, PAG in [0, 100] %, completeness in [0, 1]);
* a successful record has ``metrics``, and they are null only for an AOI without truth (its
  inputs list no truth DSM).
"""
from __future__ import annotations

import math

from methods.names import name_problem

STATUSES = ("ok", "failed")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _str(v) -> bool:
    return isinstance(v, str) and v != ""


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _dict(v) -> bool:
    return isinstance(v, dict)


def _maybe(check):
    return lambda v: v is None or check(v)


def _numbers(v) -> bool:
    """A dict of metric name -> finite number or None (a metric that could not be computed)."""
    return isinstance(v, dict) and all(isinstance(k, str) and (x is None or _number(x))
                                       for k, x in v.items())


def _name(v) -> bool:
    return name_problem(v) is None


def metric_range(name: str) -> tuple[float, float]:
    """The values metric ``name`` can take: PAG in percent, completeness a share, errors and
    counts (``n_*``) non-negative; any other metric (bias, a third party's) unbounded."""
    if name.startswith("pag_"):
        return 0.0, 100.0
    if name == "completeness":
        return 0.0, 1.0
    if name in ("mae", "rmse", "median_ae") or name.startswith("n_"):
        return 0.0, math.inf
    return -math.inf, math.inf


def range_text(name: str) -> str:
    """``[0, 100]`` or ``>= 0``: the range of :func:`metric_range` in words."""
    lo, hi = metric_range(name)
    return f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"


REQUIRED = {"status": lambda v: v in STATUSES, "method": _name, "aoi": _name, "seed": _int}
OPTIONAL = {
    "preset": _maybe(lambda v: isinstance(v, str)),
    "config": _maybe(_dict), "config_diff": _maybe(_dict),
    "config_hash": _maybe(_str), "run_hash": _maybe(_str),
    "metrics": _maybe(_numbers), "times_s": _maybe(_numbers), "memory": _maybe(_dict),
    "evaluation": _maybe(_dict), "dominant": _maybe(_dict), "inputs": _maybe(_dict),
    "data": _maybe(_dict), "device": _maybe(_dict), "error": _maybe(_dict),
    "outputs": _maybe(lambda v: isinstance(v, dict) and all(isinstance(k, str) for k in v)),
    "steps": _maybe(_int), "started": _maybe(lambda v: isinstance(v, str)),
    "finished": _maybe(lambda v: isinstance(v, str)),
}
WHAT = {"status": f"one of {', '.join(STATUSES)}",
        "method": "a method name (letters, digits, '_', '-', '.')",
        "aoi": "an AOI name (letters, digits, '_', '-', '.')", "seed": "an integer >= 0",
        "metrics": "numbers by metric name",
        "times_s": "seconds by phase", "outputs": "sha256 by file name",
        "steps": "an integer >= 0"}


def record_problems(rec: dict) -> list[str]:
    """What is wrong with ``rec`` ("field: expected ..., got ..."), empty when it is usable."""
    out = []
    for key, check in REQUIRED.items():
        if key not in rec:
            out.append(f"missing field {key!r}")
        elif not check(rec[key]):
            out.append(f"{key}: expected {WHAT[key]}, got {rec[key]!r:.40}")
    for key, check in OPTIONAL.items():
        if key in rec and not check(rec[key]):
            what = WHAT.get(key, "a string" if key in ("preset", "started", "finished")
                            else "an object")
            out.append(f"{key}: expected {what}, got {rec[key]!r:.40}")
    if _dict(rec.get("inputs")) and not isinstance(rec["inputs"].get("fingerprint", ""), str):
        out.append("inputs.fingerprint: expected a string")
    if _numbers(rec.get("metrics")):
        for key, v in rec["metrics"].items():
            lo, hi = metric_range(key)
            if v is not None and not lo <= v <= hi:
                out.append(f"metrics.{key}: {v:g} is impossible ({key} is {range_text(key)})")
    out += _metrics_missing(rec)
    return out


def _metrics_missing(rec: dict) -> list[str]:
    """A successful record without metrics, or with null metrics though its inputs hold the
    AOI's truth DSM (a report would show it as a run on an AOI without truth)."""
    if rec.get("status") != "ok":
        return []
    if "metrics" not in rec:
        return ["missing field 'metrics' (null for an AOI without truth)"]
    if rec["metrics"] is not None or not _name(rec.get("aoi")):
        return []
    from pathlib import Path

    from metrics.truth import dsm_path

    truth = dsm_path(Path("truth") / rec["aoi"], rec["aoi"]).as_posix()
    files = (rec.get("inputs") or {}).get("files") if _dict(rec.get("inputs")) else None
    if isinstance(files, dict) and truth in files:
        return [f"metrics: null, but the run's inputs include the truth DSM {truth}"]
    return []
