"""`bench check --thresholds`: passing and failing thresholds, relative improvements, missing
runs, malformed files, the shipped synthetic thresholds."""
import json

import numpy as np
import pytest

from bench.cli import main
from bench.thresholds import BUILTIN_DIR, build_checks, load_thresholds, metric_name
from test_cli_fakemethod import fabricate

AOIS = ("SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE")


def _err(scale, seed):
    return scale * np.random.default_rng(seed).normal(0, 1, (20, 20)).astype(np.float32)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("check_runs")
    for aoi in AOIS[:2]:
        for seed in (0, 1):
            fabricate(out, "eogs", aoi, seed, _err(2.0, seed))  # MAE ~1.6
            fabricate(out, "hlcgs", aoi, seed, _err(1.0, seed))  # half the error
    return out


def check(capsys, runs, tmp_path, text, suffix=".toml"):
    path = tmp_path / f"t{suffix}"
    path.write_text(text)
    code = main(["check", "--thresholds", str(path), "--runs", str(runs)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_metric_names():
    assert metric_name("mae") == "mae" and metric_name("pag_2_5") == "pag_2.5"
    assert metric_name("pag_2.5") == "pag_2.5" and metric_name("pag_1") == "pag_1"
    assert metric_name("maee") is None


def test_passing_thresholds(runs, tmp_path, capsys):
    code, out, err = check(capsys, runs, tmp_path, """
[select]
aois = ["SYN_SUBURB", "SYN_DOWNTOWN"]
[[limit]]
methods = ["eogs", "hlcgs"]
mae_max = 2.0
pag_2_5_min = 60.0
"pag_7.5_min" = 99.0
[[improvement]]
method = "hlcgs"
over = "eogs"
metric = "mae"
min_relative = 0.45
[[improvement]]
method = "hlcgs"
over = "eogs"
metric = "pag_2.5"
min_relative = 0.05
aois = ["SYN_SUBURB"]
""")
    assert code == 0, out + err
    assert "15 of 15 check(s) passed" in out
    assert "ok   hlcgs over eogs on SYN_SUBURB: relative mae improvement >= +45.0%" in out
    assert "+50.0%" in out  # exactly half the error


def test_failing_thresholds_list_what_falls_short(runs, tmp_path, capsys):
    code, out, err = check(capsys, runs, tmp_path, """
[select]
aois = ["SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE"]
[[limit]]
method = "eogs"
mae_max = 1.0
[[limit]]
method = "hlcgs"
aois = ["SYN_SUBURB"]
mae_max = 1.0
[[improvement]]
method = "eogs"
over = "hlcgs"
metric = "mae"
min_relative = 0.0
aois = ["SYN_SUBURB"]
""")
    assert code == 1
    short = [ln for ln in err.splitlines() if ln.startswith("  - ")]
    assert len(short) == 4
    mae = np.mean([np.abs(_err(2.0, s)).mean() for s in (0, 1)])
    assert f"  - eogs on SYN_SUBURB: mae <= 1: mae = {mae:.4g} (mean of 2 seed(s))" in short
    assert "  - eogs on SYN_HILLSIDE: mae <= 1: no finished run of eogs on SYN_HILLSIDE with mae" in short
    assert any("eogs over hlcgs on SYN_SUBURB" in s and "-100.0%" in s for s in short)
    assert "ok   hlcgs on SYN_SUBURB: mae <= 1" in out
    assert "4 check(s) fall short:" in err


def test_json_thresholds_and_builtin_name(runs, tmp_path, capsys):
    code, out, _ = check(capsys, runs, tmp_path, json.dumps(
        {"limit": [{"method": "hlcgs", "aois": ["SYN_SUBURB"], "rmse_max": 5}]}), ".json")
    assert code == 0 and "1 of 1 check(s) passed" in out
    assert load_thresholds("synthetic")["_path"] == str(BUILTIN_DIR / "synthetic.toml")


@pytest.mark.parametrize("text, message", [
    ("[[limit]\nmethod = 1", "not valid TOML"),
    ("[[limit]]\nmethod = \"eogs\"\nmaee_max = 1", "limit #1: unknown key 'maee_max'"),
    ("[[limit]]\nmethod = \"eogs\"", "limit #1: no <metric>_max / <metric>_min bound"),
    ("[[limit]]\nmethod = \"nope\"\nmae_max = 1", "limit #1: unknown method 'nope'"),
    ("[[limit]]\nmethod = \"eogs\"\nmae_max = \"x\"", "limit #1: mae_max must be a number"),
    ("[[limit]]\nmae_max = 1", "method / methods must be a name or a list"),
    ("[[improvement]]\nmethod = \"hlcgs\"\nmetric = \"mae\"\nmin_relative = 0.1",
     "improvement #1: missing over"),
    ("[[improvement]]\nmethod = \"hlcgs\"\nover = \"eogs\"\nmetric = \"iou\"\nmin_relative = 0",
     "improvement #1: unknown metric 'iou'"),
    ("[limits]\nx = 1", "unknown section(s) limits"),
    ("description = \"nothing\"", "no [[limit]] or [[improvement]] entry"),
    ("[select]\nfoo = 1\n[[limit]]\nmethod = \"eogs\"\nmae_max = 1", "[select] takes preset"),
])
def test_malformed_thresholds_are_one_line_errors(runs, tmp_path, capsys, text, message):
    code, out, err = check(capsys, runs, tmp_path, text)
    assert code == 2 and err.startswith("error: ") and message in err and err.count("\n") == 1, err


def test_missing_file_and_runs(runs, tmp_path, capsys):
    assert main(["check", "--thresholds", str(tmp_path / "none.toml"), "--runs", str(runs)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["check", "--thresholds", "synthetic", "--runs", str(tmp_path / "x")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_shipped_synthetic_thresholds_cover_the_builtin_aois():
    data = load_thresholds(BUILTIN_DIR / "synthetic.toml")
    assert data["select"]["preset"] == "tiny" and data["select"]["data_preset"] == "tiny"
    checks = build_checks(data, data["select"]["aois"], {"eogs", "hlcgs"})
    from bench.synthetic import BUILTIN_AOIS

    assert {c.aoi for c in checks} == set(BUILTIN_AOIS) and len(BUILTIN_AOIS) == 4
    assert {c.method for c in checks} == {"eogs", "hlcgs"}
    assert sum(c.kind == "improvement" for c in checks) == 4
    assert len(checks) == 2 * 4 * 2 + 4


def test_improvement_with_an_interval_that_excludes_zero_passes(runs, tmp_path, capsys):
    from metrics.paired import paired_bootstrap
    from bench.report.paired_sections import interval_text

    code, out, err = check(capsys, runs, tmp_path, """
[select]
aois = ["SYN_SUBURB", "SYN_DOWNTOWN"]
[[improvement]]
method = "hlcgs"
over = "eogs"
metric = "mae"
min_relative = 0.3
ci_excludes_zero = true
block = 4
""")
    assert code == 0, out + err
    assert "ok   hlcgs over eogs on SYN_SUBURB: relative mae improvement >= +30.0% and its 95 % " \
           "interval excluding 0" in out
    pairs = [(_err(2.0, s).astype(float), _err(1.0, s).astype(float)) for s in (0, 1)]
    d = paired_bootstrap({"SYN_SUBURB": pairs}, metrics=("mae",), block=4).per_aoi["SYN_SUBURB"]["mae"]
    assert d.improves and f"Δmae {interval_text(d)} (95 % interval, seeds x blocks)" in out


def test_improvement_whose_interval_favours_the_other_or_contains_zero_fails(runs, tmp_path,
                                                                             capsys):
    # eogs is 100 % worse: the relative bound -150 % passes, the interval does not
    code, out, err = check(capsys, runs, tmp_path, """
[select]
aois = ["SYN_SUBURB"]
[[improvement]]
method = "eogs"
over = "hlcgs"
metric = "pag_2.5"
min_relative = -1.5
ci_excludes_zero = true
""")
    assert code == 1 and "FAIL eogs over hlcgs on SYN_SUBURB" in out and ": favours hlcgs" in out
    # a gain confined to one 8 x 8 block of 16: positive on average, interval reaching 0
    local = tmp_path / "local"
    for seed in (0, 1):
        base = 1.0 + np.abs(_err(1.0, seed + 5).repeat(2, 0).repeat(2, 1)[:32, :32])
        better = base.copy()
        better[8:16, 8:16] -= 0.5
        fabricate(local, "eogs", "SYN_SUBURB", seed, base)
        fabricate(local, "hlcgs", "SYN_SUBURB", seed, better)
    text = """
[[improvement]]
method = "hlcgs"
over = "eogs"
metric = "mae"
min_relative = 0.0
ci_excludes_zero = {ci}
block = 8
"""
    code, out, err = check(capsys, local, tmp_path, text.format(ci="false"))
    assert code == 0, out + err  # the relative test alone passes
    code, out, err = check(capsys, local, tmp_path, text.format(ci="true"))
    assert code == 1 and "FAIL hlcgs over eogs on SYN_SUBURB" in out
    assert "0.00] 2/2 (95 % interval, seeds x blocks): contains 0" in out
    (tmp_path / "empty").mkdir()
    fabricate(tmp_path / "empty", "eogs", "SYN_SUBURB", 0, _err(1.0, 0))
    fabricate(tmp_path / "empty", "hlcgs", "SYN_SUBURB", 3, _err(1.0, 3))
    code, out, _ = check(capsys, tmp_path / "empty", tmp_path, text.format(ci="true"))
    assert code == 1 and "no paired error maps of hlcgs and eogs on SYN_SUBURB" in out


@pytest.mark.parametrize("extra, message", [
    ("ci_excludes_zero = \"yes\"", "ci_excludes_zero must be true or false"),
    ("ci_excludes_zero = true\nblock = 0", "block must be a whole number of cells >= 1"),
])
def test_malformed_interval_options(runs, tmp_path, capsys, extra, message):
    code, _, err = check(capsys, runs, tmp_path, "[[improvement]]\nmethod = \"hlcgs\"\n"
                         f"over = \"eogs\"\nmetric = \"mae\"\nmin_relative = 0\n{extra}\n")
    assert code == 2 and message in err and err.count("\n") == 1, err
    code, _, err = check(capsys, runs, tmp_path, "[[improvement]]\nmethod = \"hlcgs\"\n"
                         "over = \"eogs\"\nmetric = \"median_ae\"\nmin_relative = 0\n"
                         "ci_excludes_zero = true\n")
    assert code == 2 and "ci_excludes_zero needs metric mae, rmse or pag_*" in err


def test_class_bias_bounds_read_the_records_class_breakdown(tmp_path, capsys):
    """bias_<class>_min / _max bound the mean per-class signed bias over seeds (a compressed
    relief: buildings too low)."""
    runs = tmp_path / "runs"
    for seed, b in ((0, -1.0), (1, -2.0)):
        fabricate(runs, "eogs", "SYN_SUBURB", seed, _err(1.0, seed), extra={"class_breakdown": [
            {"class": "ground", "code": 2, "cells": 10, "bias": 0.5, "mae": 1.0},
            {"class": "building", "code": 6, "cells": 10, "bias": b, "mae": 2.0},
            {"class": "tree", "code": 5, "cells": 0, "bias": float("nan"), "mae": float("nan")}]})
    assert metric_name("bias_building") == "bias_building"
    code, out, _ = check(capsys, runs, tmp_path, """
[[limit]]
method = "eogs"
bias_building_min = -1.6
bias_ground_max = 0.6
""")
    assert code == 0 and "bias_building = -1.5 (mean of 2 seed(s))" in out
    code, out, _ = check(capsys, runs, tmp_path, """
[[limit]]
method = "eogs"
bias_building_min = -1.4
""")
    assert code == 1 and "FAIL eogs on SYN_SUBURB: bias_building >= -1.4: bias_building = -1.5" in out
    code, out, _ = check(capsys, runs, tmp_path, """
[[limit]]
method = "eogs"
bias_tree_min = -1.0
""")
    assert code == 1  # no tree cell in any record: the bound has no value and falls short
