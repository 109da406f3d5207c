"""eta(t) of eq. 15 at its breakpoints, and the iteration scaling of the schedule."""
import pytest

from methods.layers.config import HLCConfig
from methods.layers.schedule import eta, hlc_active


def test_eta_at_breakpoints_paper_schedule():
    cfg = HLCConfig()  # T_start 3000, warmup 1000, eta_max 1.5e-2
    assert eta(1, cfg) == 0.0
    assert eta(2999, cfg) == 0.0 and not hlc_active(2999, cfg)
    assert hlc_active(3000, cfg)
    assert eta(3000, cfg) == pytest.approx(1.5e-2 / 1000)
    assert eta(3499, cfg) == pytest.approx(1.5e-2 * 0.5)
    assert eta(3998, cfg) == pytest.approx(1.5e-2 * 999 / 1000)
    assert eta(3999, cfg) == pytest.approx(1.5e-2)
    assert eta(4000, cfg) == pytest.approx(1.5e-2)
    assert eta(10_000, cfg) == pytest.approx(1.5e-2)


def test_eta_without_warmup_jumps_to_eta_max():
    cfg = HLCConfig(warmup=0, t_start=10, eta_max=0.03)
    assert eta(9, cfg) == 0.0 and eta(10, cfg) == 0.03


def test_scaled_schedule_keeps_the_paper_fractions():
    cfg = HLCConfig().scaled_schedule(1000)
    assert (cfg.t_start, cfg.warmup) == (300, 100)
    assert eta(299, cfg) == 0.0 and eta(399, cfg) == pytest.approx(1.5e-2)
    tiny = HLCConfig().scaled_schedule(5)
    assert tiny.t_start >= 1 and tiny.warmup >= 1
    with pytest.raises(ValueError, match="iterations"):
        HLCConfig().scaled_schedule(0)
