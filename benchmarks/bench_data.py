"""Data-layer targets (issue 2): generating the three default synthetic AOIs <= 60 s on 2 cores,
reading an AOI <= 5 s.

    python -m pytest benchmarks/bench_data.py --benchmark-only
"""
import pytest

from bench.dataset import read_aoi
from bench.synthetic import BUILTIN_AOIS, generate


def test_generate_default_synthetic_aois(benchmark, tmp_path_factory):
    def run():
        generate(tmp_path_factory.mktemp("syn"), BUILTIN_AOIS, "small", seed=0)

    benchmark.pedantic(run, rounds=1, iterations=1)
    assert benchmark.stats.stats.max <= 60.0


@pytest.fixture(scope="module")
def small_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn_small")
    generate(root, ["SYN_DOWNTOWN"], "small", seed=0)
    return root


def test_read_aoi(benchmark, small_root):
    scene = benchmark.pedantic(read_aoi, args=(small_root, "SYN_DOWNTOWN"), rounds=3, iterations=1)
    assert len(scene.views) == 12
    assert benchmark.stats.stats.max <= 5.0
