#!/usr/bin/env bash
# Here (with PyPI), before a GPU device check: fetch the cp312 manylinux x86_64 wheels of what
# the package needs beyond the device image (pyproject.toml's dependencies and its test and
# gsplat extras, minus benchmarks/gpu/image_packages.txt, plus what those wheels need; at
# constraints.txt's versions where it pins them) into
# the git-ignored .cache/gpu_wheels (or $1), check them and print their size (they travel with
# the working tree, 64 MiB in all). benchmarks/gpu/check.sh installs them with
# pip install --no-index --find-links.
set -euo pipefail
cd "$(dirname "$0")/../.."
dest="${1:-.cache/gpu_wheels}"
python benchmarks/gpu/gpu_wheels.py download "$dest"
du -sh "$dest"
