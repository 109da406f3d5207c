"""The report's paired sections (bench/report/paired.py) from fabricated records with known error
maps: the claim check's verdicts, the paired table's cells against metrics.paired on the same
arrays (common mask, seed pairing), the readout decomposition, the edge-error table against
metrics.analyses, and the notes of missing runs."""
import numpy as np
import pytest

from bench.report import build_report
from bench.report.maps import RasterCache
from bench.report.paired import (claim_check, edge_error_tables, interval_text, paired_tables,
                                 readout_table)
from bench.report.runs import load_selection
from metrics.analyses import edge_error_share
from metrics.paired import paired_bootstrap
from metrics.raster_io import write_raster
from test_cli_fakemethod import fabricate
from test_cli_report import md_tables

SHAPE = (40, 40)
TRANSFORM = (0.5, 0.0, 1000.0, 0.0, -0.5, 2000.0)
SEEDS = (0, 1, 2)


def eogs_error(aoi, seed):
    rng = np.random.default_rng([len(aoi), seed])
    mag = 0.5 + rng.gamma(2.0, 0.6, SHAPE)
    e = np.where(rng.random(SHAPE) < 0.5, -mag, mag)
    e[:2] = np.nan  # masked for every method
    return e.astype(np.float32)


def shrink(e, by):
    return (np.sign(e) * (np.abs(e) - by)).astype(np.float32)


def errors(method, aoi, seed):
    e = eogs_error(aoi, seed)
    if method == "hlcgs":
        e = shrink(e, 0.1) if aoi == "SYN_A" else e.copy()  # better on A only
        if seed == 1:
            e[10, :] = np.nan  # a hole of this run: out of its seed's common mask
    elif method == "eogs-eq1":
        e = shrink(e, 0.02)  # the readout helps a little, everywhere
    elif method == "hlcgs-eq1":
        e = shrink(errors("hlcgs", aoi, seed), 0.02)
    elif method == "hlcgs-no-sls":
        e = (1.3 * errors("hlcgs", aoi, seed)).astype(np.float32)
    return e


def truth(aoi):
    t = np.full(SHAPE, 20.0, np.float32)
    t[10:20, 10:30] = 30.0  # one building: edges along its outline
    return t


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("paired")
    root = tmp_path_factory.mktemp("data")
    for aoi in ("SYN_A", "SYN_B"):
        (root / "truth" / aoi).mkdir(parents=True)
        write_raster(root / "truth" / aoi / f"{aoi}_DSM.tif", truth(aoi), TRANSFORM, "EPSG:32617")
        for m in ("eogs", "hlcgs", "eogs-eq1", "hlcgs-eq1", "hlcgs-no-sls"):
            for seed in (SEEDS if m != "hlcgs-no-sls" else (0,)):
                fabricate(out, m, aoi, seed, errors(m, aoi, seed), transform=TRANSFORM,
                          extra={"data": {"root": str(root), "synthetic_preset": None}})
    return out


def _sel(out):
    return load_selection(out), RasterCache()


def _pairs(cand, base, aoi):
    return [(errors(base, aoi, s).astype(np.float64), errors(cand, aoi, s).astype(np.float64))
            for s in SEEDS]


def test_claim_check_one_line_per_aoi_and_pooled(runs):
    (t,) = claim_check(*_sel(runs))
    rows = {r[0].text: r for r in t.rows}
    assert list(rows) == ["SYN_A", "SYN_B", "Pooled"]
    a, b, pooled = rows["SYN_A"], rows["SYN_B"], rows["Pooled"]
    assert a[1].text == "HLC-GS beats EOGS" and a[1].bold
    assert a[2].text == "-0.10 [-0.10, -0.10] 3/3"
    assert b[1].text == "no difference shown (interval contains 0)"
    assert b[2].text == "0.00 [0.00, 0.00] 3/3"
    ref = paired_bootstrap({"SYN_A": _pairs("hlcgs", "eogs", "SYN_A"),
                            "SYN_B": _pairs("hlcgs", "eogs", "SYN_B")})
    d = ref.pooled["mae"]
    assert pooled[2].text == interval_text(d) and d.improves and pooled[1].text == "HLC-GS beats EOGS"
    assert pooled[3].text == f"{d.baseline:.2f}" and pooled[4].text == f"{100 * d.relative:+.1f} %"


def test_paired_table_matches_metrics_paired_on_the_same_arrays(runs):
    (t,) = paired_tables(*_sel(runs))
    got = {(r[0].text, r[1].text, r[2].text): r for r in t.rows}
    pairs = {k[:2] for k in got}
    assert pairs == {("hlcgs", "eogs"), ("eogs-eq1", "eogs"), ("hlcgs-eq1", "hlcgs"),
                     ("hlcgs-eq1", "eogs-eq1"), ("hlcgs-no-sls", "hlcgs")}
    for cand, base in [("hlcgs", "eogs"), ("hlcgs-eq1", "eogs-eq1")]:
        ref = paired_bootstrap({a: _pairs(cand, base, a) for a in ("SYN_A", "SYN_B")})
        for aoi in ("SYN_A", "SYN_B", "Pooled"):
            row = got[(cand, base, aoi)]
            diffs = ref.pooled if aoi == "Pooled" else ref.per_aoi[aoi]
            assert row[3].text == ("6" if aoi == "Pooled" else "3")
            for j, (key, digits) in enumerate((("mae", 2), ("rmse", 2), ("pag_2.5", 1),
                                               ("pag_7.5", 1)), start=4):
                assert row[j].text == interval_text(diffs[key], digits)
                assert row[j].bold == diffs[key].excludes_zero
    # one seed of the ablation: paired on seed 0 only; SLS removed is worse everywhere
    no_sls = got[("hlcgs-no-sls", "hlcgs", "SYN_A")]
    assert no_sls[3].text == "1" and no_sls[4].text.endswith(" 1/1") and no_sls[4].bold
    assert float(no_sls[4].text.split()[0]) > 0
    assert any("Not run together: hlcgs-no-rm vs hlcgs" in n for n in t.notes)
    assert any("16 x 16-cell blocks (2000 resamples, RNG seed 0)" in n for n in t.notes)


def test_readout_decomposition(runs):
    (t,) = readout_table(*_sel(runs))
    rows = {r[0].text: [c.text for c in r[1:]] for r in t.rows}
    assert t.columns == ["Change", "SYN_A", "SYN_B", "Pooled"]
    assert rows["Readout on EOGS (eq. 1 - blend)"] == ["-0.02 [-0.02, -0.02] 3/3"] * 2 + [
        "-0.02 [-0.02, -0.02] 6/6"]  # pooled: 6 (AOI, seed) runs
    assert rows["HLC terms, blended readout (hlcgs - eogs)"][1] == "0.00 [0.00, 0.00] 3/3"
    assert rows["Both (hlcgs-eq1 - eogs)"][0].startswith("-0.12 [")


def test_edge_error_table_against_metrics_analyses(runs):
    (t,) = edge_error_tables(*_sel(runs))
    got = {(r[0].text, r[1].text): [c.text for c in r[2:]] for r in t.rows}
    shares = [edge_error_share(errors("hlcgs", "SYN_A", s), truth("SYN_A"),
                               np.isfinite(errors("hlcgs", "SYN_A", s)), k=2, step_m=2.0)
              for s in SEEDS]
    row = got[("SYN_A", "hlcgs")]
    assert row[0] == "3"
    assert row[1] == f"{100 * np.mean([s['error_share'] for s in shares]):.1f}"
    assert row[2] == f"{100 * np.mean([s['cell_share'] for s in shares]):.1f}"
    assert row[3] == f"{np.mean([s['mae_near'] for s in shares]):.2f}"
    # the building outline (2 x (10 + 20) cells, both sides, +-2 cells) is 15-30 % of the cells
    assert 15.0 < float(row[2]) < 30.0


def test_report_has_the_sections_and_missing_runs_are_notes(runs, tmp_path):
    text = build_report(load_selection(runs))
    for title in ("## Claim check", "## Paired comparisons", "## Readout decomposition",
                  "## Error near height discontinuities"):
        assert title in text
    assert text.index("## Claim check") < text.index("## Ablation")
    tables = md_tables(text)
    assert "Claim check: does HLC-GS beat EOGS (MAE, strict common mask)?" in tables
    assert "\\toprule" in build_report(load_selection(runs), "latex")
    fabricate(tmp_path, "eogs", "SYN_A", 0, eogs_error("SYN_A", 0), transform=TRANSFORM)
    sel, cache = _sel(tmp_path)
    assert claim_check(sel, cache) == ["Claim check: omitted — needs hlcgs and eogs runs on the "
                                       "same AOI and seed"]
    assert readout_table(sel, cache)[0].startswith("Readout decomposition: omitted")
    assert paired_tables(sel, cache)[0].startswith("Paired comparisons: omitted")
    note = edge_error_tables(sel, cache)[0]
    assert note.startswith("Error near height edges: omitted") and "no data root" in note
