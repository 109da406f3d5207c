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
from test_faults import _edit_first_json, _one_line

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
    from bench.run_record import record_problems

    rec = {"status": "ok", "method": "eogs", "aoi": AOI, "seed": 0, "metrics": None,
           "inputs": {"fingerprint": "fp", "files": {f"images/{AOI}/a.tif": "x"}}}
    assert record_problems(rec) == []
    assert record_problems(dict(rec, status="failed", metrics=None)) == []


# ------------------------------------------------------------ 6. one line and exit 2

def test_rpc_gdal_cannot_evaluate_is_named_and_verify_goes_on(tiny_copy, capsys):
    from bench.dataset import DatasetError, read_aoi

    p = _edit_first_json(tiny_copy, lambda m: m["rpc"]["row_num"].__setitem__(3, 1e300),
                         "SYN_DOWNTOWN")
    with pytest.raises(DatasetError) as exc:
        read_aoi(tiny_copy, "SYN_DOWNTOWN")
    assert _one_line(str(exc.value)) == \
        f"{p}: GDAL cannot evaluate the rpc (Cannot invert geotransform)"
    assert main(["data", "verify", "--data-root", str(tiny_copy)]) == 1
    cap = capsys.readouterr()
    assert f"  - {p}: GDAL cannot evaluate the rpc" in cap.out and "Traceback" not in cap.err
    assert all(f"{a}: OK" in cap.out for a in ("SYN_HILLSIDE", "SYN_LAYERED", AOI))


@pytest.fixture(scope="module")
def vendor(tiny_root, tmp_path_factory):
    from vendor_images import centre_bounds, source_views, write_vendor

    views = source_views(tiny_root)
    folder = tmp_path_factory.mktemp("vendor")
    write_vendor(views, folder)
    bounds = ",".join(map(repr, centre_bounds(tiny_root)[0]))
    return folder, [f"--bounds={bounds}", f"--alt-range={views[0]['min_alt']:g},"
                                          f"{views[0]['max_alt']:g}"]


def _import(vendor, out, *extra):
    folder, opts = vendor
    return main(["data", "import", "--images", str(folder), "--aoi", "MY_AOI", *opts,
                 "--out", str(out), *map(str, extra)])


def test_import_with_a_binary_sun_file_is_one_line(vendor, tmp_path, capsys):
    sun = tmp_path / "sun.csv"
    sun.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x81" * 8)
    assert _import(vendor, tmp_path / "root", "--sun", sun) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(sun) in err and "not a text CSV" in err


def test_import_out_that_is_a_file_or_unwritable_is_one_line(vendor, tmp_path, capsys,
                                                            monkeypatch):
    import errno
    import tempfile

    afile = tmp_path / "afile"
    afile.write_text("x")
    assert _import(vendor, afile) == 2
    assert _one_line(capsys.readouterr().err) == f"error: --out {afile}: not a folder"
    assert _import(vendor, afile / "sub") == 2
    err = _one_line(capsys.readouterr().err)
    assert f"--out {afile / 'sub'}: cannot write" in err

    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", k.get("dir"))
    monkeypatch.setattr(tempfile, "mkdtemp", denied)
    assert _import(vendor, tmp_path / "ro") == 2
    err = _one_line(capsys.readouterr().err)
    assert f"--out {tmp_path / 'ro'}: cannot write" in err and "permission denied" in err.lower()


def test_check_with_a_binary_thresholds_file_is_one_line(tmp_path, capsys):
    fabricate(tmp_path / "runs", "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    t = tmp_path / "t.toml"
    t.write_bytes(b"\xff\xfe\x00\x81limit" * 4)
    assert main(["check", "--thresholds", str(t), "--runs", str(tmp_path / "runs")]) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(t) in err and "not a text file" in err


def test_report_roi_outside_the_grid_is_one_line(tmp_path, capsys):
    runs = tmp_path / "runs"
    fabricate(runs, "eogs", AOI, 0, np.full((8, 8), 1.0, np.float32))
    assert main(["report", "--runs", str(runs), "--roi", f"{AOI}=4,2,10,3"]) == 2
    assert _one_line(capsys.readouterr().err) == (
        f"error: --roi {AOI}=4,2,10,3: not inside the 8x8 (rows x columns) truth grid of {AOI}")
    assert main(["report", "--runs", str(runs), "--roi", f"{AOI}=4,2,4,3"]) == 0


# ------------------------------------------------------------ 7. silent acceptances

def test_verify_lists_every_problem_of_a_json(tiny_copy):
    from bench.dataset import verify_aoi

    def edit(m):
        del m["sun_azimuth"]
        m["width"], m["max_alt"], m["sun_elevation"] = "wide", m["min_alt"] - 1, 95.0
    p = _edit_first_json(tiny_copy, edit)
    mine = [q for q in verify_aoi(tiny_copy, AOI).problems if q.startswith(str(p))]
    assert len(mine) == 4, mine
    for part in ("missing field(s) sun_azimuth", "non-numeric width/height/sun/altitude field "
                 "(width", "sun_elevation 95.0 is not in (0, 90] degrees", "max_alt "):
        assert any(part in q for q in mine), (part, mine)


def test_image_in_both_splits_fails_verify(tiny_copy, capsys):
    rdir = tiny_copy / "rpcs" / AOI
    first = (rdir / "train.txt").read_text().split()[0]
    (rdir / "test.txt").write_text((rdir / "test.txt").read_text() + first + "\n")
    assert main(["data", "verify", "--data-root", str(tiny_copy), "--aois", AOI]) == 1
    stem = first.removesuffix(".json")
    assert f"  - {rdir}: image {stem} is in both train.txt and test.txt" in \
        capsys.readouterr().out


def test_a_one_cell_truth_scores_nothing(tmp_path):
    """Item 5: a consistent 1 x 1 truth once scored MAE 0 / PAG 100 % from one cell. The
    evaluation refuses it (the protocol's min_evaluated_cells), and so does reading it as an
    AOI's truth, which is what data verify and bench run do first."""
    from rasterio.transform import Affine

    from metrics import EvaluationError, Raster, evaluate, truth_from_arrays
    from metrics.raster_io import write_raster
    from metrics.truth import TruthError, read_truth

    t = Affine(0.5, 0, 436000.0, 0, -0.5, 3357000.0)
    truth = truth_from_arrays(np.array([[12.0]], np.float32), t, "EPSG:32617", aoi="ONE")
    with pytest.raises(EvaluationError, match="only 1 truth cells have a height"):
        evaluate(Raster(np.array([[12.0]]), t, "EPSG:32617"), truth)
    write_raster(tmp_path / "ONE_DSM.tif", np.array([[12.0]], np.float32), t, "EPSG:32617")
    with pytest.raises(TruthError, match="only 1 truth cells have a height") as exc:
        read_truth(tmp_path, "ONE")
    assert "ONE_DSM.tif" in _one_line(str(exc.value))


def test_run_on_a_bad_data_root_refuses_before_any_work(tiny_copy, tmp_path, capsys):
    p = sorted((tiny_copy / "rpcs" / AOI).glob("*_RGB.json"))[0]
    p.write_text("{not json")
    out = tmp_path / "runs"
    assert main(["run", "--methods", "test-plane", "--data-root", str(tiny_copy), "--aois",
                 f"SYN_DOWNTOWN,{AOI}", "--preset", "tiny", "--out", str(out)]) == 2
    err = _one_line(capsys.readouterr().err)
    assert err.startswith(f"error: {p}: not valid JSON")
    assert not list(out.rglob("record.json"))


# ------------------------------------------------------------ 8. CI thresholds and thread counts

# MAE, PAG_2.5, PAG_7.5 of `bench run --data-preset tiny --preset tiny --threads N` (seed 0),
# as measured for issue 27 and listed in bench/thresholds/synthetic.toml.
MEASURED = {
    1: {("eogs", "SYN_SUBURB"): (2.300, 63.01, 98.77),
        ("hlcgs", "SYN_SUBURB"): (2.567, 57.89, 97.64),
        ("eogs", "SYN_DOWNTOWN"): (5.910, 23.96, 72.25),
        ("hlcgs", "SYN_DOWNTOWN"): (5.379, 28.82, 76.34),
        ("eogs", "SYN_HILLSIDE"): (3.246, 39.95, 96.38),
        ("hlcgs", "SYN_HILLSIDE"): (3.177, 40.38, 95.83),
        ("eogs", "SYN_LAYERED"): (2.401, 59.88, 98.42),
        ("hlcgs", "SYN_LAYERED"): (2.119, 69.89, 98.39)},
    2: {("eogs", "SYN_SUBURB"): (2.367, 62.16, 97.97),
        ("hlcgs", "SYN_SUBURB"): (2.452, 60.11, 97.20),
        ("eogs", "SYN_DOWNTOWN"): (5.492, 28.94, 73.14),
        ("hlcgs", "SYN_DOWNTOWN"): (5.445, 27.65, 76.19),
        ("eogs", "SYN_HILLSIDE"): (3.285, 41.05, 96.23),
        ("hlcgs", "SYN_HILLSIDE"): (3.110, 40.55, 96.31),
        ("eogs", "SYN_LAYERED"): (2.410, 60.16, 98.39),
        ("hlcgs", "SYN_LAYERED"): (2.151, 69.35, 98.39)},
    4: {("eogs", "SYN_SUBURB"): (2.343, 62.83, 98.75),
        ("hlcgs", "SYN_SUBURB"): (2.560, 58.84, 97.67),
        ("eogs", "SYN_DOWNTOWN"): (5.570, 28.39, 72.51),
        ("hlcgs", "SYN_DOWNTOWN"): (5.540, 28.00, 75.17),
        ("eogs", "SYN_HILLSIDE"): (3.108, 42.47, 96.48),
        ("hlcgs", "SYN_HILLSIDE"): (3.137, 40.75, 95.57),
        ("eogs", "SYN_LAYERED"): (2.348, 59.97, 98.61),
        ("hlcgs", "SYN_LAYERED"): (2.171, 69.35, 98.42)},
}


@pytest.mark.parametrize("threads", sorted(MEASURED))
def test_shipped_ci_thresholds_hold_at_1_2_and_4_threads(threads):
    from bench.thresholds import BUILTIN_DIR, build_checks, load_thresholds

    data = load_thresholds(BUILTIN_DIR / "synthetic.toml")
    runs = MEASURED[threads]

    def value(method, aoi, metric):
        return runs[method, aoi][("mae", "pag_2.5", "pag_7.5").index(metric)]

    checks = build_checks(data, data["select"]["aois"], {"eogs", "hlcgs"})
    assert checks
    for c in checks:
        v = value(c.method, c.aoi, c.metric)
        if c.kind == "improvement":
            b = value(c.over, c.aoi, c.metric)
            v = (b - v) / b if c.metric == "mae" else (v - b) / b
        assert (v <= c.bound if c.op == "<=" else v >= c.bound), (threads, c.describe(), v)


# ------------------------------------------------------------ 9. no machine's paths

def test_benchmarks_hold_no_absolute_path_of_one_machine():
    """A default such as /work/shared/... exists on one machine only: paths are relative to the
    repository or come from the environment."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    found = []
    for p in sorted((root / "benchmarks").rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and \
                    node.value.startswith(("/work", "/home", "/Users", "/tmp/")):
                found.append(f"{p.relative_to(root)}:{node.lineno}: {node.value}")
    assert not found, found
