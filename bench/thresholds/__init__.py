"""Regression thresholds (``bench check --thresholds FILE``): the shipped files (package data,
``*.toml``), reading a thresholds file, the checks it asks for and their verdicts against run
records; the command (:mod:`bench.cli_check`) prints them and exits 1 when one falls short.

Thresholds file (TOML; a ``.json`` file with the same structure also works)::

    [select]                       # optional: which records count
    preset = "tiny"                # method preset
    data_preset = "tiny"           # synthetic data preset (records of a --data-root: omit)
    aois = ["SYN_SUBURB"]          # what aois = "all" means below (default: every AOI run)
    allow_failed = true            # optional: failed runs in the selection do not fail the check

    [[limit]]                      # per method and AOI: mean over seeds within bounds
    methods = ["eogs", "hlcgs"]    # or method = "eogs"
    aois = "all"                   # or a list; or instead styles = ["SYN_SUBURB"]: every
                                   # checked AOI of those styles (STYLE, STYLE@N)
    mae_max = 4.0                  # <metric>_max / <metric>_min; "pag_2.5_min" or pag_2_5_min
    pag_2_5_min = 30.0
    bias_building_min = -1.5       # per-class bias (bias_ground, bias_building, bias_tree, ...)

    [[improvement]]                # relative improvement of method over another, per AOI
    method = "hlcgs"
    over = "eogs"
    metric = "mae"                 # lower is better for mae/rmse/median_ae, higher for pag_*
    min_relative = 0.05            # (over - method) / over >= 0.05 (pag: (method - over) / over)
    aois = "all"
    ci_excludes_zero = true        # optional: also the 95 % paired bootstrap interval of
                                   # method - over (metrics.paired, seeds x blocks of cells, on
                                   # the strict common mask) lies wholly on the improving side
    block = 16                     # optional: its block size in cells (default 16)

The records used are those a report would use (:mod:`bench.report.runs`): successful runs, the
reference variant of each method. A threshold for which no run exists falls short. A failed run
of a checked method on a checked AOI (of the selected presets) fails the check too, named,
unless ``[select] allow_failed = true``.

``styles`` (instead of ``aois``) names scenes by style (:func:`metrics.scenes.style_of`), so one
file checks the development scenes its bounds were derived on (:mod:`bench.thresholds.derive`)
and the test scenes of the same styles alike; an entry whose styles match none of the checked
AOIs is an error (the file is checking another folder's scenes).
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

from bench.toml_compat import toml_module

BUILTIN_DIR = Path(__file__).resolve().parent
LOWER_BETTER = {"mae", "rmse", "median_ae"}
KNOWN = {"mae", "rmse", "median_ae", "bias", "completeness", "n_holes"}
_PAG = re.compile(r"^pag_(\d+(?:[._]\d+)?)$")
# per-class signed bias from the record's class breakdown (forest included): a compressed relief
# shows as buildings too low, ground too high
CLASS_BIAS = {f"bias_{c}" for c in ("ground", "building", "tree", "water")}


class ThresholdError(ValueError):
    """A malformed thresholds file; one line naming the file and the entry."""


def metric_name(text: str) -> str | None:
    """The record's metric key for a name in a thresholds file (``pag_2_5`` -> ``pag_2.5``)."""
    if text in KNOWN or text in CLASS_BIAS:
        return text
    m = _PAG.match(text)
    if m:
        return f"pag_{float(m.group(1).replace('_', '.')):g}"
    return None


@dataclass
class Check:
    kind: str  # "limit" | "improvement"
    method: str
    aoi: str
    metric: str
    bound: float
    op: str  # ">=" or "<="
    over: str | None = None
    ci_excludes_zero: bool = False
    block: int = 16

    def describe(self) -> str:
        if self.kind == "limit":
            return f"{self.method} on {self.aoi}: {self.metric} {self.op} {self.bound:g}"
        ci = " and its 95 % interval excluding 0" if self.ci_excludes_zero else ""
        return (f"{self.method} over {self.over} on {self.aoi}: relative {self.metric} "
                f"improvement >= {self.bound:+.1%}{ci}")


def load_thresholds(path) -> dict:
    path = Path(path)
    if not path.exists() and not path.suffix and (BUILTIN_DIR / f"{path.name}.toml").exists():
        path = BUILTIN_DIR / f"{path.name}.toml"
    try:
        text = path.read_text()
    except OSError as exc:
        raise ThresholdError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ThresholdError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") \
            from None
    try:
        data = json.loads(text) if path.suffix == ".json" else toml_module().loads(text)
    except (ValueError, json.JSONDecodeError) as exc:
        raise ThresholdError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'} "
                             f"({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ThresholdError(f"{path}: top level must be a table")
    unknown = set(data) - {"select", "limit", "improvement", "description"}
    if unknown:
        raise ThresholdError(f"{path}: unknown section(s) {', '.join(sorted(unknown))} "
                             "(expected select, limit, improvement)")
    if not data.get("limit") and not data.get("improvement"):
        raise ThresholdError(f"{path}: no [[limit]] or [[improvement]] entry")
    data["_path"] = str(path)
    return data


def _names(entry: dict, where: str, single: str, plural: str) -> list[str]:
    if single in entry and plural in entry:
        raise ThresholdError(f"{where}: give {single} or {plural}, not both")
    val = entry.get(plural, entry.get(single))
    if isinstance(val, str):
        val = [val]
    if not isinstance(val, list) or not val or not all(isinstance(v, str) for v in val):
        raise ThresholdError(f"{where}: {single} / {plural} must be a name or a list of names")
    return _usable(val, f"{where}: {plural}")


def _usable(names: list[str], where: str) -> list[str]:
    """``names`` when each follows the name rule (:func:`methods.names.name_problem`)."""
    from methods.names import name_problem

    for n in names:
        if name_problem(n) is not None:
            raise ThresholdError(f"{where}: {name_problem(n)}")
    return names


def _aois(entry, where, all_aois) -> list[str]:
    if "styles" in entry:
        return _styles(entry, where, all_aois)
    val = entry.get("aois", "all")
    if val == "all":
        return list(all_aois)
    if isinstance(val, str):
        val = [val]
    if not isinstance(val, list) or not all(isinstance(v, str) for v in val) or not val:
        raise ThresholdError(f"{where}: aois must be \"all\" or a list of AOI names")
    return _usable(val, f"{where}: aois")


def _styles(entry, where, all_aois) -> list[str]:
    """The checked AOIs of the entry's ``styles``, in their order."""
    from metrics.scenes import style_of

    if "aois" in entry:
        raise ThresholdError(f"{where}: give aois or styles, not both")
    val = entry["styles"]
    if isinstance(val, str):
        val = [val]
    if not isinstance(val, list) or not val or not all(isinstance(v, str) for v in val):
        raise ThresholdError(f"{where}: styles must be a style name or a list of them")
    _usable(val, f"{where}: styles")
    out = [a for a in all_aois if style_of(a) in val]
    missing = [s for s in val if not any(style_of(a) == s for a in all_aois)]
    if missing:
        raise ThresholdError(f"{where}: styles: no checked AOI of style(s) {', '.join(missing)} "
                             f"(checked: {', '.join(all_aois) or 'none'})")
    return out


def _number(v, where: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ThresholdError(f"{where}: {key} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise ThresholdError(f"{where}: {key} must be finite, got {v!r}")
    return float(v)


def _bound(name: str, side: str, v: float, where: str, key: str) -> float:
    """``v`` when a record could meet it (:func:`metrics.scores.metric_range`: a bound
    outside a metric's range can never be met or never fail)."""
    from metrics.scores import metric_range, range_text

    lo, hi = metric_range(name)
    if not lo <= v <= hi:
        raise ThresholdError(f"{where}: {key} = {v:g} is impossible ({name} is {range_text(name)})")
    return v


def build_checks(data: dict, all_aois: list[str], known_methods: set[str]) -> list[Check]:
    path = data["_path"]
    checks = []
    for i, entry in enumerate(data.get("limit") or []):
        where = f"{path}: limit #{i + 1}"
        if not isinstance(entry, dict):
            raise ThresholdError(f"{where}: not a table")
        methods = _names(entry, where, "method", "methods")
        aois = _aois(entry, where, all_aois)
        bounds = []
        for key, v in entry.items():
            if key in ("method", "methods", "aois", "styles"):
                continue
            base, _, side = key.rpartition("_")
            name = metric_name(base) if side in ("max", "min") else None
            if name is None:
                raise ThresholdError(f"{where}: unknown key {key!r} (expected <metric>_max or "
                                     "<metric>_min, e.g. mae_max, pag_2_5_min)")
            bounds.append((name, "<=" if side == "max" else ">=",
                           _bound(name, side, _number(v, where, key), where, key)))
        if not bounds:
            raise ThresholdError(f"{where}: no <metric>_max / <metric>_min bound")
        _consistent(bounds, where)
        for m in methods:
            _known(m, known_methods, where)
            for a in aois:
                for name, op, b in bounds:
                    checks.append(Check("limit", m, a, name, b, op))
    for i, entry in enumerate(data.get("improvement") or []):
        where = f"{path}: improvement #{i + 1}"
        if not isinstance(entry, dict):
            raise ThresholdError(f"{where}: not a table")
        extra = set(entry) - {"method", "over", "metric", "min_relative", "aois", "styles",
                              "ci_excludes_zero", "block"}
        if extra:
            raise ThresholdError(f"{where}: unknown key(s) {', '.join(sorted(extra))}")
        for key in ("method", "over", "metric", "min_relative"):
            if key not in entry:
                raise ThresholdError(f"{where}: missing {key}")
        name = metric_name(str(entry["metric"]))
        if name is None:
            raise ThresholdError(f"{where}: unknown metric {entry['metric']!r}")
        for key in ("method", "over"):
            if not isinstance(entry[key], str):
                raise ThresholdError(f"{where}: {key} must be a method name")
            _usable([entry[key]], f"{where}: {key}")
            _known(entry[key], known_methods, where)
        if entry["method"] == entry["over"]:
            raise ThresholdError(f"{where}: method and over are both {entry['method']!r} (a "
                                 "method compared with itself)")
        bound = _number(entry["min_relative"], where, "min_relative")
        if name in LOWER_BETTER and bound > 1.0:
            raise ThresholdError(f"{where}: min_relative = {bound:g} is impossible (a lower "
                                 f"{name} improves by at most 100 %)")
        ci = entry.get("ci_excludes_zero", False)
        if not isinstance(ci, bool):
            raise ThresholdError(f"{where}: ci_excludes_zero must be true or false")
        if ci and name not in ("mae", "rmse") and not name.startswith("pag_"):
            raise ThresholdError(f"{where}: ci_excludes_zero needs metric mae, rmse or pag_*, "
                                 f"not {name}")
        block = entry.get("block", 16)
        if isinstance(block, bool) or not isinstance(block, int) or block < 1:
            raise ThresholdError(f"{where}: block must be a whole number of cells >= 1")
        for a in _aois(entry, where, all_aois):
            checks.append(Check("improvement", entry["method"], a, name, bound, ">=",
                                over=entry["over"], ci_excludes_zero=ci, block=block))
    return checks


def _consistent(bounds: list[tuple[str, str, float]], where: str) -> None:
    """No metric with a lower bound above its upper bound (no run could pass both)."""
    for name in {n for n, _, _ in bounds}:
        lows = [b for n, op, b in bounds if n == name and op == ">="]
        highs = [b for n, op, b in bounds if n == name and op == "<="]
        if lows and highs and max(lows) > min(highs):
            raise ThresholdError(f"{where}: {name} bounds contradict each other (min "
                                 f"{max(lows):g} > max {min(highs):g})")


def check_aois(data: dict, known_aois: set[str]) -> None:
    """Every AOI named in the thresholds (``[select]``, and each entry's ``aois``) is known:
    a built-in synthetic AOI, one with a record (of any status) under the run folder, or (for
    the entries) one of ``[select] aois``."""
    path = data["_path"]
    select = data.get("select") or {}
    named = select.get("aois") or []
    if not isinstance(named, list) or not all(isinstance(a, str) for a in named):
        raise ThresholdError(f"{path}: [select] aois must be a list of AOI names")
    _usable(named, f"{path}: [select] aois")
    unknown = [a for a in named if a not in known_aois]
    if unknown:
        raise ThresholdError(f"{path}: [select] aois: unknown AOI(s) {', '.join(unknown)} (no "
                             "record under the run folder and not a built-in AOI)")
    known = known_aois | set(named)
    for kind in ("limit", "improvement"):
        for i, entry in enumerate(data.get(kind) or []):
            val = entry.get("aois", "all") if isinstance(entry, dict) else "all"
            names = [val] if isinstance(val, str) and val != "all" else \
                val if isinstance(val, list) else []
            _usable([a for a in names if isinstance(a, str)], f"{path}: {kind} #{i + 1}: aois")
            unknown = [a for a in names if isinstance(a, str) and a not in known]
            if unknown:
                raise ThresholdError(f"{path}: {kind} #{i + 1}: aois: unknown AOI(s) "
                                     f"{', '.join(unknown)}")


def _known(method: str, known: set[str], where: str) -> None:
    if method not in known:
        raise ThresholdError(f"{where}: unknown method {method!r}; known: "
                             f"{', '.join(sorted(known))}")


def _value(sel, method: str, aoi: str, metric: str) -> tuple[float | None, int]:
    from bench.report.runs import metric_stats

    runs = sel.by_aoi(method).get(aoi, [])
    if metric in CLASS_BIAS:
        cls = metric[len("bias_"):]
        vals = [row["bias"] for r in runs for row in (r.rec.get("class_breakdown") or [])
                if row.get("class") == cls and row.get("cells")]
        vals = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
        return (sum(vals) / len(vals) if vals else None), len(vals)
    mean, _, n = metric_stats(runs, metric)
    return mean, n


def _interval_verdict(c: Check, sel, cache, comparisons: dict) -> tuple[bool, str]:
    """Whether the paired interval of ``c.method - c.over`` on ``c.aoi`` excludes 0 on the
    improving side, and the words for it."""
    from bench.report.paired_sections import compare, interval_text

    key = (c.method, c.over, c.metric, c.block)
    if key not in comparisons:
        comparisons[key] = compare(sel, cache, c.method, c.over, metrics=(c.metric,),
                                   block=c.block)
    res = comparisons[key]
    d = None if res is None else res.per_aoi.get(c.aoi, {}).get(c.metric)
    if d is None:
        return False, f"no paired error maps of {c.method} and {c.over} on {c.aoi}"
    text = f"Δ{c.metric} {interval_text(d)} ({100 * d.level:g} % interval, seeds x blocks)"
    if d.improves:
        return True, text
    return False, text + (f": favours {c.over}" if d.worsens else ": contains 0")


def relative_improvement(metric: str, over: float, value: float) -> float:
    """How much ``value`` improves on ``over`` relative to it: ``(over - value) / |over|`` for a
    lower-is-better metric, ``(value - over) / |over|`` otherwise (``[[improvement]]``'s
    ``min_relative``)."""
    return (over - value) / abs(over) if metric in LOWER_BETTER else (value - over) / abs(over)


def run_checks(checks: list[Check], sel) -> list[tuple[Check, bool, str]]:
    from bench.report.maps import RasterCache

    results, cache, comparisons = [], RasterCache(), {}
    for c in checks:
        v, n = _value(sel, c.method, c.aoi, c.metric)
        if v is None:
            results.append((c, False, f"no finished run of {c.method} on {c.aoi} with {c.metric}"))
            continue
        if c.kind == "limit":
            ok = v <= c.bound if c.op == "<=" else v >= c.bound
            results.append((c, ok, f"{c.metric} = {v:.4g} (mean of {n} seed(s))"))
            continue
        b, nb = _value(sel, c.over, c.aoi, c.metric)
        if b is None:
            results.append((c, False, f"no finished run of {c.over} on {c.aoi} with {c.metric}"))
            continue
        if b == 0:
            results.append((c, False, f"{c.over}'s {c.metric} is 0: relative change undefined"))
            continue
        rel = relative_improvement(c.metric, b, v)
        ok, msg = rel >= c.bound, f"{c.method} {v:.4g} vs {c.over} {b:.4g}: {rel:+.1%}"
        if c.ci_excludes_zero:
            ci_ok, ci_msg = _interval_verdict(c, sel, cache, comparisons)
            ok, msg = ok and ci_ok, f"{msg}; {ci_msg}"
        results.append((c, ok, msg))
    return results


def failed_runs(recs, select: dict, preset: str | None, checks: list[Check]) -> list:
    """The failed records of a checked method on a checked AOI, of the selection's method
    preset (and ``[select] data_preset``): a run that a passing check would otherwise hide."""
    from bench.records import STATUS_FAILED

    methods = {c.method for c in checks} | {c.over for c in checks if c.over}
    aois = {c.aoi for c in checks}
    return [r for r in recs if r.record.get("status") == STATUS_FAILED
            and r.record["method"] in methods and r.record["aoi"] in aois
            and r.record.get("preset") == preset
            and ("data_preset" not in select or (r.record.get("data") or {}).get(
                "synthetic_preset") == select["data_preset"])]
