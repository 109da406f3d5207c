"""The "Convergence" section: accuracy against training step, from the records' curves.

A run made with ``bench run --curve-every N`` holds ``curve``: one point per N steps (and the last
step) with the DSM's MAE / RMSE / PAG as it stood then, the per-class bias and MAE (forest
included) and the relief slope (:func:`metrics.analyses.relief_slope`). The section averages the
points of one method's seeds on one AOI step by step (only the steps every seed has) and shows
them as a table (MAE at up to :data:`TABLE_POINTS` steps, then the last point's building bias,
ground bias and relief slope) and as a figure: MAE and per-class bias against step, one panel
column per AOI, one line per method.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.report.figures import save
from bench.report.items import Figure
from bench.report.method_names import display_name
from bench.report.runs import Selection
from bench.report.tables import Col, Table

TABLE_POINTS = 6
BIAS_CLASSES = ("ground", "building", "tree")


def _mean_curve(runs: list) -> dict | None:
    """Step -> mean of each scored value over the runs (seeds) that all hold that step."""
    curves = [r.rec.get("curve") for r in runs]
    curves = [c for c in curves if c]
    if not curves:
        return None
    steps = sorted(set.intersection(*[{int(p["step"]) for p in c} for c in curves]))
    if not steps:
        return None
    by_step = [{int(p["step"]): p for p in c} for c in curves]

    def mean(step, get):
        vals = [get(c[step]) for c in by_step]
        vals = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
        return float(np.mean(vals)) if vals else math.nan

    out = {"step": steps, "seeds": len(curves)}
    for key in ("mae", "rmse", "pag_2.5", "relief_slope", "train_s"):
        out[key] = [mean(s, lambda p, k=key: p.get(k)) for s in steps]
    for cls in BIAS_CLASSES:
        out[f"bias_{cls}"] = [mean(s, lambda p, c=cls: (p.get("class_bias") or {}).get(c))
                              for s in steps]
    return out


def curves(sel: Selection) -> dict[str, dict[str, dict]]:
    """AOI -> method -> mean curve, for every method and AOI with curves."""
    out: dict[str, dict[str, dict]] = {}
    for m in sel.methods:
        for aoi, runs in sel.by_aoi(m).items():
            c = _mean_curve(runs)
            if c is not None:
                out.setdefault(aoi, {})[m] = c
    return out


def _table_steps(steps: list[int]) -> list[int]:
    """At most TABLE_POINTS steps, evenly spread and always with the last one."""
    if len(steps) <= TABLE_POINTS:
        return steps
    idx = np.unique(np.round(np.linspace(0, len(steps) - 1, TABLE_POINTS)).astype(int))
    return [steps[i] for i in idx]


def convergence_section(sel: Selection) -> list:
    by_aoi = curves(sel)
    if not by_aoi:
        return ["Convergence: omitted — no run has an accuracy curve (bench run --curve-every N)"]
    out: list = []
    for aoi in sorted(by_aoi):
        methods = by_aoi[aoi]
        steps = _table_steps(sorted(set().union(*[c["step"] for c in methods.values()])))
        cols = ([Col("Method", digits=None), Col("Seeds", digits=0)]
                + [Col(f"{s}", group="MAE (m) at step", best="min") for s in steps]
                + [Col("building", group="final bias (m)"), Col("ground", group="final bias (m)"),
                   Col("relief slope")])
        rows = []
        for m, c in methods.items():
            at = dict(zip(c["step"], c["mae"]))
            rows.append([display_name(m), c["seeds"]] + [at.get(s) for s in steps]
                        + [c["bias_building"][-1], c["bias_ground"][-1], c["relief_slope"][-1]])
        t = Table.build(f"Convergence on {aoi} (preset {sel.preset})",
                        f"convergence_{aoi.lower()}", cols, rows)
        t.notes.append("DSM scored during training (reporting only), mean over seeds; bias = mean "
                       "signed error per class after registration, forest included; relief slope "
                       "= predicted against true height above ground on flat interior cells "
                       "(1 = full relief).")
        out.append(t)
    out.append(Figure("convergence", "MAE (top) and per-class bias (bottom) against training "
                      f"step, mean over seeds (preset {sel.preset})",
                      lambda path: draw_convergence(by_aoi, path)))
    return out


def draw_convergence(by_aoi: dict[str, dict[str, dict]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aois = sorted(by_aoi)
    fig, axes = plt.subplots(2, len(aois), figsize=(4.2 * len(aois), 6.4), squeeze=False,
                             sharex="col")
    styles = {"ground": ":", "building": "-", "tree": "--"}
    for j, aoi in enumerate(aois):
        top, bottom = axes[0, j], axes[1, j]
        for k, (m, c) in enumerate(sorted(by_aoi[aoi].items())):
            colour = f"C{k}"
            top.plot(c["step"], c["mae"], color=colour, label=display_name(m))
            for cls, ls in styles.items():
                vals = c[f"bias_{cls}"]
                if any(math.isfinite(v) for v in vals):
                    bottom.plot(c["step"], vals, color=colour, linestyle=ls,
                                label=f"{display_name(m)} {cls}")
        top.set_title(aoi)
        top.set_ylabel("MAE (m)")
        top.grid(alpha=0.3)
        top.legend(fontsize=7)
        bottom.axhline(0.0, color="k", linewidth=0.6)
        bottom.set_xlabel("step")
        bottom.set_ylabel("bias (m)")
        bottom.grid(alpha=0.3)
        bottom.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return save(fig, path)
