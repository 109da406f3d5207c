"""HLC-GS cost targets (issue 14): an HLC-GS training step <= 1.10x an EOGS step on the same scene
and backend, measured as a ratio in one run (paper: 7.22 vs 7.81 minutes per scene), and the cost
of the height-layer statistics alone, and the contributor count K's trade-off between step
cost and the share of opacity the contributor lists hold.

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
import json
import math
import os
import time
from pathlib import Path

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import contributor_weights, rasterize
from methods.hlcgs.objective import hlc_losses
from methods.layers.config import HLCConfig
from methods.layers.statistics import layer_statistics
from methods.registry import get

torch.set_num_threads(2)

TARGET_RATIO = 1.10  # issue 14 (was 1.15)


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


def _t_start_models(contributors: int | None = None) -> tuple[dict, int]:
    """EOGS trained to HLC's T_start on the scene, its state loaded into an EOGS and an HLC-GS
    model (``contributors``: HLC-GS's K, default the config's)."""
    from bench.synthetic import synthetic_scene

    key = (os.environ.get("HLCBENCH_BENCH_AOI", "SYN_DOWNTOWN"),
           os.environ.get("HLCBENCH_BENCH_PRESET", "small"))
    scene = synthetic_scene(*key, 0)
    hlc_cls, eogs_cls = get("hlcgs"), get("eogs")
    hcfg = hlc_cls.default_config("cpu")
    if contributors is not None:
        hcfg = dataclasses.replace(hcfg, hlc=dataclasses.replace(hcfg.hlc,
                                                                 contributors=contributors))
    t_start = hcfg.hlc.t_start
    state = _T_START_STATE.get(key)
    if state is None:
        warm = eogs_cls()
        warm.setup(scene, eogs_cls.default_config("cpu"), seed=0)
        for step in range(1, t_start):
            warm.train_step(step)
        state = _T_START_STATE[key] = warm.state_dict()
    models = {"eogs": eogs_cls(), "hlcgs": hlc_cls()}
    # the gradient diagnostics (4 extra backward passes at T_start, mid-run and the end) are
    # instrumentation, not the method's step: off here, their cost is timed on its own
    models["hlcgs"].gradient_diagnostics = False
    models["eogs"].setup(scene, eogs_cls.default_config("cpu"), seed=0)
    models["hlcgs"].setup(scene, hcfg, seed=0)
    for m in models.values():
        m.load_state_dict(state)
    return models, t_start


_T_START_STATE: dict = {}  # the EOGS state at T_start, shared by the benchmarks of one session


def test_hlcgs_step_over_eogs_step_after_t_start(benchmark):
    steps = int(os.environ.get("HLCBENCH_BENCH_STEPS", "10"))
    models, t_start = _t_start_models()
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


@pytest.mark.parametrize("K", [8, 16, 32, 64, 128])
def test_contributor_count_trade_off(benchmark, K):
    """Cost against fidelity of the contributor lists: for K listed contributors per pixel, the
    HLC-GS / EOGS step ratio from T_start and the share of each pixel's accumulated opacity the
    lists hold (``listed_opacity_share``; what the layer statistics see). Appends one row per K to
    benchmarks/results/hlcgs_contributors.json."""
    steps = int(os.environ.get("HLCBENCH_BENCH_STEPS", "10"))
    models, t_start = _t_start_models(K)
    per_step = {}
    benchmark.pedantic(lambda: per_step.update(_interleaved(models, t_start, steps)),
                       rounds=1, iterations=1)
    stats = models["hlcgs"].info().get("hlc_stats", {})
    row = {"K": K, "ratio": per_step["hlcgs"] / per_step["eogs"],
           "eogs_step_s": per_step["eogs"], "hlcgs_step_s": per_step["hlcgs"],
           "listed_opacity_share": stats.get("listed_opacity_share"),
           "valid_share": stats.get("valid_share"), "first_step": t_start,
           "aoi": os.environ.get("HLCBENCH_BENCH_AOI", "SYN_DOWNTOWN")}
    benchmark.extra_info.update(row)
    results = Path(__file__).resolve().parent / "results" / "hlcgs_contributors.json"
    results.parent.mkdir(exist_ok=True)
    rows = [r for r in (json.loads(results.read_text()) if results.exists() else [])
            if r["K"] != K or r["aoi"] != row["aoi"]]
    from metrics.raster_io import atomic_write_text

    atomic_write_text(results, json.dumps(sorted(rows + [row], key=lambda r: (r["aoi"], r["K"])),
                                          indent=1))
    print(f"\nK = {K}: ratio {row['ratio']:.3f}, listed opacity share "
          f"{row['listed_opacity_share']:.3f}, valid-pixel share {row['valid_share']:.3f}")
    assert stats.get("steps", 0) >= steps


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
