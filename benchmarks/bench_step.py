"""Training-step speed (issue 24): the whole EOGS step at a built-in `small` AOI and at a real-size
scene, the native projection against the PyTorch one in one process, and the slowdown beside one
busy process under two OpenMP wait policies.

    python -m pytest benchmarks/bench_step.py --benchmark-only -s

* ``test_step_native_vs_torch_projection``: seconds per step (every stage on: sun render, random
  view, altitude variance) with the native projection (csrc/raster_cpu_project.cpp) and with the
  PyTorch projection, the two interleaved in rounds from the same initial model; the rasterizer
  is the native CPU one in both. Scenes: the built-in `small` SYN_DOWNTOWN, and a real-size one:
  ``HLCBENCH_BENCH_REAL=ROOT:AOI`` (an AOI of a user's data root, e.g. the imported Pléiades
  triplet of docs/data.md), else the built-in `full` SYN_DOWNTOWN (256 m, generated on first use,
  several minutes). Results are float-tolerance equal, not bit-identical (the native projection
  rounds differently; tests/test_raster_cpu.py compares the two).
* ``test_slowdown_beside_a_busy_process``: a child process times steps alone, then beside a
  one-thread busy loop it starts itself, then alone again; with libgomp's own spin count
  (300,000) and with the project's (methods/machine.py, 1,000), the busy loop at normal priority
  and at ``nice 19``. The target is a slowdown <= 2x beside one busy process (ideal on 2 cores:
  1.5x; beside a niced one: 1x).

Environment: HLCBENCH_BENCH_STEPS (timed steps per round, default 4), HLCBENCH_BENCH_ROUNDS
(default 3), HLCBENCH_BENCH_REAL (see above). Figures go to benchmarks/results/step_speed.json.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import methods  # noqa: F401  (sets the OpenMP wait policy before torch loads)
import torch

import methods.eogs.method as eogs_method
from methods.eogs.rasterizer import project_gaussians
from methods.registry import get

RESULTS = Path(__file__).resolve().parent / "results" / "step_speed.json"
ROOT = Path(__file__).resolve().parents[1]


def _steps() -> int:
    return int(os.environ.get("HLCBENCH_BENCH_STEPS", "4"))


def _rounds() -> int:
    return int(os.environ.get("HLCBENCH_BENCH_ROUNDS", "3"))


def _record(key: str, value: dict) -> None:
    from metrics.raster_io import atomic_write_text

    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    data[key] = value
    atomic_write_text(RESULTS, json.dumps(data, indent=1, sort_keys=True) + "\n")


def _all_stages(cfg):
    return dataclasses.replace(cfg, schedule=dataclasses.replace(
        cfg.schedule, shadow_start=0, consistency_start=0, altitude_variance_start=0))


def _scene(which: str):
    from bench.synthetic import synthetic_scene

    if which == "small":
        return synthetic_scene("SYN_DOWNTOWN", "small", 0)
    real = os.environ.get("HLCBENCH_BENCH_REAL")
    if real:
        from bench.dataset import read_aoi

        root, aoi = real.rsplit(":", 1)
        return read_aoi(root, aoi)
    return synthetic_scene("SYN_DOWNTOWN", "full", 0)


def _time_steps(method, n: int, projection: str) -> float:
    """Seconds per step of ``n`` steps of ``method`` with the projection backend given."""
    original = eogs_method.project_gaussians

    def forced(*args, **kwargs):  # the method passes its config's backend: override it
        return project_gaussians(*args, **{**kwargs, "backend": projection})

    eogs_method.project_gaussians = forced
    try:
        t0 = time.perf_counter()
        for s in range(method.step + 1, method.step + 1 + n):
            method.train_step(s)
        return (time.perf_counter() - t0) / n
    finally:
        eogs_method.project_gaussians = original


def _compare(which: str) -> dict:
    torch.set_num_threads(2)
    scene = _scene(which)
    cls = get("eogs")
    cfg = _all_stages(cls.default_config("cpu"))
    models = {}
    for projection in ("cpu", "torch"):
        m = cls()
        m.setup(scene.for_training(), cfg, seed=0)
        _time_steps(m, 1, projection)  # warm-up: native build, first-call costs
        models[projection] = m
    times = {"cpu": [], "torch": []}
    for _ in range(_rounds()):  # interleaved: both see the same machine state
        for projection, m in models.items():
            times[projection].append(_time_steps(m, _steps(), projection))
    m = models["cpu"]
    out = {"scene": scene.name, "gaussians": m.n_initial,
           "views": [(c.width, c.height) for c in m.cameras],
           "native_s_per_step": times["cpu"], "torch_s_per_step": times["torch"],
           "speedup": sum(times["torch"]) / sum(times["cpu"]), "threads": 2,
           "steps_per_round": _steps()}
    print(f"\n{which} ({scene.name}, {m.n_initial} Gaussians, views "
          f"{out['views'][0][0]} x {out['views'][0][1]}): native projection "
          + ", ".join(f"{t:.3f}" for t in times["cpu"]) + " s/step; torch projection "
          + ", ".join(f"{t:.3f}" for t in times["torch"]) + f" s/step: {out['speedup']:.2f}x")
    return out


def test_step_native_vs_torch_projection_small(benchmark):
    out = {}
    benchmark.pedantic(lambda: out.update(_compare("small")), rounds=1, iterations=1)
    _record("projection_small", out)
    assert out["speedup"] > 0


def test_step_native_vs_torch_projection_real_size(benchmark):
    out = {}
    benchmark.pedantic(lambda: out.update(_compare("real")), rounds=1, iterations=1)
    _record("projection_real_size", out)
    assert out["speedup"] > 0


CHILD = textwrap.dedent("""
    import dataclasses, json, subprocess, sys, time
    import methods, torch
    from methods.registry import get
    from bench.synthetic import synthetic_scene
    torch.set_num_threads(2)
    scene = synthetic_scene("SYN_DOWNTOWN", "small", 0)
    cls = get("eogs")
    cfg = cls.default_config("cpu")
    cfg = dataclasses.replace(cfg, schedule=dataclasses.replace(
        cfg.schedule, shadow_start=0, consistency_start=0, altitude_variance_start=0))

    def run(n):
        m = cls()
        m.setup(scene.for_training(), cfg, seed=0)
        m.train_step(1)
        t0 = time.perf_counter()
        for s in range(2, 2 + n):
            m.train_step(s)
        return (time.perf_counter() - t0) / n

    n, niced = int(sys.argv[1]), sys.argv[2] == "niced"
    alone = run(n)
    busy = subprocess.Popen((["nice", "-n", "19"] if niced else [])
                            + [sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        beside = run(n)
    finally:
        busy.kill()
    again = run(n)
    print(json.dumps({"alone": alone, "beside": beside, "alone_again": again,
                      "slowdown": 2 * beside / (alone + again)}))
""")


def _child(spincount: str | None, steps: int, niced: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    if spincount is not None:
        env["GOMP_SPINCOUNT"] = spincount
    r = subprocess.run([sys.executable, "-c", CHILD, str(steps), "niced" if niced else "plain"],
                       cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_slowdown_beside_a_busy_process(benchmark):
    from methods.machine import OPENMP_SPINCOUNT

    steps = max(10, 3 * _steps())
    out = {}

    def run():
        for niced in (False, True):
            tail = "_beside_niced" if niced else ""
            out[f"libgomp_default_300000{tail}"] = _child("300000", steps, niced)
            out[f"project_{OPENMP_SPINCOUNT}{tail}"] = _child(None, steps, niced)

    benchmark.pedantic(run, rounds=1, iterations=1)
    out["steps"] = steps
    _record("slowdown_beside_busy", out)
    for key, v in out.items():
        if isinstance(v, dict):
            print(f"\n{key}: alone {v['alone']:.3f} s/step, beside a busy loop {v['beside']:.3f}, "
                  f"alone again {v['alone_again']:.3f}: slowdown {v['slowdown']:.2f}x "
                  f"(target <= 2)")
    assert all(v["slowdown"] > 0 for v in out.values() if isinstance(v, dict))
