"""EOGS targets (issue 5): time split per training step, and the ``cpu`` preset's quality and
wall time on a built-in synthetic AOI against a flat plane at the median true altitude.

    python -m pytest benchmarks/bench_eogs.py --benchmark-only -s

Targets: MAE <= 1.5 m and >= 4x lower than the flat plane under the default protocol; train +
export <= 5 minutes on 2 cores (the preset is sized for about 2.5). Quality is reported, not
asserted. Environment: HLCBENCH_BENCH_AOI (default SYN_SUBURB; ``all`` for the three built-in
AOIs), HLCBENCH_BENCH_PRESET (synthetic data preset, default small), HLCBENCH_BENCH_METHOD
(default eogs), HLCBENCH_BENCH_FULL=1 adds the peak-memory check on the ``full`` data preset.
"""
from __future__ import annotations

import dataclasses
import os
import resource
import time

import numpy as np
import pytest
import torch

from methods.registry import get

torch.set_num_threads(2)

SPLIT = ("main_render", "sun_render", "random_view", "losses", "backward", "optimiser")
AOIS = ("SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE")


def _aois():
    name = os.environ.get("HLCBENCH_BENCH_AOI", "SYN_SUBURB")
    return list(AOIS) if name == "all" else [name]


def _scene(aoi, preset=None):
    from bench.synthetic import synthetic_scene

    return synthetic_scene(aoi, preset or os.environ.get("HLCBENCH_BENCH_PRESET", "small"), 0)


def _method_name():
    return os.environ.get("HLCBENCH_BENCH_METHOD", "eogs")


def test_step_time_split(benchmark):
    """Seconds per step of each part, with every stage on (sun shadows, random view)."""
    scene = _scene(_aois()[0])
    cls = get(_method_name())
    cfg = cls.default_config("cpu")
    cfg = dataclasses.replace(cfg, schedule=dataclasses.replace(
        cfg.schedule, shadow_start=0, consistency_start=0, altitude_variance_start=0))
    m = cls()
    m.setup(scene.for_training(), cfg, seed=0)
    steps = 10
    m.train_step(1)  # warm-up (native build / first-call costs)
    m.timings.clear()

    def run():
        for s in range(m.step + 1, m.step + 1 + steps):
            m.train_step(s)

    benchmark.pedantic(run, rounds=1, iterations=1)
    per_step = {k: m.timings.get(k, 0.0) / steps for k in SPLIT}
    total = sum(per_step.values())
    benchmark.extra_info.update({f"{k}_s": v for k, v in per_step.items()})
    print(f"\n{scene.name}: {len(m.model)} Gaussians, {len(m.cameras)} views of "
          f"{m.cameras[0].width} x {m.cameras[0].height} px; seconds per step "
          + ", ".join(f"{k} {v:.3f} ({100 * v / total:.0f} %)" for k, v in per_step.items())
          + f"; total {total:.3f}")
    assert all(v >= 0 for v in per_step.values()) and per_step["sun_render"] > 0


def _flat_plane(scene):
    from metrics.raster_io import Raster
    from rasterio.transform import Affine

    truth = scene.truth
    return Raster(np.full(truth.dsm.shape, np.float32(np.median(truth.dsm))),
                  Affine(*truth.transform[:6]), truth.crs)


@pytest.mark.parametrize("aoi", _aois())
def test_cpu_preset_quality_and_time(benchmark, aoi):
    from metrics.evaluate import evaluate
    from metrics.raster_io import Raster
    from rasterio.transform import Affine

    scene = _scene(aoi)
    cls = get(_method_name())
    out = {}

    def run():
        t0 = time.perf_counter()
        m = cls()
        m.setup(scene.for_training(), cls.default_config("cpu"), seed=0)
        for s in range(1, m.num_steps + 1):
            m.train_step(s)
        t1 = time.perf_counter()
        out["dsm"] = m.export_dsm(scene.grid)
        out["train_s"], out["export_s"] = t1 - t0, time.perf_counter() - t1
        out["info"] = m.info()

    benchmark.pedantic(run, rounds=1, iterations=1)
    pred = Raster(out["dsm"].elevation, Affine(*scene.grid.transform[:6]), scene.grid.crs)
    ev = evaluate(pred, scene.truth)
    flat = evaluate(_flat_plane(scene), scene.truth)
    mae, flat_mae = ev.metrics["mae"], flat.metrics["mae"]
    wall = out["train_s"] + out["export_s"]
    figures = {"mae_m": mae, "rmse_m": ev.metrics.get("rmse"), "flat_mae_m": flat_mae,
               "flat_over_mae": flat_mae / mae, "train_s": out["train_s"],
               "export_s": out["export_s"], "gaussians": out["info"]["gaussians"],
               "initial_gaussians": out["info"]["initial_gaussians"]}
    benchmark.extra_info.update(figures)
    steps = out["info"]["step"]
    split = {k: out["info"]["timings_s"].get(k, 0.0) for k in SPLIT}
    print(f"\n{aoi} ({_method_name()}, cpu preset, {steps} steps): MAE {mae:.3f} m "
          f"(target <= 1.5: {'met' if mae <= 1.5 else 'NOT met'}), flat plane {flat_mae:.3f} m, "
          f"ratio {flat_mae / mae:.2f}x (target >= 4: "
          f"{'met' if flat_mae / mae >= 4 else 'NOT met'}); train {out['train_s']:.1f} s + "
          f"export {out['export_s']:.2f} s (target <= 300 s: "
          f"{'met' if wall <= 300 else 'NOT met'}); Gaussians {out['info']['initial_gaussians']}"
          f" -> {out['info']['gaussians']}; split (s) "
          + ", ".join(f"{k} {v:.1f}" for k, v in split.items()))
    assert np.isfinite(out["dsm"].elevation).all()


@pytest.mark.skipif(os.environ.get("HLCBENCH_BENCH_FULL") != "1",
                    reason="set HLCBENCH_BENCH_FULL=1 (generates the full synthetic AOI)")
def test_full_preset_peak_memory(benchmark):
    """Peak resident memory of setup + steps with every stage on + export, ``full`` data."""
    scene = _scene(_aois()[0], "full")
    cls = get(_method_name())
    cfg = cls.default_config("cpu")
    cfg = dataclasses.replace(cfg, schedule=dataclasses.replace(
        cfg.schedule, shadow_start=0, consistency_start=0, altitude_variance_start=0))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20

    def run():
        m = cls()
        m.setup(scene.for_training(), cfg, seed=0)
        for s in range(1, 4):
            m.train_step(s)
        m.export_dsm(scene.grid)
        print(f"\n{scene.name} full: {len(m.model)} Gaussians, {len(m.cameras)} views of "
              f"{m.cameras[0].width} px")

    benchmark.pedantic(run, rounds=1, iterations=1)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    benchmark.extra_info.update(peak_rss_gib=peak, rss_before_gib=before)
    print(f"peak RSS {peak:.2f} GiB (process before the run {before:.2f} GiB; target <= 4)")
    assert peak <= 4.0
