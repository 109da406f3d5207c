"""The HLC weight schedule eta(t) of eq. 15.

Reading (the paper: "activated after T_start iterations and linearly increased to eta_max over the
subsequent 1000 iterations"; Algorithm 1 applies the HLC loss for t >= T_start), with 1-based
steps t:

* eta(t) = 0                                          for t <  T_start
* eta(t) = eta_max * (t - T_start + 1) / warmup       for T_start <= t < T_start + warmup
* eta(t) = eta_max                                    for t >= T_start + warmup - 1

so the first active step already has a non-zero weight (eta_max / warmup) and the ramp ends after
exactly ``warmup`` active steps. ``warmup = 0`` switches straight to eta_max.
"""
from __future__ import annotations

from .config import HLCConfig


def hlc_active(step: int, cfg: HLCConfig) -> bool:
    """Whether the HLC objective is part of the loss at 1-based ``step`` (Algorithm 1)."""
    return step >= cfg.t_start


def eta(step: int, cfg: HLCConfig) -> float:
    """eta(t) of eq. 15 at 1-based ``step``."""
    if step < cfg.t_start:
        return 0.0
    if cfg.warmup == 0:
        return cfg.eta_max
    return cfg.eta_max * min(1.0, (step - cfg.t_start + 1) / cfg.warmup)
