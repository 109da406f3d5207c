"""The Dask executor (a LocalCluster) writes the same records as the local one."""
import pytest

import test_cli_fakemethod  # noqa: F401  (registers the fake methods)
from bench import records
from bench.cli import main

SAME = ("method", "aoi", "seed", "preset", "config", "config_hash", "run_hash", "config_diff",
        "protocol", "metrics", "dominant", "steps", "final_losses", "method_info", "inputs",
        "diagnostics", "status")


def _by_key(out):
    return {(r.record["method"], r.record["aoi"], r.record["seed"], r.folder.name): r
            for r in records.load_records(out)}


def test_dask_records_equal_local_records(tiny_root, tmp_path, capsys):
    argv = ["run", "--methods", "test-plane,test-noisy", "--aois", "SYN_SUBURB,SYN_DOWNTOWN",
            "--data-root", str(tiny_root), "--seeds", "0,1", "--set", "test-plane.tau_c=0.3,0.45"]
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    local_out = capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "dask"), "--executor", "dask"]) == 0
    dask_out = capsys.readouterr().out
    local, dask = _by_key(tmp_path / "local"), _by_key(tmp_path / "dask")
    assert len(local) == 12 and set(local) == set(dask)
    for key, lr in local.items():
        dr = dask[key]
        for field in SAME:
            assert lr.record[field] == dr.record[field], (key, field)
        # identical file bytes for every raster (the checkpoint's zip carries its own name)
        for name, digest in lr.record["outputs"].items():
            if name.endswith(".tif"):
                assert dr.record["outputs"][name] == digest, (key, name)
    assert local_out == dask_out  # the same results table
    # resume works the same way on Dask
    assert main([*argv, "--out", str(tmp_path / "dask"), "--executor", "dask"]) == 0
    assert "12 job(s): 0 to run, 12 already finished" in capsys.readouterr().err


def test_dask_runs_a_reusing_job_after_its_source(tiny_root, tmp_path, capsys):
    from bench.executors import reuse_dependencies
    from bench.jobs import expand_jobs

    jobs = expand_jobs(["test-reuse", "test-plane"], ["SYN_SUBURB"], [0, 1], "cpu", [], tiny_root)
    deps = reuse_dependencies(jobs)
    reuse = [j for j in jobs if j.method == "test-reuse"]
    assert [[d.method, d.seed] for j in reuse for d in deps[id(j)]] == [["test-plane", 0],
                                                                         ["test-plane", 1]]
    assert main(["run", "--methods", "test-reuse,test-plane", "--aois", "SYN_SUBURB",
                 "--data-root", str(tiny_root), "--seeds", "0,1", "--out", str(tmp_path),
                 "--executor", "dask"]) == 0
    for r in records.load_records(tmp_path):
        if r.record["method"] == "test-reuse":
            assert r.record["reused_checkpoint"] is not None and r.record["steps"] == 0


def test_dask_bad_scheduler_is_one_line(tiny_root, tmp_path, capsys):
    code = main(["run", "--methods", "test-plane", "--aois", "SYN_SUBURB", "--data-root",
                 str(tiny_root), "--out", str(tmp_path), "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: --scheduler tcp://127.0.0.1:9: cannot connect")
    assert err.count("\n") == 1
    assert records.load_records(tmp_path) == []


def test_gpu_job_asks_for_a_gpu_resource(monkeypatch, tiny_root, tmp_path):
    """A CUDA job is submitted with resources={"GPU": 1} (checked on the submit call)."""
    from bench import executors
    from bench.jobs import expand_jobs

    jobs = expand_jobs(["test-plane"], ["SYN_SUBURB"], [0], "cpu", [], tiny_root, device="cuda")
    seen = []

    class FakeFuture:
        def result(self):
            return {"status": "ok"}

    class FakeClient:
        def submit(self, fn, *args, **kw):
            seen.append(kw.get("resources"))
            return FakeFuture()

        def close(self):
            pass

    ex = executors.DaskExecutor.__new__(executors.DaskExecutor)
    ex.client, ex.cluster = FakeClient(), None
    monkeypatch.setattr("dask.distributed.as_completed", lambda futs: list(futs))
    assert [rec["status"] for _, rec in ex.run(jobs, tmp_path)] == ["ok"]
    assert seen == [{"GPU": 1}]
    cpu_jobs = expand_jobs(["test-plane"], ["SYN_SUBURB"], [0], "cpu", [], tiny_root)
    list(ex.run(cpu_jobs, tmp_path))
    assert seen[-1] is None
    with pytest.raises(ValueError, match="--scheduler needs --executor dask"):
        executors.make_executor("local", "tcp://x:1")
