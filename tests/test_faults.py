"""Bad inputs and faults, as a demanding user meets them: never a silent wrong result, never a
traceback for the user's mistake (one line naming the file or key, exit 2), and one bad record
never takes a report down. Disk-full and read-only cases are mocked ``OSError``s (mounting a
small file system needs privileges a test cannot count on; as root, permissions do not stop a
write)."""
import errno
import json
from pathlib import Path

import numpy as np
import pytest
import rasterio

import test_cli_fakemethod  # noqa: F401 -- registers the fake methods
from bench import records
from bench.cli import main
from bench.dataset import DatasetError, read_aoi, verify_aoi
from bench.synthetic import BUILTIN_AOIS
from methods.base import DSMResult
from methods.registry import available, register
from metrics.raster_io import OutputError, Raster, write_raster
from test_cli_fakemethod import FakePlane, fabricate

AOI = "SYN_SUBURB"


def _one_line(text: str) -> str:
    text = text.strip()
    assert "\n" not in text and "Traceback" not in text, text
    return text


def _retag_truth(root, crs):
    """Rewrite the truth DSM with another CRS tag, coordinates unchanged."""
    p = root / "truth" / AOI / f"{AOI}_DSM.tif"
    with rasterio.open(p) as ds:
        dsm, tr = ds.read(1), ds.transform
    write_raster(p, dsm, tr, crs)
    return p


# ------------------------------------------------------------ 1. wrong place, wrong result

@pytest.mark.parametrize("crs, message", [
    ("EPSG:32618", "the DSM grid is not where the images are"),
    ("EPSG:4326", "is not a projected metric CRS"),
])
def test_truth_grid_outside_the_views_is_refused_by_read_and_verify(tiny_copy, crs, message):
    p = _retag_truth(tiny_copy, crs)
    with pytest.raises(DatasetError) as exc:
        read_aoi(tiny_copy, AOI)
    msg = _one_line(str(exc.value))
    assert str(p) in msg and message in msg and crs in msg
    if crs == "EPSG:32618":  # the zone next door: ~577 km east of the footprint
        assert "0 % of the grid lies under every view" in msg and "offset (+577" in msg
    else:
        assert "EPSG:32617" in msg  # the images' own zone
    problems = verify_aoi(tiny_copy, AOI).problems
    assert len(problems) == 1 and message in problems[0]
    assert verify_aoi(tiny_copy, "SYN_DOWNTOWN").problems == []  # the others still checked


def test_data_verify_command_names_the_retagged_file(tiny_copy, capsys):
    p = _retag_truth(tiny_copy, "EPSG:32618")
    assert main(["data", "verify", "--data-root", str(tiny_copy)]) == 1
    out = capsys.readouterr().out
    assert f"  - {p}: the DSM grid is not where the images are" in out
    assert "SYN_DOWNTOWN: OK" in out and "SYN_HILLSIDE: OK" in out


class _HalfCovered(FakePlane):
    """A plane whose model covers only the left half of the grid (opacity 0 on the right):
    the DSM is finite everywhere, as EOGS's background altitude makes it."""

    name = "test-half-covered"

    def export_dsm(self, grid):
        res = super().export_dsm(grid)
        opacity = np.zeros(grid.shape, np.float32)
        opacity[:, : grid.shape[1] // 2] = 0.9
        return DSMResult(res.elevation, dict(res.diagnostics, opacity=opacity))


if _HalfCovered.name not in available():
    register(_HalfCovered)


def test_completeness_counts_only_the_cells_the_model_covers(tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    assert main(["run", "--methods", "test-plane,test-half-covered", "--aois", AOI,
                 "--data-root", str(tiny_root), "--preset", "tiny", "--out", str(out)]) == 0
    recs = {r.record["method"]: r for r in records.load_records(out)}
    half, full = recs["test-half-covered"], recs["test-plane"]
    with rasterio.open(half.folder / "coverage.tif") as ds:
        cov = ds.read(1)
    assert cov.dtype == np.uint8 and cov[:, :32].all() and not cov[:, 32:].any()
    assert full.record["metrics"]["completeness"] == 1.0
    from metrics.truth import read_truth

    truth = read_truth(tiny_root / "truth" / AOI, AOI)  # its grid is the DSM grid
    evaluable = ~(truth.water | truth.forest)
    m = half.record["metrics"]
    assert m["completeness"] == evaluable[:, :32].sum() / evaluable.sum()
    assert m["n_holes"] == evaluable[:, 32:].sum() > 0
    assert half.record["evaluation"]["masks"]["coverage"] == "coverage.tif"
    # the error metrics stay over the protocol's cells (both DSMs are the same plane)
    assert m["mae"] == full.record["metrics"]["mae"]


def _flat_plane_metrics(root, aoi):
    """The flat plane's metrics, plus its per-class bias (``bias_<class>``, forest included, as
    the records' class breakdown)."""
    from metrics.analyses import class_breakdown
    from metrics.evaluate import evaluate
    from metrics.truth import read_truth

    truth = read_truth(root / "truth" / aoi, aoi)
    plane = Raster(np.full(truth.dsm.shape, float(np.median(truth.dsm)), np.float32),
                   truth.transform, truth.crs)
    out = dict(evaluate(plane, truth, "eogs").metrics)
    ev = evaluate(plane, truth, "eogs", use_forest_mask=False)
    for row in class_breakdown(ev.error, truth.cls, ev.valid).to_dict(orient="records"):
        if row["cells"]:
            out[f"bias_{row['class']}"] = row["bias"]
    return out


def test_shipped_limits_are_failed_by_a_flat_plane(tiny_root):
    """A threshold that a flat plane at the scene's median altitude meets guards nothing: the
    issue's wrong-CRS run (a constant DSM) passed CI that way. Every shipped mae_max is strictly
    below the plane's MAE, and every [[limit]] entry has a bound the plane fails (the plane of
    the data preset the file selects)."""
    from bench.thresholds import BUILTIN_DIR, build_checks, load_thresholds
    from bench.synthetic import ensure_cached

    roots = {"tiny": Path(tiny_root)}
    flat: dict = {}

    def plane(preset, aoi):
        if (preset, aoi) not in flat:
            root = roots.get(preset) or ensure_cached(preset, 0, list(BUILTIN_AOIS))
            flat[preset, aoi] = _flat_plane_metrics(root, aoi)
        return flat[preset, aoi]

    assert 3.1 < plane("tiny", "SYN_SUBURB")["mae"] < 3.2
    assert 8.0 < plane("tiny", "SYN_DOWNTOWN")["mae"] < 8.2
    assert plane("tiny", "SYN_DOWNTOWN")["bias_building"] < -5  # roofs far above a plane
    files = sorted(BUILTIN_DIR.glob("*.toml"))
    assert len(files) >= 2
    n_mae = 0
    for f in files:
        data = load_thresholds(f)
        preset = data["select"].get("data_preset", "tiny")
        for i, entry in enumerate(data["limit"]):
            one = dict(data, limit=[entry], improvement=[])
            groups = {}
            # a derived file (bench/thresholds/derive.py) names styles, not [select] aois:
            # its bounds are then checked on the built-in AOIs of those styles
            aois = data["select"].get("aois") or list(BUILTIN_AOIS)
            for c in build_checks(one, aois, {"eogs", "hlcgs"}):
                v = plane(preset, c.aoi)[c.metric]
                passes = v <= c.bound if c.op == "<=" else v >= c.bound
                groups.setdefault((c.method, c.aoi), []).append(passes)
                if c.metric == "mae":
                    assert c.bound < plane(preset, c.aoi)["mae"], (f.name, c.describe())
                    n_mae += 1
            for key, passed in groups.items():
                assert not all(passed), (f.name, f"limit #{i + 1}", key)
    assert n_mae >= 4


# ------------------------------------------------------------ 2. output-side I/O errors

@pytest.mark.parametrize("err, cause", [(errno.EROFS, "read-only file system"),
                                        (errno.ENOSPC, "disk full"),
                                        (errno.EACCES, "permission denied")])
def test_unwritable_out_is_one_line_exit_2(tiny_root, tmp_path, capsys, monkeypatch, err, cause):
    import tempfile

    def refuse(*a, **k):
        raise OSError(err, "mocked")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    code = main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--out", str(tmp_path / "ro")])
    err_text = capsys.readouterr().err
    assert code == 2 and _one_line(err_text) == \
        f"error: --out: cannot write {tmp_path / 'ro'}: {cause}"


def test_out_that_is_a_file(tiny_root, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--out", str(f)]) == 2
    assert _one_line(capsys.readouterr().err) == f"error: --out {f}: not a folder"


def test_disk_full_while_committing_a_record_fails_that_job_only(tiny_root, tmp_path, capsys,
                                                                   monkeypatch):
    real = records.atomic_write_text
    calls = []

    def full_once(path, text):
        calls.append(path)
        if len(calls) == 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, text)

    monkeypatch.setattr(records, "atomic_write_text", full_once)
    out = tmp_path / "runs"
    code = main(["run", "--methods", "test-plane,test-noisy", "--aois", AOI,
                 "--data-root", str(tiny_root), "--preset", "tiny", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert f"cannot write {calls[0]}: disk full (no record written)" in err
    (ok,) = records.load_records(out)  # the other job went on and committed
    assert ok.record["method"] == "test-noisy"
    # nothing of the failed job is left: no staging folder, no lock holder
    plane_dir = out / AOI / "test-plane"
    assert [p.name for p in plane_dir.iterdir() if ".tmp-" in p.name] == []
    assert main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root",
                 str(tiny_root), "--preset", "tiny", "--out", str(out)]) == 0  # retried


def test_disk_full_in_a_library_writer_is_named(tmp_path, monkeypatch):
    """GDAL and torch report a full disk in their own words; the writer says it."""
    import metrics.raster_io as rio

    monkeypatch.setattr(rio, "disk_full", lambda path: True)

    def gdal_fails(*a, **k):
        raise rasterio.errors.RasterioIOError("TIFFAppendToStrip:Write error at scanline 0")

    monkeypatch.setattr(rio.rasterio, "open", gdal_fails)
    with pytest.raises(OutputError, match=r"cannot write .*dsm\.tif: disk full"):
        write_raster(tmp_path / "dsm.tif", np.zeros((2, 2), np.float32),
                     (1, 0, 0, 0, -1, 0), "EPSG:32617")
    assert [p.name for p in tmp_path.iterdir()] == []  # no temporary file left


@pytest.mark.parametrize("argv_tail", [
    ["report", "--runs", "{runs}", "--out", "{target}"],
    ["data", "synth", "--preset", "tiny", "--aois", AOI, "--out", "{target}"],
])
def test_cli_outputs_into_a_file_path_are_one_line_exit_2(tmp_path, capsys, argv_tail):
    runs = tmp_path / "runs"
    fabricate(runs, "eogs", "SYN_A", 0, np.zeros((8, 8), np.float32))
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    target = blocker / "sub" / "report.md"  # a parent is a file
    argv = [a.format(runs=runs, target=target) for a in argv_tail]
    assert main(argv) == 2
    err = _one_line(capsys.readouterr().err)
    assert err.startswith("error: ") and "cannot write" in err and str(blocker) in err


def test_metrics_eval_out_unwritable_is_one_line_exit_2(tiny_root, tmp_path, capsys):
    from metrics.cli import main as metrics_main

    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    truth = tiny_root / "truth" / AOI
    code = metrics_main(["eval", str(truth / f"{AOI}_DSM.tif"), "--truth-dir", str(truth),
                         "--aoi", AOI, "--out", str(blocker / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "cannot write" in _one_line(err.splitlines()[-1])


def test_read_record_in_a_path_through_a_file_is_no_record(tmp_path):
    f = tmp_path / "AOI"
    f.write_text("x")
    assert records.read_record(f / "m" / "0-abc") is None


# ------------------------------------------------------------ 3. one bad record

BAD_RECORDS = [
    ("mae_abc", {"metrics": {"mae": "abc"}}, "metrics: expected numbers by metric name"),
    ("seed_one", {"seed": "one"}, "seed: expected an integer >= 0"),
    ("no_method", {"method": None}, "missing field 'method'"),
    ("times", {"times_s": "fast"}, "times_s: expected seconds by phase"),
]


@pytest.fixture
def runs_with_bad_records(tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        fabricate(runs, "eogs", "SYN_SUBURB", seed, np.full((8, 8), 1.0, np.float32))
    bad = []
    for k, (name, change, _) in enumerate(BAD_RECORDS):
        folder = fabricate(runs, "hlcgs", "SYN_SUBURB", 10 + k, np.zeros((8, 8), np.float32))
        path = folder / "record.json"
        rec = json.loads(path.read_text())
        for key, v in change.items():
            if v is None:
                del rec[key]
            else:
                rec[key] = v
        path.write_text(json.dumps(rec))
        bad.append(path)
    corrupt = fabricate(runs, "hlcgs", "SYN_SUBURB", 20, np.zeros((8, 8), np.float32))
    (corrupt / "record.json").write_text("{not json")
    return runs, bad + [corrupt / "record.json"]


def test_report_skips_bad_records_with_a_warning_each_and_counts_them(runs_with_bad_records,
                                                                       capsys):
    runs, bad = runs_with_bad_records
    assert main(["report", "--runs", str(runs)]) == 0
    cap = capsys.readouterr()
    warnings = [ln for ln in cap.err.splitlines() if ln.startswith("warning: skipped ")]
    assert len(warnings) == len(bad)
    for path, (_, _, problem) in zip(bad, BAD_RECORDS):
        assert any(str(path) in w and problem in w for w in warnings), (path, warnings)
    assert "5 unusable record(s) skipped" in cap.out
    assert "Built from 2 run record(s)" in cap.out
    assert main(["report", "--runs", str(runs), "--strict"]) == 2
    err = _one_line(capsys.readouterr().err)
    assert err.startswith("error: ") and "record.json" in err and err.endswith("(--strict)")


def test_check_skips_bad_records_or_refuses_with_strict(runs_with_bad_records, tmp_path, capsys):
    runs, bad = runs_with_bad_records
    t = tmp_path / "t.toml"
    t.write_text('[[limit]]\nmethod = "eogs"\naois = ["SYN_SUBURB"]\nmae_max = 1.5\n')
    assert main(["check", "--thresholds", str(t), "--runs", str(runs)]) == 0
    cap = capsys.readouterr()
    assert cap.err.count("warning: skipped ") == len(bad)
    assert "5 unusable record(s) skipped" in cap.out
    assert main(["check", "--thresholds", str(t), "--runs", str(runs), "--strict"]) == 2


# ------------------------------------------------------------ 4. non-finite RPC and sun

def _edit_first_json(root, edit, aoi=AOI):
    p = sorted((root / "rpcs" / aoi).glob("*_RGB.json"))[0]
    meta = json.loads(p.read_text())
    edit(meta)
    p.write_text(json.dumps(meta))
    return p


def test_nan_rpc_coefficient_is_named_and_verify_goes_on(tiny_copy, capsys):
    def edit(meta):
        meta["rpc"]["row_num"][3] = float("nan")
    p = _edit_first_json(tiny_copy, edit)
    with pytest.raises(DatasetError) as exc:
        read_aoi(tiny_copy, AOI)
    assert _one_line(str(exc.value)) == f"{p}: rpc has non-finite coefficient(s) row_num[3]"
    assert main(["data", "verify", "--data-root", str(tiny_copy)]) == 1
    out = capsys.readouterr()
    assert f"  - {p}: rpc has non-finite coefficient(s) row_num[3]" in out.out
    assert "SYN_HILLSIDE: OK" in out.out and "LAPACK" not in out.err + out.out


@pytest.mark.parametrize("key, value, message", [
    ("sun_elevation", "nan", "non-finite sun_elevation"),
    ("sun_azimuth", "inf", "non-finite sun_azimuth"),
    ("sun_elevation", -5.0, "sun_elevation -5.0 is not in (0, 90] degrees"),
])
def test_bad_sun_angles_are_named(tiny_copy, key, value, message):
    def edit(meta):
        meta[key] = value
    p = _edit_first_json(tiny_copy, edit)
    with pytest.raises(DatasetError) as exc:
        read_aoi(tiny_copy, AOI)
    assert _one_line(str(exc.value)) == f"{p}: {message}"


# ------------------------------------------------------------ 5. method configs

@pytest.mark.parametrize("setting, message", [
    ("iterations=-5", "schedule.iterations must be an integer >= 1, got -5"),
    ("lr_opacity=nan", "optim.lr_opacity must be finite, got nan"),
    ("lr_xyz=-0.1", "optim.lr_xyz must be >= 0, got -0.1"),
    ("density=-1", "init.density must be > 0, got -1.0"),
    ("ssim_window=0", "losses.ssim_window must be an odd integer >= 1, got 0"),
    ("sparsity=-1", "losses.sparsity must be >= 0, got -1.0"),
    ("init.opacity=1.5", "init.opacity must be in (0, 1), got 1.5"),
    ("backend=gpu", "backend must be one of auto, torch, cpu, cuda, got 'gpu'"),
    ("hlcgs.hlc.tau_c=1.5", "HLCConfig.tau_c must be in [0, 1)"),
])
def test_bad_method_config_is_one_line_before_any_work(tmp_path, capsys, setting, message):
    code = main(["run", "--methods", "eogs,hlcgs", "--data-preset", "tiny", "--preset", "tiny",
                 "--set", setting, "--out", str(tmp_path / "runs"), "--dry-run"])
    err = _one_line(capsys.readouterr().err)
    assert code == 2 and err.startswith("error: --set ") and message in err, err
    assert not (tmp_path / "runs").exists()


def test_every_builtin_preset_config_validates():
    from methods.registry import get

    for name in ("eogs", "hlcgs", "hlcgs-no-rm", "dispersion-reg",
                 "eogs-replacement"):
        for preset in ("spec", "paper", "cpu", "tiny"):
            cls = get(name)
            cls.validate_config(cls.default_config(preset))


def test_eogs_validation_covers_fields_added_later():
    """A float field the EOGS validator has never heard of is still checked by type."""
    import dataclasses

    from methods.eogs.config import EOGSConfig, OptimConfig
    from methods.eogs.validation import validate

    @dataclasses.dataclass
    class NewOptim(OptimConfig):
        lr_decay_to: float = 0.01

    for bad, msg in ((float("inf"), "optim.lr_decay_to must be finite"),
                     (-1.0, "optim.lr_decay_to must be >= 0")):
        cfg = dataclasses.replace(EOGSConfig(), optim=NewOptim(lr_decay_to=bad))
        with pytest.raises(ValueError, match=msg):
            validate(cfg)
    validate(dataclasses.replace(EOGSConfig(), optim=NewOptim()))


# ------------------------------------------------------------ 6. impossible thresholds

@pytest.mark.parametrize("text, message", [
    ('[[limit]]\nmethod = "test-plane"\nmae_max = nan', "limit #1: mae_max must be finite"),
    ('[[limit]]\nmethod = "test-plane"\nmae_max = -1.0', "limit #1: mae_max = -1 is impossible"),
    ('[[limit]]\nmethod = "test-plane"\npag_2_5_min = 120',
     "limit #1: pag_2_5_min = 120 is impossible (pag_2.5 is [0, 100])"),
    ('[[limit]]\nmethod = "test-plane"\ncompleteness_min = 1.5',
     "completeness_min = 1.5 is impossible"),
    ('[[limit]]\nmethod = "test-plane"\nmae_max = 1.0\nmae_min = 2.0',
     "limit #1: mae bounds contradict each other (min 2 > max 1)"),
    ('[[improvement]]\nmethod = "test-plane"\nover = "test-plane"\nmetric = "mae"\n'
     'min_relative = 0.1', "improvement #1: method and over are both 'test-plane'"),
    ('[[improvement]]\nmethod = "test-plane"\nover = "test-noisy"\nmetric = "mae"\n'
     'min_relative = 1.5', "min_relative = 1.5 is impossible"),
    ('[[limit]]\nmethod = "test-plane"\naois = ["SYN_SUBRUB"]\nmae_max = 1.0',
     "limit #1: aois: unknown AOI(s) SYN_SUBRUB"),
    ('[select]\naois = ["NOPE"]\n[[limit]]\nmethod = "test-plane"\nmae_max = 1.0',
     "[select] aois: unknown AOI(s) NOPE"),
])
def test_impossible_thresholds_are_configuration_errors(tmp_path, capsys, text, message):
    runs = tmp_path / "runs"
    fabricate(runs, "test-plane", AOI, 0, np.zeros((8, 8), np.float32))
    t = tmp_path / "t.toml"
    t.write_text(text)
    code = main(["check", "--thresholds", str(t), "--runs", str(runs)])
    err = _one_line(capsys.readouterr().err)
    assert code == 2 and err.startswith(f"error: {t}") and message in err, err


# ------------------------------------------------------------ 7. smaller ones

def test_gdal_read_failure_names_the_cause(tiny_copy):
    img = sorted((tiny_copy / "images" / AOI).glob("*.tif"))[0]
    data = img.read_bytes()
    img.write_bytes(data[: len(data) // 2])  # truncated: the header is fine, the pixels not
    with pytest.raises(DatasetError) as exc:
        read_aoi(tiny_copy, AOI)
    msg = _one_line(str(exc.value))
    assert str(img) in msg and "See previous exception" not in msg
    assert "Read failed" not in msg or ":" in msg.split("(", 1)[1]


def test_resampling_warning_names_the_resolution(tmp_path):
    from rasterio.transform import Affine

    from metrics.evaluate import evaluate
    from metrics.truth import truth_from_arrays

    gt = np.arange(256, dtype=np.float32).reshape(16, 16)
    truth = truth_from_arrays(gt, Affine(1, 0, 0, 0, -1, 16), "EPSG:32617")
    fine = np.repeat(np.repeat(gt, 2, 0), 2, 1)
    ev = evaluate(Raster(fine, Affine(0.5, 0, 0, 0, -0.5, 16), "EPSG:32617"), truth)
    (w,) = [w for w in ev.warnings if "nearest" in w]
    assert "resolution 0.5 x 0.5 differs from the truth's 1 x 1" in w and "offset" not in w


def test_verify_on_a_missing_root_is_exit_2_like_run(tmp_path, capsys):
    missing = tmp_path / "nope"
    assert main(["data", "verify", "--data-root", str(missing)]) == 2
    assert _one_line(capsys.readouterr().err) == f"error: --data-root {missing}: not a folder"
    missing.mkdir()
    assert main(["data", "verify", "--data-root", str(missing)]) == 2
    assert "no AOIs found" in _one_line(capsys.readouterr().err)


def test_corrupt_record_is_superseded_with_a_note(tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    argv = ["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
            "--preset", "tiny", "--out", str(out)]
    assert main(argv) == 0
    (r,) = records.load_records(out)
    (r.folder / "record.json").write_text("{corrupt")
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"{r.folder / 'record.json'}: not valid JSON" in err and ".superseded/" in err
    assert len(list((r.folder.parent / ".superseded").iterdir())) == 1


def test_four_band_image_warns(tiny_copy):
    from bench.dataset import read_image

    img = sorted((tiny_copy / "images" / AOI).glob("*.tif"))[0]
    with rasterio.open(img) as ds:
        rgb = ds.read()
    from metrics.raster_io import write_rgb

    write_rgb(img, np.moveaxis(np.concatenate([rgb, rgb[:1]]), 0, -1))
    with pytest.warns(UserWarning, match="4 bands; the first 3 are used as RGB"):
        out = read_image(img)
    assert out.shape[-1] == 3


def test_a_second_process_on_the_same_job_gives_up_before_training(tiny_root, tmp_path, capsys):
    from bench.cli_run import plan
    from bench.cli import build_parser
    from bench.harness import run_job

    out = tmp_path / "runs"
    args = build_parser().parse_args(["run", "--methods", "test-plane", "--aois", AOI,
                                      "--data-root", str(tiny_root), "--preset", "tiny",
                                      "--out", str(out)])
    (job,) = plan(args)
    final = records.run_dir(out, job.aoi, job.method, job.dirname)
    holder = records.Staging(final)  # "another process" holds the job's lock
    FakePlane.seen_truth.clear()
    rec = run_job(job, out)
    assert rec["busy"] and rec["committed"] is False and FakePlane.seen_truth == []
    assert "another process is running this job" in rec["error"]["message"]
    holder.abort()
    assert run_job(job, out)["status"] == "ok"


def test_stale_staging_of_a_job_never_rerun_is_cleaned(tmp_path):
    import subprocess
    import sys

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)
    parent = tmp_path / "AOI" / "m"
    parent.mkdir(parents=True)
    other_job = parent / f".1-deadbeef.tmp-{records._host()}-{dead}-0000"
    other_job.mkdir()
    st = records.Staging(parent / "0-abcdef12")
    assert not other_job.exists()
    st.abort()


def test_readme_states_what_to_expect_on_bad_input():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "## On bad input" in text
