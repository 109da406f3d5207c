"""`bench report --html`: the static page's structure, its figures (truth and input view from the
data root the records name, one colour range per row), and the page loaded from file:// in
headless Chromium: every table and image present and loaded, tables sortable, no console error,
a screenshot."""
import html as htmllib
import os
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bench.cli import main
from bench.report import build, to_text
from bench.report.html import write_html
from bench.report.maps import RasterCache
from bench.report.panels import aoi_panels, colour_index, palette
from bench.report.runs import load_selection
from bench.report.tables import Table
from cdp import Browser, chromium_path
from test_cli_fakemethod import STUDY_METHODS, fabricate, fabricate_study

AOIS = ("SYN_A", "JAX_004")
ROIS = {"SYN_A": (4, 6, 12, 10)}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    runs, data = root / "runs", root / "data"
    fabricate_study(runs, data, AOIS, seeds=(0, 1), shape=(32, 40))
    for tau in (0.35, 0.55):
        fabricate(runs, "hlcgs", "SYN_A", 0, np.ones((32, 40), np.float32),
                  diff={"hlc.tau_c": tau}, data_root=data)
    return runs, data


@pytest.fixture(scope="module")
def page(study, tmp_path_factory):
    runs, _ = study
    out = tmp_path_factory.mktemp("page")
    assert main(["report", "--runs", str(runs), "--html", str(out / "html"),
                 "--roi", "SYN_A=4,6,12,10"]) == 0
    report = build(load_selection(runs), ROIS, str(runs))
    return out / "html", report


def _n_tables(report) -> int:
    return sum(isinstance(it, Table) for _, items in report.parts for it in items)


def test_page_has_every_section_table_and_figure(page, study):
    html_dir, report = page
    text = (html_dir / "index.html").read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert not re.search(r"(src|href)=\"(https?:)?//", text)  # nothing from the network
    for sec, _ in report.parts:
        assert f'<section id="s-{sec.key}"><h2>{htmllib.escape(sec.title)}</h2>' in text
    assert text.count("<table") == _n_tables(report) >= 12
    # best in bold as in the Markdown: the same number of bold cells in both renderings
    md = to_text(report, "markdown")[0]
    assert text.count("<strong>") == len(re.findall(r"\*\*[^*]+\*\*", md)) > 10
    imgs = re.findall(r"<img ([^>]*)>", text)
    assert imgs and all('loading="lazy"' in a for a in imgs)
    srcs = [re.search(r'src="([^"]+)"', a).group(1) for a in imgs]
    assert all((html_dir / s).is_file() for s in srcs)
    assert len(srcs) == len(set(srcs)) == len(list((html_dir / "figures").rglob("*.png")))
    # per AOI a collapsible grid: view, truth, each method's DSM and error, risk, C_dom, ROI
    for aoi in AOIS:
        assert f'<details id="aoi-{aoi}"' in text
        files = {p.name for p in (html_dir / "figures" / aoi).iterdir()}
        assert "00-view-view.png" in files and "01-dsm-truth.png" in files
        for m in ("eogs", "hlcgs", "third-party-b"):
            assert f"01-dsm-{m}.png" in files and f"02-abs_error-{m}.png" in files
        assert "03-risk-hlcgs-R_HLC_pre.png" in files and "04-c_dom-hlcgs.png" in files
    roi = {p.name for p in (html_dir / "figures" / "SYN_A").iterdir() if "roi" in p.name}
    assert "05-roi_dsm-truth.png" in roi and "06-roi_abs_error-hlcgs.png" in roi
    assert "SYN_A: DSM of HLC-GS, seed 0 (run SYN_A/hlcgs/0-" in text  # what and which run
    assert "records.csv" in text and (html_dir / "records.csv").is_file()
    csvs = sorted(p.name for p in (html_dir / "tables").iterdir())
    assert len(csvs) == _n_tables(report) and "ablation.csv" in csvs


def test_panels_share_one_range_and_show_the_truth(study):
    runs, data = study
    sel = load_selection(runs)
    panels = aoi_panels(sel, "SYN_A", RasterCache(), ROIS)
    dsm = panels.row("dsm")
    assert dsm.panels[0].name == "truth"
    from metrics.raster_io import read_raster

    truth = read_raster(data / "truth" / "SYN_A" / "SYN_A_DSM.tif").data
    np.testing.assert_array_equal(dsm.panels[0].array, truth)
    allv = np.concatenate([p.array[np.isfinite(p.array)] for p in dsm.panels])
    assert (dsm.lo, dsm.hi) == pytest.approx(tuple(np.percentile(allv, [2, 98])))
    assert len(dsm.panels) == 1 + len(STUDY_METHODS)
    err = panels.row("abs_error")
    assert err.lo == 0.0 and len(err.panels) == len(STUDY_METHODS)
    view = panels.row("view").panels[0].array
    assert view.dtype == np.uint8 and view.shape == (32, 40, 3)
    roi = panels.row("roi_dsm")
    c, r, w, h = ROIS["SYN_A"]
    np.testing.assert_array_equal(roi.panels[0].array, truth[r:r + h, c:c + w])
    hl = next(p for p in roi.panels if p.name == "HLC-GS")
    assert hl.key == "hlcgs"  # the PNG is named by the registry name
    assert hl.array.shape == (h, w)  # the DSM shares the truth grid here: the same window
    # colours: one range for the row, NaN pale blue
    pal = palette("gray_r")
    a = pal[colour_index(np.array([[0.0, 1.0, 7.0, np.nan]]), 0.0, 1.0)]
    assert [tuple(v) for v in a[0]] == [(255, 255, 255), (0, 0, 0), (0, 0, 0), (0x9e, 0xca, 0xe1)]


def test_panel_pngs_show_the_rows_range(study, page):
    """The page's error PNGs are the |error| maps through the row's shared range."""
    html_dir, _ = page
    runs, _ = study
    panels = aoi_panels(load_selection(runs), "SYN_A", RasterCache(), ROIS)
    row = panels.row("abs_error")
    pal = palette("gray_r")
    for p in row.panels[:3]:
        with Image.open(html_dir / "figures" / "SYN_A" / f"02-abs_error-{p.key}.png") as im:
            got = np.asarray(im.convert("RGB"))
        np.testing.assert_array_equal(got, pal[colour_index(p.array, row.lo, row.hi)])


def test_truth_of_other_data_is_not_shown(study, tmp_path):
    runs, data = study
    import shutil

    moved = tmp_path / "data"
    shutil.copytree(data, moved)
    truth = moved / "truth" / "SYN_A" / "SYN_A_DSM.tif"
    truth.write_bytes(truth.read_bytes() + b"\0")  # a different file under the same name
    from bench.report.inputs import aoi_inputs

    sel = load_selection(runs)
    rs = sel.reference("eogs")
    for r in rs:
        r.rec["data"]["root"] = str(moved)
    ins = aoi_inputs("SYN_A", [r for r in rs if r.aoi == "SYN_A"])
    assert ins.truth is None and ins.view is not None
    assert ins.notes == [f"no truth panel: {truth}: differs from the runs' input (sha256)"]


def test_markdown_links_its_figures(study, tmp_path):
    runs, _ = study
    out = tmp_path / "rep" / "report.md"
    assert main(["report", "--runs", str(runs), "--out", str(out),
                 "--figures", str(tmp_path / "figs")]) == 0
    text = out.read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert "../figs/SYN_A_dsm.png" in links and "../figs/JAX_004_risk.png" in links
    assert all((out.parent / link).is_file() for link in links)
    assert len(links) == 6
    plain = to_text(build(load_selection(runs)), "markdown")[0]
    assert "_Figures: not written" in plain and "![" not in plain


def test_cli_html_only_prints_nothing_and_figures_need_the_text_report(study, tmp_path, capsys):
    runs, _ = study
    assert main(["report", "--runs", str(runs), "--html", str(tmp_path / "h")]) == 0
    out, err = capsys.readouterr()
    assert out == "" and f"wrote {tmp_path / 'h' / 'index.html'}" in err
    assert main(["report", "--runs", str(runs), "--html", str(tmp_path / "h2"),
                 "--figures", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --figures goes with the text report") and err.count("\n") == 1
    assert not (tmp_path / "h2").exists()
    assert main(["report", "--runs", str(runs), "--html", str(tmp_path / "h3"), "--markdown"]) == 0
    assert capsys.readouterr().out.startswith("# HLC-Bench report")


def test_a_section_figure_renders_in_every_format(study, tmp_path, monkeypatch):
    """A section carrying a figure (e.g. a convergence plot): one entry in SECTIONS, rendered
    by the text and HTML renderings alike."""
    from bench.report import document
    from bench.report.items import Figure
    from metrics.raster_io import write_png

    def plot(sel):
        return ["a note", Figure("demo_plot", "a demo plot of the runs",
                                 lambda p: write_png(p, np.zeros((8, 16, 3), np.uint8)))]

    runs, _ = study
    monkeypatch.setattr(document, "SECTIONS",
                        document.SECTIONS + [document.Section("demo", "Demo", plot)])
    report = build(load_selection(runs))
    md, written = to_text(report, "markdown", tmp_path / "f", tmp_path)
    assert "## Demo\n\n_a note_\n\n![a demo plot of the runs](f/demo_plot.png)" in md
    assert tmp_path / "f" / "demo_plot.png" in written
    tex = to_text(report, "latex")[0]
    assert "% Figure (a demo plot of the runs): not written" in tex
    tex = to_text(report, "latex", tmp_path / "f", tmp_path)[0]
    assert ("\\includegraphics[width=\\linewidth]{f/demo_plot.png}\n"
            "\\caption{a demo plot of the runs}") in tex
    files = write_html(report, tmp_path / "html")
    page = (tmp_path / "html" / "index.html").read_text()
    assert '<section id="s-demo"><h2>Demo</h2>' in page
    assert 'src="figures/demo_plot.png"' in page
    assert tmp_path / "html" / "figures" / "demo_plot.png" in files


# ---------------------------------------------------------------------------- in the browser
LOAD_ALL = """(async () => {
  document.querySelectorAll("details").forEach(d => { d.open = true; });
  const imgs = Array.from(document.images);
  const t0 = performance.now();
  imgs.forEach(i => { i.loading = "eager"; });
  await Promise.all(imgs.map(i => i.complete ? null
                             : new Promise(r => { i.onload = i.onerror = r; })));
  return {n: imgs.length, broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0))
                                       .map(i => i.getAttribute("src")),
          tables: document.querySelectorAll("table").length,
          rows: Array.from(document.querySelectorAll("table")).map(t => t.tBodies[0].rows.length),
          all_ms: performance.now() - t0};
})()"""

SORT = """(() => {
  const t = document.getElementById("tab-runtime");
  const th = t.tHead.rows[t.tHead.rows.length - 1].cells[3];  // Train (min)
  const col = () => Array.from(t.tBodies[0].rows).map(r => parseFloat(r.cells[3].textContent));
  th.click();
  const up = col();
  th.click();
  return [up, col(), th.getAttribute("aria-sort")];
})()"""


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing on CI (.ci/run installs it)")
        pytest.skip("chromium not installed (apt-get install chromium; .ci/run installs it)")
    b = Browser(tmp_path_factory.mktemp("chromium-profile"))
    yield b
    b.close()


def test_page_in_headless_chromium(page, browser, tmp_path):
    html_dir, report = page
    browser.events.clear()
    browser.load((html_dir / "index.html").resolve().as_uri())
    nav_ms = browser.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd")
    lazy = browser.evaluate("Array.from(document.images).filter(i => i.complete && "
                            "i.naturalWidth > 0).length")
    res = browser.evaluate(LOAD_ALL)
    n_png = len(list((html_dir / "figures").rglob("*.png")))
    assert res["n"] == n_png and res["broken"] == []
    assert lazy < n_png  # closed AOIs and off-screen panels wait until they are needed
    assert res["tables"] == _n_tables(report)
    expect_rows = [len(it.frame) for _, items in report.parts for it in items
                   if isinstance(it, Table)]
    assert res["rows"] == expect_rows
    up, down, state = browser.evaluate(SORT)
    assert up == sorted(up) and down == sorted(up, reverse=True) and state == "descending"
    shot = browser.screenshot(Path(os.environ.get("HLCBENCH_SCREENSHOT", tmp_path / "page.png")))
    with Image.open(shot) as im:
        assert im.format == "PNG" and im.size[0] >= 800 and im.size[1] > 1000
        pixels = np.asarray(im.convert("RGB").resize((64, 256))).reshape(-1, 3)
        assert len(np.unique(pixels, axis=0)) > 20  # not a blank page
    assert browser.console_errors() == []
    print(f"page load {nav_ms:.0f} ms; all {res['n']} images {res['all_ms']:.0f} ms")


def test_console_errors_are_caught(browser, tmp_path):
    """The check itself: a page with a broken image and a script error is not clean."""
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><link rel="icon" href="data:,"></head><body>'
                   '<img src="missing.png"><script>console.error("boom")</script></body></html>')
    browser.events.clear()
    browser.load(bad.as_uri())
    res = browser.evaluate("Array.from(document.images).map(i => i.naturalWidth)")
    assert res == [0]
    errors = browser.console_errors()
    assert any("boom" in e for e in errors) and any("missing.png" in e for e in errors)
    browser.events.clear()
