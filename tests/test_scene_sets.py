"""Synthetic scenes addressable by data seed (STYLE@N, bench/scenes.py) and the development /
test data seeds (bench/scene_sets.py): the names and their errors, the generated data (another
draw than data seed 0, the same on regeneration, cached like ``data synth --seed N``), `bench
run --aois / --data-seeds` expansions, and one run of a scene end to end (record, run folder,
hash, report inputs). Everything on the `tiny` data preset, in a private cache."""
from __future__ import annotations

import numpy as np
import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench.cli import main
from bench.scene_sets import (DEFAULT_SEEDS, DEVELOPMENT, TEST, expand_styles, parse_data_seeds,
                              scene_set)
from bench.scenes import canonical_scene, scene_folder, split_scene
from methods.names import name_problem

STYLES = ["SYN_SUBURB", "SYN_DOWNTOWN", "SYN_HILLSIDE", "SYN_LAYERED"]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A private project cache: scenes are generated into it on first use."""
    monkeypatch.setenv("HLCBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def dry(capsys, *argv):
    preset = [] if "--data-root" in argv else ["--data-preset", "tiny"]
    code = main(["run", "--dry-run", *preset, "--methods", "test-plane", *map(str, argv)])
    cap = capsys.readouterr()
    rows = [ln.split("\t") for ln in cap.out.splitlines() if ln.startswith(("run\t", "done\t"))]
    return code, rows, cap.err


def test_scene_names_and_their_canonical_spelling():
    assert split_scene("SYN_DOWNTOWN") == ("SYN_DOWNTOWN", 0)
    assert split_scene("SYN_DOWNTOWN@3") == ("SYN_DOWNTOWN", 3)
    assert split_scene("SYN_LAYERED@105") == ("SYN_LAYERED", 105)
    assert canonical_scene("SYN_SUBURB@0") == "SYN_SUBURB"  # data seed 0 is the plain AOI
    assert canonical_scene("SYN_SUBURB@03") == "SYN_SUBURB@3"
    assert scene_folder("SYN_SUBURB@3", synthetic=True) == "SYN_SUBURB"
    assert scene_folder("SYN_SUBURB@3", synthetic=False) == "SYN_SUBURB@3"  # a user's AOI name
    assert scene_folder("JAX_004", synthetic=True) == "JAX_004"
    # the one name rule admits '@' only as a trailing data seed
    assert name_problem("SYN_DOWNTOWN@3") is None
    for bad in ("SYN_DOWNTOWN@", "@3", "A@3@4", "A@b", "A@-1", "../A@3"):
        assert "is not a usable name" in name_problem(bad), bad


@pytest.mark.parametrize("name, message", [
    ("SYN_DOWNTOWN@", "SYN_DOWNTOWN@: no data seed after '@' (STYLE@N, N an integer >= 0)"),
    ("SYN_NOPE@2", "SYN_NOPE@2: unknown AOI SYN_NOPE; available: SYN_SUBURB, SYN_DOWNTOWN, "
                   "SYN_HILLSIDE, SYN_LAYERED"),
    ("SYN_DOWNTOWN@-1", "SYN_DOWNTOWN@-1: data seed -1 is not an integer >= 0"),
    ("SYN_DOWNTOWN@2.5", "SYN_DOWNTOWN@2.5: data seed 2.5 is not an integer >= 0"),
])
def test_bad_scene_names_are_one_line_errors(name, message, cache, tmp_path, capsys):
    with pytest.raises(ValueError) as exc:
        split_scene(name)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    code, rows, err = dry(capsys, "--aois", name, "--out", tmp_path / "runs")
    assert code == 2 and rows == []
    assert err == f"error: --aois: {exc.value}\n"
    assert not cache.exists()  # refused before any scene is generated


def test_a_data_seed_is_another_draw_and_the_same_on_regeneration(cache, tmp_path):
    from bench.synthetic import ensure_scene, generate, synthetic_scene
    from metrics.layout import AOIPaths

    s3 = synthetic_scene("SYN_DOWNTOWN@3", "tiny")
    s0 = synthetic_scene("SYN_DOWNTOWN", "tiny")
    assert (s3.name, s0.name) == ("SYN_DOWNTOWN@3", "SYN_DOWNTOWN")
    assert s3.truth.shape == s0.truth.shape
    assert np.abs(s3.truth.dsm - s0.truth.dsm).mean() > 1.0  # another scene, not noise
    # cached exactly as `data synth --seed 3` writes it: the style's folder, seed 3's root
    root, folder = ensure_scene("SYN_DOWNTOWN@3", "tiny")
    assert (root, folder) == (cache / "synthetic" / "tiny-seed3", "SYN_DOWNTOWN")
    assert not AOIPaths(root, "SYN_DOWNTOWN@3").rpcs.exists()
    # generated again from nothing: the same truth and the same images
    generate(tmp_path / "again", ["SYN_DOWNTOWN"], "tiny", seed=3)
    from bench.dataset import read_aoi

    again = read_aoi(tmp_path / "again", "SYN_DOWNTOWN")
    np.testing.assert_array_equal(again.truth.dsm, s3.truth.dsm)
    np.testing.assert_array_equal(again.views[0].image, s3.views[0].image)
    assert synthetic_scene("SYN_DOWNTOWN", "tiny", seed=3).name == "SYN_DOWNTOWN@3"
    with pytest.raises(ValueError, match="the name's data seed is 3"):
        synthetic_scene("SYN_DOWNTOWN@3", "tiny", seed=4)


def test_data_seeds_expand_as_documented():
    assert parse_data_seeds("1-3") == [1, 2, 3]
    assert parse_data_seeds("1,2,5") == [1, 2, 5]
    assert parse_data_seeds("1-3, 7,2") == [1, 2, 3, 7]  # duplicates dropped, order kept
    assert parse_data_seeds("dev") == [1, 2, 3] and parse_data_seeds("test") == [100, 101, 102]
    for bad, why in (("", "'' is not a seed or a range"), ("a", "'a' is not a seed"),
                     ("-1", "'-1' is not a seed"), ("1--2", "'1--2' is not a seed"),
                     ("3-1", "range 3-1 is empty (write it 1-3)")):
        with pytest.raises(ValueError, match="^--data-seeds ") as exc:
            parse_data_seeds(bad)
        assert why in str(exc.value), bad
    assert expand_styles(["SYN_SUBURB", "SYN_HILLSIDE"], [0, 2]) == [
        "SYN_SUBURB", "SYN_SUBURB@2", "SYN_HILLSIDE", "SYN_HILLSIDE@2"]


def test_development_and_test_scenes_are_disjoint():
    assert not set(DEVELOPMENT) & set(TEST)
    assert {0, 1} <= set(DEVELOPMENT)  # the built-in AOIs and docs/real-scale.md's scenes
    assert len(DEFAULT_SEEDS["dev"]) == len(DEFAULT_SEEDS["test"]) == 3
    assert set(DEFAULT_SEEDS["dev"]) <= set(DEVELOPMENT)
    assert set(DEFAULT_SEEDS["test"]) <= set(TEST)
    assert scene_set("SYN_SUBURB") == scene_set("SYN_SUBURB@1") == "development"
    assert scene_set("SYN_SUBURB@100") == scene_set("SYN_LAYERED@109") == "test"
    assert scene_set("SYN_SUBURB@50") is None  # unassigned
    assert scene_set("JAX_004") is None and scene_set("SYN_SUBURB@") is None


def test_run_selects_scenes_by_name_set_and_data_seeds(cache, tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    code, rows, err = dry(capsys, "--aois", "dev", "--out", out)
    assert code == 0, err
    assert [r[2] for r in rows] == [f"{s}@{n}" for s in STYLES for n in (1, 2, 3)]
    code, rows, _ = dry(capsys, "--data-seeds", "test", "--aois", "SYN_SUBURB", "--out", out)
    assert code == 0 and [r[2] for r in rows] == ["SYN_SUBURB@100", "SYN_SUBURB@101",
                                                  "SYN_SUBURB@102"]
    code, rows, _ = dry(capsys, "--aois", "SYN_HILLSIDE,SYN_SUBURB", "--data-seeds", "0,4-5",
                        "--out", out)
    assert code == 0 and [r[2] for r in rows] == [
        "SYN_HILLSIDE", "SYN_HILLSIDE@4", "SYN_HILLSIDE@5", "SYN_SUBURB", "SYN_SUBURB@4",
        "SYN_SUBURB@5"]
    # one run mixes data seeds: STYLE@0 is the plain AOI, each scene its own run hash
    code, rows, _ = dry(capsys, "--aois", "SYN_DOWNTOWN,SYN_DOWNTOWN@0,SYN_DOWNTOWN@3",
                        "--out", out)
    assert code == 0 and [r[2] for r in rows] == ["SYN_DOWNTOWN", "SYN_DOWNTOWN@3"]
    assert rows[0][4] != rows[1][4]
    for argv, message in (
            (["--aois", "dev", "--data-seeds", "1"], "--aois dev picks the data seeds itself"),
            (["--aois", "SYN_SUBURB@2", "--data-seeds", "1"],
             "--aois SYN_SUBURB@2 names its data seed already"),
            (["--aois", "SYN_SUBURB@0", "--data-seeds", "1"],
             "--aois SYN_SUBURB@0 names its data seed already"),
            (["--data-seeds", "x"], "--data-seeds 'x': 'x' is not a seed or a range"),
            (["--data-root", tiny_root, "--data-seeds", "1"],
             "--data-seeds applies to the built-in synthetic AOIs, not to --data-root")):
        code, rows, err = dry(capsys, *argv, "--out", out)
        assert code == 2 and rows == [] and message in err and err.count("\n") == 1, argv


def test_a_scene_runs_end_to_end_under_its_own_name(cache, tmp_path, capsys):
    from bench import records
    from bench.report.inputs import aoi_inputs
    from bench.report.runs import Run
    from bench.run_record import record_problems

    out = tmp_path / "runs"
    code = main(["run", "--methods", "test-plane", "--aois", "SYN_SUBURB@2",
                 "--data-preset", "tiny", "--preset", "tiny", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    (r,) = records.load_records(out)
    rec = r.record
    assert rec["status"] == "ok" and rec["aoi"] == "SYN_SUBURB@2" and rec["metrics"]
    assert r.folder.parent == out / "SYN_SUBURB@2" / "test-plane"
    assert rec["data"]["root"] == str(cache / "synthetic" / "tiny-seed2")
    assert rec["data"]["synthetic_preset"] == "tiny"
    assert "truth/SYN_SUBURB/SYN_SUBURB_DSM.tif" in rec["inputs"]["files"]
    assert record_problems(rec) == []
    # the same files as a --data-root run of the style: the same run hash
    code = main(["run", "--dry-run", "--methods", "test-plane", "--aois", "SYN_SUBURB",
                 "--data-root", rec["data"]["root"], "--preset", "tiny", "--out", str(out)])
    dry_rows = [ln.split("\t") for ln in capsys.readouterr().out.splitlines()
                if ln.startswith("run\t")]
    assert code == 0 and dry_rows[0][4] == r.folder.name
    # the report finds the scene's truth and input view through the style's folder
    inputs = aoi_inputs("SYN_SUBURB@2", [Run(rec, r.folder)])
    assert inputs.notes == []
    assert inputs.truth_file == "truth/SYN_SUBURB/SYN_SUBURB_DSM.tif"
    assert inputs.view_file.startswith("images/SYN_SUBURB/")
    from bench.synthetic import synthetic_scene

    np.testing.assert_array_equal(inputs.truth.data,
                                  synthetic_scene("SYN_SUBURB@2", "tiny").truth.dsm)
    # a record whose null metrics hide the scene's truth is still caught
    assert record_problems(dict(rec, metrics=None)) == [
        "metrics: null, but the run's inputs include the truth DSM truth/SYN_SUBURB/SYN_SUBURB_DSM.tif"]
