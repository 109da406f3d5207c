"""``python -m metrics eval PRED.tif --truth-dir DIR --aoi NAME``: score any DSM GeoTIFF.

Prints the metrics (or, with ``--json``, :meth:`Evaluation.to_dict` as JSON) on stdout and the
warnings on stderr. ``--out DIR`` writes ``NAME_rdsm.tif`` (registered, clipped prediction),
``NAME_rdsm_diff.tif`` (signed error, NaN outside the evaluated cells), both on the truth grid,
and ``NAME_eval.json``, each atomically. Unusable input: one line ``error: ...``, exit code 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from metrics.evaluate import evaluate
from metrics.protocols import PROTOCOLS
from metrics.raster_io import OutputError, atomic_write_text, write_raster
from metrics.truth import read_truth


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m metrics",
                                description="Evaluate DSMs against an AOI's ground truth.")
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("eval", help="evaluate one DSM GeoTIFF")
    e.add_argument("pred", help="predicted DSM (GeoTIFF, band 1, NaN/nodata = hole)")
    e.add_argument("--truth-dir", required=True, help="folder with NAME_DSM.tif, NAME_CLS.tif")
    e.add_argument("--aoi", required=True, help="AOI name, e.g. JAX_068")
    e.add_argument("--masks-dir", default=None,
                   help="folder with tree_masks/NAME.png and vis_masks/NAME.tif")
    e.add_argument("--protocol", default="eogs", choices=sorted(PROTOCOLS))
    forest = e.add_mutually_exclusive_group()
    forest.add_argument("--no-forest-mask", action="store_true",
                        help="keep forest cells (default: the protocol's; eogs and subpixel "
                             "exclude them, the satsplat protocols keep them)")
    forest.add_argument("--forest-mask", action="store_true",
                        help="exclude forest cells whatever the protocol's default")
    e.add_argument("--vis-mask", action="store_true", help="exclude the visibility mask")
    e.add_argument("--coverage", default=None,
                   help="raster (> 0 = the model covers the cell) that completeness counts, e.g. "
                        "a run's coverage.tif")
    e.add_argument("--out", default=None, help="write registered DSM, error map, JSON here")
    e.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def _format(summary: dict) -> str:
    m = summary["metrics"]
    lines = [f"AOI {summary['aoi']}  protocol {summary['protocol']['id']} "
             f"v{summary['protocol']['version']}"]
    for k, v in m.items():
        lines.append(f"{k:>12}: {v:.4f}" if isinstance(v, float) else f"{k:>12}: {v}")
    s = summary["shift"]
    ncc = "undefined" if s["ncc"] is None else f"{s['ncc']:.4f}"
    lines.append(f"{'shift':>12}: dx {s['dx']:g} px, dy {s['dy']:g} px, dz {s['dz']:.4f} m, "
                 f"ncc {ncc}")
    return "\n".join(lines)


def cmd_eval(args) -> int:
    truth = read_truth(args.truth_dir, args.aoi, masks_dir=args.masks_dir)
    forest = False if args.no_forest_mask else (True if args.forest_mask else None)
    ev = evaluate(args.pred, truth, args.protocol, use_forest_mask=forest,
                  use_vis_mask=args.vis_mask, coverage=args.coverage)
    summary = ev.to_dict()
    summary["prediction"] = str(args.pred)
    for w in ev.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.out is not None:
        out = Path(args.out)
        paths = {"registered": out / f"{args.aoi}_rdsm.tif",
                 "error": out / f"{args.aoi}_rdsm_diff.tif"}
        tags = {"prediction": str(args.pred), "aoi": args.aoi, "protocol": ev.protocol["id"],
                "protocol_version": ev.protocol["version"]}
        write_raster(paths["registered"], ev.registered, truth.transform, truth.crs,
                     description="registered, clipped prediction", units="metre", tags=tags)
        write_raster(paths["error"], ev.error, truth.transform, truth.crs,
                     description="registered prediction - truth", units="metre", tags=tags)
        summary["outputs"] = {k: str(v) for k, v in paths.items()}
        atomic_write_text(out / f"{args.aoi}_eval.json", json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2) if args.json else _format(summary))
    return 0


def closed_stdout() -> int:
    """After a BrokenPipeError (the reader of our stdout is gone, e.g. ``| head``): point stdout
    at /dev/null so that the interpreter's final flush raises nothing; exit code 141 (SIGPIPE)."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no file descriptor (a test's capture)
        pass
    return 141


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "eval":
            return cmd_eval(args)
    except (ValueError, OutputError) as exc:  # TruthError, RasterError, EvaluationError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `--json | head`
        return closed_stdout()
    return 2


__all__ = ["main"]
