"""CI check of the CUDA backend that needs no GPU: the torch-free kernels (csrc/raster_cuda.cu)
compile with the installed nvcc and link against a host driver (csrc/raster_cuda_check.cpp);
the shared math that driver evaluates on the host (projection, its VJP, fast_exp) matches the
torch projection; the torch glue compiles against torch's headers. Where a GPU exists the driver
also runs a one-Gaussian scene through the kernels."""
import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from methods.eogs.rasterizer import project_gaussians
from methods.native import build as native_build

CSRC = Path(__file__).resolve().parents[1] / "csrc"
SOURCES = ["raster_cuda.cu", "raster_cuda.h", "raster_cuda_check.cpp", "gauss_math.h"]


def _nvcc():
    found = shutil.which("nvcc")
    if found:
        return found
    home = os.environ.get("CUDA_HOME") or os.environ.get("CUDA_PATH") or "/usr/local/cuda"
    cand = Path(home) / "bin" / "nvcc"
    return str(cand) if cand.is_file() else None


NVCC = _nvcc()
pytestmark = pytest.mark.skipif(NVCC is None, reason="no nvcc on this machine (CUDA toolkit)")


def _run(cmd, **kw):
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{p.stdout}\n{p.stderr}"
    return p.stdout


@pytest.fixture(scope="module")
def driver():
    """nvcc -c the kernels, compile the host driver, link; cached by source hash."""
    h = hashlib.sha256(_run([NVCC, "--version"]).encode())
    for name in SOURCES:
        h.update((CSRC / name).read_bytes())
    out = native_build.cache_root() / f"cuda_check-{h.hexdigest()[:16]}"
    exe = out / "raster_cuda_check"
    if not exe.is_file():
        out.mkdir(parents=True, exist_ok=True)
        flags = ["-O2", "-std=c++17", "-Xcompiler", "-fPIC", f"-I{CSRC}"]
        _run([NVCC, "-c", *flags, str(CSRC / "raster_cuda.cu"), "-o", str(out / "raster_cuda.o")])
        _run([NVCC, "-c", *flags, str(CSRC / "raster_cuda_check.cpp"), "-o",
              str(out / "check.o")])
        _run([NVCC, str(out / "raster_cuda.o"), str(out / "check.o"), "-o", str(exe)])
    return exe


def test_kernels_compile_link_and_run(driver):
    res = json.loads(_run([str(driver)]))
    assert res["fast_exp_rel_error"] < 5e-7  # the exp every backend uses
    if res["gpu"]:  # one Gaussian, alpha 0.5 at its centre pixel
        assert res["gpu_rc"] == 0
        assert abs(res["centre_opacity"] - 0.5) < 1e-6
        assert res["grad_opacity"] > 1.0


def test_shared_projection_math_matches_torch(driver):
    A = [0.9, 0.1, 0.05, -0.08, 1.1, 0.12, 0.0, 0.0, 30.0]
    b = [0.02, -0.03, 5.0]
    mean, log_scales, quat = [0.1, 0.2, 0.3], [-3.0, -3.5, -4.0], [0.9, 0.1, -0.3, 0.2]
    W, H = 40, 30
    res = json.loads(_run([str(driver)] + [str(v) for v in A + b + mean + log_scales + quat +
                                           [W, H]]))
    d = torch.float64
    ls = torch.tensor([log_scales], dtype=d, requires_grad=True)
    q = torch.tensor([quat], dtype=d, requires_grad=True)
    p = project_gaussians(torch.tensor([mean], dtype=d), ls, q, torch.tensor(A, dtype=d).view(3, 3),
                          torch.tensor(b, dtype=d), W, H, backend="torch")
    (p.conics[0] * torch.tensor([0.7, -1.3, 0.4], dtype=d)).sum().backward()
    for key, ref in (("means2d", p.means2d[0]), ("conic", p.conics[0]),
                     ("grad_quat", q.grad[0]), ("grad_log_scales", ls.grad[0])):
        got = torch.tensor(res[key], dtype=d)
        assert torch.allclose(got, ref.detach(), rtol=2e-5, atol=1e-6), key


def test_glue_compiles_against_torch_headers(tmp_path):
    from torch.utils import cpp_extension

    torch_inc = cpp_extension.include_paths()
    if not (Path(torch_inc[0]) / "c10" / "cuda" / "CUDAGuard.h").is_file():
        pytest.skip("this torch install ships no c10/cuda headers")
    homes = [Path(NVCC).resolve().parents[1], os.environ.get("CUDA_HOME"),
             os.environ.get("CUDA_PATH"), "/usr/local/cuda"]
    incs = [Path(h) / "include" for h in homes if h]
    cuda_inc = next((i for i in incs if (i / "cuda_runtime.h").is_file()), None)
    if cuda_inc is None:
        pytest.skip(f"no cuda_runtime.h in {', '.join(map(str, incs))}")
    # CPU wheels ship c10/cuda but not its CMake-generated macro header: stand in for it
    shim = tmp_path / "c10" / "cuda" / "impl"
    shim.mkdir(parents=True)
    (shim / "cuda_cmake_macros.h").write_text("#pragma once\n")
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        pytest.skip("no C++ compiler")
    cmd = [cxx, "-std=c++17", "-fsyntax-only", f"-I{CSRC}", f"-isystem{cuda_inc}"]
    cmd += [f"-isystem{p}" for p in torch_inc] + [f"-idirafter{tmp_path}",
                                                  str(CSRC / "raster_cuda_glue.cpp")]
    # a pass is remembered per (sources, torch, compiler): same inputs, same verdict
    h = hashlib.sha256((torch.__version__ + _run([cxx, "--version"])).encode())
    for name in ("raster_cuda_glue.cpp", "raster_cuda.h"):
        h.update((CSRC / name).read_bytes())
    stamp = native_build.cache_root() / f"cuda_glue_ok-{h.hexdigest()[:16]}"
    if not stamp.is_file():
        _run(cmd)
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text("ok\n")
