"""HTML report target (issue 17): the page of 300 run records (10 AOIs x 10 methods x 3 seeds,
fabricated without training; 64 x 64 rasters, ``HLCBENCH_BENCH_SHAPE=H,W`` for others) builds
in <= 10 s on 2 cores; its load time in headless Chromium is printed.

    python -m pytest benchmarks/bench_report_html.py --benchmark-only -s
"""
import os
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cdp import Browser, chromium_path  # noqa: E402
from test_cli_fakemethod import fabricate_study  # noqa: E402

from bench.report import build  # noqa: E402
from bench.report.html import write_html  # noqa: E402
from bench.report.runs import load_selection  # noqa: E402
from bench.results import load  # noqa: E402

SHAPE = tuple(int(v) for v in os.environ.get("HLCBENCH_BENCH_SHAPE", "64,64").split(","))
AOIS = tuple(f"JAX_{k:03d}" for k in range(5)) + tuple(f"IARPA_{k:03d}" for k in range(5))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study300")
    t0 = time.perf_counter()
    n = fabricate_study(root / "runs", root / "data", AOIS, seeds=(0, 1, 2), shape=SHAPE)
    print(f"\nfabricated {n} records in {time.perf_counter() - t0:.1f} s")
    assert n == 300
    return root / "runs"


def _page(runs, out):
    report = build(load_selection(runs), {"JAX_000": (8, 8, 24, 24)}, str(runs))
    return write_html(report, out, load(runs))


def test_html_report_of_300_records(benchmark, study, tmp_path):
    k = iter(range(100))
    files = benchmark.pedantic(lambda: _page(study, tmp_path / f"html{next(k)}"), rounds=3,
                               iterations=1)
    pngs = [f for f in files if f.suffix == ".png"]
    print(f"\n{len(files)} files, {len(pngs)} PNGs, page "
          f"{(files[-1]).stat().st_size / 1024:.0f} KiB; build min "
          f"{benchmark.stats.stats.min:.2f} s, mean {benchmark.stats.stats.mean:.2f} s")
    assert benchmark.stats.stats.min <= 10.0
    if chromium_path() is None:
        pytest.skip("chromium not installed: load time not measured")
    b = Browser(tmp_path / "profile")
    try:
        navs = []
        for _ in range(5):  # the first load also warms the browser up
            b.load(files[-1].resolve().as_uri())
            navs.append(b.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd"))
        nav = sorted(navs)[len(navs) // 2]
        res = b.evaluate("""(async () => {
          const t0 = performance.now();
          document.querySelectorAll("details").forEach(d => { d.open = true; });
          const imgs = Array.from(document.images);
          imgs.forEach(i => { i.loading = "eager"; });
          await Promise.all(imgs.map(i => i.complete ? null
                                     : new Promise(r => { i.onload = i.onerror = r; })));
          return [imgs.length, imgs.filter(i => i.naturalWidth > 0).length,
                  performance.now() - t0];
        })()""")
        print(f"page load (load event) median {nav:.0f} ms of {', '.join(f'{v:.0f}' for v in navs)};"
              f" all {res[0]} images open and decoded "
              f"{res[2]:.0f} ms later ({res[1]} loaded)")
        assert res[0] == res[1] == len(pngs) and b.console_errors() == []
    finally:
        b.close()
