"""Report target (issue 7): the report of 100 run records builds in <= 5 s on 2 cores.

100 records on seven 512 x 512 AOIs (four JAX, three IARPA, like the paper): eogs, hlcgs, the
three ablations, dispersion-reg and eogs-replacement, seeds 0 and 1, and a two-value tau_c sweep;
the eogs runs carry C_dom and a dominant-height error map, the hlcgs runs a pre-HLC risk map, so
every section (including the raster analyses on the strict common mask) is computed.

    python -m pytest benchmarks/bench_report.py --benchmark-only
"""
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_cli_fakemethod import fabricate  # noqa: E402

from bench.report import build_report  # noqa: E402
from bench.report.runs import load_selection  # noqa: E402

torch.set_num_threads(2)
AOIS = ("JAX_004", "JAX_068", "JAX_214", "JAX_260", "IARPA_001", "IARPA_002", "IARPA_003")
METHODS = {"eogs": 2.0, "eogs-replacement": 1.9, "dispersion-reg": 2.1, "hlcgs-no-rm": 1.3,
           "hlcgs-no-drc": 1.2, "hlcgs-no-sls": 1.6, "hlcgs": 1.0}
SHAPE = (512, 512)


@pytest.fixture(scope="module")
def hundred(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs100")
    n = 0
    for a, aoi in enumerate(AOIS):
        for seed in (0, 1):
            rng = np.random.default_rng([a, seed])
            base = rng.normal(0, 1, SHAPE).astype(np.float32)
            base[:20] = np.nan
            for method, scale in METHODS.items():
                diag, dom = {}, None
                if method == "eogs":
                    diag = {"C_dom": rng.uniform(0, 1, SHAPE).astype(np.float32)}
                    dom = 0.9 * scale * base
                if method == "hlcgs":
                    diag = {"R_HLC_pre": np.abs(base) + rng.uniform(0, 0.5, SHAPE)}
                fabricate(out, method, aoi, seed, scale * base, diag=diag, dominant_error=dom)
                n += 1
    for tau in (0.35, 0.55):
        fabricate(out, "hlcgs", AOIS[1], 0, np.ones(SHAPE, np.float32), diff={"hlc.tau_c": tau})
        n += 1
    assert n == 100
    return out


@pytest.mark.parametrize("fmt", ["markdown", "latex"])
def test_report_of_100_records(benchmark, hundred, fmt):
    text = benchmark.pedantic(lambda: build_report(load_selection(hundred), fmt), rounds=3,
                              iterations=1)
    assert "Built from 100 run record(s)" in text
    assert "omitted" not in text.replace("ROI: omitted", "")  # every other section is computed
    assert benchmark.stats.stats.min <= 5.0  # best of 3: the machine is shared
