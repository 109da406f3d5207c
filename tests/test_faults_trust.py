"""Hostile or careless inputs that must not be trusted (issue 27): a checkpoint runs no code, a
name from a record becomes no path outside the output folder, an impossible metric is no result,
a failed run does not pass a check, and the CLI's refusals are one line with exit 2."""
import json

import numpy as np
import pytest

import test_cli_fakemethod  # noqa: F401 -- registers the fake methods
from bench import records
from bench.cli import main
from test_cli_fakemethod import fabricate, fake_aoi_data
from test_faults import _one_line

AOI = "SYN_SUBURB"


def _edit_record(folder, **changes):
    path = folder / "record.json"
    rec = json.loads(path.read_text())
    for key, v in changes.items():
        if v is None:
            rec.pop(key, None)
        else:
            rec[key] = v
    path.write_text(json.dumps(rec))
    return path


def _files(root):
    return {p for p in root.rglob("*") if p.is_file()}


# ------------------------------------------------------------ 1. checkpoints run no code

class _Evil:
    """Unpickling this calls ``open(marker, "w")``: what a crafted checkpoint would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


@pytest.mark.parametrize("relist", [False, True], ids=["sha-mismatch", "sha-relisted"])
def test_crafted_checkpoint_creates_nothing_and_is_refused(tiny_root, tmp_path, capsys, relist):
    import torch

    from metrics.truth import file_digest

    out, marker = tmp_path / "runs", tmp_path / "pwned"
    common = ["--aois", AOI, "--data-root", str(tiny_root), "--preset", "tiny", "--out", str(out)]
    assert main(["run", "--methods", "test-plane", *common]) == 0
    (src,) = records.load_records(out)
    ckpt = src.folder / "checkpoint.pt"
    torch.save(_Evil(marker), ckpt)
    if relist:  # the record edited to list the crafted file: weights_only must still refuse it
        outputs = dict(src.record["outputs"], **{"checkpoint.pt": file_digest(ckpt)})
        _edit_record(src.folder, outputs=outputs)
    capsys.readouterr()
    assert main(["run", "--methods", "test-reuse", *common]) == 1
    assert not marker.exists()
    (rec,) = [r.record for r in records.load_records(out) if r.record["method"] == "test-reuse"]
    assert rec["status"] == "failed" and rec["error"]["type"] == "CheckpointError"
    msg = _one_line(rec["error"]["message"])
    assert str(ckpt) in msg
    assert ("weights_only=True" if relist else "its record lists") in msg
    assert f"FAILED: CheckpointError: {ckpt}" in capsys.readouterr().err


def test_state_dict_with_numpy_arrays_loads_weights_only(tmp_path):
    """hlcgs keeps its pre-HLC risk raster as a float32 array: allowlisted, and read back."""
    import torch

    from bench.checkpoints import load_checkpoint
    from metrics.truth import file_digest

    folder = records.run_dir(tmp_path, AOI, "hlcgs", "0-abc")
    st = records.Staging(folder)
    state = {"step": 3, "rng": (3, (1, 2), None), "t": torch.ones(2),
             "R_HLC_pre": {"raster": np.arange(6, dtype=np.float32).reshape(2, 3),
                           "grid": {"transform": (1.0, 0.0), "crs": "EPSG:32617"}}}
    torch.save(state, st.path / "checkpoint.pt")
    st.commit({"status": "ok", "method": "hlcgs", "aoi": AOI, "seed": 0,
               "outputs": {"checkpoint.pt": file_digest(st.path / "checkpoint.pt")}})
    got, digest = load_checkpoint(folder, "cpu")
    assert digest == file_digest(folder / "checkpoint.pt")
    assert got["R_HLC_pre"]["raster"].dtype == np.float32 and got["rng"] == (3, (1, 2), None)
    np.testing.assert_array_equal(got["R_HLC_pre"]["raster"], state["R_HLC_pre"]["raster"])


# ------------------------------------------------------------ 2. names from records

@pytest.mark.parametrize("name", ["../../../x", "a/b", "..", ".hidden"])
def test_traversal_record_writes_nothing_outside_the_output_folder(tmp_path, capsys, name):
    runs, out = tmp_path / "work" / "runs", tmp_path / "work" / "out"
    fabricate(runs, "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    bad = fabricate(runs, "hlcgs", AOI, 0, np.full((8, 8), 0.5, np.float32))
    path = _edit_record(bad, aoi=name)
    before = _files(tmp_path)
    assert main(["report", "--runs", str(runs), "--out", str(out / "r.md"),
                 "--figures", str(out / "figs")]) == 0
    assert main(["report", "--runs", str(runs), "--html", str(out / "html")]) == 0
    new = _files(tmp_path) - before
    assert new and all(out in p.parents for p in new), sorted(new)
    warnings = [ln for ln in capsys.readouterr().err.splitlines() if "skipped" in ln]
    assert len(warnings) == 2 and all(str(path) in w and "aoi: expected an AOI name" in w
                                      for w in warnings)


def test_writers_refuse_a_name_that_is_no_path_part(tmp_path):
    from bench.report.figures import combined_path

    with pytest.raises(ValueError, match="AOI '../x' is not a usable name"):
        combined_path(tmp_path, "../x", "dsm")
    with pytest.raises(ValueError, match="method 'a/b' is not a usable name"):
        records.run_dir(tmp_path, AOI, "a/b", "0-abc")
    assert combined_path(tmp_path, AOI, "dsm") == tmp_path / f"{AOI}_dsm.png"


def test_thresholds_and_data_root_names_follow_the_rule(tiny_root, tmp_path, capsys):
    fabricate(tmp_path / "runs", "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    t = tmp_path / "t.toml"
    t.write_text('[[limit]]\nmethod = "eogs"\naois = ["../x"]\nmae_max = 1.5\n')
    assert main(["check", "--thresholds", str(t), "--runs", str(tmp_path / "runs")]) == 2
    assert "'../x' is not a usable name" in _one_line(capsys.readouterr().err)
    root = tmp_path / "data"
    (root / "rpcs" / "my aoi").mkdir(parents=True)
    (root / "rpcs" / "my aoi" / "a.json").write_text("{}")
    assert main(["data", "verify", "--data-root", str(root)]) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(root / "rpcs" / "my aoi") in err and "not a usable name" in err


# ------------------------------------------------------------ 3. impossible metrics

IMPOSSIBLE = [("mae", -5.0, "metrics.mae: -5 is impossible (mae is >= 0)"),
              ("rmse", -0.1, "metrics.rmse: -0.1 is impossible"),
              ("median_ae", -1.0, "metrics.median_ae: -1 is impossible"),
              ("pag_2.5", 101.0, "metrics.pag_2.5: 101 is impossible (pag_2.5 is [0, 100])"),
              ("completeness", 1.5, "metrics.completeness: 1.5 is impossible"),
              ("n_eval", -3, "metrics.n_eval: -3 is impossible")]


@pytest.mark.parametrize("key, value, problem", IMPOSSIBLE, ids=[k for k, _, _ in IMPOSSIBLE])
def test_impossible_metric_is_skipped_with_a_warning_and_refused_strict(tmp_path, capsys, key,
                                                                        value, problem):
    runs = tmp_path / "runs"
    fabricate(runs, "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    bad = fabricate(runs, "hlcgs", AOI, 0, np.full((8, 8), 0.5, np.float32))
    rec = json.loads((bad / "record.json").read_text())
    path = _edit_record(bad, metrics=dict(rec["metrics"], **{key: value}))
    assert main(["report", "--runs", str(runs)]) == 0
    cap = capsys.readouterr()
    (warning,) = [ln for ln in cap.err.splitlines() if "skipped" in ln]
    assert str(path) in warning and problem in warning
    assert "| hlcgs |" not in cap.out  # never ranked
    t = tmp_path / "t.toml"
    t.write_text('[[limit]]\nmethod = "hlcgs"\naois = ["SYN_SUBURB"]\nmae_max = 1.5\n')
    assert main(["check", "--thresholds", str(t), "--runs", str(runs)]) == 1
    assert "FAIL hlcgs on SYN_SUBURB: mae <= 1.5: no finished run" in capsys.readouterr().out
    assert main(["check", "--thresholds", str(t), "--runs", str(runs), "--strict"]) == 2
    assert problem in _one_line(capsys.readouterr().err)


# ------------------------------------------------------------ 4. failed runs fail the check

@pytest.mark.parametrize("allow", [False, True])
def test_check_fails_on_a_failed_run_in_its_selection(tmp_path, capsys, allow):
    runs = tmp_path / "runs"
    fabricate(runs, "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    failed = fabricate(runs, "eogs", AOI, 1, np.full((8, 8), 1.0, np.float32))
    _edit_record(failed, status="failed", metrics=None,
                 error={"type": "FloatingPointError", "message": "non-finite loss at step 3"})
    _edit_record(fabricate(runs, "eogs", "SYN_DOWNTOWN", 1, np.full((8, 8), 1.0, np.float32)),
                 status="failed")
    t = tmp_path / "t.toml"
    t.write_text(("[select]\nallow_failed = true\n" if allow else "")
                 + '[[limit]]\nmethod = "eogs"\naois = ["SYN_SUBURB"]\nmae_max = 1.5\n')
    code = main(["check", "--thresholds", str(t), "--runs", str(runs)])
    cap = capsys.readouterr()
    line = f"failed run eogs on {AOI} seed 1: {failed} (FloatingPointError: non-finite loss"
    assert code == (0 if allow else 1)
    assert ("note " if allow else "FAIL ") + line in cap.out
    assert "SYN_DOWNTOWN" not in cap.out  # not an AOI of the check
    assert "1 of 1 check(s) passed" in cap.out and "1 failed run(s)" in cap.out
    if not allow:
        assert f"failed run {failed}" in cap.err
    t.write_text('[select]\nallow_failed = "yes"\n[[limit]]\nmethod = "eogs"\nmae_max = 1.5\n')
    assert main(["check", "--thresholds", str(t), "--runs", str(runs)]) == 2
    assert "allow_failed must be true or false" in _one_line(capsys.readouterr().err)


# ------------------------------------------------------------ 7. records without metrics

@pytest.mark.parametrize("metrics, problem", [
    (None, "metrics: null, but the run's inputs include the truth DSM truth/SYN_SUBURB/"),
    ("absent", "missing field 'metrics'")])
def test_record_without_metrics_on_an_aoi_with_truth_is_flagged(tmp_path, capsys, metrics,
                                                                 problem):
    runs, data = tmp_path / "runs", tmp_path / "data"
    fake_aoi_data(data, AOI, (8, 8))
    fabricate(runs, "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32), data_root=data)
    bad = fabricate(runs, "hlcgs", AOI, 0, np.full((8, 8), 0.5, np.float32), data_root=data)
    rec = json.loads((bad / "record.json").read_text())
    rec.pop("metrics") if metrics == "absent" else rec.update(metrics=None)
    (bad / "record.json").write_text(json.dumps(rec))
    assert main(["report", "--runs", str(runs)]) == 0
    cap = capsys.readouterr()
    (warning,) = [ln for ln in cap.err.splitlines() if "skipped" in ln]
    assert str(bad / "record.json") in warning and problem in warning
    assert "no truth" not in cap.out


def test_record_of_an_aoi_without_truth_still_reads(tmp_path):
    from bench.record_schema import record_problems

    rec = {"status": "ok", "method": "eogs", "aoi": AOI, "seed": 0, "metrics": None,
           "inputs": {"fingerprint": "fp", "files": {f"images/{AOI}/a.tif": "x"}}}
    assert record_problems(rec) == []
    assert record_problems(dict(rec, status="failed", metrics=None)) == []
