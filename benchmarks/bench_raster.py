"""Rasterizer targets (issue 3), forward + backward, 3-channel features, radii 2-4 px, 2 threads:

* cpu backend: 128 x 128 / 10k <= 8 ms, 256 x 256 / 40k <= 35 ms, 512 x 512 / 150k <= 120 ms
  (median); stretch: half the prototype's 6.6 / 30 / 113 ms;
* >= 10x faster than the torch backend on the same inputs, measured in one run;
* peak memory at 512 x 512 / 150k within 100 MB of the process baseline.

    python -m pytest benchmarks/bench_raster.py --benchmark-only -s

Each benchmark's extra_info holds the contributing (Gaussian, pixel) pairs, pairs per second and
the native phase split (binning / forward tiles / backward, ms, last round). With
HLCBENCH_RASTER_PROTOTYPE pointing at the measured prototype (default: shared/prototypes/rasterizer
in the repository, where a checkout has one; skipped when absent) it is timed on the same inputs
too, so the ratio holds on a loaded machine.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from methods.eogs.raster_torch import random_scene
from methods.eogs.rasterizer import rasterize
from methods.native import build as native_build

torch.set_num_threads(2)

SIZES = [(128, 10_000, 8.0), (256, 40_000, 35.0), (512, 150_000, 120.0)]
IDS = [f"{s}px-{n // 1000}k" for s, n, _ in SIZES]
PROTOTYPE_MS = {128: 6.6, 256: 30.0, 512: 113.0}


@pytest.fixture(scope="module", autouse=True)
def native():
    native_build.load_cpu()


def _scene(size, n):
    m, c, o, f, alt = random_scene(size, size, n, channels=3, radius=(2.0, 4.0), seed=0)
    ins = [t.clone().requires_grad_(True) for t in (m, c, o, f)]
    g = torch.Generator().manual_seed(1)
    gf, go = torch.rand(size, size, 3, generator=g), torch.rand(size, size, generator=g)
    return ins, alt, gf, go


def _step(ins, alt, gf, go, size, backend):
    for t in ins:
        t.grad = None
    r = rasterize(*ins, alt, size, size, backend=backend)
    torch.autograd.backward([r.features, r.opacity], [gf, go])
    return r


def _median_ms(fn, rounds):
    fn()
    ts = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


@pytest.mark.parametrize("size, n, target_ms", SIZES, ids=IDS)
def test_cpu_forward_backward(benchmark, size, n, target_ms):
    ins, alt, gf, go = _scene(size, n)
    r = _step(ins, alt, gf, go, size, "cpu")
    pairs = int(r.pairs)
    benchmark.pedantic(_step, args=(ins, alt, gf, go, size, "cpu"), rounds=max(10, 400_000 // n),
                       warmup_rounds=2, iterations=1)
    med = benchmark.stats.stats.median
    phases = torch.ops.hlc_raster.phase_ms().tolist()
    benchmark.extra_info.update({
        "pairs": pairs, "pairs_per_s": pairs / med, "median_ms": 1e3 * med,
        "target_ms": target_ms, "prototype_ms": PROTOTYPE_MS[size],
        "bin_ms": phases[0], "forward_tiles_ms": phases[1], "backward_ms": phases[2],
        "threads": torch.get_num_threads()})
    print(f"\ncpu {size}x{size}/{n}: median {1e3 * med:.2f} ms (target {target_ms}), "
          f"{pairs / med / 1e6:.1f} M pairs/s, bin/fwd/bwd {phases[0]:.2f}/{phases[1]:.2f}/"
          f"{phases[2]:.2f} ms")
    assert 1e3 * med <= target_ms


@pytest.mark.parametrize("size, n, target_ms", SIZES, ids=IDS)
def test_cpu_at_least_10x_faster_than_torch(benchmark, size, n, target_ms):
    ins, alt, gf, go = _scene(size, n)
    cpu_ms = _median_ms(lambda: _step(ins, alt, gf, go, size, "cpu"), rounds=10)
    benchmark.pedantic(_step, args=(ins, alt, gf, go, size, "torch"), rounds=3, iterations=1)
    torch_ms = 1e3 * benchmark.stats.stats.median
    benchmark.extra_info.update({"cpu_ms": cpu_ms, "torch_ms": torch_ms,
                                 "speedup": torch_ms / cpu_ms})
    print(f"\n{size}x{size}/{n}: torch {torch_ms:.1f} ms, cpu {cpu_ms:.2f} ms, "
          f"speedup {torch_ms / cpu_ms:.1f}x")
    assert torch_ms / cpu_ms >= 10.0


def _status_kb(key: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


_MEMORY_PROBE = """
import sys, torch
from pathlib import Path
sys.path.insert(0, {root!r})
torch.set_num_threads(2)
from benchmarks.bench_raster import _scene, _status_kb, _step
from methods.native import build as native_build
native_build.load_cpu()
ins, alt, gf, go = _scene(512, 150_000)
Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS
base = _status_kb("VmRSS")
for _ in range(3):
    _step(ins, alt, gf, go, 512, "cpu")
print((_status_kb("VmHWM") - base) / 1024)
"""


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(),
                    reason="needs Linux /proc/self/clear_refs to reset the peak RSS")
def test_cpu_peak_memory_512(benchmark):
    """Peak RSS of three forward + backward calls (the first one included) over the RSS with
    the inputs allocated and the extension loaded, in a fresh process (memory that earlier
    benchmarks freed would otherwise hide the growth)."""
    root = str(Path(__file__).resolve().parents[1])

    def probe():
        out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE.format(root=root)],
                             capture_output=True, text=True, cwd=root)
        assert out.returncode == 0, out.stderr
        return float(out.stdout.split()[-1])

    extra_mb = benchmark.pedantic(probe, rounds=1, iterations=1)
    benchmark.extra_info["peak_over_baseline_mb"] = extra_mb
    print(f"\npeak memory over baseline at 512x512/150k: {extra_mb:.1f} MB")
    assert extra_mb <= 100.0


REPO = Path(__file__).resolve().parents[1]
PROTO_DIR = Path(os.environ.get("HLCBENCH_RASTER_PROTOTYPE")
                 or REPO / "shared" / "prototypes" / "rasterizer")


@pytest.fixture(scope="module")
def prototype():
    if not (PROTO_DIR / "rast_cpu.cpp").is_file():
        pytest.skip(f"prototype not found in {PROTO_DIR} (set HLCBENCH_RASTER_PROTOTYPE)")
    from torch.utils import cpp_extension
    build = native_build.cache_root() / "rast_light_prototype"
    build.mkdir(parents=True, exist_ok=True)
    cpp_extension.load(name="rast_light", sources=[str(PROTO_DIR / "rast_cpu.cpp")],
                       extra_cflags=["-O3", "-fopenmp"], extra_ldflags=["-fopenmp"],
                       build_directory=str(build), is_python_module=False)
    sys.path.insert(0, str(PROTO_DIR))
    try:
        import reference
    finally:
        sys.path.remove(str(PROTO_DIR))
    return reference


@pytest.mark.parametrize("size, n, target_ms", SIZES, ids=IDS)
def test_prototype_same_inputs(benchmark, prototype, size, n, target_ms):
    """The prototype's forward + backward (its own ops) on our inputs, interleaved with ours so
    that both see the same machine load; also their single-thread CPU times (min over rounds),
    a proxy that a loaded machine disturbs much less than wall-clock time."""
    ins, alt, gf, go = _scene(size, n)
    m, c, o, f = (t.detach() for t in ins)
    depth = -alt  # the prototype sorts by increasing depth

    def proto():
        bb = prototype.compute_bbox(m, c, size, size)
        out = torch.ops.rast_light.forward(m, c, o, f, depth, bb, size, size)
        torch.ops.rast_light.backward(m, c, o, f, bb, out[2], out[3], out[4], out[5], gf, go)

    def ours():
        _step(ins, alt, gf, go, size, "cpu")

    rounds = max(10, 400_000 // n)
    wall = {"ours": [], "proto": []}
    cpu1 = {"ours": float("inf"), "proto": float("inf")}
    for fn in (ours, proto):
        fn()
    for _ in range(rounds):
        for key, fn in (("ours", ours), ("proto", proto)):
            t0 = time.perf_counter()
            fn()
            wall[key].append(1e3 * (time.perf_counter() - t0))
    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(rounds):
            for key, fn in (("ours", ours), ("proto", proto)):
                t0 = time.process_time()
                fn()
                cpu1[key] = min(cpu1[key], 1e3 * (time.process_time() - t0))
    finally:
        torch.set_num_threads(n_threads)
    benchmark.pedantic(proto, rounds=1, iterations=1)
    med = {k: statistics.median(v) for k, v in wall.items()}
    benchmark.extra_info.update({
        "ours_median_ms": med["ours"], "proto_median_ms": med["proto"],
        "ours_min_ms": min(wall["ours"]), "proto_min_ms": min(wall["proto"]),
        "ours_cpu1_ms": cpu1["ours"], "proto_cpu1_ms": cpu1["proto"],
        "speedup_median": med["proto"] / med["ours"], "speedup_cpu1": cpu1["proto"] / cpu1["ours"]})
    print(f"\n{size}x{size}/{n}: wall median ours {med['ours']:.2f} / prototype "
          f"{med['proto']:.2f} ms ({med['proto'] / med['ours']:.2f}x); min {min(wall['ours']):.2f}"
          f" / {min(wall['proto']):.2f} ms; 1-thread CPU {cpu1['ours']:.2f} / "
          f"{cpu1['proto']:.2f} ms ({cpu1['proto'] / cpu1['ours']:.2f}x)")
