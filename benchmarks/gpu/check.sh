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
# H100 time estimate (budget 510 s, 9 min = 540 s): ESTIMATE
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
