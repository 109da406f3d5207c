"""`bench data synth | list | verify`."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from bench.dataset import list_aois, verify_aoi


def register(sub) -> None:
    data = sub.add_parser("data", help="synthetic AOIs and dataset checks")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    p = dsub.add_parser("synth", help="generate the built-in synthetic AOIs")
    p.add_argument("--out", type=Path, default=None,
                   help="output data root (default: the built-in cache)")
    p.add_argument("--preset", default="small", help="tiny | small | full (default small)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--aois", default="all", help="comma-separated names, or all")
    p.add_argument("--bend", type=float, default=0.0,
                   help="mild non-linear camera term (columns bend by BEND*H/4 px at the edges)")
    p.set_defaults(func=cmd_synth)

    p = dsub.add_parser("list", help="AOIs found under a data root, with sizes")
    p.add_argument("--data-root", type=Path, default=None,
                   help="data root (default: the built-in synthetic AOIs, small preset)")
    p.set_defaults(func=cmd_list)

    p = dsub.add_parser("verify", help="report every problem of a dataset at once")
    p.add_argument("--data-root", type=Path, required=True)
    p.add_argument("--aois", default="all")
    p.add_argument("--masks-dir", type=Path, default=None)
    p.set_defaults(func=cmd_verify)


def _select(names_arg: str, available: list[str], what: str) -> list[str]:
    from bench.errors import UsageError

    if names_arg == "all":
        return list(available)
    names = [n.strip() for n in names_arg.split(",") if n.strip()]
    unknown = [n for n in names if n not in available]
    if unknown:
        raise UsageError(f"unknown {what} {', '.join(unknown)}; available: {', '.join(available)}")
    return names


def cmd_synth(args) -> int:
    from bench.errors import UsageError
    from bench.synthetic import BUILTIN_AOIS, PRESETS, cache_root, generate

    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose from {', '.join(PRESETS)}")
    names = _select(args.aois, list(BUILTIN_AOIS), "AOI")
    out = args.out or cache_root() / f"{args.preset}-seed{args.seed}"
    t0 = time.perf_counter()
    for s in generate(out, names, args.preset, args.seed, args.bend):
        print(f"{s['aoi']}: {s['views']} views of {s['image_px']} px, DSM {s['dsm_px']} px")
    print(f"wrote {len(names)} AOI(s) to {out} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_list(args) -> int:
    from tabulate import tabulate

    from bench.dataset import read_aoi

    root = args.data_root
    if root is None:
        from bench.synthetic import ensure_cached

        root = ensure_cached("small", 0)
    rows = []
    for aoi in list_aois(root):
        try:
            s = read_aoi(root, aoi)
        except ValueError as exc:
            rows.append([aoi, "-", "-", "-", "-", f"error: {exc}"])
            continue
        w = {v.camera.width for v in s.views}
        rows.append([aoi, f"{len(s.train_views)}/{len(s.test_views)}",
                     f"{min(w)}-{max(w)}" if len(w) > 1 else str(w.pop()),
                     f"{s.grid.height}x{s.grid.width} @ {s.grid.gsd:g} m",
                     "yes" if s.truth is not None else "no", f"{s.info['fit_max_px']:.3f}"])
    if not rows:
        print(f"no AOIs under {root} (expected rpcs/<AOI>/*.json)", file=sys.stderr)
        return 1
    print(tabulate(rows, headers=["AOI", "train/test", "image px", "DSM grid", "truth",
                                  "fit RMS px"]))
    return 0


def cmd_verify(args) -> int:
    aois = list_aois(args.data_root)
    if not aois:
        print(f"{args.data_root}: no AOIs found (expected rpcs/<AOI>/*.json)", file=sys.stderr)
        return 1
    n_bad = 0
    for aoi in _select(args.aois, aois, "AOI"):
        rep = verify_aoi(args.data_root, aoi, args.masks_dir)
        status = "OK" if not rep.problems else f"{len(rep.problems)} problem(s)"
        print(f"{aoi}: {status}")
        for prob in rep.problems:
            print(f"  - {prob}")
        for name, px in rep.residuals_px.items():
            print(f"  {name}: RPC-to-affine fit residual {px:.4f} px (RMS)")
        n_bad += bool(rep.problems)
    return 1 if n_bad else 0
