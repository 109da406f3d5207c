"""`bench run` end to end on the tiny synthetic AOIs with the fake methods (and once with the
real `eogs`): records, resume, force, failures, a killed run, no-truth AOIs, checkpoint reuse,
bad input."""
import json
import math
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench import records
from test_cli_fakemethod import bench_process
from bench.cli import main
from metrics.raster_io import read_raster
from metrics.truth import file_digest

AOI = "SYN_SUBURB"


def run(capsys, *argv):
    code = main(["run", *map(str, argv)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def recs(out):
    return {(r.record["method"], r.record["aoi"], r.record["seed"],
             tuple(sorted(r.record["config_diff"].items()))): r
            for r in records.load_records(out)}


@pytest.fixture(scope="module")
def base_run(tiny_root, tmp_path_factory):
    """test-plane + test-noisy on two AOIs, seeds 0 and 1."""
    out = tmp_path_factory.mktemp("runs")
    code = main(["run", "--methods", "test-plane,test-noisy", "--aois", f"{AOI},SYN_HILLSIDE",
                 "--data-root", str(tiny_root), "--seeds", "0,1", "--out", str(out)])
    assert code == 0
    return out


def test_run_writes_complete_records(base_run, tiny_root):
    got = recs(base_run)
    assert len(got) == 8
    r = got[("test-plane", AOI, 0, ())]
    rec, folder = r.record, r.folder
    assert folder.parent == base_run / AOI / "test-plane"
    assert folder.name == f"0-{rec['run_hash'][:8]}"
    assert rec["status"] == "ok" and rec["preset"] == "cpu" and rec["seed"] == 0
    assert rec["config"]["hlc"]["tau_c"] == 0.45 and rec["config"]["schedule"]["iterations"] == 6
    assert len(rec["config_hash"]) == 64 and rec["config_diff"] == {}
    assert rec["protocol"] == {"id": "eogs", "version": "1"}
    assert rec["code_version"]["git"]  # git describe of this checkout
    assert rec["device"]["kind"] == "cpu" and rec["steps"] == 6
    assert set(rec["times_s"]) >= {"train", "export", "eval", "total"}
    assert rec["times_s"]["total"] >= rec["times_s"]["train"] >= 0
    assert rec["memory"]["peak_rss_bytes"] > 10 * 2**20
    assert rec["method_info"] == {"parameters": 1, "trained_steps": 6}
    assert rec["final_losses"]["total"] == pytest.approx(0.5 ** 6)
    assert rec["loss_history"][-1][0] == 6
    # hashes of inputs and outputs are real file digests
    truth_key = f"truth/{AOI}/{AOI}_DSM.tif"
    assert rec["inputs"]["files"][truth_key] == file_digest(tiny_root / truth_key)
    assert sum(k.startswith(f"images/{AOI}/") for k in rec["inputs"]["files"]) == 8
    for name, digest in rec["outputs"].items():
        assert file_digest(folder / name) == digest
    assert {"dsm.tif", "error.tif", "error_H_dom.tif", "checkpoint.pt", "diag_C_dom.tif",
            "diag_R_HLC_pre.tif"} <= set(rec["outputs"])
    # the error map is registered DSM - truth; its MAE is the record's
    err = read_raster(folder / "error.tif").data
    assert np.nanmean(np.abs(err)) == pytest.approx(rec["metrics"]["mae"], rel=1e-5)
    assert rec["dominant"]["metrics"]["mae"] > 0
    # per-class bias: every class of the truth raster, trees included despite the forest mask
    by_class = {c["class"]: c for c in rec["class_breakdown"]}
    assert by_class["building"]["cells"] > 0 and by_class["tree"]["cells"] > 0
    # (the unmasked evaluation registers on its own, so its border cells may differ slightly)
    n_gb = by_class["ground"]["cells"] + by_class["building"]["cells"]
    assert abs(n_gb - rec["metrics"]["n_eval"]) < 0.05 * rec["metrics"]["n_eval"]
    assert np.isfinite(by_class["building"]["bias"])
    # no method ever saw the truth
    assert test_cli_fakemethod._FakeBase.seen_truth and all(
        t is None for t in test_cli_fakemethod._FakeBase.seen_truth)


def test_noisier_method_scores_worse_and_seeds_differ(base_run):
    got = recs(base_run)
    for seed in (0, 1):
        assert got[("test-noisy", AOI, seed, ())].record["metrics"]["mae"] > \
            got[("test-plane", AOI, seed, ())].record["metrics"]["mae"]
    assert got[("test-noisy", AOI, 0, ())].record["metrics"]["mae"] != \
        got[("test-noisy", AOI, 1, ())].record["metrics"]["mae"]


def test_rerun_skips_finished_jobs_and_force_redoes(base_run, tiny_root, capsys):
    before = {k: (r.folder / "record.json").read_text() for k, r in recs(base_run).items()}
    code, out, err = run(capsys, "--methods", "test-plane,test-noisy", "--aois",
                         f"{AOI},SYN_HILLSIDE", "--data-root", tiny_root, "--seeds", "0,1",
                         "--out", base_run)
    assert code == 0
    assert "8 job(s): 0 to run, 8 already finished" in err
    assert {k: (r.folder / "record.json").read_text() for k, r in recs(base_run).items()} == before
    # the results table is printed from the records
    assert out.startswith("### Results")
    maes = [recs(base_run)[("test-plane", AOI, s, ())].record["metrics"]["mae"] for s in (0, 1)]
    assert f"| {AOI} | test-plane | **{np.mean(maes):.2f} ± {np.std(maes, ddof=1):.2f}** |" in out
    code, _, err = run(capsys, "--methods", "test-plane", "--aois", AOI, "--data-root",
                       tiny_root, "--seeds", "0", "--out", base_run, "--force")
    assert code == 0 and "1 job(s): 1 to run" in err
    r = recs(base_run)[("test-plane", AOI, 0, ())]
    assert r.record["started"] >= json.loads(before[("test-plane", AOI, 0, ())])["started"]
    assert len(list((r.folder.parent / records.SUPERSEDED).iterdir())) == 1


def test_progress_line_per_job(tiny_root, tmp_path, capsys):
    code, out, err = run(capsys, "--methods", "test-plane", "--aois", AOI, "--data-root",
                         tiny_root, "--out", tmp_path, "--set", "iterations=20")
    assert code == 0
    lines = [ln for ln in err.splitlines() if ln.startswith(f"test-plane {AOI} seed 0")]
    assert lines[-1].startswith(f"test-plane {AOI} seed 0 iterations=20: it 20/20 total ")
    assert "it/s ETA 0m00s" in lines[-1]
    assert len(lines) == 10  # every 10 % on a non-terminal stream
    assert "[1/1] test-plane SYN_SUBURB seed 0 iterations=20: done in" in err


def test_sweep_makes_one_job_per_value(tiny_root, tmp_path, capsys):
    code, out, err = run(capsys, "--methods", "test-plane", "--aois", AOI, "--data-root",
                         tiny_root, "--out", tmp_path, "--set", "test-plane.tau_c=0.35,0.40,0.45")
    assert code == 0 and "3 job(s): 3 to run" in err
    got = recs(tmp_path)
    taus = sorted(r.record["config"]["hlc"]["tau_c"] for r in got.values())
    assert taus == [0.35, 0.40, 0.45]
    assert len({r.folder.name for r in got.values()}) == 3
    # the default value is the default run: resuming the plain job skips it
    code, _, err = run(capsys, "--methods", "test-plane", "--aois", AOI, "--data-root",
                       tiny_root, "--out", tmp_path)
    assert "1 job(s): 0 to run" in err


def test_failing_job_records_its_error_others_go_on_and_retry(tiny_root, tmp_path, capsys):
    code, out, err = run(capsys, "--methods", "test-plane,test-noisy", "--aois", AOI,
                         "--data-root", tiny_root, "--out", tmp_path,
                         "--set", "test-plane.fail_at=3")
    assert code == 1
    got = recs(tmp_path)
    bad = got[("test-plane", AOI, 0, (("fail_at", 3),))]
    assert bad.record["status"] == "failed"
    assert bad.record["error"]["type"] == "RuntimeError"
    assert bad.record["error"]["message"] == "planned failure at step 3"
    assert "planned failure" in bad.record["error"]["traceback"]
    assert got[("test-noisy", AOI, 0, ())].record["status"] == "ok"
    assert "1 job(s) failed" in err and "planned failure at step 3" in err
    # a failed job is not finished: the next run retries it (and keeps the failure aside)
    code, _, err = run(capsys, "--methods", "test-plane,test-noisy", "--aois", AOI,
                       "--data-root", tiny_root, "--out", tmp_path,
                       "--set", "test-plane.fail_at=3")
    assert code == 1 and "2 job(s): 1 to run, 1 already finished" in err
    assert len(list((bad.folder.parent / records.SUPERSEDED).iterdir())) == 1


def test_killed_run_leaves_no_record_and_resumes(tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    args = ["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
            "--out", str(out), "--set", "iterations=30", "--set", "sleep=0.1"]
    proc = bench_process(args, tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    method_dir = out / AOI / "test-plane"
    deadline = time.time() + 60
    try:
        while time.time() < deadline:  # wait until training is under way
            line = proc.stderr.readline()
            if ": it " in line or proc.poll() is not None:
                break
        assert proc.poll() is None, "the run ended before it could be killed"
        staging = [p for p in method_dir.iterdir() if ".tmp-" in p.name]
        assert len(staging) == 1
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert records.load_records(out) == []  # no partial record
    assert [p for p in method_dir.iterdir() if ".tmp-" in p.name] == staging
    code, _, err = run(capsys, *args[1:])  # the same job again
    assert code == 0 and "1 job(s): 1 to run, 0 already finished" in err
    assert [p for p in method_dir.iterdir() if ".tmp-" in p.name] == []  # stale staging removed
    (r,) = records.load_records(out)
    assert r.record["status"] == "ok" and r.record["steps"] == 30


def test_aoi_without_truth_exports_and_says_no_metrics(tiny_root, tmp_path, capsys):
    data = tmp_path / "data"
    for sub in ("images", "rpcs"):
        shutil.copytree(tiny_root / sub / AOI, data / sub / AOI)
    code, out, err = run(capsys, "--methods", "test-plane", "--data-root", data, "--out",
                         tmp_path / "runs")
    assert code == 0
    (r,) = records.load_records(tmp_path / "runs")
    assert r.record["status"] == "ok" and r.record["metrics"] is None
    assert r.record["metrics_note"] == f"no ground truth for {AOI}: DSM exported, no metrics computed"
    assert (r.folder / "dsm.tif").is_file() and not (r.folder / "error.tif").exists()
    assert f"| {AOI} | test-plane | no truth |" in out


def test_checkpoint_reuse_skips_training(tiny_root, tmp_path, capsys):
    common = ["--aois", AOI, "--data-root", tiny_root, "--out", tmp_path]
    assert run(capsys, "--methods", "test-plane", *common)[0] == 0
    code, _, err = run(capsys, "--methods", "test-reuse", "--seeds", "0,1", *common)
    assert code == 0
    got = recs(tmp_path)
    src = got[("test-plane", AOI, 0, ())]
    reused = got[("test-reuse", AOI, 0, ())].record
    assert reused["reused_checkpoint"]["run"] == str(src.folder.resolve())
    assert reused["reused_checkpoint"]["sha256"] == file_digest(src.folder / "checkpoint.pt")
    assert reused["steps"] == 0 and reused["method_info"]["trained_steps"] == 6
    fresh = got[("test-reuse", AOI, 1, ())].record  # no test-plane run with seed 1
    assert fresh["reused_checkpoint"] is None and fresh["steps"] == 6
    # a config that disagrees with the source run's trains from scratch
    assert run(capsys, "--methods", "test-reuse", "--set", "tau_c=0.3", *common)[0] == 0
    other = recs(tmp_path)[("test-reuse", AOI, 0, (("hlc.tau_c", 0.3),))].record
    assert other["reused_checkpoint"] is None and other["steps"] == 6


def test_plain_run_defaults(monkeypatch):
    from bench.cli import build_parser

    args = build_parser().parse_args(["run"])
    assert (args.methods, args.aois, args.seeds, args.preset, args.device, args.executor) == \
        ("eogs,hlcgs", "all", "0", "cpu", "cpu", "local")
    assert args.out == Path("runs") and args.data_root is None and args.data_preset is None


@pytest.mark.parametrize("argv, message", [
    (["--methods", "nope"], "unknown method nope; available: "),
    (["--aois", "SYN_MARS"], "unknown AOI SYN_MARS; available: SYN_SUBURB, SYN_DOWNTOWN, SYN_HILLSIDE"),
    (["--data-preset", "huge"], "--data-preset 'huge': choose from tiny, small, full"),
    (["--set", "nope=1"], "no selected method (test-plane) has a config field 'nope'"),
    (["--set", "tau_c=x"], "bad value 'x' for test-plane hlc.tau_c"),
    (["--seeds", "a"], "--seeds 'a': expected comma-separated integers"),
    (["--preset", "huge"], "method test-plane: preset 'huge'"),
    (["--device", "tpu"], "--device 'tpu': choose auto, cpu or cuda"),
    (["--scheduler", "tcp://x:1"], "--scheduler needs --executor dask"),
])
def test_bad_input_is_one_line_before_any_work(argv, message, tmp_path, capsys):
    out = tmp_path / "runs"
    argv = ["--methods", "test-plane", "--data-preset", "tiny", *argv, "--out", str(out)]
    code, stdout, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_bad_data_root(tmp_path, tiny_root, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run(capsys, "--methods", "test-plane", "--data-root", tmp_path / "empty")
    assert code == 2 and "no AOIs found (expected rpcs/<AOI>/*.json)" in err
    code, _, err = run(capsys, "--methods", "test-plane", "--data-root", tmp_path / "missing")
    assert code == 2 and "not a folder" in err
    code, _, err = run(capsys, "--methods", "test-plane", "--data-root", tiny_root,
                       "--aois", "JAX_004")
    assert code == 2 and "unknown AOI JAX_004; available: SYN_DOWNTOWN, SYN_HILLSIDE, SYN_LAYERED, SYN_SUBURB" in err
    code, _, err = run(capsys, "--methods", "test-plane", "--data-root", tiny_root,
                       "--data-preset", "tiny")
    assert code == 2 and "--data-preset applies to the built-in synthetic AOIs" in err


def test_cuda_request_without_cuda_is_an_error(capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    code, _, err = run(capsys, "--methods", "test-plane", "--device", "cuda")
    assert code == 2 and "--device cuda: torch sees no CUDA device" in err


def test_real_eogs_tiny(tiny_root, tmp_path, capsys):
    """The real EOGS through the harness: a short schedule on one tiny AOI."""
    from methods.registry import available

    if "eogs" not in available():
        pytest.fail("eogs is not registered")
    code, out, err = run(capsys, "--methods", "eogs", "--aois", AOI, "--data-root", tiny_root,
                         "--preset", "tiny", "--set", "iterations=4", "--out", tmp_path)
    assert code == 0, err
    (r,) = records.load_records(tmp_path)
    rec = r.record
    assert rec["status"] == "ok" and rec["steps"] == 4
    assert rec["config"]["schedule"]["iterations"] == 4
    assert rec["method_info"]["gaussians"] > 0
    assert 0 < rec["metrics"]["mae"] < 50 and rec["metrics"]["completeness"] > 0.5
    assert {"dsm.tif", "error.tif", "diag_opacity.tif", "diag_sigma_h.tif"} <= set(rec["outputs"])
    # the initial cloud already covers the grid (accumulated opacity >= 0.05 everywhere)
    assert "coverage.tif" in rec["outputs"] and rec["evaluation"]["masks"]["coverage"] == \
        "coverage.tif"


def test_accuracy_curve_is_reporting_only(tiny_root, tmp_path, capsys):
    """`--curve-every N` scores the DSM every N steps into the record's `curve` without touching
    the method: the final DSM is bit for bit the one of a run without the curve, and the last
    point's scores equal the record's metrics."""
    common = ["--methods", "eogs", "--aois", AOI, "--data-root", tiny_root, "--preset", "tiny",
              "--set", "iterations=9"]
    code, _, err = run(capsys, *common, "--out", tmp_path / "plain")
    assert code == 0, err
    code, _, err = run(capsys, *common, "--curve-every", 4, "--out", tmp_path / "curve")
    assert code == 0, err
    (plain,), (curved,) = records.load_records(tmp_path / "plain"), records.load_records(
        tmp_path / "curve")
    # pixels, not file hashes: each GeoTIFF's tags name the run that wrote it
    import rasterio
    with rasterio.open(plain.folder / "dsm.tif") as a, rasterio.open(curved.folder / "dsm.tif") as b:
        assert np.array_equal(a.read(1), b.read(1), equal_nan=True)
    assert plain.record["run_hash"] != curved.record["run_hash"]  # another run folder
    assert plain.record["config_hash"] == curved.record["config_hash"]  # the same method
    assert "curve" not in plain.record
    curve = curved.record["curve"]
    assert [p["step"] for p in curve] == [4, 8, 9]
    last, metrics = curve[-1], curved.record["metrics"]
    for key in ("mae", "rmse", "pag_2.5"):
        assert last[key] == pytest.approx(metrics[key], rel=1e-6)
    assert set(last["class_bias"]) >= {"ground", "building"}
    assert math.isfinite(last["relief_slope"])
    assert 0 < curve[0]["train_s"] < curve[1]["train_s"] < curve[2]["train_s"]
    assert curved.record["times_s"]["curve"] > 0
