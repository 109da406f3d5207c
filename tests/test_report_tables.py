"""A table wider than a page becomes several in the text renderings (bench/report/tables.py,
Table.parts): the row labels repeated, column groups never cut, notes after the last part, one
LaTeX tabular per part; the HTML page and the CSV keep the whole table."""
import re

import pytest

from bench.report.tables import COLUMN_PAD_CHARS, PAGE_CHARS, Col, Table


def wide_table(n_groups=5, best=True):
    cols = [Col("Method", digits=None)] + [
        c for g in range(n_groups) for c in (Col("MAE", f"G{g}", best="min" if best else None),
                                             Col("PAG", f"G{g}", 1, best="max" if best else None))]
    rows = [["A"] + [v for g in range(n_groups) for v in (1.0 + g, 90.0 - g)],
            ["B"] + [v for g in range(n_groups) for v in (2.0 + g, 95.0 - g)]]
    t = Table.build("Wide", "wide", cols, rows)
    t.notes.append("a note")
    return t


def test_widths_are_the_widest_cell_or_header():
    t = wide_table(1)
    assert t.column_widths() == [len("Method"), len("1.00"), len("90.0")]
    t = Table.build("T", "t", [Col("x", digits=None), Col("value"), Col("v")],
                    [["a long label", 1.0, 123.456], ["b", 2.0, 1.0]], delta_ref=0)
    # a delta against row 0 is shown after the value
    assert t.column_widths() == [12, len("2.00 (↑1.00)"), len("1.00 (↓122.46)")]


def test_a_table_that_fits_is_one_part():
    t = wide_table(2)
    assert t.parts() == [t]
    assert t.to_latex().count("\\begin{tabular}") == 1
    assert "(part" not in t.to_markdown()


def test_parts_repeat_the_labels_and_keep_groups_whole():
    t = wide_table(5)
    key = len("Method") + COLUMN_PAD_CHARS
    # room for the key and two groups, not three
    page = key + 2 * (4 + COLUMN_PAD_CHARS) * 2 + 1  # "1.00", "90.0": 4 wide
    parts = t.parts(page)
    assert [p.title for p in parts] == [f"Wide (part {k} of 3)" for k in (1, 2, 3)]
    assert [p.label for p in parts] == ["wide", "wide_2", "wide_3"]
    assert [[c.group for c in p.columns] for p in parts] == [
        ["", "G0", "G0", "G1", "G1"], ["", "G2", "G2", "G3", "G3"], ["", "G4", "G4"]]
    assert all(list(p.frame.iloc[:, 0]) == ["A", "B"] for p in parts)
    assert parts[2].frame[("G4", "PAG")].tolist() == [86.0, 91.0]
    assert [p.notes for p in parts] == [[], [], ["a note"]]
    assert all(p.wide for p in parts)  # full-width floats
    for p in parts:  # each part within the page by the same estimate
        assert sum(w + COLUMN_PAD_CHARS for w in p.column_widths()) <= page
    # best in bold per column, as in the whole table
    bold = {(i, c.group, c.name) for i, r in enumerate(t.cells())
            for c, cell in zip(t.columns, r) if cell.bold}
    got = {(i, c.group, c.name) for p in parts for i, r in enumerate(p.cells())
           for c, cell in zip(p.columns, r) if cell.bold}
    assert got == bold and (0, "G3", "MAE") in got and (1, "G3", "PAG") in got


def test_a_group_wider_than_a_page_is_a_part_alone():
    t = wide_table(3)
    parts = t.parts(10)
    assert [[c.group for c in p.columns][1:] for p in parts] == [["G0"] * 2, ["G1"] * 2,
                                                                  ["G2"] * 2]


def test_latex_and_markdown_render_every_part_and_the_html_the_whole():
    n = 40  # 40 groups of 2 columns: far wider than a page
    t = wide_table(n)
    k = len(t.parts())
    assert k > 2
    latex = t.to_latex()
    assert latex.count("\\begin{tabular}") == k == latex.count("\\end{table*}")
    assert "\\label{tab:wide}" in latex and f"\\label{{tab:wide_{k}}}" in latex
    assert latex.count("% a note") == 1
    assert latex.index("% a note") > latex.rindex("\\begin{tabular}")
    md = t.to_markdown()
    assert len(re.findall(r"^### Wide \(part \d+ of \d+\)$", md, re.M)) == k
    for block in md.split("### ")[1:]:
        header = next(line for line in block.splitlines() if line.startswith("| "))
        assert header.startswith("| Method |")
    html = t.to_html()
    assert html.count("<table") == 1 and "G39" in html and "(part" not in html
    assert len(t.to_csv().splitlines()[0].split(",")) == 1 + 2 * n


def test_the_shipped_page_holds_two_style_blocks_of_the_results_table():
    """The per-AOI table's blocks (4 metrics, cells such as "0.69 ± 0.02") at the shipped page
    width: two blocks and the Method column fit, three do not."""
    cols = [Col("Method", digits=None)] + [
        Col(name, g) for g in ("S1", "S2", "S3")
        for name in ("MAE ↓", "RMSE ↓", "PAG_2.5 ↑", "PAG_7.5 ↑")]
    rows = [["Height-dispersion reg."] + [0.69] * 12]
    t = Table.build("R", "r", cols, rows, [[None] + [0.02] * 12])
    assert t.cells()[0][1].text == "0.69 ± 0.02"
    parts = t.parts()
    assert PAGE_CHARS == 150 and [len(p.columns) for p in parts] == [9, 5]


@pytest.mark.parametrize("fmt", ["markdown", "latex"])
def test_the_report_splits_what_it_renders(fmt):
    from bench.report.tables import render

    t = wide_table(40)
    assert render(t, fmt).count("(part 1 of") == 1
