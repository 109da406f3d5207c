"""Claim bounds derived from development-scene runs (bench/thresholds/derive.py, `bench check
--derive`): the rule's numbers worked out by hand on fabricated records with chosen MAE and
PAG_2.5, the file checking the development runs and then test scenes of the same styles
(`styles` entries), reproducibility, and the refusals (test scenes only, one scene per style);
the `styles` key of the thresholds format."""
import math

import numpy as np
import pytest

from bench.cli import main
from bench.thresholds import ThresholdError, build_checks, load_thresholds
from bench.thresholds.derive import outward
from test_cli_fakemethod import fabricate

N = 32 * 32


def error_map(mae, pag):
    """A 32 x 32 signed error map with the given MAE and PAG_2.5: (100 - pag) % of the cells
    at 5 m, the others at the height that makes the mean |e| ``mae``."""
    q = round(N * (100.0 - pag) / 100.0)
    c = (N * mae - 5.0 * q) / (N - q)
    assert 0 <= c <= 2.5
    a = np.full(N, c, np.float64)
    a[:q] = 5.0
    a[::2] *= -1
    return a.reshape(32, 32).astype(np.float32)


# development runs: (scene, seed) -> EOGS MAE, PAG_2.5 and HLC-GS's relative MAE gain
SUBURB = {("SYN_SUBURB", 0): (0.60, 96.875, 0.10), ("SYN_SUBURB", 1): (0.62, 93.75, 0.12),
          ("SYN_SUBURB@1", 0): (0.70, 90.625, 0.08), ("SYN_SUBURB@1", 1): (0.68, 93.75, 0.10),
          ("SYN_SUBURB@2", 0): (0.64, 96.875, 0.11), ("SYN_SUBURB@2", 1): (0.66, 90.625, 0.09)}
DOWNTOWN = {("SYN_DOWNTOWN@1", 0): (1.80, 81.25, -0.05), ("SYN_DOWNTOWN@1", 1): (2.00, 78.125, 0.05),
            ("SYN_DOWNTOWN@2", 0): (1.90, 81.25, 0.00), ("SYN_DOWNTOWN@2", 1): (2.10, 75.0, 0.02)}


BUILDINGS = {"class_breakdown": [{"class": "building", "bias": -1.0, "mae": 1.0, "cells": 12}]}


def fabricate_runs(out, table):
    for (aoi, seed), (mae, pag, gain) in table.items():
        fabricate(out, "eogs", aoi, seed, error_map(mae, pag), extra=BUILDINGS)
        fabricate(out, "hlcgs", aoi, seed, error_map(mae * (1 - gain), pag), extra=BUILDINGS)


@pytest.fixture(scope="module")
def dev(tmp_path_factory):
    out = tmp_path_factory.mktemp("dev")
    fabricate_runs(out, {**SUBURB, **DOWNTOWN})
    fabricate_runs(out, {("SYN_SUBURB@100", 0): (0.1, 100.0, 0.5)})  # a test scene: left out
    return out


@pytest.fixture(scope="module")
def derived(dev, tmp_path_factory):
    path = tmp_path_factory.mktemp("derived") / "claim.toml"
    assert main(["check", "--derive", str(path), "--runs", str(dev)]) == 0
    return path


def _entry(data, kind, method, style):
    (e,) = [e for e in data[kind] if e["method"] == method and e["styles"] == [style]]
    return e


def test_the_rule_by_hand(derived):
    data = load_thresholds(derived)
    suburb = _entry(data, "limit", "eogs", "SYN_SUBURB")
    # MAE 0.60 0.62 0.70 0.68 0.64 0.66: mean 0.65, sd sqrt(0.007 / 5) = 0.03742;
    # 0.65 + 3 x 0.03742 = 0.7622 -> up to 0.77
    assert suburb["mae_max"] == 0.77
    # PAG_2.5 mean 93.75, sd sqrt(4 x 3.125^2 / 5) = 2.795; 93.75 - 8.385 = 85.37 -> down 85.0
    assert suburb["pag_2_5_min"] == 85.0
    assert suburb["bias_building_min"] == -1.5  # the backbone's target, not derived
    gain = _entry(data, "improvement", "hlcgs", "SYN_SUBURB")
    # gains 0.10 0.12 0.08 0.10 0.11 0.09: mean 0.10, sd sqrt(0.001 / 5) = 0.01414;
    # 0.10 - 0.0424 = 0.0576 -> down to 0.05; above 0: the interval must exclude 0 too
    assert (gain["over"], gain["metric"], gain["min_relative"]) == ("eogs", "mae", 0.05)
    assert gain["ci_excludes_zero"] is True
    down = _entry(data, "improvement", "hlcgs", "SYN_DOWNTOWN")
    g = np.array([-0.05, 0.05, 0.0, 0.02])
    assert down["min_relative"] == math.floor((g.mean() - 3 * g.std(ddof=1)) * 100) / 100
    assert down["min_relative"] == -0.13 and "ci_excludes_zero" not in down  # 0.005 - 0.126
    m = np.array([1.80, 2.00, 1.90, 2.10])
    assert _entry(data, "limit", "eogs", "SYN_DOWNTOWN")["mae_max"] == pytest.approx(
        math.ceil((m.mean() + 3 * m.std(ddof=1)) * 100) / 100)  # 1.95 + 0.387 -> 2.34
    assert data["select"] == {"preset": "cpu", "data_preset": "tiny"}
    assert len(data["limit"]) == 4 and len(data["improvement"]) == 2


def test_the_header_states_rule_records_and_what_was_left_out(derived, dev):
    text = derived.read_text()
    flat = " ".join(line.lstrip("# ") for line in text.splitlines())  # the header unwrapped
    assert text.startswith("# Claim bounds derived from development-scene runs")
    assert f"python -m bench check --derive {derived} --runs {dev}" in text
    assert "mae_max = mean + 3 sd rounded up to 0.01" in flat
    assert "SYN_SUBURB (SYN_SUBURB, SYN_SUBURB@1, SYN_SUBURB@2)" in flat
    assert "Left out (not development scenes): SYN_SUBURB@100." in flat
    assert "0.6500  0.0374" in text  # the statistics behind the bound


def test_derived_again_is_the_same_file(derived, dev, tmp_path):
    again = tmp_path / "again.toml"
    assert main(["check", "--derive", str(again), "--runs", str(dev)]) == 0
    assert again.read_text().replace(str(again), str(derived)) == derived.read_text()


def test_the_bounds_hold_on_their_runs_and_are_checked_on_test_scenes(derived, dev, tmp_path,
                                                                       capsys):
    assert main(["check", "--thresholds", str(derived), "--runs", str(dev)]) == 0
    out = capsys.readouterr().out
    # the development runs only: the test scene SYN_SUBURB@100 is checked too (it is there)
    assert "eogs on SYN_SUBURB@2: mae <= 0.77" in out
    test = tmp_path / "test"
    fabricate_runs(test, {("SYN_SUBURB@100", 0): (0.66, 93.75, 0.10),
                          ("SYN_SUBURB@100", 1): (0.64, 93.75, 0.10),
                          ("SYN_SUBURB@101", 0): (0.90, 93.75, 0.10),  # worse than 0.77
                          ("SYN_SUBURB@101", 1): (0.90, 93.75, 0.10),
                          ("SYN_DOWNTOWN@100", 0): (1.9, 78.125, 0.0),
                          ("SYN_DOWNTOWN@100", 1): (1.9, 78.125, 0.0)})
    assert main(["check", "--thresholds", str(derived), "--runs", str(test)]) == 1
    out = capsys.readouterr().out
    assert "ok   eogs on SYN_SUBURB@100: mae <= 0.77: mae = 0.65" in out
    assert "FAIL eogs on SYN_SUBURB@101: mae <= 0.77: mae = 0.9" in out
    assert "ok   hlcgs over eogs on SYN_DOWNTOWN@100" in out


def test_nothing_is_derived_from_test_scenes(tmp_path, capsys):
    fabricate_runs(tmp_path / "runs", {("SYN_SUBURB@100", 0): (0.6, 90.625, 0.1)})
    code = main(["check", "--derive", str(tmp_path / "t.toml"), "--runs", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "no run on a development scene" in err
    assert "found SYN_SUBURB@100" in err and not (tmp_path / "t.toml").exists()


def test_a_style_needs_two_development_scenes(tmp_path, capsys):
    fabricate_runs(tmp_path / "runs", {k: v for k, v in SUBURB.items() if k[0] == "SYN_SUBURB"})
    code = main(["check", "--derive", str(tmp_path / "t.toml"), "--runs", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "eogs has runs on 1 development scene(s) of style SYN_SUBURB (SYN_SUBURB); the rule " \
           "needs 2" in err


def test_outward_rounding():
    assert outward(0.7622, 0.01, up=True) == 0.77 and outward(85.37, 0.5, up=False) == 85.0
    assert outward(0.77, 0.01, up=True) == 0.77  # a multiple stays (no float drift upward)
    assert outward(-0.1661, 0.01, up=False) == -0.17


def test_styles_pick_the_checked_aois(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text('[[limit]]\nmethod = "eogs"\nstyles = ["SYN_SUBURB"]\nmae_max = 1.0\n')
    data = load_thresholds(path)
    aois = ["SYN_DOWNTOWN@1", "SYN_SUBURB", "SYN_SUBURB@100", "JAX_004"]
    assert [c.aoi for c in build_checks(data, aois, {"eogs"})] == ["SYN_SUBURB",
                                                                   "SYN_SUBURB@100"]
    with pytest.raises(ThresholdError, match="styles: no checked AOI of style\\(s\\) SYN_SUBURB "
                                             "\\(checked: JAX_004\\)"):
        build_checks(data, ["JAX_004"], {"eogs"})
    path.write_text('[[limit]]\nmethod = "eogs"\nstyles = ["SYN_SUBURB"]\naois = "all"\n'
                    'mae_max = 1.0\n')
    with pytest.raises(ThresholdError, match="limit #1: give aois or styles, not both"):
        build_checks(load_thresholds(path), aois, {"eogs"})
    path.write_text('[[improvement]]\nmethod = "hlcgs"\nover = "eogs"\nmetric = "mae"\n'
                    'min_relative = 0.0\nstyles = []\n')
    with pytest.raises(ThresholdError, match="styles must be a style name or a list"):
        build_checks(load_thresholds(path), aois, {"eogs", "hlcgs"})


def test_preset_goes_with_derive(tmp_path, capsys):
    assert main(["check", "--thresholds", "synthetic", "--runs", str(tmp_path),
                 "--preset", "cpu"]) == 2
    assert "--preset goes with --derive" in capsys.readouterr().err
