"""Backbone targets (issue 13): `eogs` with the `cpu` preset on the built-in AOIs over seeds, and
the convergence study with the `paper` preset, through `bench run` with accuracy curves.

    python -m pytest benchmarks/bench_backbone.py --benchmark-only -s -k cpu      # ~10 min
    python -m pytest benchmarks/bench_backbone.py --benchmark-only -s -k paper    # hours on a CPU
    python -m pytest benchmarks/bench_backbone.py --benchmark-only -s -k full     # ~45 min

The `full` study is the real-scale check (issue 31): `eogs`, `cpu` preset, `full` data (256 m
tiles, 13 training views of 846 px) on SYN_DOWNTOWN and SYN_HILLSIDE, seed 0; target MAE
within 1.3x of the `small` value and <= 20 min per job on 2 cores.

Targets (cpu preset, `small` data, mean over seeds 0-2, forest masked): MAE <= 1.5 m on each
AOI, building bias within +-1.5 m, <= 4 minutes per AOI on 2 cores. Quality and time are
reported (and written to benchmarks/results/), not asserted: the machine is shared and noisy.
Environment: HLCBENCH_BENCH_AOIS (comma-separated; default the three built-in AOIs),
HLCBENCH_BENCH_SEEDS (default 0,1,2), HLCBENCH_BENCH_OUT (run folder; default a temporary
one, so nothing is reused), HLCBENCH_BENCH_CURVE (curve interval; cpu 100, paper 250).
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from bench import records
from bench.cli import main

RESULTS = Path(__file__).resolve().parent / "results"
AOIS = ("SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE")


def _aois() -> list[str]:
    raw = os.environ.get("HLCBENCH_BENCH_AOIS", "")
    return [a for a in raw.split(",") if a] or list(AOIS)


def _run(preset: str, curve_every: int, seeds: str, data_preset: str = "small",
         aois: list[str] | None = None) -> Path:
    out = Path(os.environ.get("HLCBENCH_BENCH_OUT") or tempfile.mkdtemp(prefix="bench-backbone-"))
    code = main(["run", "--methods", "eogs", "--aois", ",".join(aois or _aois()),
                 "--preset", preset, "--data-preset", data_preset, "--seeds", seeds,
                 "--curve-every", str(curve_every), "--threads", "2", "--out", str(out)])
    assert code == 0, f"bench run failed (records in {out})"
    return out


def _summary(out: Path, preset: str) -> dict:
    """Per AOI: mean and sd over seeds of MAE / PAG_2.5 / building and ground bias, wall time,
    and the mean curve (step, MAE, building bias, relief slope)."""
    rows: dict[str, list[dict]] = {}
    for lr in records.load_records(out):
        rec = lr.record
        if rec.get("status") == "ok" and rec.get("preset") == preset and rec["method"] == "eogs":
            rows.setdefault(rec["aoi"], []).append(rec)
    summary = {}
    for aoi, recs in sorted(rows.items()):
        bias = [{r["class"]: r["bias"] for r in rec["class_breakdown"]} for rec in recs]

        def stat(vals):
            vals = np.asarray(vals, float)
            return [float(vals.mean()), float(vals.std(ddof=1)) if len(vals) > 1 else 0.0]
        curve = {}
        for rec in recs:
            for p in rec.get("curve") or []:
                curve.setdefault(p["step"], []).append(p)
        summary[aoi] = {
            "seeds": sorted(rec["seed"] for rec in recs),
            "mae": stat([rec["metrics"]["mae"] for rec in recs]),
            "pag_2.5": stat([rec["metrics"]["pag_2.5"] for rec in recs]),
            "building_bias": stat([b.get("building", np.nan) for b in bias]),
            "ground_bias": stat([b.get("ground", np.nan) for b in bias]),
            "train_plus_export_s": stat([rec["times_s"]["train"] + rec["times_s"]["export"]
                                         for rec in recs]),
            "gaussians": stat([rec["method_info"]["gaussians"] for rec in recs]),
            "initial_gaussians": stat([rec["method_info"]["initial_gaussians"] for rec in recs]),
            "phase_s": {k: stat([rec["method_info"]["timings_s"][k] for rec in recs])
                        for k in recs[0]["method_info"].get("timings_s", {})},
            "torch_threads": (recs[0].get("environment") or {}).get("torch_threads"),
            "curve": [{"step": s, "mae": float(np.mean([p["mae"] for p in ps])),
                       "building_bias": float(np.mean([p["class_bias"].get("building", np.nan)
                                                       for p in ps])),
                       "relief_slope": float(np.mean([p["relief_slope"] for p in ps])),
                       "gaussians": float(np.mean([p["gaussians"] for p in ps])),
                       "train_s": float(np.mean([p["train_s"] for p in ps]))}
                      for s, ps in sorted(curve.items()) if len(ps) == len(recs)]}
    return summary


def _report(summary: dict, name: str, targets: bool) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(summary, indent=1) + "\n")
    for aoi, s in summary.items():
        mae, bias, wall = s["mae"], s["building_bias"], s["train_plus_export_s"]
        line = (f"{aoi}: MAE {mae[0]:.3f} +- {mae[1]:.3f} m, building bias {bias[0]:+.2f} +- "
                f"{bias[1]:.2f} m, {wall[0]:.0f} s per run, seeds {s['seeds']}")
        if targets:
            line += (f" | MAE <= 1.5: {'met' if mae[0] <= 1.5 else 'NOT met'}; |bias| <= 1.5: "
                     f"{'met' if abs(bias[0]) <= 1.5 else 'NOT met'}; <= 240 s: "
                     f"{'met' if wall[0] <= 240 else 'NOT met'}")
        print(line)


def _study(benchmark, preset: str, curve_every: int, seeds: str, name: str, targets: bool,
           data_preset: str = "small", aois: list[str] | None = None):
    out = {}
    benchmark.pedantic(lambda: out.setdefault("dir", _run(
        preset, int(os.environ.get("HLCBENCH_BENCH_CURVE", curve_every)),
        os.environ.get("HLCBENCH_BENCH_SEEDS", seeds), data_preset, aois)),
        rounds=1, iterations=1)
    summary = _summary(out["dir"], preset)
    _report(summary, name, targets=targets)
    assert set(summary) == set(aois or _aois())


def test_cpu_preset_over_seeds(benchmark):
    _study(benchmark, "cpu", 100, "0,1,2", "backbone_cpu", targets=True)


def test_paper_preset_convergence(benchmark):
    _study(benchmark, "paper", 250, "0", "convergence_paper_builtin", targets=False)


def test_cpu_preset_full_data(benchmark):
    """Real scale: the `full` data preset (256 m tiles), SYN_DOWNTOWN and SYN_HILLSIDE, seed 0."""
    _study(benchmark, "cpu", 100, "0", "backbone_full", targets=False, data_preset="full",
           aois=["SYN_DOWNTOWN", "SYN_HILLSIDE"])
