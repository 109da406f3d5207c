"""The report's paired sections (bench/report/paired_sections.py) from fabricated records with known error
maps: the claim check's verdicts, the paired table's cells against metrics.paired on the same
arrays (common mask, seed pairing), the readout decomposition, the edge-error table against
metrics.analyses, the replicate counts and the refusal of a verdict on too few scenes or
seeds, the block-size table and the power line, and the notes of missing runs."""
import numpy as np
import pytest

from bench.report import build_report
from bench.report.maps import RasterCache
from bench.report.paired_sections import (block_size_table, claim_check, comparison_rows,
                                          edge_error_tables, paired_tables, readout_table,
                                          verdict)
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
                          data_root=root)
    return out


def _sel(out):
    return load_selection(out), RasterCache()


def _pairs(cand, base, aoi):
    return [(errors(base, aoi, s).astype(np.float64), errors(cand, aoi, s).astype(np.float64))
            for s in SEEDS]


def _interval(row, group, d, digits=2):
    """The table's Δ, 2.5 %, 97.5 % and sign of ``group`` equal ``d``'s."""
    assert row[f"{group} Δ"] == pytest.approx(d.estimate, abs=1e-9)
    assert row[f"{group} 2.5 %"] == pytest.approx(d.lo, abs=1e-9)
    assert row[f"{group} 97.5 %"] == pytest.approx(d.hi, abs=1e-9)
    if f"{group} sign" in row:
        assert row[f"{group} sign"] == f"{d.sign_count}/{len(d.runs)}"


def test_claim_check_one_line_per_aoi_and_pooled(runs):
    """Two scenes of three seeds: every row shows its interval, none names a winner (one scene,
    or two, is not a replication); SYN_A alone would have been "HLC-GS beats EOGS"."""
    (t,) = claim_check(*_sel(runs))
    v = t.values().set_index("AOI")
    assert list(v.index) == ["SYN_A", "SYN_B", "Pooled"]
    assert v.loc["SYN_A", "Verdict"] == "not enough replicates (1 scene, 3 seeds)"
    assert v.loc["SYN_A", "ΔMAE (m) Δ"] == pytest.approx(-0.1, abs=1e-6)
    assert v.loc["SYN_A", "ΔMAE (m) 97.5 %"] == pytest.approx(-0.1, abs=1e-6)
    assert v.loc["SYN_A", "ΔMAE (m) sign"] == "3/3"
    # 40 x 40 cells in 16 x 16 blocks: 3 x 3 per scene
    assert (v.loc["SYN_A", "Scenes"], v.loc["SYN_A", "Seeds"], v.loc["SYN_A", "Blocks"]) == \
        (1, "3", 9)
    assert v.loc["SYN_B", "Verdict"] == "not enough replicates (1 scene, 3 seeds)"
    assert (v.loc["SYN_B", "ΔMAE (m) 2.5 %"], v.loc["SYN_B", "ΔMAE (m) 97.5 %"]) == (0.0, 0.0)
    ref = paired_bootstrap({"SYN_A": _pairs("hlcgs", "eogs", "SYN_A"),
                            "SYN_B": _pairs("hlcgs", "eogs", "SYN_B")})
    d = ref.pooled["mae"]
    assert v.loc["Pooled", "Verdict"] == "not enough replicates (2 scenes, 3 seeds)"
    assert (v.loc["Pooled", "Scenes"], v.loc["Pooled", "Blocks"]) == (2, 18)
    # the scene draws {A, A}, {A, B}, {B, B}: -0.1, -0.05, 0; the interval reaches 0
    assert d.lo == pytest.approx(-0.1, abs=1e-6) and d.hi == pytest.approx(0.0, abs=1e-6)
    _interval(v.loc["Pooled"], "ΔMAE (m)", d)
    assert v.loc["Pooled", "EOGS MAE (m)"] == pytest.approx(d.baseline)
    assert v.loc["Pooled", "Relative (%)"] == pytest.approx(100 * d.relative)
    md = t.to_markdown()
    assert ("| SYN_A | not enough replicates (1 scene, 3 seeds) | 1 | 3 | 9 | -0.10 | -0.10 | "
            "-0.10 | 3/3 |") in md
    # the power line: (z_0.975 + z_0.8) x sd of the pooled replicates / pooled EOGS MAE
    rel = (1.959964 + 0.841621) * d.sd / d.baseline
    (line,) = [n for n in t.notes if n.startswith("Power:")]
    assert f"with 80 % power (two-sided 5 %) is {100 * rel:.1f} % of EOGS's MAE" in line
    assert f"(1.960 + 0.842) x {d.sd:.3g} m / {d.baseline:.3g} m" in line
    assert "(2 scenes, 3 seeds, 18 blocks)" in line
    assert any("A verdict needs 3 scenes and 2 seeds in every scene" in n for n in t.notes)


def test_block_size_table_rows_against_metrics_paired(runs):
    (t,) = block_size_table(*_sel(runs))
    v = t.values()
    assert list(v["Block (cells)"]) == [16, 32, 48]
    assert list(v["Blocks"]) == [18, 8, 2]  # per 40 x 40 scene: 3 x 3, 2 x 2, 1
    pairs = {a: _pairs("hlcgs", "eogs", a) for a in ("SYN_A", "SYN_B")}
    for (_, row), b in zip(v.iterrows(), (16, 32, 48)):
        d = paired_bootstrap(pairs, metrics=("mae",), block=b).pooled["mae"]
        _interval(row, "ΔMAE (m)", d)
        assert row["ΔMAE (m) sd"] == pytest.approx(d.sd, abs=1e-12)
        assert row["Scenes"] == 2
        assert row["Verdict"] == "not enough replicates (2 scenes, 3 seeds)"


def test_paired_table_matches_metrics_paired_on_the_same_arrays(runs):
    (t,) = paired_tables(*_sel(runs))
    v = t.values()
    names = {"HLC-GS": "hlcgs", "EOGS": "eogs", "EOGS (eq. 1)": "eogs-eq1",
             "HLC-GS (eq. 1)": "hlcgs-eq1", "HLC-GS w/o SLS": "hlcgs-no-sls"}  # display names
    got = {(names[r["Candidate"]], names[r["Baseline"]], r["AOI"]): r for _, r in v.iterrows()}
    assert {k[:2] for k in got} == {("hlcgs", "eogs"), ("eogs-eq1", "eogs"),
                                    ("hlcgs-eq1", "hlcgs"), ("hlcgs-eq1", "eogs-eq1"),
                                    ("hlcgs-no-sls", "hlcgs")}
    assert t.blocks == [0, 3, 6, 9, 12]  # per pair (in PAIRS order) 2 AOIs and Pooled
    for cand, base in [("hlcgs", "eogs"), ("hlcgs-eq1", "eogs-eq1")]:
        ref = paired_bootstrap({a: _pairs(cand, base, a) for a in ("SYN_A", "SYN_B")})
        for aoi in ("SYN_A", "SYN_B", "Pooled"):
            row = got[(cand, base, aoi)]
            diffs = ref.pooled if aoi == "Pooled" else ref.per_aoi[aoi]
            assert row["Runs"] == (6 if aoi == "Pooled" else 3)
            for key, group in (("mae", "ΔMAE (m)"), ("rmse", "ΔRMSE (m)"),
                               ("pag_2.5", "ΔPAG_2.5 (pts)"), ("pag_7.5", "ΔPAG_7.5 (pts)")):
                _interval(row, group, diffs[key])
    # one seed of the ablation: paired on seed 0 only; SLS removed is worse everywhere
    no_sls = got[("hlcgs-no-sls", "hlcgs", "SYN_A")]
    assert no_sls["Runs"] == 1 and no_sls["ΔMAE (m) sign"] == "1/1"
    assert no_sls["ΔMAE (m) 2.5 %"] > 0
    assert any("Not run together: HLC-GS w/o RM vs HLC-GS" in n for n in t.notes)
    assert any("16 x 16-cell blocks (2000 resamples, RNG seed 0;" in n for n in t.notes)
    row = got[("hlcgs", "eogs", "Pooled")]
    assert (row["Scenes"], row["Seeds"], row["Blocks"]) == (2, "3", 18)
    assert (no_sls["Scenes"], no_sls["Seeds"]) == (1, "1")


def test_readout_decomposition(runs):
    (t,) = readout_table(*_sel(runs))
    v = t.values().set_index("Change")
    eogs_readout = v.loc["Readout on EOGS: EOGS (eq. 1) - EOGS"]
    for g in ("SYN_A", "SYN_B", "Pooled"):
        assert eogs_readout[f"{g} Δ"] == pytest.approx(-0.02, abs=1e-6)
        assert eogs_readout[f"{g} 97.5 %"] == pytest.approx(-0.02, abs=1e-6)
    assert eogs_readout["SYN_A sign"] == "3/3" and eogs_readout["Pooled sign"] == "6/6"
    assert v.loc["HLC terms, blended readout: HLC-GS - EOGS", "SYN_B Δ"] == 0.0
    assert v.loc["Both: HLC-GS (eq. 1) - EOGS", "SYN_A Δ"] == pytest.approx(-0.12, abs=1e-6)
    assert eogs_readout["Replicates (pooled)"] == "2 scenes, 3 seeds, 18 blocks"


def test_edge_error_table_against_metrics_analyses(runs):
    (t,) = edge_error_tables(*_sel(runs))
    v = t.values().set_index(["AOI", "Method"])
    shares = [edge_error_share(errors("hlcgs", "SYN_A", s), truth("SYN_A"),
                               np.isfinite(errors("hlcgs", "SYN_A", s)), k=2, step_m=2.0)
              for s in SEEDS]
    row = v.loc[("SYN_A", "HLC-GS")]
    assert row["Runs"] == 3
    for col, key, scale in (("Share of |error| (%)", "error_share", 100),
                            ("Share of cells (%)", "cell_share", 100),
                            ("MAE near (m)", "mae_near", 1), ("MAE far (m)", "mae_far", 1)):
        assert row[col] == pytest.approx(scale * np.mean([s[key] for s in shares]))
    # the building outline (2 x (10 + 20) cells, both sides, +-2 cells) is 15-30 % of the cells
    assert 15.0 < row["Share of cells (%)"] < 30.0
    assert t.blocks == [0, 5]


def test_report_has_the_sections_and_missing_runs_are_notes(runs, tmp_path):
    text = build_report(load_selection(runs))
    for title in ("## Claim check", "## Block-size sensitivity", "## Paired comparisons",
                  "## Readout decomposition", "## Error near height discontinuities"):
        assert title in text
    assert text.index("## Claim check") < text.index("## Ablation")
    tables = md_tables(text)
    assert "Claim check: does HLC-GS beat EOGS (MAE, strict common mask)?" in tables
    assert "Block-size sensitivity: pooled ΔMAE (HLC-GS - EOGS) by block size" in tables
    assert "\\toprule" in build_report(load_selection(runs), "latex")
    fabricate(tmp_path, "eogs", "SYN_A", 0, eogs_error("SYN_A", 0), transform=TRANSFORM)
    sel, cache = _sel(tmp_path)
    assert claim_check(sel, cache) == ["Claim check: omitted — needs hlcgs and eogs runs on the "
                                       "same AOI and seed"]
    assert readout_table(sel, cache)[0].startswith("Readout decomposition: omitted")
    assert block_size_table(sel, cache)[0].startswith("Block-size sensitivity: omitted")
    assert paired_tables(sel, cache)[0].startswith("Paired comparisons: omitted")
    note = edge_error_tables(sel, cache)[0]
    assert note.startswith("Error near height edges: omitted")
    assert "SYN_A: the records list no truth/SYN_A/SYN_A_DSM.tif among their inputs" in note


def test_sections_are_reachable_as_results_tables(runs):
    from bench import results

    df = results.load(runs)
    (t,) = results.table(df, "claim")
    assert t.label == "claim_check" and len(t.frame) == 3
    (e,) = results.table(df[df["method"] == "eogs"], "edge_error")
    assert set(e.values()["Method"]) == {"EOGS"}


def test_a_seed_whose_maps_share_no_cell_is_named_not_dropped_silently(tmp_path):
    for seed in (0, 1):
        b, c = eogs_error("SYN_A", seed), shrink(eogs_error("SYN_A", seed), 0.1)
        if seed == 1:
            b[:, 20:], c[:, :20] = np.nan, np.nan  # disjoint: no common cell
        fabricate(tmp_path, "eogs", "SYN_A", seed, b, transform=TRANSFORM)
        fabricate(tmp_path, "hlcgs", "SYN_A", seed, c, transform=TRANSFORM)
    (t,) = claim_check(*_sel(tmp_path))
    v = t.values()
    assert list(v["AOI"]) == ["SYN_A"] and v.loc[0, "ΔMAE (m) sign"] == "1/1"
    assert any(n.startswith("Left out: HLC-GS vs EOGS on SYN_A seed 1") for n in t.notes)


def test_a_verdict_needs_three_scenes_and_two_seeds_each(tmp_path):
    """Three scenes (SYN_C, SYN_D, SYN_E) of two seeds with a uniform gain: the pooled row names
    the winner, each scene row refuses; with one seed on one scene the pooled row refuses too."""
    for k, aoi in enumerate(("SYN_C", "SYN_D", "SYN_E")):
        for seed in (0, 1):
            e = eogs_error(aoi, 10 * k + seed)
            for out in ("ok", "thin")[:1 if (k == 0 and seed == 1) else 2]:
                fabricate(tmp_path / out, "eogs", aoi, seed, e, transform=TRANSFORM)
                fabricate(tmp_path / out, "hlcgs", aoi, seed, shrink(e, 0.1),
                          transform=TRANSFORM)
    (t,) = claim_check(*_sel(tmp_path / "ok"))
    v = t.values().set_index("AOI")
    assert list(v.index) == ["SYN_C", "SYN_D", "SYN_E", "Pooled"]
    for aoi in ("SYN_C", "SYN_D", "SYN_E"):
        assert v.loc[aoi, "Verdict"] == "not enough replicates (1 scene, 2 seeds)"
        assert v.loc[aoi, "ΔMAE (m) 97.5 %"] == pytest.approx(-0.1, abs=1e-6)
    assert v.loc["Pooled", "Verdict"] == "HLC-GS beats EOGS"
    assert (v.loc["Pooled", "Scenes"], v.loc["Pooled", "Seeds"], v.loc["Pooled", "Blocks"]) == \
        (3, "2", 27)
    assert v.loc["Pooled", "ΔMAE (m) sign"] == "6/6"
    (t,) = claim_check(*_sel(tmp_path / "thin"))
    v = t.values().set_index("AOI")
    assert v.loc["SYN_C", "Verdict"] == "not enough replicates (1 scene, 1 seed)"
    assert v.loc["SYN_C", "ΔMAE (m) 97.5 %"] == pytest.approx(-0.1, abs=1e-6)  # still shown
    assert v.loc["Pooled", "Verdict"] == "not enough replicates (3 scenes, 1-2 seeds)"
    assert v.loc["Pooled", "Seeds"] == "1-2"


def test_rows_of_a_comparison_with_styles_of_several_scenes():
    """STYLE@N scenes get one style row, or on request their scene rows and then the style row
    (the rows are built from metrics.paired's result alone)."""
    pairs = {aoi: [(eogs_error(aoi, s).astype(float),
                    shrink(eogs_error(aoi, s), 0.1).astype(float)) for s in (0, 1)]
             for aoi in ("SYN_C", "SYN_C@1", "SYN_C@2", "JAX_004")}
    res = paired_bootstrap(pairs, metrics=("mae",), n_boot=200)
    rows = comparison_rows(res)  # grouped: a style of several scenes is one row
    assert [r[0] for r in rows] == ["JAX_004", "style SYN_C", "Pooled"]
    per_scene = comparison_rows(res, per_scene=True)
    assert [r[0] for r in per_scene] == ["JAX_004", "SYN_C", "SYN_C@1", "SYN_C@2",
                                         "style SYN_C", "Pooled"]
    assert dict(per_scene)["SYN_C@1"] is res.per_aoi["SYN_C@1"]
    style = dict(rows)["style SYN_C"]["mae"]
    assert style == res.per_style["SYN_C"]["mae"] and style.replicates.scenes == 3
    assert verdict(style) == "HLC-GS beats EOGS"
    assert verdict(res.per_aoi["JAX_004"]["mae"]) == "not enough replicates (1 scene, 2 seeds)"
