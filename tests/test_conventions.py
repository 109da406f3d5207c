"""Install, CLI and output habits of the ecosystem: help and version, logging levels, closed
pipes, devices, progress bars, file modes, the cache folder, provenance, GeoTIFF metadata, the
Dask extra and its workers, the native build's dependencies."""
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rasterio

import test_cli_fakemethod  # noqa: F401 -- registers the fake methods
from bench import records
from bench.cli import main

ROOT = Path(__file__).resolve().parents[1]
AOI = "SYN_SUBURB"


def _bench(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "bench", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, **kw)


# ------------------------------------------------------------ CLI

def test_no_arguments_prints_help_instead_of_running(capsys, monkeypatch):
    import bench.cli_run

    monkeypatch.setattr(bench.cli_run, "cmd_run", lambda args: pytest.fail("a run started"))
    assert main([]) == 2
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m bench") and "run " in out and "report" in out


def test_version_is_the_package_metadata(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"hlc-bench {metadata.version('hlc-bench')}"


def test_run_help_lists_methods_presets_and_devices(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    names = re.sub(r"-\s+", "-", out)  # argparse wraps the method list at hyphens
    for name in ("eogs", "hlcgs", "hlcgs-no-rm", "dispersion-reg", "eogs-replacement", "3dgs",
                 "2dgs", "cars"):
        assert name in names
    assert "spec | paper | cpu | tiny" in out and "auto | cpu | cuda | cuda:N" in out
    assert "--threads" in out and "--workers" in out


def test_the_preset_names_declared_once_are_the_presets_the_configs_define():
    from methods.builtin import METHOD_PRESETS
    from methods.eogs.config import EOGSConfig, apply_preset

    for preset in METHOD_PRESETS:
        apply_preset(EOGSConfig(), preset)
    with pytest.raises(ValueError, match="unknown preset"):
        apply_preset(EOGSConfig(), "nope")


@pytest.mark.parametrize("where", ["before", "after"])
def test_quiet_keeps_only_warnings_verbose_adds_nothing_missing(tiny_root, tmp_path, capsys,
                                                                where):
    argv = ["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
            "--preset", "tiny", "--out", str(tmp_path / "r")]
    quiet = ["-q", *argv] if where == "before" else [*argv, "-q"]
    assert main(quiet) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "| SYN_SUBURB | test-plane |" in cap.out  # results stay on stdout
    assert main([*argv, "--force"]) == 0
    err = capsys.readouterr().err
    assert "1 job(s): 1 to run" in err and "[1/1] test-plane SYN_SUBURB seed 0: done" in err
    assert not err.startswith("warning:")
    # a warning still shows under -q
    rec = next(iter(records.load_records(tmp_path / "r")))
    (rec.folder / "record.json").write_text("{")
    main(["-q", "check", "--thresholds", "synthetic", "--runs", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert err.startswith("warning: skipped ") and "record.json: not valid JSON" in err


def test_a_closed_stdout_is_not_a_traceback(tiny_root):
    r = subprocess.run(f"{sys.executable} -m bench data list --data-root {tiny_root} | head -1",
                       shell=True, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.stdout.startswith("AOI") and "Traceback" not in r.stderr, r.stderr
    truth = tiny_root / "truth" / AOI
    cmd = (f"{sys.executable} -m metrics eval {truth / (AOI + '_DSM.tif')} --truth-dir {truth} "
           f"--aoi {AOI} --json | head -1")
    r = subprocess.run(cmd, shell=True, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.stdout == "{\n" and "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr


def test_closed_stdout_handler_returns_sigpipe_code(monkeypatch, capsys):
    import bench.cli_data

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(bench.cli_data, "cmd_list", broken)
    assert main(["data", "list"]) == 141
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("device, count, expect", [
    ("cuda:1", 2, "cuda:1"), ("cuda", 2, "cuda"), ("auto", 1, "cuda"), ("auto", 0, "cpu"),
    ("cuda:2", 2, "--device cuda:2: torch sees 2 CUDA device(s)"),
    ("cuda:0", 0, "--device cuda:0: torch sees 0 CUDA device(s)"),
    ("cpu:1", 0, "--device 'cpu:1': choose auto, cpu or cuda (cuda:N for GPU N)"),
])
def test_device_cuda_n(monkeypatch, device, count, expect):
    import torch

    from bench.provenance import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
    if expect.startswith("--device"):
        with pytest.raises(ValueError) as exc:
            resolve_device(device)
        assert str(exc.value).startswith(expect)
    else:
        assert resolve_device(device) == expect


def test_cuda_n_is_a_valid_method_device():
    from methods.eogs.config import EOGSConfig
    from methods.eogs.validation import validate

    import dataclasses

    validate(dataclasses.replace(EOGSConfig(), device="cuda:3"))
    with pytest.raises(ValueError, match="device must be"):
        validate(dataclasses.replace(EOGSConfig(), device="cuda:x"))


# ------------------------------------------------------------ progress

class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_on_a_terminal_is_a_bar_fitted_to_80_columns(monkeypatch):
    from bench import logs
    from bench.progress import Progress

    monkeypatch.setenv("COLUMNS", "80")
    logs.setup(0)
    term = _Terminal()
    p = Progress("hlcgs SYN_DOWNTOWN seed 0 tau_c=0.35 eta_max=0.02", 0, term, interval=0.0)
    p.start(50)
    for step in range(1, 51):
        p.update(step, {"total": 0.123456, "photometric": 0.1, "consistency_altitude": 0.02,
                        "hlc_dom": 0.001})
    text = term.getvalue()
    frames = [f for f in text.replace("\n", "\r").split("\r") if f.strip()]
    assert len(frames) > 2 and all(len(f) <= 80 for f in frames), max(map(len, frames))
    assert "50/50" in frames[-1] and "it/s" in frames[-1]
    assert text.endswith("\n")  # the finished bar stays


def test_progress_eta_is_smoothed_not_a_running_mean(monkeypatch):
    """A slow first step (e.g. the native build) must not dominate the ETA for the whole job."""
    from bench import progress as prog

    now = [0.0]
    monkeypatch.setattr(prog.time, "perf_counter", lambda: now[0])
    out = io.StringIO()
    p = prog.Progress("job", 0, out)
    p.start(100)
    now[0] = 30.0
    p.update(1, {})  # the first step took 30 s
    for step in range(2, 51):
        now[0] += 0.5  # then 2 it/s
        p.update(step, {})
    last = out.getvalue().splitlines()[-1]
    assert last.startswith("job: it 50/100") and "it/s ETA" in last
    assert 1.5 < p.rate <= 2.0  # a running mean would say 50 / 54.5 s = 0.92 it/s
    assert "ETA 0m2" in last or "ETA 0m3" in last  # 50 steps at ~2 it/s, not 59 s


# ------------------------------------------------------------ files, cache, provenance

def test_outputs_respect_the_umask(tiny_root, tmp_path, capsys):
    old = os.umask(0o022)
    try:
        out = tmp_path / "runs"
        assert main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root",
                     str(tiny_root), "--preset", "tiny", "--out", str(out)]) == 0
        assert main(["report", "--runs", str(out), "--out", str(tmp_path / "report.md")]) == 0
    finally:
        os.umask(old)
    (r,) = records.load_records(out)
    for name in ("record.json", "dsm.tif", "error.tif", "coverage.tif", "diag_opacity.tif"):
        assert (r.folder / name).stat().st_mode & 0o777 == 0o644, name
    assert (tmp_path / "report.md").stat().st_mode & 0o777 == 0o644


def test_cache_is_the_platform_cache_folder_unless_overridden(monkeypatch, tmp_path):
    from methods.machine import cache_dir
    from methods.native.build import cache_root
    from bench.synthetic import cache_root as synthetic_root

    monkeypatch.delenv("HLCBENCH_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "hlc-bench"
    assert cache_root() == tmp_path / "xdg" / "hlc-bench" / "torch_ext"
    assert synthetic_root() == tmp_path / "xdg" / "hlc-bench" / "synthetic"
    monkeypatch.setenv("HLCBENCH_CACHE", str(tmp_path / "mine"))
    assert cache_root() == tmp_path / "mine" / "torch_ext"
    assert synthetic_root() == tmp_path / "mine" / "synthetic"
    import bench
    site = Path(bench.__file__).resolve().parents[1]
    assert site not in cache_dir().parents


def test_cached_synthetic_data_of_another_generator_is_made_again(monkeypatch, tmp_path):
    from bench import synthetic

    monkeypatch.setenv("HLCBENCH_CACHE", str(tmp_path))
    made = []
    monkeypatch.setattr(synthetic, "generate", lambda root, names, preset, seed: made.append(
        list(names)) or [(Path(root) / "rpcs" / n).mkdir(parents=True, exist_ok=True)
                         or (Path(root) / "rpcs" / n / "test.txt").write_text("")
                         or (Path(root) / "truth" / n).mkdir(parents=True, exist_ok=True)
                         or (Path(root) / "truth" / n / f"{n}_DSM.txt").write_text("")
                         for n in names])
    root = synthetic.ensure_cached("tiny", 0, [AOI])
    assert made == [[AOI]] and (root / ".generator").read_text().strip() == \
        str(synthetic.GENERATOR_VERSION)
    synthetic.ensure_cached("tiny", 0, [AOI])
    assert made == [[AOI]]  # current: nothing generated
    (root / ".generator").write_text("1\n")
    synthetic.ensure_cached("tiny", 0, [AOI])
    assert made[-1] == [AOI] and len(made) == 2


def test_code_version_is_package_metadata_and_git_only_for_this_checkout(tmp_path, monkeypatch):
    from importlib import metadata

    from bench import provenance

    provenance.code_version.cache_clear()
    v = provenance.code_version()
    assert v["package"] == metadata.version("hlc-bench")
    assert provenance._own_checkout(ROOT) == (ROOT / ".git").exists()
    # an installed copy inside someone else's repository records no commit of theirs
    other = tmp_path / "other"
    (other / "site" / "bench").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(other)], check=True)
    (other / "pyproject.toml").write_text('[project]\nname = "not-us"\n')
    assert not provenance._own_checkout(other)
    assert not provenance._own_checkout(other / "site")
    provenance.code_version.cache_clear()


def test_records_pin_the_environment(tiny_root, tmp_path, capsys):
    import numpy
    import torch

    out = tmp_path / "runs"
    assert main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--threads", "1", "--out", str(out)]) == 0
    (r,) = records.load_records(out)
    env = r.record["environment"]
    assert env["torch"] == torch.__version__ and env["numpy"] == numpy.__version__
    assert env["rasterio"] == rasterio.__version__ and env["gdal"] == rasterio.__gdal_version__
    assert env["torch_threads"] == 1 and env["cpu_count"] == os.cpu_count()
    from methods.machine import cpu_model

    assert env["cpu_model"] == cpu_model() and r.record["device"]["name"] == cpu_model()
    assert cpu_model() not in ("", "x86_64") or not Path("/proc/cpuinfo").exists()
    assert env["gpus"] == ([torch.cuda.get_device_name(i)
                            for i in range(torch.cuda.device_count())]
                           if torch.cuda.is_available() else [])


# ------------------------------------------------------------ GeoTIFFs

def test_run_rasters_are_compressed_tiled_described_and_tagged(tiny_root, tmp_path, capsys):
    out = tmp_path / "runs"
    assert main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
                 "--preset", "tiny", "--out", str(out)]) == 0
    (r,) = records.load_records(out)
    rec = r.record
    for name, desc, unit in (("dsm.tif", "elevation", "metre"),
                             ("error.tif", "registered DSM - truth", "metre"),
                             ("diag_opacity.tif", "opacity", "1")):
        with rasterio.open(r.folder / name) as ds:
            assert ds.compression is not None and ds.compression.name.lower() == "deflate"
            assert ds.profile["tiled"] and ds.block_shapes[0] == (256, 256)
            assert ds.descriptions[0] == desc and ds.units[0] == unit
            tags = ds.tags()
            assert tags["method"] == "test-plane" and tags["run_hash"] == rec["run_hash"]
            assert tags["protocol"] == "eogs" and tags["software"].startswith("hlc-bench")


def test_synthetic_images_carry_their_rpc_in_the_tiff(tiny_root):
    from bench.rpc import rpc_from_dict

    meta_path = sorted((tiny_root / "rpcs" / AOI).glob("*_RGB.json"))[0]
    meta = json.loads(meta_path.read_text())
    with rasterio.open(tiny_root / "images" / AOI / meta["img"]) as ds:
        tiff = ds.rpcs
        assert ds.compression.name.lower() == "deflate"
    want = rpc_from_dict(meta["rpc"])
    assert tiff is not None
    for attr in ("lat_off", "long_off", "height_off", "line_off", "samp_off", "lat_scale"):
        assert getattr(tiff, attr) == pytest.approx(getattr(want, attr), rel=1e-12, abs=1e-12)
    assert np.allclose(tiff.line_num_coeff, want.line_num_coeff, rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------ Dask, native build

def test_dask_is_an_extra_with_a_one_line_hint(monkeypatch, tiny_root, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    code = main(["run", "--methods", "test-plane", "--aois", AOI, "--data-root", str(tiny_root),
                 "--out", str(tmp_path), "--executor", "dask"])
    err = capsys.readouterr().err
    assert code == 2 and err.strip() == (
        "error: --executor dask needs Dask: pip install 'hlc-bench[dask]' (or pip install -e "
        "'.[dask]' in a checkout)")


def test_local_dask_cluster_is_processes_of_one_thread(monkeypatch):
    from bench import executors

    seen = {}

    class FakeCluster:
        def __init__(self, **kw):
            seen.update(kw)

        def close(self):
            pass

    class FakeClient:
        def __init__(self, cluster):
            pass

        def register_plugin(self, plugin):
            seen["plugin"] = plugin

        def close(self):
            pass

    monkeypatch.setattr("dask.distributed.LocalCluster", FakeCluster)
    monkeypatch.setattr("dask.distributed.Client", FakeClient)
    monkeypatch.setattr(executors, "_gpu_count", lambda: 0)
    executors.DaskExecutor(None, workers=3).close()
    assert seen["processes"] is True and seen["threads_per_worker"] == 1
    assert seen["n_workers"] == 3
    assert "test_cli_fakemethod" in seen["plugin"].modules  # run-time methods reach workers
    seen.clear()
    monkeypatch.setattr(executors, "_gpu_count", lambda: 4)
    monkeypatch.setitem(sys.modules, "dask_cuda", None)  # plain LocalCluster: GPU = worker
    executors.DaskExecutor(None).close()
    assert seen["n_workers"] == 4 and seen["resources"] == {"GPU": 1}


@pytest.mark.parametrize("name, count, expect", [(0, 4, 0), (3, 4, 3), (5, 4, 1), ("2", 2, 0),
                                                 (1, 1, None)])
def test_each_local_worker_takes_its_own_gpu(monkeypatch, name, count, expect):
    import torch

    import distributed

    from bench.executors import worker_gpu

    class W:
        pass

    w = W()
    w.name = name
    monkeypatch.setattr(distributed, "get_worker", lambda: w)
    monkeypatch.setattr("dask.distributed.get_worker", lambda: w)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
    assert worker_gpu() == expect


def test_native_build_puts_the_ninja_package_on_path(monkeypatch, tmp_path):
    import ninja

    from methods.native import build

    monkeypatch.setenv("PATH", str(tmp_path))  # no ninja on PATH
    build._ninja_on_path()
    assert os.environ["PATH"].split(os.pathsep)[0] == str(ninja.BIN_DIR)
    assert (Path(ninja.BIN_DIR) / "ninja").exists()


def test_native_fallback_is_one_warning_with_cause_and_fix(monkeypatch):
    from methods.native import build

    monkeypatch.setattr(build._CPU, "error", "Ninja is required to load C++ extensions")
    msg = build.fallback_warning("cpu", "rasterize")
    assert "\n" not in msg and msg.startswith("rasterize: native CPU backend unavailable "
                                              "(Ninja is required")
    assert "about 20x slower" in msg and msg.endswith("Fix: pip install ninja (a dependency of "
                                                      "hlc-bench)")
    monkeypatch.setattr(build._CPU, "error", "no C++ compiler found (looked for 'c++' on PATH)")
    assert "install a C++ compiler" in build.fallback_warning("cpu", "rasterize")
