"""The shape of a run record (docs/data.md, "Run records") as the reports and checks read it:
:func:`record_problems` lists what is missing or of the wrong type, so that a record edited by
hand or written by another tool is skipped with one line instead of breaking a report.

Only the fields that a reader relies on are checked: every record has ``status``, ``method``,
``aoi`` and ``seed``; the others, when present, have the types below (``None`` is allowed where a
run may lack the thing, e.g. ``metrics`` of an AOI without truth).
"""
from __future__ import annotations

import math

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


REQUIRED = {"status": lambda v: v in STATUSES, "method": _str, "aoi": _str, "seed": _int}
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
WHAT = {"status": f"one of {', '.join(STATUSES)}", "method": "a method name",
        "aoi": "an AOI name", "seed": "an integer >= 0", "metrics": "numbers by metric name",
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
    return out
