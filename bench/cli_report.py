"""`bench report`: paper-style tables (Markdown or LaTeX) and figures from run records only."""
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
    p.add_argument("--figures", type=Path, default=None, help="write PNG figures into this folder")
    p.add_argument("--preset", default=None,
                   help="method preset of the records to use (default: the most common)")
    p.add_argument("--roi", action="append", default=[], metavar="AOI=COL,ROW,WIDTH,HEIGHT",
                   help="a region of interest on the truth grid (pixels); repeatable")
    p.set_defaults(func=cmd_report, fmt="markdown")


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


def cmd_report(args) -> int:
    from bench.errors import UsageError
    from bench.records import RecordError, iter_run_dirs
    from bench.report import report_from_dir
    from metrics.raster_io import atomic_write_text

    rois = parse_roi(args.roi)
    if not args.runs.is_dir():
        raise UsageError(f"--runs {args.runs}: not a folder")
    if next(iter_run_dirs(args.runs), None) is None:
        raise UsageError(f"{args.runs}: no run records (expected <AOI>/<method>/<run>/record.json)")
    try:
        text, figures = report_from_dir(args.runs, args.fmt, args.preset, rois, args.figures)
    except RecordError as exc:
        raise UsageError(str(exc)) from None
    if args.out is None:
        sys.stdout.write(text)
    else:
        atomic_write_text(args.out, text)
        print(f"wrote {args.out}", file=sys.stderr)
    for f in figures:
        print(f"wrote {f}", file=sys.stderr)
    return 0
