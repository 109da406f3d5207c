"""`bench.results`: the records frame checked value by value against the records, the report's
tables from it, CSV / parquet export (and the message without pyarrow)."""
import json
import sys

import numpy as np
import pandas as pd
import pytest

from bench import results
from bench.cli import main
from bench.records import Staging, run_dir
from bench.report import build_report
from bench.report.runs import load_selection
from metrics.scores import error_metrics
from test_cli_fakemethod import fabricate

BREAKDOWN = [{"class": "ground", "code": 2, "cells": 40, "bias": 0.25, "mae": 0.5},
             {"class": "building", "code": 6, "cells": 12, "bias": -1.5, "mae": 1.75}]


def err(scale, seed, shape=(12, 12)):
    e = scale * np.random.default_rng(seed).normal(0, 1, shape).astype(np.float32)
    e[0] = np.nan
    return e


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    for aoi in ("SYN_A", "SYN_B"):
        for method, scale in (("eogs", 2.0), ("hlcgs", 1.0)):
            for seed in (0, 1):
                fabricate(out, method, aoi, seed, err(scale, seed + 10 * len(aoi)),
                          times={"train": 100.0 * scale + seed, "export": 3.0, "eval": 1.0},
                          extra={"class_breakdown": BREAKDOWN,
                                 "method_info": {"gaussians": 1000 + seed, "timings_s": {}}})
    for tau in (0.35, 0.55):
        fabricate(out, "hlcgs", "SYN_A", 0, err(1.1, 0), diff={"hlc.tau_c": tau})
    st = Staging(run_dir(out, "SYN_A", "hlcgs", "9-deadbeef"))
    st.commit({"status": "failed", "method": "hlcgs", "aoi": "SYN_A", "seed": 9,
               "preset": "cpu", "error": {"type": "RuntimeError", "message": "boom"}})
    return out


def test_frame_matches_the_records_value_by_value(runs):
    df = results.load(runs)
    folders = sorted(p.parent for p in runs.rglob("record.json"))
    assert len(df) == len(folders) == 11
    assert list(df.columns[:5]) == ["method", "aoi", "seed", "preset", "status"]
    for _, row in df.iterrows():
        rec = json.loads((runs / row["folder"] / "record.json").read_text())
        assert (row["method"], row["aoi"], row["seed"], row["preset"], row["status"]) == (
            rec["method"], rec["aoi"], rec["seed"], rec["preset"], rec["status"])
        if rec["status"] != "ok":
            assert row["error"] == "RuntimeError: boom" and np.isnan(row["mae"])
            continue
        assert row["config_hash"] == rec["config_hash"] and row["run_hash"] == rec["run_hash"]
        for key, v in rec["metrics"].items():
            assert row[key] == v, key
        for phase, v in rec["times_s"].items():
            assert row[f"{phase}_s"] == v
        assert row["peak_rss_bytes"] == rec["memory"]["peak_rss_bytes"] == 2**28
        assert row["variant"] == json.dumps(rec["config_diff"], sort_keys=True)
        assert row["device"] == "cpu" and row["protocol"] == "eogs"
        if "class_breakdown" in rec:
            assert row["class_bias.building"] == -1.5 and row["class_mae.ground"] == 0.5
            assert row["class_cells.building"] == 12
            assert row["info.gaussians"] == rec["method_info"]["gaussians"]
    # independent of the records' own numbers: the MAE of a known error map
    e = err(1.0, 1 + 10 * len("SYN_B"))
    mae = error_metrics(e[np.isfinite(e)])["mae"]
    one = df[(df.aoi == "SYN_B") & (df.method == "hlcgs") & (df.seed == 1)]
    assert len(one) == 1 and one["mae"].iloc[0] == pytest.approx(mae)
    assert one["train_s"].iloc[0] == 101.0
    # sweeps: one numeric column per changed field
    assert df["set.hlc.tau_c"].dropna().sort_values().tolist() == [0.35, 0.55]
    assert df["seed"].dtype == "Int64"


def test_load_takes_several_folders_and_rejects_a_missing_one(runs, tmp_path):
    other = tmp_path / "other"
    fabricate(other, "eogs", "SYN_C", 0, err(1.0, 3))
    df = results.load([runs, other])
    assert len(df) == 12 and set(df.aoi) == {"SYN_A", "SYN_B", "SYN_C"}
    with pytest.raises(FileNotFoundError, match="nope: not a folder"):
        results.load(tmp_path / "nope")


def test_table_is_the_reports_table(runs):
    df = results.load(runs)
    t = results.table(df, "results")[0]
    report = build_report(load_selection(runs), "markdown")
    assert t.to_markdown() in report
    assert t.frame.columns.tolist()[:2] == [("", "Method"), ("SYN_A", "MAE ↓")]
    sel_a = df[df.aoi == "SYN_A"]
    ta = results.table(sel_a, "results")[0]
    assert [g for g, _ in ta.frame.columns][1:] == ["SYN_A"] * 4  # only the rows' runs
    ref = df[(df.aoi == "SYN_A") & (df.method == "hlcgs") & (df.variant == "{}")]
    row = ta.frame[ta.frame[("", "Method")] == "HLC-GS"].iloc[0]  # the display name
    assert row[("SYN_A", "MAE ↓")] == pytest.approx(ref["mae"].mean())
    assert ta.std.iloc[1][("SYN_A", "MAE ↓")] == pytest.approx(ref["mae"].std(ddof=1))
    rt = results.table(df, "runtime")[0]
    assert rt.frame.set_index("Method").loc["EOGS", "Train (min)"] == pytest.approx(
        df[(df.method == "eogs")]["train_s"].mean() / 60)
    sens = results.table(df, "sensitivity")
    assert sens[0].label == "threshold_sensitivity" and len(sens) == 2
    with pytest.raises(ValueError, match="Ablation: omitted — needs runs of hlcgs"):
        results.table(df[df.method == "eogs"], "ablation")
    with pytest.raises(ValueError, match="report section 'figures' has no table"):
        results.table(df, "figures")
    with pytest.raises(KeyError, match="no report section 'nope'"):
        results.table(df, "nope")


def test_table_values_and_csv(runs):
    t = results.table(results.load(runs), "results")[0]
    v = t.values()
    assert "SYN_A MAE ↓ std" in v.columns
    back = pd.read_csv(pd.io.common.StringIO(t.to_csv()))
    assert back["SYN_A MAE ↓"].tolist() == pytest.approx(t.frame[("SYN_A", "MAE ↓")].tolist())


def test_cli_exports_csv_and_parquet(runs, tmp_path, capsys):
    csv, pq = tmp_path / "r.csv", tmp_path / "r.parquet"
    assert main(["report", "--runs", str(runs), "--csv", str(csv), "--parquet", str(pq)]) == 0
    out, err_text = capsys.readouterr()
    assert out == "" and f"wrote {csv}" in err_text  # only the exports were asked for
    df = results.load(runs)
    back = pd.read_csv(csv)
    assert back["mae"].tolist() == pytest.approx(df["mae"].tolist(), nan_ok=True)
    assert back["method"].tolist() == df["method"].tolist()
    pdf = pd.read_parquet(pq)
    assert pdf["mae"].tolist() == pytest.approx(df["mae"].tolist(), nan_ok=True)
    assert pdf["seed"].tolist() == df["seed"].tolist()
    assert pdf["set.hlc.tau_c"].dropna().tolist() == df["set.hlc.tau_c"].dropna().tolist()


def test_parquet_without_pyarrow_is_one_line(runs, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    assert main(["report", "--runs", str(runs), "--parquet", str(tmp_path / "r.parquet")]) == 2
    err_text = capsys.readouterr().err
    assert err_text.count("\n") == 1 and "pip install 'hlc-bench[parquet]'" in err_text
    assert err_text.startswith(f"error: {tmp_path / 'r.parquet'}: writing parquet needs pyarrow")
    assert not (tmp_path / "r.parquet").exists()
