"""The readout variants ``eogs-eq1`` and ``hlcgs-eq1``: trained as their source method, exported
with the paper's eq. 1 readout (altitude / accumulated opacity); registry, configs, checkpoint
reuse rules, and the readout on a hand-made model."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from methods.config_tree import configs_agree
from bench.hashing import to_plain
from methods.eogs.model import GaussianModel, rgb_to_sh
from methods.registry import get
from test_eogs_export import E0, FRAME, GRID, MIN_ALT, N0, SCALE, _scene, cell_of

OPAQUE = (E0 - 8.2, N0 + 7.9, 17.0)  # five stacked copies: accumulated opacity ~ 1
FAINT = (E0 + 6.1, N0 - 5.3, 12.0)  # one Gaussian of opacity 0.5


def _planted(name):
    """``name``'s default model holding only the OPAQUE stack and the FAINT Gaussian."""
    cfg = get(name).default_config("tiny")
    cfg = dataclasses.replace(cfg, device="cpu",
                              init=dataclasses.replace(cfg.init, density=0.001))
    m = get(name)()
    m.setup(_scene(), cfg, seed=0)
    pts = [OPAQUE] * 5 + [FAINT]
    opac = [0.9999] * 5 + [0.5]
    means = torch.tensor(FRAME.to_world(np.asarray(pts, np.float64)), dtype=torch.float32)
    n = len(pts)
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    m.model = GaussianModel({"means": means, "f_dc": torch.full((n, 3), rgb_to_sh(0.5)),
                             "opacity_logit": torch.logit(torch.tensor(opac)),
                             "log_scales": torch.full((n, 3), math.log(1.5 / SCALE)),
                             "quats": quats}, m.model.lrs, 1e-15)
    m.n_initial = n
    return m


@pytest.mark.parametrize("source, variant", [("eogs", "eogs-eq1"), ("hlcgs", "hlcgs-eq1")])
def test_eq1_readout_equals_the_blend_where_opaque_and_differs_where_not(source, variant):
    blended = _planted(source)
    eq1 = _planted(variant)
    eq1.load_state_dict(blended.state_dict())  # the same model, re-exported
    a, b = blended.export_dsm(GRID), eq1.export_dsm(GRID)
    op = a.diagnostics["opacity"]
    np.testing.assert_array_equal(op, b.diagnostics["opacity"])
    ro, rf = cell_of(*OPAQUE[:2]), cell_of(*FAINT[:2])
    assert op[ro] == pytest.approx(1.0, abs=0.01)
    # opaque: both read the Gaussians' height; the blend is short of it by the missing opacity
    # times the height above the background (here under 0.03 m)
    assert b.elevation[ro] == pytest.approx(OPAQUE[2], abs=1e-3)
    gap = (1.0 - op[ro]) * (OPAQUE[2] - MIN_ALT)
    assert b.elevation[ro] - a.elevation[ro] == pytest.approx(gap, abs=2e-3) and gap < 0.03
    # semi-transparent: eq. 1 still reads 12 m; the blend pulls it towards min_alt
    o = float(op[rf])
    assert 0.3 < o < 0.6
    assert b.elevation[rf] == pytest.approx(FAINT[2], abs=0.05)
    assert a.elevation[rf] == pytest.approx(o * FAINT[2] + (1 - o) * MIN_ALT, abs=0.05)
    assert b.elevation[rf] - a.elevation[rf] > 3.0
    # where the model is empty: eq. 1's eps prior reads min_alt, the blend reads min_alt
    empty = cell_of(E0 + 12.0, N0 + 12.0)
    assert a.elevation[empty] == pytest.approx(MIN_ALT, abs=1e-3)
    assert b.elevation[empty] == pytest.approx(MIN_ALT, abs=1e-3)
    # only the readout differs: every diagnostic is the same raster
    assert set(a.diagnostics) == set(b.diagnostics)
    for k in a.diagnostics:
        np.testing.assert_array_equal(a.diagnostics[k], b.diagnostics[k])


@pytest.mark.parametrize("source, variant", [("eogs", "eogs-eq1"), ("hlcgs", "hlcgs-eq1")])
def test_variant_configs_differ_from_the_source_only_in_the_readout(source, variant):
    cls = get(variant)
    assert cls.checkpoint_source == source and cls.name == variant
    for preset in ("cpu", "paper", "tiny"):
        mine, theirs = cls.default_config(preset), get(source).default_config(preset)
        assert mine.export.normalise_altitude and not theirs.export.normalise_altitude
        assert dataclasses.replace(mine, export=theirs.export) == theirs
    src = to_plain(get(source).default_config("cpu"))
    cfg = cls.default_config("cpu")
    assert not configs_agree(src, cfg)  # the generic rule would refuse the readout change
    assert cls.accepts_checkpoint(src, cfg)
    other = dict(src, schedule=dict(src["schedule"], iterations=7))  # a different training
    assert not cls.accepts_checkpoint(other, cfg)


def test_eogs_eq1_reuses_the_eogs_run_and_only_re_exports(tiny_root, tmp_path, capsys):
    from bench import records
    from bench.cli import main
    from metrics.raster_io import read_raster

    code = main(["run", "--methods", "eogs-eq1,eogs", "--aois", "SYN_SUBURB", "--data-root",
                 str(tiny_root), "--preset", "tiny", "--set", "iterations=4", "--out",
                 str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    got = {r.record["method"]: r for r in records.load_records(tmp_path)}
    src, eq1 = got["eogs"], got["eogs-eq1"]
    assert src.record["steps"] == 4  # the source ran first although listed second
    assert eq1.record["steps"] == 0
    assert eq1.record["reused_checkpoint"]["run"] == str(src.folder.resolve())
    assert eq1.record["config"]["export"]["normalise_altitude"] is True
    a, b = (read_raster(r.folder / "dsm.tif").data for r in (src, eq1))
    op = read_raster(src.folder / "diag_opacity.tif").data
    np.testing.assert_array_equal(op, read_raster(eq1.folder / "diag_opacity.tif").data)
    # after 4 steps nothing is opaque: the eq. 1 DSM lies above the background blend
    assert np.nanmax(op) < 0.9 and np.nanmean(b - a) > 0.5
