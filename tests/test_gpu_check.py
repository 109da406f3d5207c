"""The GPU device check (benchmarks/gpu/, issue 18) without a GPU: the carried-wheel closure,
the planning helpers, the affine view handed to gsplat's orthographic camera (through gsplat's
PyTorch reference projection), and the whole script's dry run ``check.sh --cpu`` end to end."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from packaging.utils import canonicalize_name

from benchmarks.gpu import check, gpu_wheels, render_bench

REPO = Path(__file__).resolve().parents[1]


def make_wheel(folder: Path, name: str, version: str, requires=(), tag="py3-none-any",
               requires_python=None) -> Path:
    """A minimal valid wheel file (metadata only)."""
    folder.mkdir(parents=True, exist_ok=True)
    dist = f"{name.replace('-', '_')}-{version}"
    path = folder / f"{dist}-{tag}.whl"
    meta = [f"Metadata-Version: 2.1", f"Name: {name}", f"Version: {version}"]
    if requires_python:
        meta.append(f"Requires-Python: {requires_python}")
    meta += [f"Requires-Dist: {r}" for r in requires]
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{dist}.dist-info/METADATA", "\n".join(meta) + "\n")
        z.writestr(f"{dist}.dist-info/WHEEL", "Wheel-Version: 1.0\nGenerator: test\n"
                   f"Root-Is-Purelib: true\nTag: {tag}\n")
        z.writestr(f"{dist}.dist-info/RECORD", "")
    return path


def satisfying_version(req) -> str:
    for v in ["99.0"] + [s.version for s in req.specifier]:
        if req.specifier.contains(v, prereleases=True):
            return v
    raise AssertionError(f"no test version satisfies {req}")


def fake_wheel_folder(folder: Path) -> Path:
    """Stand-ins for every pyproject requirement the device image lacks (no dependencies), at
    constraints.txt's versions."""
    image, pins = gpu_wheels.image_packages(), gpu_wheels.constraint_pins()
    for r in gpu_wheels.project_requirements():
        name = canonicalize_name(r.name)
        if name not in image and gpu_wheels.applies(r):
            make_wheel(folder, r.name, pins.get(name) or satisfying_version(r))
    return folder


def _pyproject(tmp_path, deps, extras=None) -> Path:
    p = tmp_path / "pyproject.toml"
    opt = "".join(f'{k} = {json.dumps(v)}\n' for k, v in (extras or {}).items())
    p.write_text(f"[project]\nname = 'x'\ndependencies = {json.dumps(deps)}\n"
                 f"[project.optional-dependencies]\n{opt}")
    return p


def _image(tmp_path, lines) -> Path:
    p = tmp_path / "image.txt"
    p.write_text("# test image\n" + "\n".join(lines) + "\n")
    return p


def _verify(tmp_path, folder, deps, image_lines, extras=None, **kw):
    ex = extras or {"test": [], "gsplat": []}
    kw.setdefault("constraints", tmp_path / "no-constraints.txt")
    return gpu_wheels.verify(folder, _pyproject(tmp_path, deps, ex), _image(tmp_path, image_lines),
                             **kw)


def test_closure_follows_requirements_extras_and_markers(tmp_path):
    w = tmp_path / "w"
    make_wheel(w, "rasterio", "1.5.2", ["affine", "numpy>=1.24", "click>=4; extra == 'plot'"],
               tag="cp312-cp312-manylinux_2_28_x86_64")
    make_wheel(w, "dask", "2026.1.0", ["toolz", "distributed==2026.1.0; extra == 'distributed'",
                                        "importlib-metadata; python_version < '3.12'"])
    rep = _verify(tmp_path, w, ["rasterio>=1.3", "dask[distributed]"], ["numpy==2.5.2", "toolz"])
    assert not rep["ok"]
    assert any("missing: affine" in p and "rasterio-1.5.2" in p for p in rep["problems"])
    assert any("missing: distributed==2026.1.0" in p for p in rep["problems"])
    assert not any("importlib" in p or "click" in p for p in rep["problems"])  # markers
    make_wheel(w, "affine", "3.0.1")
    make_wheel(w, "distributed", "2026.1.0", ["dask==2026.1.0"])
    rep = _verify(tmp_path, w, ["rasterio>=1.3", "dask[distributed]"], ["numpy==2.5.2", "toolz"])
    assert rep["ok"], rep["problems"]
    assert {x["name"] for x in rep["wheels"]} == {"rasterio", "dask", "affine", "distributed"}


def test_closure_reports_versions_tags_python_duplicates_extras_and_size(tmp_path):
    w = tmp_path / "w"
    make_wheel(w, "affine", "2.0")
    rep = _verify(tmp_path, w, ["affine>=3", "numpy>=3"], ["numpy==2.5.2"])
    assert any("affine-2.0" in p and "affine>=3" in p for p in rep["problems"])
    assert any("the image's numpy 2.5.2 does not satisfy numpy>=3" in p for p in rep["problems"])
    w2 = tmp_path / "w2"
    make_wheel(w2, "tornado", "6.6", tag="cp311-cp311-macosx_11_0_arm64")
    make_wheel(w2, "zict", "3.0", requires_python=">=3.13")
    make_wheel(w2, "extra-thing", "1.0")
    make_wheel(w2, "zict", "2.9")
    rep = _verify(tmp_path, w2, ["tornado", "zict"], [], limit_mib=1e-6)
    text = "\n".join(rep["problems"])
    assert "tornado-6.6-cp311-cp311-macosx_11_0_arm64.whl: not installable" in text
    assert "Requires-Python >=3.13 excludes 3.12.3" in text
    assert "two versions of zict" in text
    assert "extra_thing-1.0-py3-none-any.whl: carried but not needed" in text
    assert "over the 1e-06 MiB limit" in text
    assert not rep["ok"]
    pins = tmp_path / "constraints.txt"
    pins.write_text("# tested\nTornado==6.5\nzict==3.0\n")
    text = "\n".join(_verify(tmp_path, w2, ["tornado", "zict"], [], constraints=pins)["problems"])
    assert "constraints.txt pins tornado==6.5" in text and "pins zict" in text  # zict 2.9
    missing = gpu_wheels.verify(tmp_path / "absent")
    assert not missing["ok"] and "prepare_wheels.sh" in missing["problems"][0]


def test_requirement_lines_are_the_pyproject_requirements():
    lines = gpu_wheels.requirement_lines()
    names = {canonicalize_name(line.split("[")[0].split(">")[0].split("=")[0].split("<")[0])
             for line in lines}
    assert {"torch", "rasterio", "dask", "pytest", "gsplat"} <= names


def test_plan_iterations_and_progress_parsing():
    assert check.plan_iterations(300.0, 0.02, 10_000) == 10_000
    assert check.plan_iterations(100.0, 0.03, 10_000) == 3300  # 3333 rounded down
    assert check.plan_iterations(1.0, 0.03, 10_000) == 33  # fewer than one multiple
    assert check.plan_iterations(-5.0, 0.03, 10_000) == 1
    assert check.plan_iterations(10.0, 1.0, 40, multiple=1) == 10
    with pytest.raises(ValueError):
        check.plan_iterations(10.0, 0.0, 40)
    log = ("eogs @ SYN: it 1000/10000 total 0.2 | 61.20 it/s ETA 2m27s\n"
           "eogs @ SYN: it 2000/10000 total 0.1 photometric 0.1 | 58.00 it/s ETA 2m18s\n")
    assert check.progress_rate(log) == (2000, 10000, 58.0)
    assert check.progress_rate("nothing") is None


def test_gsplat_view_is_the_affine_view():
    """The view handed to gsplat's orthographic camera projects like ours: same pixel means,
    conics (0.3 px^2 dilation included) and front-to-back order, in float64."""
    pytest.importorskip("gsplat")
    s = render_bench.affine_scene(64, 3000, seed=3)
    par = render_bench.projection_parity(s, 64, 64)
    assert par["gaussians"] > 2500
    assert par["means2d_max_abs_px"] < 1e-9 and par["conics_max_rel"] < 1e-9
    assert par["same_order"]
    # the scene's footprints: 3-sigma radii of 2-4 px before dilation, 3-6 px after
    from methods.eogs.rasterizer import project_gaussians

    p = project_gaussians(s["means"], s["log_scales"], s["quats"], s["A"], s["b"], 64, 64,
                          backend="torch")
    r = p.radii[p.radii > 0].float()
    assert 2.0 <= float(r.median()) <= 6.0


@pytest.mark.slow  # 60-150 s on the 2-core machine
def test_check_sh_cpu_dry_run(tmp_path):
    """``check.sh --cpu`` end to end, with stand-in wheels: every step passes and check.json
    holds the figures of each (the training jobs shortened to 13 steps, HLC active from 12)."""
    out = tmp_path / "out"
    wheels = fake_wheel_folder(tmp_path / "wheels")
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHON=sys.executable)
    p = subprocess.run(["bash", str(REPO / "benchmarks/gpu/check.sh"), str(out), "--cpu",
                        "--wheels", str(wheels), "--train-iterations", "13"],
                       capture_output=True, text=True, env=env, timeout=1500)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:]
    res = json.loads((out / "check.json").read_text())
    assert res["schema"] == check.SCHEMA and res["mode"] == "cpu" and res["ok"] is True
    st = res["steps"]
    assert [k for k in st] == ["install", "build", "tests", "benchmark", "training"]
    assert all(v["status"] == "ok" and v["seconds"] >= 0 for v in st.values())
    assert st["install"]["wheels"]["ok"] and st["install"]["pip_dry_run"]["rc"] == 0
    assert st["build"]["extension"] == "cpu" and st["build"]["nvcc_check"]["failed"] == 0
    t = st["tests"]
    assert t["passed"] >= 7 and t["failed"] == 0 and t["errors"] == 0
    assert any("hlcgs_listed_contributor_path" in c["name"] and c["outcome"] == "passed"
               for c in t["cases"])
    b = st["benchmark"]
    by = {(c["backend"], c["size"]): c for c in b["cases"]}
    assert {"cpu", "cpu_k64", "torch"} <= {k[0] for k in by} and {64, 96} <= {k[1] for k in by}
    for (name, size), c in by.items():
        assert c["median_ms"] > 0 and c["pairs"] > 0, name
        if name != "torch":
            assert c["vs_torch"]["features_max_abs"] < 1e-5, name
    assert b["gsplat"]["timed"] is False and "CPU dry run" in b["gsplat"]["reason"]
    tr = st["training"]
    assert [j["method"] for j in tr["jobs"]] == ["eogs", "hlcgs"]
    for j in tr["jobs"]:
        assert j["status"] == "ok" and j["steps"] == 13 and j["iterations"] == 13
        assert math.isfinite(j["metrics"]["mae"]) and 0 < j["metrics"]["mae"] < 20
        assert j["time_per_step_ms"] > 0 and j["times_s"]["total"] > 0
        rec = json.loads((out / j["record"]).read_text())
        assert rec["method"] == j["method"] and rec["steps"] == 13
    assert tr["jobs"][1]["hlc_stats"]["steps"] == 2  # steps 12 and 13
    log = (out / "check.log").read_text()
    assert "summary: install ok, build ok, tests ok, benchmark ok, training ok" in log
    assert (out / "tests.xml").is_file()
    assert len(list(out.iterdir())) <= 8  # what the device tool brings back
