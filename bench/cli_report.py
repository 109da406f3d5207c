"""`bench report`: paper-style tables (Markdown or LaTeX), figures, a static HTML page and the
records as CSV / parquet, from run records only."""
from __future__ import annotations

import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("report", help="tables and figures built from run records")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--latex", dest="fmt", action="store_const", const="latex",
                     help="LaTeX tables (booktabs)")
    fmt.add_argument("--markdown", dest="fmt", action="store_const", const="markdown",
                     help="Markdown tables (default)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run folder (default ./runs)")
    p.add_argument("--out", type=Path, default=None, help="write the report here (default stdout)")
    p.add_argument("--figures", type=Path, default=None,
                   help="write PNG figures into this folder (the text report links them)")
    p.add_argument("--html", type=Path, default=None, metavar="DIR",
                   help="write a static HTML page (DIR/index.html, figures beside it)")
    p.add_argument("--csv", type=Path, default=None, metavar="FILE",
                   help="write the records as a table (one row per run record) as CSV")
    p.add_argument("--parquet", type=Path, default=None, metavar="FILE",
                   help="the same as parquet (needs pyarrow: the [parquet] extra)")
    p.add_argument("--preset", default=None,
                   help="method preset of the records to use (default: the most common)")
    p.add_argument("--roi", action="append", default=[], metavar="AOI=COL,ROW,WIDTH,HEIGHT",
                   help="a region of interest on the truth grid (pixels); repeatable")
    p.add_argument("--per-scene", action="store_true",
                   help="per-AOI tables with a column (row) block per scene; by default the "
                        "scenes of one style (STYLE, STYLE@N) share one block: mean ± sd over "
                        "the style's scenes and seeds")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2) when a record is unusable instead of skipping it")
    p.set_defaults(func=cmd_report, fmt=None)


def parse_roi(items) -> dict:
    from bench.errors import UsageError

    rois = {}
    for text in items:
        aoi, eq, rest = text.partition("=")
        try:
            vals = tuple(int(v) for v in rest.split(","))
        except ValueError:
            vals = ()
        if not eq or not aoi or len(vals) != 4 or vals[2] <= 0 or vals[3] <= 0 or min(vals) < 0:
            raise UsageError(f"--roi {text!r}: expected AOI=col,row,width,height (integers, "
                             "width and height > 0)")
        rois[aoi] = vals
    return rois


def check_rois(sel, rois: dict, cache) -> None:
    """Each ``--roi`` window lies inside its AOI's truth grid (the error map of one of its runs):
    a one-line UsageError (exit 2) otherwise. An AOI without such a run is left to the ROI
    table, which says so."""
    from bench.errors import UsageError

    for aoi, (c, r, w, h) in rois.items():
        runs = [run for m in sel.methods for run in sel.by_aoi(m).get(aoi, [])]
        err = next((e for e in map(cache.error, runs) if e is not None), None)
        if err is not None and (c + w > err.shape[1] or r + h > err.shape[0]):
            raise UsageError(f"--roi {aoi}={c},{r},{w},{h}: not inside the {err.shape[0]}x"
                             f"{err.shape[1]} (rows x columns) truth grid of {aoi}")


def cmd_report(args) -> int:
    from bench.errors import UsageError
    from bench.logs import log
    from bench.records import RecordError, iter_run_dirs
    from bench.report import build, to_text
    from bench.report.runs import load_selection
    from metrics.raster_io import atomic_write_text

    rois = parse_roi(args.roi)
    if not args.runs.is_dir():
        raise UsageError(f"--runs {args.runs}: not a folder")
    if next(iter_run_dirs(args.runs), None) is None:
        raise UsageError(f"{args.runs}: no run records (expected <AOI>/<method>/<run>/record.json)")
    exports = [(f, kind) for f, kind in ((args.csv, "csv"), (args.parquet, "parquet")) if f]
    # the text report: with --out or --markdown / --latex, or when nothing else is asked for
    text_report = args.out is not None or args.fmt is not None or not (exports or args.html)
    if args.figures is not None and not text_report:
        raise UsageError("--figures goes with the text report (--out FILE, --markdown or "
                         "--latex); the HTML page writes its own figures")
    try:
        sel = load_selection(args.runs, args.preset, args.strict)
        frame = None
        if exports or args.html:
            from bench.results import load

            frame = load(args.runs)
    except RecordError as exc:
        raise UsageError(f"{exc} (--strict)") from None
    for line in sel.bad:
        log.warning(f"skipped {line}")
    written = []
    for path, kind in exports:
        from bench.results import ExportError, write_frame

        try:
            written.append(write_frame(frame, path, kind))
        except ExportError as exc:
            raise UsageError(str(exc)) from None
    from bench.report.maps import RasterCache

    cache = RasterCache()
    check_rois(sel, rois, cache)
    report = build(sel, rois, str(args.runs), cache=cache, per_scene=args.per_scene)
    if args.html:
        from bench.report.html import write_html

        files = write_html(report, args.html, frame)
        log.info(f"wrote {args.html / 'index.html'} ({len(files) - 1} files beside it)")
    if text_report:
        link_dir = args.out.resolve().parent if args.out is not None else None
        text, figures = to_text(report, args.fmt or "markdown", args.figures, link_dir)
        if args.out is None:
            sys.stdout.write(text)
        else:
            atomic_write_text(args.out, text)
            log.info(f"wrote {args.out}")
        written += figures
    for f in written:
        log.info(f"wrote {f}")
    return 0
