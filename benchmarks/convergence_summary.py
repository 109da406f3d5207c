"""Summarise long-budget runs (``spec`` / ``paper`` presets) into one JSON, the study behind
docs/backbone.md "EOGS at its own budget":

    python -m benchmarks.convergence_summary RUN_DIR [RUN_DIR ...] --out FILE.json

Per job of the run folders (named by the folder's name and the job's path in it), finished or
not: the method, AOI, preset, config changes, the final metrics and
time per step of a finished job, and its accuracy curve (MAE, relief slope, ground and building
bias, Gaussians, nadir opacity, training seconds). A job that was stopped keeps the curve it had
written (the ``curve.jsonl`` of its resume folder, docs/data.md "Run folders") and is marked
``finished: false``.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from bench import records

CURVE_KEYS = ("step", "mae", "relief_slope", "gaussians", "nadir_opacity", "train_s")


def _point(p: dict) -> dict:
    out = {k: p[k] for k in CURVE_KEYS if k in p}
    bias = p.get("class_bias") or {}
    out["ground_bias"], out["building_bias"] = bias.get("ground"), bias.get("building")
    return out


def _finished(rec: dict) -> dict:
    bias = {r["class"]: r["bias"] for r in rec.get("class_breakdown") or []}
    train_s = rec["times_s"]["train"]
    return {"method": rec["method"], "aoi": rec["aoi"], "seed": rec["seed"],
            "preset": rec["preset"], "config_diff": rec.get("config_diff") or {},
            # the data root's folder name only (a path of the machine it ran on means nothing here)
            "data": {**(rec.get("data") or {}),
                     "root": Path((rec.get("data") or {}).get("root") or "").name},
            "finished": True, "steps": rec["steps"], "mae": rec["metrics"]["mae"],
            "pag_2.5": rec["metrics"]["pag_2.5"], "ground_bias": bias.get("ground"),
            "building_bias": bias.get("building"),
            "gaussians": rec["method_info"].get("gaussians"),
            "initial_gaussians": rec["method_info"].get("initial_gaussians"),
            "train_s": train_s, "s_per_step": train_s / max(rec["steps"], 1),
            "torch_threads": (rec.get("environment") or {}).get("torch_threads"),
            "curve": [_point(p) for p in rec.get("curve") or []]}


def _stopped(curve_file: Path) -> dict:
    """A job stopped before it finished: ``<aoi>/<method>/.<run>.resume/curve.jsonl``."""
    points = [json.loads(line) for line in curve_file.read_text().splitlines() if line.strip()]
    method_dir = curve_file.parent.parent
    return {"method": method_dir.name, "aoi": method_dir.parent.name,
            "run": curve_file.parent.name[1:-len(".resume")], "finished": False,
            "steps_reached": points[-1]["step"] if points else 0,
            "curve": [_point(p) for p in points]}


def summarise(run_dirs: list[Path]) -> list[dict]:
    rows = []
    for root in run_dirs:
        done = set()
        for lr in records.load_records(root):
            if lr.record.get("status") == "ok":
                rows.append(dict(_finished(lr.record), runs=root.name,
                                 folder=str(lr.folder.relative_to(root))))
                done.add(lr.folder.name)
        for curve_file in sorted(root.glob("*/*/.*.resume/curve.jsonl")):
            row = _stopped(curve_file)
            if row["run"] not in done:
                rows.append(dict(row, runs=root.name,
                                 folder=str(curve_file.parent.relative_to(root))))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    text = json.dumps(summarise(args.run_dirs), indent=1) + "\n"
    fd, tmp = tempfile.mkstemp(dir=args.out.parent, prefix=f".{args.out.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
