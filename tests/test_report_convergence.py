"""The report's "Convergence" section from the records' accuracy curves (bench run --curve-every)."""
import math

import numpy as np
import pytest

from bench.report import build, to_text
from bench.report.convergence import _table_steps, convergence_section, curves
from bench.report.items import Figure
from bench.report.runs import load_selection
from test_cli_fakemethod import fabricate


def _curve(steps, mae0, bias_b):
    return [{"step": s, "train_s": 0.1 * s, "mae": mae0 / (1 + i), "rmse": 2 * mae0 / (1 + i),
             "pag_2.5": 50.0 + i, "relief_slope": 0.5 + 0.1 * i,
             "class_bias": {"ground": 0.2 * i, "building": bias_b + i}}
            for i, s in enumerate(steps)]


@pytest.fixture
def runs(tmp_path):
    err = np.zeros((8, 8), np.float32)
    for seed, mae0 in ((0, 4.0), (1, 6.0)):
        fabricate(tmp_path, "eogs", "SYN_A", seed, err,
                  extra={"curve": _curve([10, 20, 30], mae0, -3.0)})
    # a seed whose curve lacks step 20: the mean keeps only the steps every seed has
    fabricate(tmp_path, "hlcgs", "SYN_A", 0, err, extra={"curve": _curve([10, 30], 3.0, -1.0)})
    fabricate(tmp_path, "hlcgs", "SYN_A", 1, err, extra={"curve": _curve([10, 20, 30], 5.0, -2.0)})
    fabricate(tmp_path, "eogs", "SYN_B", 0, err)  # no curve: not in the section
    return tmp_path


def test_mean_curves_over_seeds(runs):
    c = curves(load_selection(runs))
    assert set(c) == {"SYN_A"} and set(c["SYN_A"]) == {"eogs", "hlcgs"}
    e = c["SYN_A"]["eogs"]
    assert e["step"] == [10, 20, 30] and e["seeds"] == 2
    assert e["mae"] == pytest.approx([5.0, 2.5, 5.0 / 3])  # (4 + 6) / 2 / (1 + i)
    assert e["bias_building"] == pytest.approx([-3.0, -2.0, -1.0])
    assert all(math.isnan(v) for v in e["bias_tree"])
    h = c["SYN_A"]["hlcgs"]
    assert h["step"] == [10, 30]
    # seed 0 has its step 30 as its second point (i = 1), seed 1 as its third (i = 2)
    assert h["mae"] == pytest.approx([4.0, (3.0 / 2 + 5.0 / 3) / 2])


def test_section_table_and_figure(runs, tmp_path):
    items = convergence_section(load_selection(runs))
    (table, fig) = items
    assert isinstance(fig, Figure) and fig.name == "convergence"
    frame = table.frame
    assert list(frame.iloc[:, 0]) == ["EOGS", "HLC-GS"]
    assert frame.iloc[0, 2:5].tolist() == pytest.approx([5.0, 2.5, 5.0 / 3])
    assert math.isnan(frame.iloc[1, 3])  # hlcgs has no common step 20
    assert frame.iloc[0, 5] == pytest.approx(-1.0)  # final building bias
    assert frame.iloc[0, 7] == pytest.approx(0.7)  # final relief slope
    png = fig.draw(tmp_path / "c.png")
    assert png.stat().st_size > 1000
    md = to_text(build(load_selection(runs)), "markdown")[0]
    assert "## Convergence" in md and "Convergence on SYN_A" in md


def test_no_curve_is_a_note(tmp_path):
    fabricate(tmp_path, "eogs", "SYN_A", 0, np.zeros((4, 4), np.float32))
    (item,) = convergence_section(load_selection(tmp_path))
    assert item.startswith("Convergence: omitted") and "--curve-every" in item


def test_table_steps_keep_the_last():
    assert _table_steps([1, 2, 3]) == [1, 2, 3]
    picked = _table_steps(list(range(250, 10_001, 250)))
    assert len(picked) == 6 and picked[0] == 250 and picked[-1] == 10_000
