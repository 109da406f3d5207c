"""HLC-GS cost targets (issue 6): an HLC-GS training step <= 1.15x an EOGS step on the same scene
and backend, measured as a ratio in one run (paper: 7.22 vs 7.81 minutes per scene), and the cost
of the height-layer statistics alone.

    python -m pytest benchmarks/bench_hlcgs.py --benchmark-only -s

Two step ratios: ``test_hlcgs_step_over_eogs_step_after_t_start`` (the target) trains EOGS to
HLC's T_start on the scene (cpu preset: 180 iterations), loads that state into an EOGS and an
HLC-GS model and times the next steps of both, interleaved: the regime in which HLC-GS pays for
its objective. ``test_hlcgs_step_over_eogs_step`` times steps from the initial model with every
stage on (a worst case of full contributor lists under HLCBENCH_BENCH_OPACITY).

Also: the native contributor_weights against the torch reference (forward + backward).

Environment: HLCBENCH_BENCH_AOI (default SYN_DOWNTOWN), HLCBENCH_BENCH_PRESET (synthetic data
preset, default small), HLCBENCH_BENCH_STEPS (timed steps per method, default 6),
HLCBENCH_BENCH_OPACITY (unset: the models as initialised; else every Gaussian's initial opacity,
the same for both). As initialised (cpu preset), no pixel reaches O(u) >= 0.5 in the timed steps,
so the HLC losses and their gradients are exactly zero there (everything is still computed);
e.g. HLCBENCH_BENCH_OPACITY=0.3 times steps with valid pixels and non-zero HLC gradients.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import contributor_weights, rasterize
from methods.hlcgs.objective import hlc_losses
from methods.layers.config import HLCConfig
from methods.layers.statistics import layer_statistics
from methods.registry import get

torch.set_num_threads(2)

TARGET_RATIO = 1.15


def _contributors(H, W, K, seed=0):
    """A view of H x W pixels with K contributors each: alpha in [0.05, 0.95], altitudes falling
    front to back with 1-6 m jumps (so several layers per pixel), float32."""
    g = torch.Generator().manual_seed(seed)
    alpha = torch.rand(H, W, K, generator=g) * 0.9 + 0.05
    T = torch.cumprod(torch.cat([torch.ones(H, W, 1), 1 - alpha[..., :-1]], -1), -1)
    jumps = (torch.rand(H, W, K, generator=g) < 0.25) * (1 + 5 * torch.rand(H, W, K, generator=g))
    h = 40.0 - torch.cumsum(torch.rand(H, W, K, generator=g) * 0.6 + jumps, -1)
    return alpha, alpha * T, h, torch.full((H, W), K, dtype=torch.int64)


@pytest.mark.parametrize("K", [16, 32])
def test_layer_statistics_forward_backward(benchmark, K):
    alpha, omega, h, count = _contributors(256, 256, K)
    omega.requires_grad_(True)
    h.requires_grad_(True)
    cfg = HLCConfig()

    def run():
        losses = hlc_losses(layer_statistics(alpha, omega, h, count, 0.5, cfg), cfg)
        losses.total.backward()

    benchmark.pedantic(run, rounds=5, iterations=1, warmup_rounds=1)


@pytest.mark.parametrize("backend", ["cpu", "torch"])
def test_contributor_weights_forward_backward(benchmark, backend):
    """contributor_weights forward + backward (omega and h carry the loss, as in HLC-GS) on a
    184 x 184 view with K = 64 listed contributors per pixel: the native op against the torch
    reference."""
    W = H = 184
    m, c, o, f, alt = random_scene(W, H, 40000, channels=1, radius=(4.0, 14.0),
                                   opacity=(0.02, 0.3), seed=0)
    contrib = rasterize(m, c, o, f, alt, W, H, num_contributors=64, backend="cpu").contributors
    ins = [t.clone().requires_grad_(True) for t in (m, c, o, alt)]
    benchmark.extra_info["listed"] = int((contrib >= 0).sum())

    def run():
        _, _, omega, h = contributor_weights(contrib, *ins, backend=backend)
        (omega.sum() + 1e-3 * (omega * h).sum()).backward()

    benchmark.pedantic(run, rounds=5, iterations=1, warmup_rounds=1)


def _method(name, scene):
    cls = get(name)
    cfg = cls.default_config("cpu")
    # Time the regime in which every stage runs (sun shadows, random views and, for HLC-GS, the
    # HLC objective from step 1).
    cfg = dataclasses.replace(cfg, schedule=dataclasses.replace(cfg.schedule, shadow_start=0,
                                                                 consistency_start=0))
    if hasattr(cfg, "hlc"):
        cfg = dataclasses.replace(cfg, hlc=dataclasses.replace(cfg.hlc, t_start=1))
    m = cls()
    m.setup(scene, cfg, seed=0)
    opacity = os.environ.get("HLCBENCH_BENCH_OPACITY")
    if opacity:  # same initial opacity for both methods
        p = float(opacity)
        with torch.no_grad():
            m.model.params["opacity_logit"].fill_(math.log(p / (1.0 - p)))
    return m


def _interleaved(models: dict, first_step: int, steps: int) -> dict[str, float]:
    """Seconds per step of each model over ``steps`` steps after two warm-up steps, interleaved
    so that both see the same machine load."""
    times = dict.fromkeys(models, 0.0)
    for step in range(first_step, first_step + steps + 2):
        for name, m in models.items():
            t0 = time.perf_counter()
            m.train_step(step)
            if step >= first_step + 2:
                times[name] += time.perf_counter() - t0
    return {name: t / steps for name, t in times.items()}


def test_hlcgs_step_over_eogs_step_after_t_start(benchmark):
    from bench.synthetic import synthetic_scene

    scene = synthetic_scene(os.environ.get("HLCBENCH_BENCH_AOI", "SYN_DOWNTOWN"),
                            os.environ.get("HLCBENCH_BENCH_PRESET", "small"), 0)
    steps = int(os.environ.get("HLCBENCH_BENCH_STEPS", "10"))
    hlc_cls, eogs_cls = get("hlcgs"), get("eogs")
    hcfg = hlc_cls.default_config("cpu")
    t_start = hcfg.hlc.t_start
    warm = eogs_cls()
    warm.setup(scene, eogs_cls.default_config("cpu"), seed=0)
    for step in range(1, t_start):
        warm.train_step(step)
    state = warm.state_dict()
    models = {"eogs": eogs_cls(), "hlcgs": hlc_cls()}
    models["eogs"].setup(scene, eogs_cls.default_config("cpu"), seed=0)
    models["hlcgs"].setup(scene, hcfg, seed=0)
    for m in models.values():
        m.load_state_dict(state)
    per_step = {}

    def run():
        per_step.update(_interleaved(models, t_start, steps))

    benchmark.pedantic(run, rounds=1, iterations=1)
    h = models["hlcgs"]
    ratio = per_step["hlcgs"] / per_step["eogs"]
    stats = h.info().get("hlc_stats", {})
    benchmark.extra_info.update(eogs_step_s=per_step["eogs"], hlcgs_step_s=per_step["hlcgs"],
                                ratio=ratio, first_step=t_start, gaussians=len(h.model),
                                view=f"{h.cameras[0].width}x{h.cameras[0].height}",
                                contributors=h.config.hlc.contributors, hlc_stats=stats)
    print(f"\nfrom T_start = {t_start}: EOGS {per_step['eogs']:.3f} s/step, HLC-GS "
          f"{per_step['hlcgs']:.3f} s/step, ratio {ratio:.3f} (target <= {TARGET_RATIO}); "
          f"{len(h.model)} Gaussians, valid-pixel share {stats.get('valid_share', float('nan')):.3f}, "
          f"listed opacity share {stats.get('listed_opacity_share', float('nan')):.3f}")
    assert stats.get("steps", 0) >= steps  # HLC was on in every timed step
    assert ratio <= TARGET_RATIO


def test_hlcgs_step_over_eogs_step(benchmark):
    from bench.synthetic import synthetic_scene

    scene = synthetic_scene(os.environ.get("HLCBENCH_BENCH_AOI", "SYN_DOWNTOWN"),
                            os.environ.get("HLCBENCH_BENCH_PRESET", "small"), 0)
    steps = int(os.environ.get("HLCBENCH_BENCH_STEPS", "6"))
    eogs, hlcgs = _method("eogs", scene), _method("hlcgs", scene)
    per_step = {}

    def run():
        per_step.update(_interleaved({"eogs": eogs, "hlcgs": hlcgs}, 1, steps))

    benchmark.pedantic(run, rounds=1, iterations=1)
    ratio = per_step["hlcgs"] / per_step["eogs"]
    benchmark.extra_info.update(eogs_step_s=per_step["eogs"], hlcgs_step_s=per_step["hlcgs"],
                                ratio=ratio, gaussians=len(eogs.model),
                                view=f"{eogs.cameras[0].width}x{eogs.cameras[0].height}",
                                contributors=hlcgs.config.hlc.contributors,
                                hlc_stats=hlcgs.info().get("hlc_stats"))
    print(f"\nEOGS {per_step['eogs']:.3f} s/step, HLC-GS {per_step['hlcgs']:.3f} s/step, "
          f"ratio {ratio:.3f} (target <= {TARGET_RATIO}); HLC valid-pixel share "
          f"{hlcgs.info().get('hlc_stats', {}).get('valid_share', float('nan')):.3f}")
    assert ratio <= TARGET_RATIO
