#!/usr/bin/env bash
# The GPU device check of issue 18, in one call of the device tool (run in the repository root,
# with the wheel folder carried):
#
#     run  command="bash benchmarks/gpu/check.sh $OUT"  carry=[".cache/gpu_wheels"]  timeout_s=570
#
# Here first: benchmarks/gpu/prepare_wheels.sh (fetches the wheels), then the dry run
# `bash benchmarks/gpu/check.sh /tmp/gpucheck --cpu`. Figures go to OUTDIR/check.json, the whole
# log to OUTDIR/check.log (plus tests.xml and record_eogs.json / record_hlcgs.json: five files).
# Steps and the dry run: benchmarks/gpu/check.py's docstring. Exit 0 when every step passed,
# 1 when one failed (a compile error of the extension ends the check there), 2 without CUDA.
#
# H100 time estimate (budget 510 s of the 9 minutes = 540 s; the call's timeout_s 570 kills
# only a hung run). Derived from this project's 2-core CPU timings (dry run, 2026-12) and the
# usual GPU ratios; nothing of it has run on a GPU yet:
#   1 install        ~15 s  pip of 14 local wheels (43 MiB, rasterio 34 of them) + -e .
#     gsplat JIT     ~90 s  in the background from ~15 s: ~30 sources; here one heavy .cu took
#                           42 s of one core, IntersectTile.cu 25 s (nvcc 13, sm_90): ~800 core-s
#                           here, ~550 on the device's faster cores, / 10 jobs + the straggler;
#                           waited for until 240 s after the start at most, else skipped
#   2 build          ~60 s  raster_cuda.cu took 20 s of one core here, the glue ~20 s (two ninja
#                           jobs, beside gsplat's); the nvcc compile / link check ~25 s more
#   3 tests          ~30 s  11 cases; the dry run's 7 took 10-14 s here on the CPU backend
#   4 benchmark      ~45 s  2 sizes x (ours K=0, K=64, gsplat x2: 12 rounds each, ~10 ms) + the
#                           torch backend (5 rounds of ~0.2-0.5 s at 800 x 800 / 600k: 27 M
#                           candidate pairs) + scene set-up and the JIT-loaded kernels
#   5 training      ~300 s  data ~15 s; eogs paper 10,000 steps: a step dispatches 1,000 (steps
#                           <= 1000) to 1,740 (after) PyTorch ops and ~20 host syncs (profiled
#                           on the CPU, small data, 51k Gaussians, 184 px views): launch-bound
#                           at ~7 us an op, ~7 / ~12 ms, so ~115 s (+-50 %; limit 200 s, the
#                           issue's target is < 180 s); hlcgs (+6 % ops after step 3000) gets
#                           the steps that fit in what is left (--set iterations=N, at least
#                           the 10,000 when eogs averages < ~13 ms a step), + ~10 s export/eval
#   total           ~450-500 s
set -uo pipefail
if [ $# -lt 1 ] || [ "${1#-}" != "$1" ]; then
    echo "usage: benchmarks/gpu/check.sh OUTDIR [--cpu] [--wheels DIR] [--budget S]" >&2
    exit 2
fi
out="$1"
shift
mkdir -p "$out" || exit 2
out="$(cd "$out" && pwd)"
cd "$(dirname "$0")/../.." || exit 2
py="${PYTHON:-python3}"
export PYTHONUNBUFFERED=1
"$py" benchmarks/gpu/check.py "$out" "$@" 2>&1 | tee "$out/check.log"
exit "${PIPESTATUS[0]}"
