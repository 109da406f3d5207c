"""The report on scene sets (STYLE@N): per-AOI tables grouped by style, mean ± sd over the
style's scenes and seeds, the per-scene tables on request (bench report --per-scene), and the
wide per-scene table split for the page. Fabricated records (tests/test_cli_fakemethod.py's
fabricate_study) with known error maps; the expected numbers come from the records' own metrics
through pandas, not from the report's code."""
import numpy as np
import pytest

from bench import results
from bench.cli import main
from bench.report import build, to_text
from bench.report.runs import load_selection
from bench.report.scene_groups import SceneGroup, scene_groups
from bench.report.tables import Table
from test_cli_fakemethod import fabricate_study

STYLES = ("SYN_A", "SYN_B")
SCENES = [f"{s}@{n}" for s in STYLES for n in (100, 101, 102)]
METHODS = {"eogs": 2.0, "hlcgs": 1.0, "hlcgs-no-sls": 1.5, "eogs-replacement": 1.8,
           "eogs-eq1": 1.9}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    fabricate_study(root / "runs", root / "data", SCENES, methods=METHODS, seeds=(0, 1),
                    shape=(32, 32))
    return root / "runs"


def test_scene_groups_follow_the_styles():
    groups = scene_groups(["SYN_B@2", "SYN_A", "SYN_B", "SYN_A@10", "SYN_A@2", "JAX_004"])
    assert groups == [SceneGroup("JAX_004", ("JAX_004",)),
                      SceneGroup("SYN_A", ("SYN_A", "SYN_A@2", "SYN_A@10")),  # data-seed order
                      SceneGroup("SYN_B", ("SYN_B", "SYN_B@2"))]
    assert [g.label for g in groups] == ["JAX_004", "style SYN_A", "style SYN_B"]
    assert [g.label for g in scene_groups(["SYN_B@2", "SYN_A"], per_scene=True)] == [
        "SYN_A", "SYN_B@2"]
    # names that are no scenes of styles: every AOI on its own, in name order
    assert [g.label for g in scene_groups(["X@y", "SYN_A@1", "SYN_A@2"])] == [
        "SYN_A@1", "SYN_A@2", "X@y"]


def test_the_per_aoi_table_has_a_block_per_style(runs):
    df = results.load(runs)
    (t,) = results.table(df, "results")
    assert [g for g, _ in t.frame.columns][1:] == (["style SYN_A"] * 4 + ["style SYN_B"] * 4
                                                   + ["Mean"] * 4)
    ok = df[df.status == "ok"].assign(style_of=lambda d: d.aoi.str.split("@").str[0])
    for m, name in (("eogs", "EOGS"), ("hlcgs", "HLC-GS")):
        i = list(t.frame[("", "Method")]).index(name)
        for style in STYLES:
            runs_ = ok[(ok.method == m) & (ok.style_of == style)]
            assert len(runs_) == 6  # 3 scenes x 2 seeds
            scene_means = runs_.groupby("aoi")["mae"].mean()
            assert t.frame.iloc[i][(f"style {style}", "MAE ↓")] == pytest.approx(
                scene_means.mean())
            assert t.std.iloc[i][(f"style {style}", "MAE ↓")] == pytest.approx(
                runs_["mae"].std(ddof=1))
        assert t.frame.iloc[i][("Mean", "MAE ↓")] == pytest.approx(
            ok[ok.method == m].groupby("aoi")["mae"].mean().mean())
    assert any("style SYN_A = SYN_A@100, SYN_A@101, SYN_A@102" in n for n in t.notes)
    # the per-scene table on request: one block per scene, each mean ± sd over its seeds
    (p,) = results.table(df, "results", per_scene=True)
    assert [g for g, _ in p.frame.columns][1::4] == SCENES + ["Mean"]
    one = ok[(ok.method == "hlcgs") & (ok.aoi == "SYN_B@101")]["mae"]
    i = list(p.frame[("", "Method")]).index("HLC-GS")
    assert p.frame.iloc[i][("SYN_B@101", "MAE ↓")] == pytest.approx(one.mean())
    assert p.std.iloc[i][("SYN_B@101", "MAE ↓")] == pytest.approx(one.std(ddof=1))


def test_a_style_without_every_scene_has_no_value(runs, tmp_path):
    df = results.load(runs)
    partial = df[~((df.method == "hlcgs") & (df.aoi == "SYN_A@102"))]
    (t,) = results.table(partial, "results")
    i = list(t.frame[("", "Method")]).index("HLC-GS")
    assert np.isnan(t.frame.iloc[i][("style SYN_A", "MAE ↓")])
    assert not np.isnan(t.frame.iloc[i][("style SYN_B", "MAE ↓")])
    assert any("no style value" in n for n in t.notes)


def test_the_paired_sections_group_by_style(runs):
    sel = load_selection(runs)
    report = build(sel, keys=["claim", "paired", "readout", "edge_error", "quartiles", "risk"])
    tables = {t.label: t for _, items in report.parts for t in items if isinstance(t, Table)}
    claim = tables["claim_check"].values()
    assert list(claim["AOI"]) == ["style SYN_A", "style SYN_B", "Pooled"]
    # 3 scenes of 2 seeds per style: enough replicates for a verdict; HLC-GS halves the error
    assert list(claim["Verdict"]) == ["HLC-GS beats EOGS"] * 3
    assert list(claim["Scenes"]) == [3, 3, 6]
    edge = tables["edge_error"].values()
    assert set(edge["AOI"]) == {"style SYN_A", "style SYN_B"}
    assert set(edge[edge["AOI"] == "style SYN_A"]["Runs"]) == {6}
    assert list(tables["error_quartile_aoi"].values()["AOI"]) == ["style SYN_A", "style SYN_B"]
    risk = tables["risk_localization"].values()
    assert list(dict.fromkeys(risk["AOI"])) == ["style SYN_A", "style SYN_B", "Mean"]
    per = build(sel, keys=["claim", "quartiles"], per_scene=True)
    claim = [t for _, items in per.parts for t in items if isinstance(t, Table)][0].values()
    assert list(claim["AOI"]) == SCENES + ["style SYN_A", "style SYN_B", "Pooled"]
    assert set(claim["Verdict"][:6]) == {"not enough replicates (1 scene, 2 seeds)"}


def test_the_readout_table_has_a_block_per_style(runs, tmp_path):
    from bench.report.maps import RasterCache
    from bench.report.paired_sections import compare, readout_table

    sel = load_selection(runs)
    (t,) = readout_table(sel, RasterCache())
    v = t.values().set_index("Change")
    assert [g for g, n in t.frame.columns if n == "Δ"] == ["style SYN_A", "style SYN_B",
                                                           "Pooled"]
    ref = compare(sel, RasterCache(), "eogs-eq1", "eogs")
    row = v.loc["Readout on EOGS: EOGS (eq. 1) - EOGS"]
    assert row["style SYN_A Δ"] == pytest.approx(ref.per_style["SYN_A"]["mae"].estimate)
    assert row["Pooled 2.5 %"] == pytest.approx(ref.pooled["mae"].lo)
    assert np.isnan(v.loc["Readout on HLC-GS: HLC-GS (eq. 1) - HLC-GS", "style SYN_A Δ"])
    # eogs-eq1 missing on one scene of SYN_B: no SYN_B value and no pooled one
    df = results.load(runs)
    keep = df[~((df.method == "eogs-eq1") & (df.aoi == "SYN_B@102"))]
    (t,) = results.table(keep, "readout")
    row = t.values().set_index("Change").loc["Readout on EOGS: EOGS (eq. 1) - EOGS"]
    assert np.isnan(row["style SYN_B Δ"]) and np.isnan(row["Pooled Δ"])
    assert row["style SYN_A Δ"] == pytest.approx(ref.per_style["SYN_A"]["mae"].estimate)


def test_the_style_blocks_average_the_scene_rows(runs):
    """A style's quartile row is the mean of its scenes' rows of the per-scene table."""
    sel = load_selection(runs)

    def rows(per_scene):
        report = build(sel, keys=["quartiles"], per_scene=per_scene)
        (_, t2) = report.parts[0][1]
        return t2.values().set_index("AOI")

    grouped, per = rows(False), rows(True)
    for style in STYLES:
        scenes = [s for s in SCENES if s.startswith(style)]
        assert grouped.loc[f"style {style}"].tolist() == pytest.approx(
            per.loc[scenes].mean().tolist())


def test_cli_per_scene_flag_and_the_split_latex(runs, tmp_path, capsys):
    out = tmp_path / "r.tex"
    assert main(["report", "--runs", str(runs), "--latex", "--per-scene", "--out",
                 str(out)]) == 0
    tex = out.read_text()
    # 6 scenes and the Mean, 4 metrics each: 29 columns, no page holds them
    assert "Quantitative DSM results on the SYN scenes (preset cpu) (part 1 of" in tex
    assert "\\label{tab:dsm_results_syn_2}" in tex
    grouped = to_text(build(load_selection(runs)), "latex")[0]
    assert "\\multicolumn{4}{c}{style SYN\\_A}" in grouped
    assert "\\multicolumn{4}{c}{SYN\\_A@101}" in tex
    assert "\\multicolumn{4}{c}{SYN\\_A@101}" not in grouped
