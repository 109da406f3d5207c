"""The README's Python examples ("Results in Python") run as written, on fabricated run records
and the built-in tiny synthetic AOI."""
import re
from pathlib import Path

import numpy as np
import pytest

from test_cli_fakemethod import fabricate

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(section: str) -> list[str]:
    text = README.read_text()
    start = text.index(f"## {section}\n")
    end = text.find("\n## ", start + 1)
    return re.findall(r"```python\n(.*?)```", text[start:end], re.S)


def test_readme_results_examples_run(tmp_path, monkeypatch, capsys):
    blocks = python_blocks("Results in Python")
    assert len(blocks) == 2
    runs = tmp_path / "runs"
    rng = np.random.default_rng(0)
    for method, scale in (("eogs", 2.0), ("hlcgs", 1.0)):
        for seed in (0, 1):
            fabricate(runs, method, "SYN_A", seed,
                      (scale * rng.normal(0, 1, (8, 8))).astype(np.float32))
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(blocks[0], "README.md (results)", "exec"), ns)
    assert len(ns["df"]) == 4 and ns["per_aoi"][0].label == "dsm_results_syn"
    out = capsys.readouterr().out
    assert "### Quantitative DSM results on the SYN scenes" in out and "Train (min)" in out
    ns = {}
    exec(compile(blocks[1], "README.md (evaluate)", "exec"), ns)
    ev = ns["ev"]
    # N(0, 0.5) noise: E|e| = 0.5 * sqrt(2 / pi) ~= 0.40 m, minus what the vertical shift absorbs
    assert ev.metrics["mae"] == pytest.approx(0.5 * np.sqrt(2 / np.pi), abs=0.03)
    assert ev.shift["dx"] == 0 and ev.shift["dy"] == 0
    assert capsys.readouterr().out.startswith("MAE 0.4")
