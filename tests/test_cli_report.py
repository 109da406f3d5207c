"""`bench report` from fabricated run records with known error maps: table values, Markdown and
LaTeX structure, omitted sections, figures, CLI errors."""
import re

import numpy as np
import pytest

from bench.cli import main
from bench.report import build_report
from bench.report.figures import figure_panels, write_figures
from bench.report.maps import RasterCache
from bench.report.runs import load_selection
from metrics.analyses import error_quartiles, risk_localisation
from metrics.scores import error_metrics
from test_cli_fakemethod import fabricate

SHAPE = (24, 24)
SCALE = {"eogs": 2.0, "eogs-replacement": 1.8, "hlcgs": 1.0, "hlcgs-no-rm": 1.2,
         "hlcgs-no-drc": 1.1, "hlcgs-no-sls": 1.5, "dispersion-reg": 2.2}


def base_error(aoi, seed):
    rng = np.random.default_rng([len(aoi), seed])
    e = rng.normal(0.0, 1.0, SHAPE).astype(np.float32)
    e[:3, :] = np.nan  # masked cells, shared by all methods
    return e


def err_of(method, aoi, seed, tau=None):
    e = SCALE[method] * base_error(aoi, seed)
    if method == "eogs-replacement":
        e[5, :] = np.nan  # a hole only this method has: the common mask drops row 5
    if tau is not None:
        e = e * (1.0 + abs(tau - 0.45))
    return e.astype(np.float32)


def c_dom(aoi, seed):
    return np.random.default_rng([3, seed, len(aoi)]).uniform(0, 1, SHAPE).astype(np.float32)


def risk_pre(aoi, seed):
    return np.abs(base_error(aoi, seed)) + 0.01 * np.arange(SHAPE[1])[None, :]


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("records")
    for aoi in ("SYN_A", "SYN_B", "JAX_004"):
        for method in SCALE:
            seeds = (0, 1) if method in ("eogs", "hlcgs") else (0,)
            if method == "dispersion-reg" and aoi != "SYN_A":
                continue  # incomplete AOI set: no mean
            for seed in seeds:
                diag, dom = {}, None
                if method == "eogs":
                    diag = {"C_dom": c_dom(aoi, seed)}
                    dom = 0.5 * err_of("eogs", aoi, seed)
                if method == "hlcgs":
                    diag = {"R_HLC_pre": risk_pre(aoi, seed), "R_HLC": risk_pre(aoi, seed) / 5}
                fabricate(out, method, aoi, seed, err_of(method, aoi, seed), diag=diag,
                          dominant_error=dom,
                          times={"train": 120.0 if method == "hlcgs" else 100.0, "export": 3.0,
                                 "eval": 1.0})
        for tau in (0.35, 0.55):
            fabricate(out, "hlcgs", aoi, 0, err_of("hlcgs", aoi, 0, tau), diff={"hlc.tau_c": tau})
    fabricate(out, "eogs", "SYN_A", 0, err_of("eogs", "SYN_A", 0), preset="paper")
    from bench import records
    st = records.Staging(records.run_dir(out, "SYN_A", "hlcgs", "9-deadbeef"))
    st.commit({"status": "failed", "method": "hlcgs", "aoi": "SYN_A", "seed": 9,
               "error": {"type": "RuntimeError", "message": "boom"}})
    return out


def md_tables(text):
    """{title: [rows as lists of cells]} of every pipe table after a '### title' line."""
    tables, title, rows = {}, None, None
    for line in text.splitlines():
        if line.startswith("### "):
            title, rows = line[4:], []
            tables[title] = rows
        elif line.startswith("|") and rows is not None:
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])])
    return tables


def whole(tables, title, n_key=1):
    """The rows of a table that the report split into parts ("TITLE (part k of n)",
    bench.report.tables.Table.parts) joined back side by side, the repeated key columns once;
    asserts it was split."""
    parts = [tables[f"{title} (part {k} of {n})"] for n in range(2, 20)
             for k in range(1, n + 1) if f"{title} (part 1 of {n})" in tables]
    assert len(parts) >= 2, title
    assert all([r[:n_key] for r in p] == [r[:n_key] for r in parts[0]] for p in parts)
    return [parts[0][i] + [c for p in parts[1:] for c in p[i][n_key:]]
            for i in range(len(parts[0]))]


def cell(v):
    return f"{v:.2f}"


def test_markdown_tables_are_well_formed_with_expected_sections(runs_dir):
    text = build_report(load_selection(runs_dir), "markdown")
    tables = md_tables(text)
    for title, rows in tables.items():
        assert len({len(r) for r in rows}) == 1, title  # same cell count in every row
        assert set(rows[1][0]) <= set(":-") and rows[1][0], title  # separator row
    for section in ("Per-AOI results", "Ablation", "Post-hoc replacement",
                    "Height-dispersion regularisation", "Runtime", "Parameter sensitivity",
                    "Dominant-height confidence", "Error quartiles", "Pre-HLC risk localisation",
                    "Local ROI"):
        assert f"## {section}" in text
    assert "1 failed run(s) not shown" in text
    assert "1 record(s) of other presets (paper) left out" in text
    assert "_ROI: omitted — no ROI given" in text


def test_per_aoi_table_values_bold_and_complete_means(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    # 2 AOIs and the Mean, 4 metrics each: wider than a page, so in parts
    syn = whole(tables, "Quantitative DSM results on the SYN scenes (preset cpu)")
    header = syn[0]
    assert header[:5] == ["Method", "SYN_A MAE ↓", "SYN_A RMSE ↓", "SYN_A PAG_2.5 ↑",
                          "SYN_A PAG_7.5 ↑"]
    assert header[-4:] == ["Mean MAE ↓", "Mean RMSE ↓", "Mean PAG_2.5 ↑", "Mean PAG_7.5 ↑"]
    rows = {r[0]: r for r in syn[2:]}
    # the paper's order under the display names (bench/report/method_names.py)
    assert list(rows) == ["EOGS", "EOGS + Replacement", "Height-dispersion reg.",
                          "HLC-GS w/o RM", "HLC-GS w/o DRC", "HLC-GS w/o SLS", "HLC-GS"]
    maes = [error_metrics(err_of("hlcgs", "SYN_A", s)[np.isfinite(err_of("hlcgs", "SYN_A", s))])["mae"]
            for s in (0, 1)]
    assert rows["HLC-GS"][1] == f"**{np.mean(maes):.2f} ± {np.std(maes, ddof=1):.2f}**"
    assert not rows["EOGS"][1].startswith("**")
    # dispersion-reg ran on SYN_A only: no mean, and its SYN_B cells are empty
    disp = rows["Height-dispersion reg."]
    assert disp[-4:] == ["–"] * 4 and disp[5] == "–"
    m_a = np.mean([error_metrics(e[np.isfinite(e)])["mae"] for e in
                   (err_of("eogs", "SYN_A", 0), err_of("eogs", "SYN_A", 1))])
    m_b = np.mean([error_metrics(e[np.isfinite(e)])["mae"] for e in
                   (err_of("eogs", "SYN_B", 0), err_of("eogs", "SYN_B", 1))])
    assert rows["EOGS"][-4] == cell((m_a + m_b) / 2)
    assert "Quantitative DSM results on the JAX scenes (preset cpu)" in tables


def test_ablation_deltas_against_full_hlcgs(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    t = tables["Ablation of the HLC-GS modules (deltas against the full HLC-GS)"]
    rows = {r[0]: r for r in t[2:]}
    assert list(rows) == ["(a) EOGS", "(b) HLC-GS w/o RM", "(c) HLC-GS w/o DRC",
                          "(d) HLC-GS w/o SLS", "(e) HLC-GS"]
    assert rows["(a) EOGS"][1:4] == ["×", "×", "×"]
    assert rows["(c) HLC-GS w/o DRC"][1:4] == ["✓", "×", "✓"]
    aois = ("JAX_004", "SYN_A", "SYN_B")

    def mean_mae(m, seeds):
        return np.mean([np.mean([error_metrics(err_of(m, a, s)[np.isfinite(err_of(m, a, s))])["mae"]
                                 for s in seeds]) for a in aois])
    full, no_sls = mean_mae("hlcgs", (0, 1)), mean_mae("hlcgs-no-sls", (0,))
    assert rows["(d) HLC-GS w/o SLS"][4] == f"{no_sls:.2f} (↑{no_sls - full:.2f})"
    assert rows["(e) HLC-GS"][4] == f"**{full:.2f}**"


def test_replacement_uses_the_strict_common_mask(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    t = tables["Post-hoc dominant-height replacement vs training-time HLC (strict common mask)"]
    rows = {r[0]: r for r in t[2:]}
    assert list(rows) == ["EOGS", "EOGS + Replacement", "HLC-GS"]
    vals = []
    for a in ("JAX_004", "SYN_A", "SYN_B"):
        errs = [err_of(m, a, 0) for m in ("eogs", "eogs-replacement", "hlcgs")]
        common = np.logical_and.reduce([np.isfinite(e) for e in errs])
        assert not common[5].any()  # the replacement's hole is out of every method's cells
        vals.append(error_metrics(errs[0][common])["mae"])
    assert rows["EOGS"][1] == cell(np.mean(vals))


def test_quartiles_and_risk_match_the_metrics_analyses(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    q = tables["Error-stratified comparison (EOGS error quartiles)"]
    per_aoi = []
    for a in ("JAX_004", "SYN_A", "SYN_B"):
        dfs = []
        for s in (0, 1):
            eb, ec = err_of("eogs", a, s), err_of("hlcgs", a, s)
            dfs.append(error_quartiles(eb, ec, np.isfinite(eb) & np.isfinite(ec)))
        per_aoi.append(np.mean([df["delta_mae"].to_numpy() for df in dfs], axis=0))
    expect = np.mean(per_aoi, axis=0)
    assert [r[0] for r in q[2:]] == ["Q1", "Q2", "Q3", "Q4"]
    assert [r[3] for r in q[2:]] == [cell(v) for v in expect]
    assert float(q[-1][3]) > float(q[2][3]) > 0  # errors halved: gains grow with the quartile
    r = tables["Pre-HLC risk localisation (cells ranked by the HLC-GS run's pre-activation risk)"]
    syn_a = [row for row in r[2:] if row[0] == "SYN_A"]
    assert [row[1] for row in syn_a] == ["top 10%", "rest 90%", "top 20%", "rest 80%"]
    dfs = []
    for s in (0, 1):
        eb, ec = err_of("eogs", "SYN_A", s), err_of("hlcgs", "SYN_A", s)
        rk = risk_pre("SYN_A", s)
        dfs.append(risk_localisation(rk, eb, ec, np.isfinite(eb) & np.isfinite(ec)))
    red = np.mean([df.iloc[0]["mae_reduction"] for df in dfs])
    assert syn_a[0][4] == cell(red)
    assert [row[0] for row in r[2:]][-4:] == ["Mean"] * 4


def test_confidence_bins_pool_the_eogs_runs(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    t = tables["Accuracy of dominant-height hypotheses by C_dom (EOGS model)"]
    assert [r[0] for r in t[2:]] == ["0.0-0.2", "0.2-0.4", "0.4-0.6", "0.6-0.8", "0.8-1.0"]
    assert sum(float(r[1]) for r in t[2:]) == pytest.approx(100.0, abs=0.05)
    for r in t[2:]:  # the dominant error is half the eogs error, cell by cell
        assert float(r[3]) == pytest.approx(float(r[2]) / 2, abs=0.011)


def test_sensitivity_from_sweeps(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    s = tables["Sensitivity: MAE range over the tested values"]
    row = next(r for r in s[2:] if r[0] == "hlc.tau_c")
    assert row[1] == "HLC-GS" and row[2] == "0.35, 0.45, 0.55"
    d = tables["Sensitivity of HLC-GS to hlc.tau_c (JAX_004, SYN_A, SYN_B)"]
    assert [r[0] for r in d[2:]] == ["0.35", "0.45 (default)", "0.55"]
    assert d[3][1].startswith("**")  # the default (no inflation) is best


def test_runtime_and_dispersion_tables(runs_dir):
    tables = md_tables(build_report(load_selection(runs_dir), "markdown"))
    rt = {r[0]: r for r in tables["Runtime per scene"][2:]}
    assert rt["HLC-GS"][1] == "6" and rt["HLC-GS"][3] == "2.00" and rt["EOGS"][3] == "1.67"
    assert rt["HLC-GS"][4] == "12.000"  # 120 s / 10 steps
    disp = tables["Height-dispersion regularisation under the same backbone"]
    assert [r[0] for r in disp[2:]] == ["EOGS", "Height-dispersion reg.", "HLC-GS"]
    assert "Means over AOIs: SYN_A." in build_report(load_selection(runs_dir), "markdown")


def test_roi_rows(runs_dir):
    text = build_report(load_selection(runs_dir), "markdown", rois={"SYN_A": (2, 4, 8, 8)})
    t = md_tables(text)["Local ROI comparison (same cells for every method)"]
    hl = next(r for r in t[2:] if r[1] == "HLC-GS")
    e = [err_of("hlcgs", "SYN_A", 0), err_of("eogs", "SYN_A", 0)]
    common = np.logical_and.reduce([np.isfinite(err_of(m, "SYN_A", 0)) for m in SCALE])
    win = np.zeros(SHAPE, bool)
    win[4:12, 2:10] = True
    assert hl[2] == f"**{error_metrics(e[0][win & common])['mae']:.2f}**"


def _tex_structure(text):
    """Checks a LaTeX report the way a compiler would trip: environments, braces, booktabs,
    cells per row."""
    body = "\n".join(ln for ln in text.splitlines() if not ln.startswith("%"))
    stack = []
    for m in re.finditer(r"\\(begin|end)\{([^}]*)\}", body):
        if m.group(1) == "begin":
            stack.append(m.group(2))
        else:
            assert stack and stack.pop() == m.group(2), m.group(0)
    assert not stack
    depth = 0
    for ch in re.sub(r"\\[{}]", "", body):
        depth += ch == "{"
        depth -= ch == "}"
        assert depth >= 0
    assert depth == 0
    n_tables = 0
    for tab in re.findall(r"\\begin\{tabular\}\{(.*?)\}\n(.*?)\\end\{tabular\}", body, re.S):
        spec, content = tab
        m = re.fullmatch(r"l(?:\*\{(\d+)\}\{c\})?", spec)
        assert m, spec
        ncols = 1 + int(m.group(1) or 0)
        lines = content.strip().splitlines()
        assert lines[0] == "\\toprule" and lines[-1] == "\\bottomrule" and "\\midrule" in lines
        for ln in lines:
            if not ln.endswith("\\\\"):
                assert re.fullmatch(r"\\(toprule|midrule|bottomrule|cmidrule\(lr\)\{\d+-\d+\})", ln), ln
                continue
            cells = re.split(r"(?<!\\)&", ln[:-2])
            spans = sum(int(re.match(r"\s*\\multicolumn\{(\d+)\}", c).group(1))
                        if "\\multicolumn" in c else 1 for c in cells)
            assert spans == ncols, ln
            assert not re.search(r"(?<!\\)[_%#]", re.sub(r"\$[^$]*\$", "", ln)), ln
        n_tables += 1
    return n_tables


def test_latex_report_structure(runs_dir):
    text = build_report(load_selection(runs_dir), "latex", rois={"SYN_A": (2, 4, 8, 8)})
    assert text.startswith("% HLC-Bench report")
    assert _tex_structure(text) >= 12
    assert "\\label{tab:dsm_results_syn}" in text and "\\label{tab:ablation}" in text
    assert "\\multicolumn{4}{c}{SYN\\_A}" in text and "PAG$_{2.5}$ $\\uparrow$" in text
    assert "{\\color{red}$\\uparrow$" in text  # a degradation against HLC-GS
    assert "$\\pm$" in text and "\\textbf{" in text


def test_missing_sections_are_one_line_notes(tmp_path):
    fabricate(tmp_path, "eogs", "SYN_A", 0, err_of("eogs", "SYN_A", 0))
    text = build_report(load_selection(tmp_path), "markdown")
    for line in ("_Ablation: omitted — needs runs of hlcgs",
                 "_Post-hoc replacement: omitted — needs runs of eogs and eogs-replacement_",
                 "_Height-dispersion comparison: omitted — no runs of dispersion-reg_",
                 "_Sensitivity: omitted", "_Error quartiles: omitted", "_Risk localisation: omitted",
                 "_Confidence bins: omitted"):
        assert line in text
    assert "### Quantitative DSM results on the SYN scenes" in text
    tex = build_report(load_selection(tmp_path), "latex")
    # the main comparison, the per-AOI results and the runtime
    assert "% Ablation: omitted" in tex and _tex_structure(tex) == 3


def test_figures_share_a_colour_range_per_aoi(runs_dir, tmp_path):
    from PIL import Image

    sel = load_selection(runs_dir)
    panels = figure_panels(sel, "SYN_A", RasterCache())
    errs, lo, hi = panels["abs_error"]
    allv = np.concatenate([np.abs(a[np.isfinite(a)]) for _, a in errs])
    assert lo == 0.0 and hi == pytest.approx(np.percentile(allv, 98))
    assert len(errs) == len(SCALE)
    risks, lo, hi = panels["risk"]
    assert [n for n, _ in risks] == ["HLC-GS R_HLC_pre", "HLC-GS R_HLC"]
    allr = np.concatenate([a[np.isfinite(a)] for _, a in risks])
    assert lo == 0.0 and hi == pytest.approx(min(np.percentile(allr, 99), 1.0))
    written = write_figures(sel, tmp_path / "fig", aois=["SYN_A"])
    assert sorted(p.name for p in written) == ["SYN_A_abs_error.png", "SYN_A_dsm.png",
                                               "SYN_A_risk.png"]
    with Image.open(tmp_path / "fig" / "SYN_A_abs_error.png") as im:
        assert im.format == "PNG" and im.size[0] > 2 * im.size[1]


def test_cli_report_writes_files_and_rejects_bad_input(runs_dir, tmp_path, capsys):
    assert main(["report", "--runs", str(runs_dir), "--latex", "--out", str(tmp_path / "r.tex")]) == 0
    assert (tmp_path / "r.tex").read_text().startswith("% HLC-Bench report")
    assert main(["report", "--runs", str(runs_dir), "--preset", "paper"]) == 0
    out = capsys.readouterr().out
    assert "Built from 1 run record(s)" in out and "method preset paper" in out
    (tmp_path / "empty").mkdir()
    for argv, msg in ((["--runs", str(tmp_path / "empty")], "no run records"),
                      (["--runs", str(tmp_path / "nope")], "not a folder"),
                      (["--runs", str(runs_dir), "--roi", "SYN_A=1,2,3"], "expected AOI=col,row,width,height")):
        assert main(["report", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and msg in err and err.count("\n") == 1


def test_hlc_gradient_section_averages_the_seeds(tmp_path):
    from bench.report.hlc_gradients import hlc_gradient_table

    def info(seed):
        norms = {"eogs": 1.0 + seed, "hlc_dom": 0.1 * (seed + 1), "hlc_sec": 0.4, "hlc_far": 0.2,
                 "total": 1.5, "L_dom": 3.0, "L_sec": 2.0 + seed, "L_far": 1.0}
        steps = [{"step": s, "eta": 0.01, "omega_share": 0.9, "grad_norm": norms,
                  "drc_active_share": 0.25 * (seed + 1) if s != 3 else None} for s in (3, 6, 10)]
        return {"method_info": {"hlc_gradients": {"parameters": ["means"], "steps": steps}}}

    for seed in (0, 1):
        fabricate(tmp_path, "hlcgs", "SYN_A", seed, err_of("hlcgs", "SYN_A", seed),
                  diff={"hlc.t_start": 3}, extra=info(seed))
    fabricate(tmp_path, "eogs", "SYN_A", 0, err_of("eogs", "SYN_A", 0))  # no hlc_gradients
    (t,) = hlc_gradient_table(load_selection(tmp_path))
    df = t.values()
    assert list(df["Step"]) == ["3 (T_start)", "6 (middle)", "10 (last)"]
    assert list(df["Seeds"]) == [2, 2, 2] and set(df["Method"]) == {"HLC-GS"}
    row = df.iloc[1]
    assert row["DRC active (% of Ω)"] == pytest.approx(37.5)  # mean of 25 % and 50 %
    assert row["DRC active (% of Ω) std"] == pytest.approx(np.std([25.0, 50.0], ddof=1))
    assert np.isnan(df.iloc[0]["DRC active (% of Ω)"])  # Omega was empty at that step
    assert row["gradient norm ‖∇ EOGS‖"] == pytest.approx(1.5)
    assert row["ratio dom / sec"] == pytest.approx(0.15 / 0.4)  # ratio of the seed means
    assert row["ratio dom / EOGS"] == pytest.approx(0.15 / 1.5)
    assert row["unweighted norm L_sec"] == pytest.approx(2.5)
    assert "| HLC-GS | SYN_A | 6 (middle) | 2 | 37.5 ± 17.7 |" in t.to_markdown()
