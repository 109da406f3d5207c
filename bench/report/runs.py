"""Which records a report uses, and their per-seed aggregation.

* Only successful records enter the tables (failed ones are counted in a note).
* One method preset per report: ``preset`` if given, else the one with the most records.
* Per AOI, one set of inputs: the data fingerprint with the most records (so a ``tiny`` and a
  ``small`` synthetic run of the same AOI name never mix).
* Per method, a *variant* is a distinct ``config_diff`` (fields changed from the preset's
  defaults). The *reference* variant, used by every table but the sensitivity ones, is the one
  with the fewest changed fields, then the most runs, then the latest. A sweep point is a
  variant that differs from the reference in exactly one field.
"""
from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.records import STATUS_OK, load_records
from bench.report.method_names import method_sort_key
from bench.run_record import RunRecord, fingerprint_of, run_diff, tiling_text

def aoi_group(aoi: str) -> str:
    """The table an AOI belongs to: JAX (DFC2019), IARPA (IARPA2016), SYN (built-in), Other."""
    up = aoi.upper()
    for g in ("JAX", "IARPA", "SYN"):
        if up.startswith(g + "_") or up == g:
            return g
    return "Other"


GROUP_ORDER = ("JAX", "IARPA", "SYN", "Other")


@dataclass
class Run:
    """A successful run as the reports read it: its record and its folder."""

    rec: RunRecord
    folder: Path

    @property
    def method(self) -> str:
        return self.rec["method"]

    @property
    def aoi(self) -> str:
        return self.rec["aoi"]

    @property
    def seed(self) -> int:
        return int(self.rec["seed"])

    @property
    def metrics(self) -> dict | None:
        return self.rec.get("metrics")

    @property
    def variant(self) -> str:
        return json.dumps(self.diff, sort_keys=True)

    @property
    def diff(self) -> dict:
        """The config fields the run changed, and its tiling (:func:`bench.run_record.
        run_diff`)."""
        return run_diff(self.rec)

    @property
    def fingerprint(self) -> str:
        return fingerprint_of(self.rec)

    def file(self, name: str) -> Path:
        return self.folder / name

    def has(self, name: str) -> bool:
        return name in (self.rec.get("outputs") or {}) and (self.folder / name).is_file()

    def config_value(self, path: str):
        if path == "tiling":  # not a config field: the run's tiling (a sweep's value)
            return tiling_text(self.rec) or "whole AOI"
        node = self.rec.get("config") or {}
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                return None
            node = node[part]
        return node


class Selection:
    """The records of one report (see the module docstring)."""

    def __init__(self, runs: list[Run], preset: str | None = None, n_failed: int = 0,
                 bad: list[str] | None = None):
        self.notes: list[str] = []
        self.n_failed = n_failed
        self.bad = list(bad or [])
        if self.bad:
            self.notes.append(f"{len(self.bad)} unusable record(s) skipped (each named in a "
                              "warning; --strict refuses them)")
        presets = Counter(r.rec.get("preset") for r in runs)
        if preset is None and presets:
            preset = max(presets, key=lambda p: (presets[p], str(p)))
        self.preset = preset
        others = sum(n for p, n in presets.items() if p != preset)
        if others:
            self.notes.append(f"{others} record(s) of other presets "
                              f"({', '.join(sorted(str(p) for p in presets if p != preset))}) "
                              f"left out (this report: preset {preset})")
        runs = [r for r in runs if r.rec.get("preset") == preset]
        by_aoi_fp: dict[str, Counter] = defaultdict(Counter)
        latest: dict[tuple, str] = {}
        for r in runs:
            by_aoi_fp[r.aoi][r.fingerprint] += 1
            k = (r.aoi, r.fingerprint)
            latest[k] = max(latest.get(k, ""), r.rec.get("finished", ""))
        keep_fp = {a: max(c, key=lambda fp: (c[fp], latest[(a, fp)])) for a, c in by_aoi_fp.items()}
        dropped = [r for r in runs if r.fingerprint != keep_fp[r.aoi]]
        if dropped:
            self.notes.append(f"{len(dropped)} record(s) made from other input data of the same "
                              "AOI name left out")
        self.runs = [r for r in runs if r.fingerprint == keep_fp[r.aoi]]
        self.no_truth = [r for r in self.runs if r.metrics is None]
        if self.no_truth:
            self.notes.append(f"{len(self.no_truth)} run(s) on AOIs without ground truth: DSMs "
                              "exported, no metrics")
        if n_failed:
            self.notes.append(f"{n_failed} failed run(s) not shown (their record.json says why)")
        self.variants: dict[str, dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
        for r in self.runs:
            self.variants[r.method][r.variant].append(r)
        self.reference_variant = {}
        for m, vs in self.variants.items():
            items = sorted(vs.items(), key=lambda it: max(r.rec.get("finished", "")
                                                          for r in it[1]), reverse=True)
            # stable sort: among equals the latest stays first
            items.sort(key=lambda it: (len(json.loads(it[0])), -len(it[1])))
            self.reference_variant[m] = items[0][0]

    @property
    def methods(self) -> list[str]:
        return sorted(self.variants, key=method_sort_key)

    def reference(self, method: str) -> list[Run]:
        if method not in self.variants:
            return []
        return self.variants[method][self.reference_variant[method]]

    def by_aoi(self, method: str, with_metrics: bool = True) -> dict[str, list[Run]]:
        out: dict[str, list[Run]] = defaultdict(list)
        for r in self.reference(method):
            if not with_metrics or r.metrics is not None:
                out[r.aoi].append(r)
        return {a: sorted(rs, key=lambda r: r.seed) for a, rs in out.items()}

    def aois(self, with_metrics: bool = True) -> list[str]:
        return sorted({r.aoi for r in self.runs if not with_metrics or r.metrics is not None})

    def pairs(self, methods: list[str], aoi: str) -> list[tuple[int, list[Run]]]:
        """(seed, [one run per method]) for every seed that all ``methods`` ran on ``aoi``."""
        per = [{r.seed: r for r in self.by_aoi(m).get(aoi, [])} for m in methods]
        seeds = sorted(set.intersection(*[set(p) for p in per])) if per else []
        return [(s, [p[s] for p in per]) for s in seeds]

    def sweeps(self, method: str) -> dict[str, dict]:
        """Field -> {value (JSON text): [runs]} for the variants that differ from the
        reference in exactly one field; the reference's own value is included."""
        if method not in self.variants:
            return {}
        ref_key = self.reference_variant[method]
        ref = json.loads(ref_key)
        ref_runs = self.variants[method][ref_key]
        out: dict[str, dict] = {}
        for key, rs in self.variants[method].items():
            if key == ref_key:
                continue
            d = json.loads(key)
            changed = [k for k in set(d) | set(ref) if d.get(k, _MISSING) != ref.get(k, _MISSING)]
            if len(changed) != 1 or changed[0] not in d:
                continue
            field = changed[0]
            vals = out.setdefault(field, {})
            vals[json.dumps(d[field])] = rs
        for field, vals in out.items():
            ref_val = ref_runs[0].config_value(field) if ref_runs else None
            vals.setdefault(json.dumps(ref_val), ref_runs)
        return out


_MISSING = object()


def load_selection(runs_dir, preset: str | None = None, strict: bool = False) -> Selection:
    """The selection of the records under ``runs_dir``; unusable records are skipped (listed
    in ``Selection.bad``) or, with ``strict``, raise :class:`bench.records.RecordError`."""
    bad: list[str] = []
    recs = load_records(runs_dir, strict=strict, bad=bad)
    ok = [Run(lr.record, lr.folder) for lr in recs if lr.record.get("status") == STATUS_OK]
    return Selection(ok, preset, n_failed=len(recs) - len(ok), bad=bad)


def metric_stats(runs: list[Run], key: str) -> tuple[float | None, float | None, int]:
    """Mean, sample standard deviation (ddof 1) and count of a metric over runs (seeds)."""
    vals = [r.metrics.get(key) for r in runs if r.metrics and r.metrics.get(key) is not None]
    vals = [float(v) for v in vals if math.isfinite(float(v))]
    if not vals:
        return None, None, 0
    a = np.asarray(vals)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else None, int(a.size)
