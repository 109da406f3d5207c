"""`bench data synth | list | verify | import`."""
from __future__ import annotations

import time
from pathlib import Path

from bench.dataset import verify_aoi
from bench.selection import data_root_aois, select_names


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

    p = dsub.add_parser("import", help="your own images with RPCs -> an AOI in the layout",
                        description="Crop GeoTIFF / NITF images with RPCs (TIFF tags, .RPB or "
                        "_RPC.TXT sidecars) to an AOI and write it in the EOGS / EO-NeRF layout.")
    p.add_argument("--images", nargs="+", required=True, metavar="DIR_OR_FILE",
                   help="image files, or folders of them (.tif .tiff .ntf .nitf .jp2)")
    p.add_argument("--aoi", required=True, help="name of the AOI to write")
    p.add_argument("--bounds", required=True, metavar="LON_MIN,LAT_MIN,LON_MAX,LAT_MAX",
                   help="the AOI's box in WGS84 degrees (write --bounds=-81.7,... when "
                   "LON_MIN is negative)")
    alt = p.add_mutually_exclusive_group(required=True)
    alt.add_argument("--alt-range", metavar="MIN,MAX",
                     help="altitude range of the AOI, metres above the WGS84 ellipsoid "
                     "(--alt-range=-10,40 when MIN is negative)")
    alt.add_argument("--dem", type=Path, help="a DEM GeoTIFF (ellipsoidal heights) sampled "
                     "over the bounds for the altitude range")
    p.add_argument("--dem-margin", type=float, default=30.0,
                   help="metres added below and above the DEM's range (default 30)")
    p.add_argument("--sun", type=Path, default=None, metavar="FILE.csv",
                   help="CSV rows image,elevation,azimuth,date for images whose metadata lacks "
                   "them (wins over the metadata)")
    p.add_argument("--test", type=int, default=0, help="views held out for testing (default 0)")
    p.add_argument("--out", type=Path, required=True, help="data root to write the AOI into")
    p.add_argument("--bands", default=None, help="1-based bands to use as R,G,B (or one band)")
    p.add_argument("--pad", type=int, default=8, help="pixels around the footprint (default 8)")
    p.add_argument("--min-crop", type=int, default=32,
                   help="drop a view whose crop is smaller than this, pixels (default 32)")
    p.add_argument("--min-coverage", type=float, default=1.0,
                   help="share of the AOI's footprint a view must see (default 1)")
    p.add_argument("--force", action="store_true", help="replace an AOI of that name")
    p.set_defaults(func=cmd_import)


def cmd_synth(args) -> int:
    from bench.errors import UsageError
    from bench.synthetic import BUILTIN_AOIS, DATA_PRESETS, cache_root, generate

    if args.preset not in DATA_PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose from "
                         f"{', '.join(DATA_PRESETS)}")
    names = select_names(args.aois, list(BUILTIN_AOIS), "AOI")
    out = args.out or cache_root() / f"{args.preset}-seed{args.seed}"
    from metrics.raster_io import output_error

    t0 = time.perf_counter()
    try:
        summaries = generate(out, names, args.preset, args.seed, args.bend)
    except OSError as exc:
        raise output_error(exc, out) from None
    for s in summaries:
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
    for aoi in data_root_aois(root):
        try:
            s = read_aoi(root, aoi)
        except ValueError as exc:
            rows.append([aoi, "-", "-", "-", "-", f"error: {exc}"])
            continue
        w = {v.camera.width for v in s.views}
        rows.append([aoi, f"{len(s.train_views)}/{len(s.test_views)}",
                     f"{min(w)}-{max(w)}" if len(w) > 1 else str(w.pop()),
                     f"{s.grid.height}x{s.grid.width} @ {s.grid.gsd:g} m",
                     "yes" if s.truth is not None else "no", f"{s.info['fit_max_px']:.3g}"])
    print(tabulate(rows, headers=["AOI", "train/test", "image px", "DSM grid", "truth",
                                  "worst view's fit RMS px"]))
    return 0


def cmd_verify(args) -> int:
    aois = data_root_aois(args.data_root)
    n_bad = 0
    for aoi in select_names(args.aois, aois, "AOI"):
        rep = verify_aoi(args.data_root, aoi, args.masks_dir)
        status = "OK" if not rep.problems else f"{len(rep.problems)} problem(s)"
        print(f"{aoi}: {status}")
        for prob in rep.problems:
            print(f"  - {prob}")
        for line in rep.notes:
            print(f"  note: {line}")
        if rep.few_views:
            print(f"  warning: {rep.few_views}")
        if rep.reference_share is not None and rep.reference_share < 1.0:
            print(f"  truth: {100 * rep.reference_share:.1f} % of the grid has a reference "
                  "height (the rest are holes, left out of every evaluation)")
        for name, px in rep.residuals_px.items():
            print(f"  {name}: RPC-to-affine fit residual {px:.4f} px (RMS)")
        n_bad += bool(rep.problems)
    return 1 if n_bad else 0


def _import_options(args):
    from bench.data_import.altitude import dem_alt_range, parse_alt_range
    from bench.data_import.bounds import parse_bounds
    from bench.data_import.build import ImportOptions
    from bench.errors import UsageError

    bounds = parse_bounds(args.bounds)
    alt = parse_alt_range(args.alt_range) if args.alt_range else \
        dem_alt_range(args.dem, bounds, args.dem_margin)
    bands = None
    if args.bands:
        try:
            bands = tuple(int(b) for b in args.bands.split(","))
        except ValueError:
            raise UsageError(f"--bands {args.bands!r}: expected comma-separated band numbers") \
                from None
        if len(bands) not in (1, 3):
            raise UsageError(f"--bands {args.bands!r}: give three bands (R,G,B) or one")
    return ImportOptions(images=args.images, aoi=args.aoi, bounds=bounds, alt=alt, out=args.out,
                         sun_csv=args.sun, n_test=args.test, pad=args.pad,
                         min_crop=args.min_crop, min_coverage=args.min_coverage, bands=bands,
                         force=args.force)


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def cmd_import(args) -> int:
    from tabulate import tabulate

    from bench.data_import.altitude import AltitudeError
    from bench.data_import.bounds import BoundsError
    from bench.data_import.build import ImportFailure, import_aoi
    from bench.data_import.sources import SourceError
    from bench.output_folder import check_output_folder
    from bench.errors import UsageError

    check_output_folder(args.out, "--out", create=False)
    try:
        res = import_aoi(_import_options(args))
    except (AltitudeError, BoundsError, ImportFailure, SourceError) as exc:
        raise UsageError(str(exc)) from None
    table = [[r.name, r.split if r.kept else "dropped",
              f"{r.window[2]}x{r.window[3]} at {r.window[0]},{r.window[1]}" if r.kept else "-",
              _fmt(r.off_nadir_deg, ".1f"), _fmt(r.fit_rms_px, ".3f"),
              f"{r.sun_elevation:.1f} / {r.sun_azimuth:.1f}" if r.kept else "-",
              r.date or "-", r.sun_source if r.kept else r.reason] for r in res.rows]
    print(tabulate(table, headers=["view", "split", "crop (px)", "off-nadir (deg)",
                                   "fit RMS (px)", "sun el / az (deg)", "date",
                                   "sun from / why dropped"], disable_numparse=True))
    kept = [r for r in res.rows if r.kept]
    g = res.grid
    print(f"\n{res.aoi}: {len(kept)} view(s) kept "
          f"({sum(r.split == 'train' for r in kept)} train, "
          f"{sum(r.split == 'test' for r in kept)} test), {len(res.rows) - len(kept)} dropped; "
          f"altitude {res.alt.min_alt:g} to {res.alt.max_alt:g} m ({res.alt.source}); "
          f"DSM grid {g.height}x{g.width} at {g.gsd:g} m")
    for note in res.notes:
        print(f"note: {note}")
    print(f"wrote {res.root / 'images' / res.aoi} and {res.root / 'rpcs' / res.aoi}; next: "
          f"python -m bench run --data-root {res.root} --aois {res.aoi}")
    return 0
