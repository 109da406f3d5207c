"""Every method is printed under one display name (bench/report/method_names.py) in every table
of the report and in each of its renderings (Markdown, LaTeX, HTML, CSV); records keep the
registry names."""
import pytest

from bench.report import build, to_text
from bench.report.method_names import DISPLAY_NAMES, METHOD_ORDER, display_name
from bench.report.runs import load_selection
from bench.report.tables import Table
from test_cli_fakemethod import STUDY_METHODS, fabricate_study

METHODS = {**STUDY_METHODS, "eogs-eq1": 2.0, "hlcgs-eq1": 0.95, "hlcgs-replacement": 0.9}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("names")
    fabricate_study(root / "runs", root / "data", ["SYN_A", "SYN_B"], methods=METHODS,
                    seeds=(0, 1), shape=(32, 32))
    return build(load_selection(root / "runs"))


def test_the_mapping_covers_every_builtin_method_once():
    from methods.builtin import BUILTIN

    assert set(BUILTIN) <= set(DISPLAY_NAMES) and set(METHOD_ORDER) == set(DISPLAY_NAMES)
    assert len(set(DISPLAY_NAMES.values())) == len(DISPLAY_NAMES)  # no two methods alike
    assert display_name("hlcgs-no-rm") == "HLC-GS w/o RM"
    assert display_name("third-party-a") == "third-party-a"  # unknown: its own name


def test_no_table_cell_is_a_registry_name(report):
    """A known method whose registry name differs from its display name never appears as a
    cell (the main table once mixed "EOGS" with "eogs-replacement")."""
    renamed = {m for m, d in DISPLAY_NAMES.items() if m != d}
    tables = [it for _, items in report.parts for it in items if isinstance(it, Table)]
    assert len(tables) > 10
    seen = set()
    for t in tables:
        for row in t.cells():
            for cell in row:
                assert cell.text not in renamed, (t.label, cell.text)
                seen.add(cell.text)
    # the names the paper prints, in the tables
    assert {"EOGS", "HLC-GS", "EOGS + Replacement", "HLC-GS w/o SLS", "HLC-GS (eq. 1)",
            "HLC-GS + Replacement", "third-party-a"} <= seen


def test_every_rendering_carries_the_display_names(report):
    md, _ = to_text(report, "markdown")
    latex, _ = to_text(report, "latex")
    assert "| EOGS + Replacement |" in md and "| eogs-replacement |" not in md
    assert "HLC-GS w/o DRC &" in latex and "hlcgs-no-drc &" not in latex
    (t,) = [it for s, items in report.parts if s.key == "runtime" for it in items]
    assert t.to_csv().splitlines()[1].startswith("EOGS,")
    assert "<td>HLC-GS (eq. 1)</td>" in t.to_html()
    assert report.inputs.sel.methods[0] == "eogs"  # the selection keeps the registry names
