"""The report's main comparison (bench/report/sections.main_tables) from fabricated records with
known errors: the paper's row order and names, means over AOIs with the seed spread of the
per-seed means, training time and peak memory, and the note for a method missing an AOI."""
import numpy as np
import pytest

from bench.report import build_report
from bench.report.runs import load_selection
from bench.report.sections import main_tables
from test_cli_fakemethod import fabricate

SHAPE = (20, 20)


def constant_error(size):
    e = np.full(SHAPE, size, np.float32)
    e[::2] *= -1  # signed: half the cells under, half over; |e| = size everywhere
    return e


# |error| per (method, AOI, seed); 3dgs is better on SYN_A, worse on SYN_B
SIZES = {("eogs", "SYN_A", 0): 2.0, ("eogs", "SYN_B", 0): 4.0,
         ("eogs", "SYN_A", 1): 3.0, ("eogs", "SYN_B", 1): 5.0,
         ("3dgs", "SYN_A", 0): 1.0, ("3dgs", "SYN_B", 0): 6.0,
         ("3dgs", "SYN_A", 1): 1.0, ("3dgs", "SYN_B", 1): 8.0,
         ("hlcgs", "SYN_A", 0): 1.5}  # only one AOI: left out with a note


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("main")
    for (m, aoi, seed), size in SIZES.items():
        train = {"eogs": 60.0, "3dgs": 120.0, "hlcgs": 90.0}[m]
        fabricate(out, m, aoi, seed, constant_error(size),
                  times={"load": 0.1, "setup": 0.2, "train": train + seed * 30.0, "export": 1.0,
                         "eval": 1.0},
                  extra={"memory": {"peak_rss_bytes": (2 + seed) * 2**20 * (3 if m == "3dgs"
                                                                                 else 1),
                                    "peak_cuda_bytes": None}})
    return out


def _rows(t, frame):
    """Row label -> {column name: value} of one of the table's frames (values or spreads)."""
    names = [c.name for c in t.columns]
    labels = list(t.frame.iloc[:, 0])
    return {labels[i]: dict(zip(names, frame.iloc[i])) for i in range(len(frame))}


def test_main_table_rows_values_and_spread(runs):
    (t,) = main_tables(load_selection(runs))
    rows, sd = _rows(t, t.frame), _rows(t, t.std)
    assert list(rows) == ["3DGS", "EOGS"]  # the paper's order; hlcgs lacks SYN_B
    # per-seed means over the AOIs: eogs (2+4)/2 = 3, (3+5)/2 = 4; 3dgs 3.5, 4.5
    assert rows["EOGS"]["MAE ↓"] == pytest.approx(3.5)
    assert rows["3DGS"]["MAE ↓"] == pytest.approx(4.0)
    assert rows["EOGS"]["RMSE ↓"] == pytest.approx(3.5)  # constant |e|: RMSE = MAE per AOI
    assert sd["EOGS"]["MAE ↓"] == pytest.approx(np.std([3.0, 4.0], ddof=1))
    assert sd["3DGS"]["MAE ↓"] == pytest.approx(np.std([3.5, 4.5], ddof=1))
    # PAG_2.5: eogs seed 0 = (100 + 0) / 2, seed 1 = (0 + 0) / 2
    assert rows["EOGS"]["PAG_2.5 ↑"] == pytest.approx(25.0)
    assert rows["3DGS"]["Seeds"] == 2
    assert rows["3DGS"]["Train (min)"] == pytest.approx((120 + 150) / 2 / 60)
    assert rows["3DGS"]["Peak RSS (MiB)"] == pytest.approx(9.0)
    assert rows["EOGS"]["Peak RSS (MiB)"] == pytest.approx(3.0)
    assert any("HLC-GS" in n and "runs missing" in n for n in t.notes)


def test_main_table_in_every_format(runs):
    sel = load_selection(runs)
    md = build_report(sel)
    assert "## Main comparison" in md and md.index("## Main comparison") < md.index("## Per-AOI")
    assert "Main comparison on the SYN scenes" in md
    latex = build_report(sel, "latex")
    assert "main_comparison_syn" in latex and "3DGS" in latex


def test_main_table_without_a_complete_method(tmp_path):
    fabricate(tmp_path, "eogs", "SYN_A", 0, constant_error(1.0))
    fabricate(tmp_path, "3dgs", "SYN_B", 0, constant_error(1.0))
    assert main_tables(load_selection(tmp_path)) == [
        "Main comparison (SYN): omitted — no method ran on every SYN AOI (SYN_A, SYN_B)"]
