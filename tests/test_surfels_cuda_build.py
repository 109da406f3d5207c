"""CI check of the CUDA twin of the surfel rasterizer that needs no GPU: the torch-free kernels
(csrc/surfel_cuda.cu, sharing csrc/surfel_math.h with the CPU backend) compile with the installed
nvcc and export the host API of csrc/surfel_cuda.h. There is no torch glue for them yet, so no
test runs them (docs/surfels.md)."""
import hashlib
import shutil
import subprocess

import pytest

from methods.native import build as native_build

from test_raster_cuda_build import CSRC, NVCC

SOURCES = ["surfel_cuda.cu", "surfel_cuda.h", "surfel_math.h", "gauss_math.h"]
pytestmark = pytest.mark.skipif(NVCC is None, reason="no nvcc on this machine (CUDA toolkit)")


def test_surfel_kernels_compile_and_export_the_host_api():
    h = hashlib.sha256(subprocess.run([NVCC, "--version"], capture_output=True,
                                      text=True).stdout.encode())
    for name in SOURCES:
        h.update((CSRC / name).read_bytes())
    out = native_build.cache_root() / f"surfel_cuda_check-{h.hexdigest()[:16]}"
    obj = out / "surfel_cuda.o"
    if not obj.is_file():
        out.mkdir(parents=True, exist_ok=True)
        p = subprocess.run([NVCC, "-c", "-O2", "-std=c++17", "-Xcompiler", "-fPIC", f"-I{CSRC}",
                            str(CSRC / "surfel_cuda.cu"), "-o", str(obj)],
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm to list the object's symbols")
    syms = subprocess.run([nm, "-C", str(obj)], capture_output=True, text=True).stdout
    for fn in ("hlc_surfel_cuda::forward(", "hlc_surfel_cuda::backward("):
        assert any(fn in line and " T " in line for line in syms.splitlines()), fn
