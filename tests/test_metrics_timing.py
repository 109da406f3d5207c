"""PhaseTimer and memory helpers."""
import sys

import numpy as np
import pytest

from metrics.timing import (PhaseTimer, current_rss_bytes, memory_summary, peak_cuda_bytes,
                            peak_rss_bytes, reset_peak_rss)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_phase_timer_accumulates_per_phase():
    clock = FakeClock()
    timer = PhaseTimer(cuda_sync=False, clock=clock)
    with timer("train"):
        clock.t += 2.0
    with timer("export"):
        clock.t += 0.5
    with timer.phase("train"):
        clock.t += 1.0
    assert timer.to_dict() == {"train": 3.0, "export": 0.5}
    assert timer.counts == {"train": 2, "export": 1} and timer.total() == 3.5


def test_phase_timer_records_time_when_the_phase_raises():
    clock = FakeClock()
    timer = PhaseTimer(cuda_sync=False, clock=clock)
    with pytest.raises(RuntimeError):
        with timer("eval"):
            clock.t += 1.25
            raise RuntimeError("boom")
    assert timer.to_dict() == {"eval": 1.25}


def test_auto_sync_without_cuda_is_a_no_op_and_real_clock_advances():
    timer = PhaseTimer()
    with timer("x"):
        sum(range(10000))
    assert timer.to_dict()["x"] > 0


def test_peak_rss_grows_with_a_large_allocation():
    assert reset_peak_rss() == sys.platform.startswith("linux")
    base = current_rss_bytes() if sys.platform.startswith("linux") else peak_rss_bytes()
    a = np.ones(64 * 1024 * 1024 // 8)  # 64 MiB, touched
    assert peak_rss_bytes() >= base + 48 * 1024 * 1024
    del a


def test_cuda_helpers_none_without_cuda():
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        assert isinstance(peak_cuda_bytes(), int)
    else:
        assert peak_cuda_bytes() is None
        assert memory_summary()["peak_cuda_bytes"] is None
