"""Metrics target (issue 4): evaluating a 512 x 512 DSM with the `eogs` protocol <= 2 s on
2 cores (the subpixel protocol is timed for information).

    python -m pytest benchmarks/bench_metrics.py --benchmark-only
"""
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from metrics import Raster, evaluate, truth_from_arrays
from rasterio.transform import Affine

CRS = "EPSG:32617"
T = Affine(0.5, 0, 436078.5, 0, -0.5, 3357752.0)


@pytest.fixture(scope="module")
def case():
    """A 512 px truth with terrain, boxes, water and forest; the prediction shifted by
    (17, -9) px, offset by 2 m, with noise and 3 % holes."""
    rng = np.random.default_rng(0)
    n, m = 512, 40
    f = gaussian_filter(rng.normal(size=(n + 2 * m, n + 2 * m)), 6) * 80 + 30
    for _ in range(300):
        r, c = rng.integers(0, n + 2 * m - 30, size=2)
        f[r:r + rng.integers(8, 30), c:c + rng.integers(8, 30)] += rng.uniform(3, 20)
    gt = f[m:m + n, m:m + n].astype(np.float32)
    dx, dy = 17, -9
    pred = f[m - dy:m - dy + n, m - dx:m - dx + n] - 2.0 + rng.normal(scale=0.3, size=(n, n))
    pred[rng.random((n, n)) < 0.03] = np.nan
    cls = np.full((n, n), 2.0)
    cls[:40, :60] = 9
    cls[300:360, 100:200] = 5
    return Raster(pred.astype(np.float32), T, CRS), truth_from_arrays(gt, T, CRS, cls=cls), (dx, dy)


@pytest.mark.parametrize("protocol,limit", [("eogs", 2.0), ("subpixel", None)])
def test_evaluate_512(benchmark, case, protocol, limit):
    pred, truth, (dx, dy) = case
    ev = benchmark.pedantic(evaluate, args=(pred, truth, protocol), rounds=5, iterations=1,
                            warmup_rounds=1)
    assert ev.shift["dx"] == pytest.approx(dx, abs=0.1)
    assert ev.shift["dy"] == pytest.approx(dy, abs=0.1)
    assert ev.metrics["mae"] < 0.5
    if limit is not None:
        assert benchmark.stats.stats.max <= limit
