"""Claim bounds derived from development-scene runs (``bench check --derive FILE``): the rule
that writes a thresholds file such as ``cpu.toml`` from run records, so the bounds a claim is
checked against are set on scenes nothing is claimed on (bench/scene_sets.py) and can be
written again from the same records, byte for byte.

**The rule** (:data:`RULE`), per style of the development scenes among the records (the
reference variant of each method, one method preset, one data preset):

* for each of :data:`METHODS` and each of its runs on the style's development scenes (scenes
  x seeds): ``mae_max = mean + K sd`` rounded up to :data:`STEPS` (0.01 m) and
  ``pag_2_5_min = mean - K sd`` rounded down (0.5 points), K = :data:`K_SD` = 3 and sd the
  sample standard deviation over those runs, which holds the scene-to-scene spread as well
  as the seed-to-seed one (a test scene is a new scene, not a new seed);
* ``bias_building_min`` is the backbone's target (:data:`FIXED`: within 1.5 m), not derived;
* for each :data:`IMPROVEMENTS` pair, the relative MAE improvement of each paired run (same
  scene and seed) ``(over - method) / over``: ``min_relative = mean - K sd`` rounded down to
  0.01, and ``ci_excludes_zero = true`` where that bound is above 0 (the development runs
  show a gain even K sd below their mean, so the claim asks for an interval that shows it);
* a style needs runs of every method on :data:`MIN_SCENES` development scenes: a spread
  measured on one scene has no scene-to-scene part.

Entries name ``styles``, not AOIs (:mod:`bench.thresholds`), so the file checks the
development runs it came from and the test runs of the same styles (``bench check --thresholds
FILE --runs RUNS-test``) alike. Records of test scenes and of scenes in neither set are left
out and named in the file's header: nothing is derived from a test scene.
"""
from __future__ import annotations

import json
import math
import textwrap
from dataclasses import dataclass, field

import numpy as np

from bench.thresholds import ThresholdError, relative_improvement

K_SD = 3.0
METHODS = ("eogs", "hlcgs")
# (metric, side): the limits derived per method and style
LIMITS = (("mae", "max"), ("pag_2.5", "min"))
STEPS = {"mae": 0.01, "pag_2.5": 0.5, "relative": 0.01}
FIXED = {"bias_building_min": -1.5}  # the backbone's target (docs/backbone.md), not derived
IMPROVEMENTS = (("hlcgs", "eogs", "mae"),)  # (method, over, metric)
MIN_SCENES = 2


@dataclass(frozen=True)
class Rule:
    """The rule's numbers (the module docstring); :data:`RULE` is the shipped one."""

    k: float = K_SD
    methods: tuple[str, ...] = METHODS
    limits: tuple[tuple[str, str], ...] = LIMITS
    steps: dict = field(default_factory=lambda: dict(STEPS))
    fixed: dict = field(default_factory=lambda: dict(FIXED))
    improvements: tuple[tuple[str, str, str], ...] = IMPROVEMENTS
    min_scenes: int = MIN_SCENES

    def text(self) -> str:
        """The rule in one paragraph, for the derived file's header."""
        lims = ", ".join(f"{_key(m, side)} = mean {'+' if side == 'max' else '-'} {self.k:g} sd "
                         f"rounded {'up' if side == 'max' else 'down'} to {self.steps[m]:g}"
                         for m, side in self.limits)
        imps = "; ".join(f"{meth} over {over} ({metric}): min_relative = mean - {self.k:g} sd of "
                         f"the paired runs' relative improvement, rounded down to "
                         f"{self.steps['relative']:g}, ci_excludes_zero where above 0"
                         for meth, over, metric in self.improvements)
        fixed = ", ".join(f"{k} = {v:g}" for k, v in self.fixed.items())
        return (f"per method ({', '.join(self.methods)}) and style, over its runs on the "
                f"style's development scenes (scenes x seeds, sd with ddof 1): {lims}; {imps}; "
                f"{fixed} (a target, not derived); a style needs {self.min_scenes} development "
                "scenes")


RULE = Rule()


def outward(value: float, step: float, up: bool) -> float:
    """``value`` rounded to a multiple of ``step``: up for an upper bound, down for a lower
    one (a hair from a multiple counts as on it: floating point)."""
    q = value / step
    n = math.ceil(q - 1e-9) if up else math.floor(q + 1e-9)
    return round(n * step, 10)


@dataclass
class Stat:
    """Mean and sample sd of a quantity over ``runs`` runs on ``scenes`` scenes."""

    mean: float
    sd: float
    runs: int
    scenes: int


@dataclass
class Derived:
    """What :func:`derive` found: per (method, style) and metric the limits' statistics and
    bounds, per (improvement, style) the same, the scenes used and those left out."""

    limits: dict = field(default_factory=dict)  # (method, style) -> {metric: (Stat, bound)}
    # (method, over, metric, style) -> (Stat, bound)
    improvements: dict = field(default_factory=dict)
    scenes: dict = field(default_factory=dict)  # style -> development scenes
    seeds: list = field(default_factory=list)
    left_out: list = field(default_factory=list)  # AOIs that are not development scenes
    preset: str | None = None
    data_preset: str | None = None
    n_records: int = 0


def _stat(values: list[float], scenes: int) -> Stat:
    a = np.asarray(values, np.float64)
    return Stat(float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0, int(a.size), scenes)


def _metric(run, key: str) -> float | None:
    v = (run.metrics or {}).get(key)
    return float(v) if v is not None and math.isfinite(float(v)) else None


def development_runs(runs: list) -> tuple[list, list[str]]:
    """The runs on development scenes (:func:`bench.scene_sets.scene_set`) and the names of
    the other AOIs among ``runs``."""
    from bench.scene_sets import scene_set

    keep = [r for r in runs if scene_set(r.aoi) == "development"]
    return keep, sorted({r.aoi for r in runs} - {r.aoi for r in keep})


def derive(runs: list, preset: str | None = None, rule: Rule = RULE,
           source: str = "the records") -> Derived:
    """The bounds of ``rule`` from ``runs`` (:class:`bench.report.runs.Run`, successful
    records); one-line :class:`ThresholdError` when there is nothing to derive from or a style
    has too few development scenes. ``source`` names the records in errors."""
    from bench.report.runs import Selection
    from metrics.scenes import group_by_style

    dev, left_out = development_runs(runs)
    if not dev:
        raise ThresholdError(f"{source}: no run on a development scene (data seeds "
                             "bench/scene_sets.py DEVELOPMENT); found "
                             f"{', '.join(left_out) or 'none'}; bounds are derived on "
                             "development scenes only")
    sel = Selection(dev, preset)
    out = Derived(left_out=left_out, preset=sel.preset, n_records=len(sel.runs))
    presets = sorted({str((r.rec.get("data") or {}).get("synthetic_preset")) for r in sel.runs})
    if len(presets) > 1:
        raise ThresholdError(f"{source}: records of several data presets ({', '.join(presets)}); "
                             "derive from one")
    out.data_preset = None if presets == ["None"] else presets[0]
    out.seeds = sorted({r.seed for r in sel.runs})
    styles = group_by_style(sel.aois())
    for style, scenes in styles.items():
        out.scenes[style] = scenes
        for m in rule.methods:
            by = sel.by_aoi(m)
            have = [a for a in scenes if by.get(a)]
            if len(have) < rule.min_scenes:
                raise ThresholdError(
                    f"{source}: {m} has runs on {len(have)} development scene(s) of style "
                    f"{style} ({', '.join(have) or 'none'}); the rule needs {rule.min_scenes} "
                    "(a spread over one scene has no scene-to-scene part)")
            row = {}
            for metric, side in rule.limits:
                vals = [v for a in have for r in by[a] if (v := _metric(r, metric)) is not None]
                st = _stat(vals, len(have))
                bound = (st.mean + rule.k * st.sd) if side == "max" else (st.mean - rule.k * st.sd)
                bound = outward(bound, rule.steps[metric], side == "max")
                if metric.startswith("pag_"):
                    bound = min(100.0, max(0.0, bound))
                row[metric] = (st, bound)
            out.limits[(m, style)] = row
        for meth, over, metric in rule.improvements:
            rel, used = [], set()
            for a in scenes:
                for _, (b, c) in sel.pairs([over, meth], a):
                    vb, vc = _metric(b, metric), _metric(c, metric)
                    if vb is None or vc is None or vb == 0:
                        continue
                    rel.append(relative_improvement(metric, vb, vc))
                    used.add(a)
            if len(used) < rule.min_scenes:
                raise ThresholdError(
                    f"{source}: {meth} and {over} share runs on {len(used)} development "
                    f"scene(s) of style {style}; the rule needs {rule.min_scenes}")
            st = _stat(rel, len(used))
            out.improvements[(meth, over, metric, style)] = (
                st, outward(st.mean - rule.k * st.sd, rule.steps["relative"], False))
    return out


def _key(metric: str, side: str) -> str:
    return f"{metric.replace('.', '_')}_{side}"


def _num(v: float) -> str:
    """A TOML float (``0.75``, ``92.0``)."""
    return repr(float(round(v, 10)))


def to_toml(d: Derived, rule: Rule = RULE, command: str = "", source: str = "") -> str:
    """The thresholds file of ``d``: a header stating the rule, the records and the
    statistics behind each bound, then ``[select]``, one ``[[limit]]`` per method and style
    and one ``[[improvement]]`` per pair and style. Deterministic: the same records give the
    same bytes."""
    from bench.report.method_names import display_name

    lines = ["# Claim bounds derived from development-scene runs (bench/thresholds/derive.py):",
             "#", f"#   {command or 'python -m bench check --derive FILE --runs RUNS'}", "#"]
    lines += ["# " + s for s in _wrap(f"Rule: {rule.text()}.")]
    lines += ["#"] + ["# " + s for s in _wrap(
        f"Records: {d.n_records} run record(s) of development scenes"
        + (f" under {source}" if source else "") + f", method preset {d.preset}, "
        + (f"data preset {d.data_preset}, " if d.data_preset else "")
        + f"training seeds {', '.join(map(str, d.seeds))}; scenes: "
        + "; ".join(f"{s} ({', '.join(v)})" for s, v in d.scenes.items()) + "."
        + (f" Left out (not development scenes): {', '.join(d.left_out)}." if d.left_out
           else ""))]
    lines += ["#", f"#   {'style':<16}{'method':<18}{'runs':>5}{'scenes':>7}  "
              + "  ".join(f"{m + ' mean':>12}{'sd':>8}{'bound':>8}" for m, _ in rule.limits)]
    for (m, style), row in d.limits.items():
        st0 = next(iter(row.values()))[0]
        lines.append(f"#   {style:<16}{display_name(m):<18}{st0.runs:>5}{st0.scenes:>7}  "
                     + "  ".join(f"{st.mean:>12.4f}{st.sd:>8.4f}{b:>8g}"
                                 for st, b in row.values()))
    for (meth, over, metric, style), (st, b) in d.improvements.items():
        lines.append(f"#   {style:<16}{display_name(meth)} over {display_name(over)}, relative "
                     f"{metric} improvement: mean {st.mean:+.4f}, sd {st.sd:.4f} over {st.runs} "
                     f"paired runs -> min_relative {b:+g}")
    what = "claim bounds derived from development scenes of " + ", ".join(d.scenes)
    lines += ["", f"description = {json.dumps(what)}", "", "[select]"]
    if d.preset is not None:
        lines.append(f"preset = {json.dumps(d.preset)}")
    if d.data_preset is not None:
        lines.append(f"data_preset = {json.dumps(d.data_preset)}")
    for (m, style), row in d.limits.items():
        lines += ["", "[[limit]]", f"method = {json.dumps(m)}",
                  f"styles = [{json.dumps(style)}]"]
        lines += [f"{_key(metric, side)} = {_num(row[metric][1])}" for metric, side in rule.limits]
        lines += [f"{k} = {_num(v)}" for k, v in rule.fixed.items()]
    for (meth, over, metric, style), (_, b) in d.improvements.items():
        lines += ["", "[[improvement]]", f"method = {json.dumps(meth)}",
                  f"over = {json.dumps(over)}", f"metric = {json.dumps(metric)}",
                  f"styles = [{json.dumps(style)}]", f"min_relative = {_num(b)}"]
        if b > 0:
            lines.append("ci_excludes_zero = true")
    return "\n".join(lines) + "\n"


def _wrap(text: str, width: int = 96) -> list[str]:
    return textwrap.wrap(text, width)
