"""Forward + backward of one affine view (issue 18, step 4 of benchmarks/gpu/check.py): our
native backend, the PyTorch backend and gsplat's rasterizer with its orthographic camera fed
the same view, each with its median time and peak GPU memory.

A scene is N 3-D Gaussians seen through the affine camera (u, v, a) = A x + b (docs/eogs.md
3.2) with 3-sigma footprints of 2-4 px, like benchmarks/bench_raster_cuda.py's 2-D scenes; the
step renders 3 feature channels and the opacity and back-propagates fixed random weights of
both into means, scales, rotations, opacities and features (gsplat: the same five inputs).

gsplat sees the view as ``viewmat`` = [A | b] with the altitude row negated and offset (its
camera z, a depth that grows away from the camera, so that its front-to-back order is our
decreasing altitude) and ``K`` = [[W/2, 0, W/2], [0, H/2, H/2], [0, 0, 1]]: its orthographic
projection x = fx x_c + cx then equals our x = (u + 1) W / 2, and its 2-D covariance
J R Sigma R^T J^T + 0.3 I ours (:func:`gsplat_view`; :func:`projection_parity` compares the
two projections through gsplat's PyTorch reference, which needs no GPU).

    python benchmarks/gpu/render_bench.py --device cuda --out bench.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from methods.eogs.rasterizer import project_gaussians, rasterize  # noqa: E402

SIZES = ((512, 150_000), (800, 600_000))  # (image side, Gaussians): the two cases
HLC_K = 64  # HLC-GS's contributors per pixel (HLCConfig.contributors)
A_VIEW = ((0.9, 0.1, 0.05), (-0.08, 1.1, 0.12), (0.0, 0.0, 30.0))  # an off-nadir affine view
B_VIEW = (0.02, -0.03, 5.0)


def affine_scene(size: int, n: int, seed: int = 0) -> dict:
    """``n`` Gaussians filling the view of :data:`A_VIEW` on a ``size`` x ``size`` image, 3-sigma
    major radius 2-4 px (before the 0.3 px^2 dilation), float32 CPU tensors."""
    g = torch.Generator().manual_seed(seed)

    def u(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    A = torch.tensor(A_VIEW, dtype=torch.float64)
    b = torch.tensor(B_VIEW, dtype=torch.float64)
    uvz = torch.stack([u(n) * 2.1 - 1.05, u(n) * 2.1 - 1.05, u(n) - 0.5], 1)
    means = torch.linalg.solve(A, (uvz - b).T).T  # uniform over the image, +- 5 % margin
    px = 2.0 / size  # one pixel in normalised image units (A's first rows are ~1)
    s1 = (2.0 + 2.0 * u(n)) / 3.0 * px
    scales = torch.stack([s1, s1 * (0.5 + 0.5 * u(n)), s1 * (0.5 + 0.5 * u(n))], 1)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    quats = quats / quats.norm(dim=1, keepdim=True)
    out = {"means": means, "log_scales": scales.log(), "quats": quats,
           "opacities": 0.05 + 0.9 * u(n), "features": u(n, 3), "background": u(3),
           "A": A, "b": b}
    return {k: v.float() for k, v in out.items()}


def gsplat_view(A: torch.Tensor, b: torch.Tensor, width: int, height: int,
                max_altitude: float) -> tuple[torch.Tensor, torch.Tensor]:
    """gsplat's (viewmat [4, 4], K [3, 3]) of the affine view (A, b) for its ``ortho`` camera;
    camera z = max_altitude + 1 - a (> gsplat's near plane, increasing front to back)."""
    view = torch.zeros(4, 4, dtype=A.dtype, device=A.device)
    view[:3, :3] = A
    view[:3, 3] = b
    view[2] = -view[2]
    view[2, 3] += float(max_altitude) + 1.0
    view[3, 3] = 1.0
    K = torch.tensor([[width / 2.0, 0.0, width / 2.0], [0.0, height / 2.0, height / 2.0],
                      [0.0, 0.0, 1.0]], dtype=A.dtype, device=A.device)
    return view, K


def _max_altitude(s: dict) -> float:
    return float((s["means"].double() @ s["A"][2].double() + float(s["b"][2])).max())


def projection_parity(s: dict, width: int, height: int) -> dict:
    """Max |difference| of 2-D means (px) and conics (relative to their largest entry) between
    our PyTorch projection and gsplat's PyTorch reference of its ortho projection of the same
    view, float64 on the CPU, and whether the two orders front to back agree."""
    from gsplat.cuda._torch_impl import _fully_fused_projection, _quat_scale_to_covar_preci

    d = {k: v.double().cpu() for k, v in s.items()}
    p = project_gaussians(d["means"], d["log_scales"], d["quats"], d["A"], d["b"], width,
                          height, backend="torch")
    covars, _ = _quat_scale_to_covar_preci(d["quats"], torch.exp(d["log_scales"]),
                                           compute_preci=False, triu=False)
    view, K = gsplat_view(d["A"], d["b"], width, height, _max_altitude(s))
    _, means2d, depths, conics, _ = _fully_fused_projection(
        d["means"], covars, view[None], K[None], width, height, camera_model="ortho")
    keep = p.radii > 0
    scale = float(p.conics[keep].abs().max())
    return {"gaussians": int(keep.sum()),
            "means2d_max_abs_px": float((means2d[0][keep] - p.means2d[keep]).abs().max()),
            "conics_max_rel": float((conics[0][keep] - p.conics[keep]).abs().max()) / scale,
            "same_order": bool(torch.equal(torch.argsort(depths[0], stable=True),
                                           torch.argsort(-p.altitude, stable=True)))}


def _inputs(s: dict, device: str) -> tuple[list[torch.Tensor], dict]:
    """The five differentiable inputs (means, log_scales, quats, opacities, features) on
    ``device`` and the fixed tensors (A, b, background)."""
    ins = [s[k].to(device).requires_grad_(True)
           for k in ("means", "log_scales", "quats", "opacities", "features")]
    return ins, {k: s[k].to(device) for k in ("A", "b", "background")}


def ours_step(backend: str, size: int, num_contributors: int = 0):
    """One render of our rasterizer: projection (CUDA kernel for "cuda", else PyTorch) and
    rasterisation with ``backend``; returns (features, opacity, pairs)."""
    project = "cuda" if backend == "cuda" else "torch"

    def step(ins, fixed):
        means, log_scales, quats, opac, feats = ins
        p = project_gaussians(means, log_scales, quats, fixed["A"], fixed["b"], size, size,
                              backend=project)
        r = rasterize(p.means2d, p.conics, opac, feats, p.altitude, size, size,
                      background=fixed["background"], num_contributors=num_contributors,
                      backend=backend)
        return r.features, r.opacity, r.pairs
    return step


def gsplat_step(size: int, max_altitude: float, packed: bool):
    """One render of gsplat's ``rasterization`` (ortho camera, classic mode) of the same view."""
    from gsplat import rasterization

    def step(ins, fixed):
        means, log_scales, quats, opac, feats = ins
        view, K = gsplat_view(fixed["A"], fixed["b"], size, size, max_altitude)
        colors, alphas, _ = rasterization(means, quats, torch.exp(log_scales), opac, feats,
                                          view[None], K[None], size, size, packed=packed,
                                          backgrounds=fixed["background"][None],
                                          camera_model="ortho", rasterize_mode="classic")
        return colors[0], alphas[0, ..., 0], None
    return step


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_step(step, s: dict, device: str, rounds: int, warmup: int, seed: int = 1) -> dict:
    """Median / min / max ms of forward + backward over ``rounds`` after ``warmup`` rounds, the
    contributing pairs (ours) and, on CUDA, the peak memory during the timed rounds: absolute,
    and above what was allocated before them (the inputs)."""
    ins, fixed = _inputs(s, device)
    weights: list[torch.Tensor] = []
    g = torch.Generator().manual_seed(seed)

    def once():
        for t in ins:
            t.grad = None
        f, o, pairs = step(ins, fixed)
        if not weights:  # d loss / d features and d loss / d opacity
            weights.extend([torch.rand(f.shape, generator=g).to(device),
                            torch.rand(o.shape, generator=g).to(device)])
        torch.autograd.backward([f, o], weights)
        _sync(device)
        return f, o, pairs

    for _ in range(warmup):
        f, o, pairs = once()
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    ts = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        f, o, pairs = once()
        ts.append(1e3 * (time.perf_counter() - t0))
    out = {"median_ms": statistics.median(ts), "min_ms": min(ts), "max_ms": max(ts),
           "rounds": rounds, "warmup": warmup,
           "pairs": None if pairs is None else int(pairs)}
    if device == "cuda":
        peak = torch.cuda.max_memory_allocated()
        out.update(peak_gpu_mib=peak / 2**20, step_peak_gpu_mib=(peak - base) / 2**20)
    out["_image"] = (f.detach(), o.detach())
    return out


def image_difference(a: tuple, b: tuple) -> dict:
    """Max and mean |difference| of two renders' features and opacity."""
    (fa, oa), (fb, ob) = a, b
    return {"features_max_abs": float((fa - fb).abs().max()),
            "features_mean_abs": float((fa - fb).abs().mean()),
            "opacity_max_abs": float((oa - ob).abs().max()),
            "opacity_mean_abs": float((oa - ob).abs().mean())}


def run(sizes, device: str, rounds: int = 10, torch_rounds: int = 3, warmup: int = 2,
        gsplat: bool = False, gsplat_reason: str | None = None, log=print) -> dict:
    """Every case of every size; ``device`` "cuda" (our CUDA backend, K = 0 and K = 64, the
    torch backend, gsplat packed and unpacked) or "cpu" (the dry run: our CPU backend and the
    torch backend at tiny sizes, gsplat's projection parity only)."""
    ours = "cuda" if device == "cuda" else "cpu"
    cases = []
    parity = None
    for size, n in sizes:
        s = affine_scene(size, n)
        if parity is None:
            try:
                parity = projection_parity(affine_scene(size, min(n, 20_000), seed=7), size,
                                           size)
            except ImportError as exc:
                parity = {"skipped": f"gsplat not importable ({exc})"}
        plan = [(f"{ours}", ours_step(ours, size), rounds),
                (f"{ours}_k{HLC_K}", ours_step(ours, size, HLC_K), rounds),
                ("torch", ours_step("torch", size), torch_rounds)]
        if gsplat:
            alt = _max_altitude(s)
            plan += [("gsplat", gsplat_step(size, alt, packed=True), rounds),
                     ("gsplat_unpacked", gsplat_step(size, alt, packed=False), rounds)]
        images = {}
        for name, step, r in plan:
            t0 = time.perf_counter()
            try:
                res = time_step(step, s, device, r, warmup)
                images[name] = res.pop("_image")
            except Exception as exc:  # noqa: BLE001 - recorded; the other cases go on
                res = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"}
            if device == "cuda":
                torch.cuda.empty_cache()
            res.update(backend=name, size=size, gaussians=n,
                       wall_s=round(time.perf_counter() - t0, 2))
            if name.endswith(f"_k{HLC_K}"):
                res["contributor_buffer_mib"] = size * size * HLC_K * 8 / 2**20  # int64 ids
            cases.append(res)
            log(f"  {size}x{size}/{n // 1000}k {name:>16}: " +
                (f"{res['median_ms']:9.2f} ms" if "median_ms" in res else res["error"]) +
                (f", peak {res['peak_gpu_mib']:.0f} MiB (step {res['step_peak_gpu_mib']:.0f})"
                 if "peak_gpu_mib" in res else ""))
        for c in cases:  # the same view rendered by each: how far apart the images are
            name = c["backend"]
            if c["size"] != size or name not in images:
                continue
            for ref in ("torch", ours) if name.startswith("gsplat") else ("torch",):
                if ref in images and ref != name:
                    c["vs_" + ref] = image_difference(images[name], images[ref])
    return {"device": device, "cases": cases, "gsplat_projection_parity": parity,
            "gsplat": {"timed": bool(gsplat), "reason": gsplat_reason},
            "ratios": ratios(cases, ours)}


def ratios(cases: list[dict], ours: str) -> dict:
    """Per size: ours / gsplat time and memory, ours / torch time (where both ran)."""
    out = {}
    for size in sorted({c["size"] for c in cases}):
        by = {c["backend"]: c for c in cases if c["size"] == size and "median_ms" in c}
        r = {}
        if ours in by and "torch" in by:
            r["time_vs_torch"] = by[ours]["median_ms"] / by["torch"]["median_ms"]
        if ours in by and "gsplat" in by:
            best = min((by[k] for k in ("gsplat", "gsplat_unpacked") if k in by),
                       key=lambda c: c["median_ms"])
            r["time_vs_gsplat_best"] = by[ours]["median_ms"] / best["median_ms"]
            r["gsplat_best"] = best["backend"]
            if "step_peak_gpu_mib" in by[ours]:
                r["step_memory_vs_gsplat_best"] = (by[ours]["step_peak_gpu_mib"] /
                                                   max(best["step_peak_gpu_mib"], 1e-9))
        out[str(size)] = r
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"))
    ap.add_argument("--sizes", default=",".join(f"{s}:{n}" for s, n in SIZES),
                    help="SIDE:GAUSSIANS,... (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--torch-rounds", type=int, default=3)
    ap.add_argument("--gsplat", action="store_true", help="time gsplat too (needs its build)")
    ap.add_argument("--gsplat-reason", default=None, help="why gsplat is not timed")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    try:
        sizes = [tuple(int(v) for v in item.split(":")) for item in args.sizes.split(",")]
        if any(len(t) != 2 or min(t) <= 0 for t in sizes):
            raise ValueError
    except ValueError:
        ap.error(f"--sizes {args.sizes!r}: expected SIDE:GAUSSIANS[,SIDE:GAUSSIANS...]")
    if args.device == "cuda" and not torch.cuda.is_available():
        print("render_bench: no CUDA device", file=sys.stderr)
        return 2
    torch.manual_seed(0)
    res = run(sizes, args.device, args.rounds, args.torch_rounds, gsplat=args.gsplat,
              gsplat_reason=args.gsplat_reason, log=lambda m: print(m, flush=True))
    if args.device == "cuda":
        res["gpu"] = torch.cuda.get_device_name()
    from metrics.raster_io import atomic_write_text

    atomic_write_text(args.out, json.dumps(res, indent=1))
    return 1 if any("error" in c for c in res["cases"]) else 0


if __name__ == "__main__":
    sys.exit(main())
