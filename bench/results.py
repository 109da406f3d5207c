"""Run records as a pandas DataFrame, and the report's tables from it.

    from bench import results
    df = results.load("runs")                      # one row per run record
    df.groupby(["aoi", "method"])["mae"].mean()
    t = results.table(df, "results")[0]            # the report's per-AOI table
    t.frame, t.to_markdown(), t.to_csv()

:func:`load` reads every record under the folders given (failed ones too, ``status``
``failed`` with their ``error``); :func:`table` builds a report section's tables with the report's
own builders from the records behind the rows (their ``folder``), so filtering rows chooses the
runs. Columns: see :data:`COLUMNS` and the README ("Results in Python").
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from bench.run_record import RunRecord, fingerprint_of, run_diff, tiling_text

# Identity and provenance columns, in order; then the metrics (every key of the record's
# ``metrics``), ``class_bias.<class>`` / ``class_mae.<class>`` / ``class_cells.<class>``,
# ``dominant.<metric>``, ``seam.<field>`` (a tiled run's seam metric), ``shift_dx`` ...,
# ``<phase>_s`` times, memory, ``info.<key>`` and one ``set.<field>`` per config field a run
# changed (sweeps).
COLUMNS = ("method", "aoi", "seed", "preset", "status", "variant", "tiling", "config_hash",
           "run_hash", "protocol", "protocol_version", "steps", "device", "device_name",
           "data_preset", "fingerprint", "started", "finished", "error", "folder")
TAIL = ("host", "git", "data_root")


def _scalar(v):
    return v if v is None or isinstance(v, (bool, int, float, str)) else json.dumps(v)


def _row(rec: RunRecord, folder: Path) -> dict:
    ev = rec.get("evaluation") or {}
    shift = ev.get("shift") or {}
    dev = rec.get("device") or {}
    proto = rec.get("protocol") or {}
    err = rec.get("error") or {}
    row = {"method": rec.get("method"), "aoi": rec.get("aoi"),
           "seed": None if rec.get("seed") is None else int(rec["seed"]),
           "preset": rec.get("preset"), "status": rec.get("status"),
           "variant": json.dumps(run_diff(rec), sort_keys=True),
           "tiling": tiling_text(rec),
           "config_hash": rec.get("config_hash"), "run_hash": rec.get("run_hash"),
           "protocol": proto.get("id"), "protocol_version": proto.get("version"),
           "steps": rec.get("steps"), "device": dev.get("kind"), "device_name": dev.get("name"),
           "data_preset": (rec.get("data") or {}).get("synthetic_preset"),
           "fingerprint": fingerprint_of(rec) or None,
           "started": rec.get("started"), "finished": rec.get("finished"),
           "error": (f"{err.get('type')}: {err.get('message')}" if err else None),
           "folder": str(folder)}
    for k, v in (rec.get("metrics") or {}).items():
        row[k] = _scalar(v)
    for c in rec.get("class_breakdown") or []:
        name = c.get("class")
        row[f"class_bias.{name}"] = c.get("bias")
        row[f"class_mae.{name}"] = c.get("mae")
        row[f"class_cells.{name}"] = c.get("cells")
    for k, v in ((rec.get("dominant") or {}).get("metrics") or {}).items():
        row[f"dominant.{k}"] = _scalar(v)
    for k, v in (rec.get("seam") or {}).items():
        row[f"seam.{k}"] = v
    for k in ("dx", "dy", "dz", "ncc"):
        if k in shift:
            row[f"shift_{k}"] = shift[k]
    for k, v in (rec.get("times_s") or {}).items():
        row[f"{k}_s"] = v
    for k, v in (rec.get("memory") or {}).items():
        row[k] = v
    for k, v in (rec.get("method_info") or {}).items():
        if not isinstance(v, (dict, list)):
            row[f"info.{k}"] = v
    for k, v in sorted((rec.get("config_diff") or {}).items()):
        row[f"set.{k}"] = v
    row.update(host=rec.get("host"), git=(rec.get("code_version") or {}).get("git"),
               data_root=(rec.get("data") or {}).get("root"))
    return row


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def load(runs) -> pd.DataFrame:
    """One row per run record under ``runs`` (a folder of ``<AOI>/<method>/<run>/`` or a list
    of them), ordered as found (AOI, method, run folder)."""
    from bench.records import load_records

    roots = [runs] if isinstance(runs, (str, Path)) else list(runs)
    rows = []
    for root in roots:
        if not Path(root).is_dir():
            raise FileNotFoundError(f"{root}: not a folder of run records")
        rows += [_row(lr.record, lr.folder) for lr in load_records(root)]
    df = pd.DataFrame(rows)
    for c in COLUMNS + TAIL:
        if c not in df:
            df[c] = pd.Series([None] * len(df), dtype=object)
    rest = [c for c in df.columns if c not in COLUMNS and c not in TAIL]
    sets = sorted(c for c in rest if c.startswith("set."))
    df = df[list(COLUMNS) + [c for c in rest if c not in sets] + sets + list(TAIL)]
    for c in sets:  # one type per sweep column: numbers, else their JSON text
        vals = [v for v in df[c] if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if not all(_is_number(v) for v in vals):
            df[c] = [None if v is None or (isinstance(v, float) and math.isnan(v))
                     else json.dumps(v) for v in df[c]]
    if len(df):
        df["seed"] = df["seed"].astype("Int64")
    return df


def _selection(df: pd.DataFrame, preset: str | None):
    from bench.records import STATUS_OK, read_record
    from bench.report.runs import Run, Selection

    if "folder" not in df:
        raise ValueError("table(): the frame has no 'folder' column (make it with "
                         "bench.results.load)")
    runs, failed = [], 0
    for folder in df["folder"]:
        rec = read_record(folder)
        if rec is None:
            raise FileNotFoundError(f"{folder}: no record.json")
        if rec.get("status") == STATUS_OK:
            runs.append(Run(rec, Path(folder)))
        else:
            failed += 1
    return Selection(runs, preset, n_failed=failed)


def table(df: pd.DataFrame, section: str = "results", *, preset: str | None = None,
          rois: dict | None = None, per_scene: bool = False) -> list:
    """The tables (:class:`bench.report.tables.Table`) of report section ``section``
    (``bench.report.document.SECTIONS`` keys: main, results, claim, block_sensitivity, paired,
    readout, edge_error, ablation, hlc_gradients, replacement, dispersion, runtime, sensitivity,
    confidence, quartiles, risk, roi, ...) built from the runs of the rows of ``df``;
    ``per_scene``: a block per scene in the per-AOI tables instead of one per style
    (``bench report --per-scene``). Raises ValueError with the section's note when it has no
    table."""
    from bench.report.document import build
    from bench.report.tables import Table

    sel = _selection(df, preset)
    report = build(sel, rois, keys=[section], per_scene=per_scene)
    items = report.parts[0][1]
    tables = [it for it in items if isinstance(it, Table)]
    if not tables:
        raise ValueError("; ".join(it for it in items if isinstance(it, str))
                         or f"report section {section!r} has no table")
    return tables


class ExportError(RuntimeError):
    """An export that cannot be written (a missing optional dependency); one line."""


def write_frame(df: pd.DataFrame, path, fmt: str) -> Path:
    """``df`` as CSV or parquet at ``path``, atomically (parquet needs pyarrow: the
    ``[parquet]`` extra)."""
    from metrics.raster_io import atomic_output

    path = Path(path)
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ExportError(f"{path}: writing parquet needs pyarrow "
                               "(pip install 'hlc-bench[parquet]')") from None
    with atomic_output(path) as tmp:
        if fmt == "parquet":
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False)
    return path


__all__ = ["load", "table", "write_frame", "ExportError", "COLUMNS"]
