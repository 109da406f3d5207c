"""The "HLC gradient diagnostics" section: how hard each HLC term pushes the Gaussians, from the
records' ``method_info["hlc_gradients"]`` (written by ``hlcgs`` and its ablations,
:mod:`methods.hlcgs.gradient_diagnostics`).

Per method (its reference variant), AOI and recorded step (T_start, the middle of the HLC span,
the last step), the mean over seeds of: the share of Omega where DRC can act (U_dom rho_sigma >
0), the gradient norms of EOGS's loss and of the three weighted HLC terms eta lambda L, their
ratios (of the seed means), and the unweighted norms of L_dom, L_sec, L_far. A module whose
weighted norm is small next to EOGS's, or whose active share is small, cannot move the model
much: the reading behind an ablation row that shows no difference.
"""
from __future__ import annotations

import math

import numpy as np

from bench.report.runs import Run, Selection
from bench.report.method_names import display_name
from bench.report.tables import Col, Table

KEY = "hlc_gradients"
WEIGHTED = (("eogs", "‖∇ EOGS‖"), ("hlc_dom", "‖∇ η λ_dom L_dom‖"),
            ("hlc_sec", "‖∇ η λ_sec L_sec‖"), ("hlc_far", "‖∇ η λ_far L_far‖"))
RATIOS = (("hlc_dom", "hlc_sec", "dom / sec"), ("hlc_dom", "eogs", "dom / EOGS"),
          ("hlc_sec", "eogs", "sec / EOGS"))
UNWEIGHTED = (("L_dom", "L_dom"), ("L_sec", "L_sec"), ("L_far", "L_far"))


def _entries(run: Run) -> dict[int, dict]:
    """Step -> that step's entry of the run's ``hlc_gradients`` (empty without them)."""
    got = (run.rec.get("method_info") or {}).get(KEY) or {}
    return {int(e["step"]): e for e in got.get("steps", [])}


def _stats(values: list) -> tuple[float | None, float | None]:
    """Mean and sample std (ddof 1, None for one value) of the finite values."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return None, None
    a = np.asarray(v)
    return float(a.mean()), (float(a.std(ddof=1)) if a.size > 1 else None)


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _step_label(step: int, steps: list[int], t_start) -> str:
    if step == t_start:
        return f"{step} (T_start)"
    return f"{step} (last)" if step == steps[-1] else f"{step} (middle)"


def hlc_gradient_table(sel: Selection) -> list:
    groups = []  # (method, aoi, runs with entries)
    for m in sel.methods:
        for aoi, runs in sorted(sel.by_aoi(m, with_metrics=False).items()):
            runs = [r for r in runs if _entries(r)]
            if runs:
                groups.append((m, aoi, runs))
    if not groups:
        return ["HLC gradient diagnostics: omitted — no run record has "
                f"method_info.{KEY} (hlcgs and its ablations record them)"]
    cols = ([Col("Method", digits=None), Col("AOI", digits=None), Col("Step", digits=None),
             Col("Seeds", digits=0), Col("DRC active (% of Ω)", digits=1)]
            + [Col(label, "gradient norm", digits=4) for _, label in WEIGHTED]
            + [Col(label, "ratio", digits=2) for _, _, label in RATIOS]
            + [Col(label, "unweighted norm", digits=3) for _, label in UNWEIGHTED])
    rows, stds, blocks = [], [], []
    for m, aoi, runs in groups:
        blocks.append(len(rows))
        per_run = [_entries(r) for r in runs]
        steps = sorted(set.intersection(*[set(e) for e in per_run]))
        for step in steps:
            es = [e[step] for e in per_run]
            share = _stats([None if e.get("drc_active_share") is None
                            else 100.0 * e["drc_active_share"] for e in es])
            norm = {k: _stats([e["grad_norm"].get(k) for e in es])
                    for k in [k for k, _ in WEIGHTED] + [k for k, _ in UNWEIGHTED]}
            label = _step_label(step, steps, runs[0].config_value("hlc.t_start"))
            rows.append([display_name(m), aoi, label, len(es), share[0]]
                        + [norm[k][0] for k, _ in WEIGHTED]
                        + [_ratio(norm[a][0], norm[b][0]) for a, b, _ in RATIOS]
                        + [norm[k][0] for k, _ in UNWEIGHTED])
            stds.append([None] * 4 + [share[1]] + [norm[k][1] for k, _ in WEIGHTED]
                        + [None] * len(RATIOS) + [norm[k][1] for k, _ in UNWEIGHTED])
    t = Table.build("HLC gradient diagnostics", "hlc_gradients", cols, rows, stds,
                    blocks=blocks, wide=True)
    t.notes.append("Gradient norms: L2 over every Gaussian parameter the optimiser updates (means, "
                   "colour, opacity, scales, rotations), of one training step's loss terms, mean "
                   "± std over seeds; ratios are of the seed means. DRC active: the share of the "
                   "valid pixels Ω where U_dom ρ_σ > 0, the only pixels where L_dom (eq. 8) has "
                   "a gradient.")
    return [t]
